"""The Dockerfile and .dockerignore have the properties the deployment needs.

No Docker engine runs here: the Dockerfile is parsed (with the small parser below) and its
properties are checked. The install itself is checked by the real image build, ``make
image-check`` (.ci/image-check: podman build, then the image's ``torquelab --help``, presets,
``serve`` and HEALTHCHECK), which needs root.
"""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from helpers import free_port

ROOT = Path(__file__).resolve().parent.parent
IMAGE_PREFIX = "/opt/torquelab"
"""Every path the builder stage writes lives under this prefix."""


# -- Dockerfile and .dockerignore parsing (for the checks below) ------------------------------
@dataclass
class Instruction:
    keyword: str
    """Upper-case instruction name (FROM, RUN, COPY, ...)."""
    value: str
    """Everything after the keyword (continuation lines joined, flags included)."""
    lineno: int
    """Line of the instruction's first line in the Dockerfile (1-based)."""

    def flags_and_rest(self) -> tuple[dict[str, str], str]:
        """Leading ``--name=value`` flags, and the remaining text."""
        flags: dict[str, str] = {}
        rest = self.value.strip()
        while rest.startswith("--"):
            m = re.match(r"--([A-Za-z0-9-]+)(?:=(\S*))?\s*", rest)
            if not m:
                break
            flags[m.group(1)] = m.group(2) if m.group(2) is not None else "true"
            rest = rest[m.end():]
        return flags, rest

    def exec_form(self) -> list[str] | None:
        """The JSON (exec) form of CMD/ENTRYPOINT/HEALTHCHECK CMD, or ``None`` for shell form."""
        _, rest = self.flags_and_rest()
        if self.keyword == "HEALTHCHECK":
            if not rest.startswith("CMD"):
                return None
            rest = rest[3:].strip()
        try:
            v = json.loads(rest)
        except json.JSONDecodeError:
            return None
        return v if isinstance(v, list) and all(isinstance(x, str) for x in v) else None


@dataclass
class Stage:
    base: str
    name: str | None
    instructions: list[Instruction] = field(default_factory=list)


def parse_dockerfile(text: str) -> list[Instruction]:
    """Instructions of a Dockerfile (comments dropped, backslash continuations joined)."""
    out: list[Instruction] = []
    buf: list[str] = []
    start = 0
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if not buf:
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            start = i
        elif line.lstrip().startswith("#"):
            continue  # comment lines inside a continued instruction are ignored
        if line.endswith("\\"):
            buf.append(line[:-1])
            continue
        buf.append(line)
        joined = " ".join(part.strip() for part in buf)
        buf = []
        keyword, _, value = joined.partition(" ")
        out.append(Instruction(keyword.upper(), value.strip(), start))
    if buf:
        raise ValueError(f"Dockerfile ends inside a continued instruction (line {start})")
    return out


def global_args(instructions: list[Instruction]) -> dict[str, str]:
    """ARGs declared before the first FROM, with their defaults."""
    args: dict[str, str] = {}
    for ins in instructions:
        if ins.keyword == "FROM":
            break
        if ins.keyword == "ARG":
            k, _, v = ins.value.partition("=")
            args[k.strip()] = v.strip()
    return args


def stages(instructions: list[Instruction]) -> list[Stage]:
    """The build stages, in order."""
    out: list[Stage] = []
    for ins in instructions:
        if ins.keyword == "FROM":
            _, rest = ins.flags_and_rest()
            parts = rest.split()
            name = parts[2] if len(parts) >= 3 and parts[1].upper() == "AS" else None
            out.append(Stage(parts[0], name))
        elif out:
            out[-1].instructions.append(ins)
    return out


def parse_env(value: str) -> dict[str, str]:
    """``ENV a=1 b=2`` (or the legacy ``ENV a 1``) as a dict."""
    words = shlex.split(value)
    if words and "=" not in words[0]:
        return {words[0]: " ".join(words[1:])}
    return dict(w.split("=", 1) for w in words)


