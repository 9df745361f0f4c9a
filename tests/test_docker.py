"""The Dockerfile and .dockerignore have the properties the deployment needs.

No Docker engine runs here: the Dockerfile is parsed (with the parser of
scripts/replay-docker-install) and checked; the slow test replays its install steps in a
fresh virtual environment from a clean copy of the repository. The real image build is
``make image-check`` (.ci/image-check), a separate check.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import re
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from helpers import free_port

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "replay-docker-install"


def _load_replay():
    loader = importlib.machinery.SourceFileLoader("replay_docker_install", str(SCRIPT))
    spec = importlib.util.spec_from_loader(loader.name, loader)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[loader.name] = mod  # dataclasses look the module up while the class is created
    loader.exec_module(mod)
    return mod


replay = _load_replay()
TEXT = (ROOT / "Dockerfile").read_text()
INSTRUCTIONS = replay.parse_dockerfile(TEXT)
STAGES = replay.stages(INSTRUCTIONS)
FINAL = STAGES[-1]


def _final(keyword: str):
    return [i for i in FINAL.instructions if i.keyword == keyword]


def test_base_image_is_a_build_argument():
    assert replay.global_args(INSTRUCTIONS) == {"BASE_IMAGE": "python:3.12-slim"}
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
            bad = [p for p in paths if not p.startswith(replay.IMAGE_PREFIX) and p != "/dev/null"]
            assert not bad, f"line {ins.lineno}: absolute paths outside {replay.IMAGE_PREFIX}: {bad}"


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
    def do_GET(self):  # noqa: N802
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
    ignore = replay.dockerignore_matcher((ROOT / ".dockerignore").read_text())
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
    m = replay.dockerignore_matcher("*.egg-info\n**/__pycache__\nruns\n!runs/keep.npz\n")
    assert m("x.egg-info") and not m("sub/x.egg-info")  # '*' does not cross '/'
    assert m("a/b/__pycache__/c.pyc") and m("__pycache__")
    assert m("runs/a.npz") and not m("runs/keep.npz")


def test_parser_joins_continuations_and_skips_comments():
    ins = replay.parse_dockerfile("# c\nFROM x AS b\nRUN a \\\n # inner\n    && b\nENV A=1 \\\n    B=2\n")
    assert [i.keyword for i in ins] == ["FROM", "RUN", "ENV"]
    assert ins[1].value == "a && b" and ins[1].lineno == 3
    assert replay.parse_env(ins[2].value) == {"A": "1", "B": "2"}
    assert replay.stages(ins)[0].name == "b"


def _dashboard_serves_at_head() -> bool:
    """Whether the committed tree (what the replay installs) has ``app.dashboard.serve``."""
    res = subprocess.run(["git", "-C", str(ROOT), "grep", "-q", "-E", r"^def serve\(", "HEAD", "--",
                          "app/dashboard.py", "app/dashboard/__init__.py"], capture_output=True)
    return res.returncode == 0


@pytest.mark.slow
def test_replay_install_in_a_fresh_environment():
    """The Dockerfile's install steps, replayed from `git archive HEAD` into a new venv (about a minute)."""
    if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    if subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", "HEAD:Dockerfile"], capture_output=True).returncode:
        pytest.skip("Dockerfile not committed yet: the replay installs from git archive HEAD")
    argv = [sys.executable, str(SCRIPT), "--json"]
    if not _dashboard_serves_at_head():
        argv.append("--no-serve")
    res = subprocess.run(argv, capture_output=True, text=True, timeout=1200)
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert res.returncode == 0 and summary["ok"], summary.get("error") or res.stderr[-2000:]
    assert summary["help_ok"] and summary["vehicle_presets"] >= 2
    if "--no-serve" not in argv:
        assert summary["healthcheck_exit"] == 0
