"""The repository explains itself: no file refers to notes, papers or data outside it (a clone has none)."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIP_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache", "node_modules", "build", "dist"}
SUFFIXES = {".py", ".md", ".toml", ".txt", ".cfg", ".yml", ".yaml", ".sh", ".json", ""}
# Spelled in pieces so that this file does not match itself.
OUTSIDE = re.compile("|".join([
    r"\.\./" + "shared", "/work" + "/", "PIT" + "FALLS", "SOURCES" + r"\.md", "shared" + "/(papers|tracks)",
    "papers'? " + "README", "CONTAINERS" + r"\.md",
]))


def _project_files():
    """The project's files: the tracked ones in a git checkout, else a walk that skips caches and environments."""
    res = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True)
    if res.returncode == 0 and res.stdout:
        rels = [Path(p) for p in res.stdout.decode().split("\0") if p]
    else:
        rels = [p.relative_to(ROOT) for p in ROOT.rglob("*")]
    for rel in rels:
        path = ROOT / rel
        if any(part in SKIP_DIRS or part.endswith(".egg-info") or (part.startswith(".") and part != ".ci"
               and part != rel.name) for part in rel.parts) or not path.is_file():
            continue
        if path.suffix in SUFFIXES and path.stat().st_size < 2_000_000:
            yield rel, path


def test_no_file_refers_outside_the_repository():
    hits = []
    for rel, path in _project_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{rel}:{i}: {line.strip()[:100]}")
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


def test_the_probe_sees_an_outside_reference():
    assert OUTSIDE.search("see ../" + "shar" + "ed/x.md") and OUTSIDE.search("(" + "SOUR" + "CES.md s.4)")
    assert not OUTSIDE.search('see docs/pitfalls.md "Norisring"')


def test_the_pitfalls_cited_in_the_code_exist():
    """Every pitfall cited by its title anywhere in the project is a heading of docs/pitfalls.md."""
    doc = (ROOT / "docs" / "pitfalls.md").read_text(encoding="utf-8")
    titles = {m.group(1).strip() for m in re.finditer(r"^#+\s+(.+)$", doc, re.M)}
    cited = set()
    for _rel, path in _project_files():
        if path.suffix not in (".py", ".md", ".toml"):
            continue
        text = path.read_text(encoding="utf-8", errors="replace").replace('\\"', '"')
        text = re.sub(r"\s*\n\s*(#\s*)?", " ", text)  # citations may wrap across lines
        cited |= {m.group(1) for m in re.finditer(r'docs/pitfalls\.md(?:``)?,? \(?"([^"]+)"', text)}
    assert cited, "no citation found: the probe is broken"
    assert not cited - titles, f"cited but not in docs/pitfalls.md: {sorted(cited - titles)}"