def dockerignore_matcher(text: str):
    """A predicate ``excluded(relpath)`` for the patterns of a ``.dockerignore``.

    Docker semantics, for the subset used here: patterns are relative to the context root,
    ``*`` and ``?`` do not cross ``/``, ``**`` matches any number of directories, a path is
    excluded when it or one of its parents matches, ``!pattern`` re-includes; the last match wins.
    """
    rules: list[tuple[bool, re.Pattern]] = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        negate = line.startswith("!")
        pat = line[1:].strip() if negate else line
        pat = pat.strip("/")
        if pat.startswith("./"):
            pat = pat[2:]
        rx = ""
        i = 0
        while i < len(pat):
            if pat.startswith("**/", i):
                rx += "(?:.*/)?"
                i += 3
            elif pat.startswith("**", i):
                rx += ".*"
                i += 2
            elif pat[i] == "*":
                rx += "[^/]*"
                i += 1
            elif pat[i] == "?":
                rx += "[^/]"
                i += 1
            else:
                rx += re.escape(pat[i])
                i += 1
        rules.append((negate, re.compile(rx + r"\Z")))

    def excluded(rel: str) -> bool:
        rel = rel.strip("/")
        parts = rel.split("/")
        prefixes = ["/".join(parts[: k + 1]) for k in range(len(parts))]
        result = False
        for negate, rx in rules:
            if any(rx.match(p) for p in prefixes):
                result = not negate
        return result

    return excluded


TEXT = (ROOT / "Dockerfile").read_text()
INSTRUCTIONS = parse_dockerfile(TEXT)
STAGES = stages(INSTRUCTIONS)
FINAL = STAGES[-1]


def _final(keyword: str):
    return [i for i in FINAL.instructions if i.keyword == keyword]


def test_base_image_is_a_build_argument():
    assert global_args(INSTRUCTIONS) == {"BASE_IMAGE": "python:3.12-slim"}
    assert INSTRUCTIONS[0].keyword == "ARG"
    for st in STAGES:
        assert st.base == "${BASE_IMAGE}", f"FROM {st.base}: every stage must start from the build argument"


def test_multi_stage_copies_only_the_environment():
    assert len(STAGES) == 2 and STAGES[0].name == "builder"
    copies = _final("COPY")
    assert copies and all(c.flags_and_rest()[0].get("from") == "builder" for c in copies), \
        "the runtime stage copies the built environment only"


def test_calls_python3_never_bare_python():
    for ins in INSTRUCTIONS:
        if ins.keyword in ("RUN", "CMD", "HEALTHCHECK"):
            assert not re.search(r"(^|[\s\"'/])python(\s|\"|$)", ins.value), f"line {ins.lineno}: use python3"
    assert any("python3 -m venv" in i.value for i in STAGES[0].instructions if i.keyword == "RUN")


def test_dependencies_come_from_pyproject():
    builder_runs = " ".join(i.value for i in STAGES[0].instructions if i.keyword == "RUN")
    assert "tomllib" in builder_runs and "pyproject.toml" in builder_runs
    assert "['project']['dependencies']" in builder_runs
    assert "pip install" in builder_runs and "-e ." in builder_runs
    copied = [i.value for i in STAGES[0].instructions if i.keyword == "COPY"]
    assert copied[0].split()[0] == "pyproject.toml", "pyproject.toml is copied (and installed) before the sources"


def test_builder_writes_only_under_the_image_prefix():
    """The replay maps /opt/torquelab to a scratch directory: no other absolute path may be written."""
    for ins in STAGES[0].instructions:
        if ins.keyword in ("RUN", "WORKDIR"):
            paths = re.findall(r"(?<![\w.:])/[A-Za-z][\w./-]*", ins.value)
            bad = [p for p in paths if not p.startswith(IMAGE_PREFIX) and p != "/dev/null"]
            assert not bad, f"line {ins.lineno}: absolute paths outside {IMAGE_PREFIX}: {bad}"


def test_non_root_user():
    users = _final("USER")
    assert len(users) == 1
    user = users[0].value.split(":")[0]
    assert user != "root" and not (user.isdigit() and int(user) == 0)
    runs = " ".join(i.value for i in _final("RUN"))
    assert re.search(rf"useradd\b.*\b{re.escape(user)}\b", runs), "the user is created in the runtime stage"
    builder_runs = " ".join(i.value for i in STAGES[0].instructions if i.keyword == "RUN")
    assert "chmod -R a+rX /opt/torquelab" in builder_runs, "the installed tree is readable by the user"
    # USER comes after every RUN of the runtime stage, and before CMD.
    order = [i.keyword for i in FINAL.instructions]
    assert max(k for k, kw in enumerate(order) if kw == "RUN") < order.index("USER") < order.index("CMD")


def test_expose_cmd_and_healthcheck():
    assert [i.value for i in _final("EXPOSE")] == ["8080"]
    (cmd,) = _final("CMD")
    assert cmd.exec_form() == ["torquelab", "serve", "--host", "0.0.0.0"]
    (hc,) = _final("HEALTHCHECK")
    flags, _ = hc.flags_and_rest()
    assert {"interval", "timeout", "retries"} <= set(flags)
    argv = hc.exec_form()
    assert argv[0] == "python3" and argv[1] == "-c"
    assert "urllib.request" in argv[2] and "http://127.0.0.1:8080/" in argv[2]


def test_no_machine_specific_settings_in_the_dockerfile():
    """The local TLS setup (certificates, pip.conf) belongs to the test base image only."""
    assert "pip.conf" not in TEXT and "ca-certificates.crt" not in TEXT
    assert "localhost/" not in TEXT


class _Ok(BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200)
        self.end_headers()
        self.wfile.write(b"ok")

    def log_message(self, *args):
        pass


def test_healthcheck_command_works():
    """The HEALTHCHECK one-liner exits 0 against a server that answers 200, non-zero when nothing listens."""
    (hc,) = _final("HEALTHCHECK")
    argv = hc.exec_form()
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Ok)
    port = server.server_address[1]
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        code = argv[2].replace("127.0.0.1:8080", f"127.0.0.1:{port}")
        ok = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=30)
        assert ok.returncode == 0, ok.stderr
    finally:
        server.shutdown()
        server.server_close()
    dead = argv[2].replace("127.0.0.1:8080", f"127.0.0.1:{free_port()}")
    bad = subprocess.run([sys.executable, "-c", dead], capture_output=True, timeout=30)
    assert bad.returncode != 0


def test_dockerignore_excludes_environments_and_results():
    ignore = dockerignore_matcher((ROOT / ".dockerignore").read_text())
    for path in (".venv", ".venv/bin/python", ".git", ".git/HEAD", "app/__pycache__/cli.cpython-311.pyc",
                 "core/sub/__pycache__", ".pytest_cache", "runs/a.npz", "cache/x", "torquelab.egg-info",
                 "out.rrd"):
        assert ignore(path), f"{path} should not be sent to the build"
    # ... but everything the Dockerfile copies is kept.
    for ins in STAGES[0].instructions:
        if ins.keyword == "COPY":
            for src in ins.value.split()[:-1]:
                assert (ROOT / src).exists(), f"COPY {src}: missing from the repository"
                assert not ignore(src), f"COPY {src}: excluded by .dockerignore"
    for kept in ("core/params.py", "app/cli.py", "assets/vehicles", "pyproject.toml", "README.md"):
        assert not ignore(kept)


def test_dockerignore_matcher_semantics():
    m = dockerignore_matcher("*.egg-info\n**/__pycache__\nruns\n!runs/keep.npz\n")
    assert m("x.egg-info") and not m("sub/x.egg-info")  # '*' does not cross '/'
    assert m("a/b/__pycache__/c.pyc") and m("__pycache__")
    assert m("runs/a.npz") and not m("runs/keep.npz")


def test_parser_joins_continuations_and_skips_comments():
    ins = parse_dockerfile("# c\nFROM x AS b\nRUN a \\\n # inner\n    && b\nENV A=1 \\\n    B=2\n")
    assert [i.keyword for i in ins] == ["FROM", "RUN", "ENV"]
    assert ins[1].value == "a && b" and ins[1].lineno == 3
    assert parse_env(ins[2].value) == {"A": "1", "B": "2"}
    assert stages(ins)[0].name == "b"
