"""The ``torquelab`` command: help, exit statuses, one-line errors, --json, record --from."""
from __future__ import annotations

import importlib.util
import io
import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from helpers import circle_trajectory, free_port

from app import cli, cliutil

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(sys.executable).with_name("torquelab")


def torquelab(*argv: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """Run the CLI in a fresh interpreter, as a user would (stdout/stderr are pipes, not TTYs)."""
    env = {**os.environ, "COLUMNS": "100", **kw.pop("env_extra", {})}
    env.pop("TORQUELAB_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=kw.pop("cwd", ROOT), env=env, **kw)


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("torquelab") and ": error:" in line]


def _module_exists(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def _require(module: str, attr: str, why: str):
    """``module.attr``; its absence is a failure (``why`` says what needs it)."""
    mod = importlib.import_module(module)
    assert hasattr(mod, attr), f"{module}.{attr} is missing: {why}"
    return getattr(mod, attr)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory) -> Path:
    return circle_trajectory(speed_mps=10.0, n=81).save(tmp_path_factory.mktemp("runs") / "circle.npz")


# -- help and layout ----------------------------------------------------------------------
def test_help_lists_the_subcommands():
    res = torquelab("--help")
    assert res.returncode == 0, res.stderr
    modules, _ = cli.load_commands()
    assert {"record", "serve"} <= set(modules)
    for name in ("record", "serve"):
        assert f"\n    {name} " in res.stdout
    for name, _mod in modules.items():
        sub = name.replace("_", "-")
        assert sub in res.stdout or name in res.stdout, f"{name} missing from --help"
    assert "examples:" in res.stdout


def test_console_script_is_installed():
    if not SCRIPT.exists():
        pytest.skip("torquelab console script not installed next to this Python (pip install -e .)")
    res = subprocess.run([str(SCRIPT), "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "record" in res.stdout


@pytest.mark.parametrize("name", cli.COMMANDS)
def test_every_command_module_exists_and_has_examples(name):
    assert _module_exists(f"app.cmd_{name}"), f"app/cmd_{name}.py is missing"
    modules, missing = cli.load_commands()
    assert name not in missing
    parser, _ = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert len(sub.choices) >= 1
    cmd_parser = next(p for p in sub.choices.values() if p.prog.split()[-1] in (name, name.replace("_", "-")))
    assert "examples:" in (cmd_parser.epilog or ""), f"{name}: --help has no examples"
    assert cmd_parser.get_default("func") is modules[name].run


def test_help_does_not_import_heavy_modules():
    """casadi, viser and rerun are imported inside run(), never by building the parser."""
    code = ("import sys, app.cli; app.cli.build_parser(); "
            "print(sorted(m for m in ('casadi', 'viser', 'rerun', 'plotly') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_the_clis_friction_range_is_the_cores():
    """--mu is checked while parsing against a copy of core.params.MU_MAX (the command modules do not
    import casadi): the copy is the value the vehicle, the scenario and the closed loop refuse above."""
    from core.closedloop import ClosedLoopError, ClosedLoopScenario
    from core.mintime import MinTimeError, Scenario
    from core.params import MU_MAX, ParameterError, VehicleParams

    assert cliutil.MU_MAX == MU_MAX
    assert cliutil.friction_coefficient(str(MU_MAX)) == MU_MAX
    above = float(np.nextafter(MU_MAX, 3.0))
    with pytest.raises(Exception, match=r"must lie in \(0, 2\], got"):
        cliutil.friction_coefficient(repr(above))
    Scenario(track="hairpin", mu=MU_MAX)
    for make, err in ((lambda: Scenario(track="hairpin", mu=above), MinTimeError),
                      (lambda: VehicleParams(mu_max=above), ParameterError),
                      (lambda: ClosedLoopScenario(mu_true=above), ClosedLoopError)):
        with pytest.raises(err):
            make()


def test_version():
    res = torquelab("--version")
    assert res.returncode == 0 and res.stdout.startswith("torquelab ")


# -- usage errors: exit 2 -------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    [],
    ["no-such-command"],
    ["record"],                                        # no destination
    ["record", "-o", "x.rrd"],                         # no source
    ["record", "--from", "a.npz", "-o", "x.rrd", "--spawn"],  # two destinations
    ["record", "--from", "a.npz", "-o", "x.rrd", "--mu", "-1"],
    ["record", "--from", "a.npz", "-o", "x.rrd", "--allocation", "greedy"],
    ["record", "--from", "a.npz", "-o", "x.rrd", "--powertrain", "4wim-4ws"],  # solve option with --from
    ["serve", "--port", "99999"],
    ["serve", "--port", "eighty"],
])
def test_usage_errors_exit_2(argv, tmp_path):
    res = torquelab(*argv, cwd=tmp_path)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    assert "usage:" in res.stderr
    assert not (tmp_path / "x.rrd").exists()


# -- failed runs: exit 1, one line --------------------------------------------------------------
def test_record_from_missing_file_is_one_line_error(tmp_path):
    res = torquelab("record", "--from", "missing.npz", "-o", "out.rrd", cwd=tmp_path)
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    errs = error_lines(res.stderr)
    assert len(errs) == 1 and "missing.npz" in errs[0], res.stderr
    assert errs[0].startswith("torquelab: error: ")
    assert list(tmp_path.iterdir()) == []


def test_record_from_corrupt_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    res = torquelab("record", "--from", str(bad), "-o", str(tmp_path / "out.rrd"))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert len(error_lines(res.stderr)) == 1
    assert not (tmp_path / "out.rrd").exists()


def test_record_to_missing_directory(saved_run, tmp_path):
    res = torquelab("record", "--from", str(saved_run), "-o", str(tmp_path / "nope" / "out.rrd"))
    assert res.returncode == 2 and "Traceback" not in res.stderr  # a bad output name: a usage error
    assert "does not exist" in error_lines(res.stderr)[-1]


def test_record_unknown_track_to_draw(saved_run, tmp_path):
    res = torquelab("record", "--from", str(saved_run), "--track", "no-such-track", "-o", str(tmp_path / "o.rrd"))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    (err,) = error_lines(res.stderr)
    assert "no-such-track" in err
    assert not (tmp_path / "o.rrd").exists()


# -- success --------------------------------------------------------------------------------
def test_record_from_saved_trajectory(saved_run, tmp_path):
    out = tmp_path / "circle.rrd"
    res = torquelab("record", "--from", str(saved_run), "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert out.exists() and "wrote" in res.stdout
    # Not a terminal: no progress bar drawn.
    assert "\r" not in res.stderr and "[#" not in res.stderr
    import pyarrow as pa
    import rerun.chunk as rc

    store = rc.RrdReader(out).store()
    (chunk,) = store.stream().filter(content="/plots/speed", is_static=False).to_chunks()
    rb = chunk.to_record_batch()
    np.testing.assert_array_equal(np.asarray(rb.column("Scalars:scalars").flatten()),
                                  circle_trajectory(speed_mps=10.0, n=81)["speed_mps"])
    t = np.asarray(rb.column("time").cast(pa.int64())) * 1e-9
    assert t[-1] == pytest.approx(2 * np.pi * 30.0 / 10.0, abs=1e-8)


def test_record_json_last_line(saved_run, tmp_path):
    out = tmp_path / "circle.rrd"
    res = torquelab("record", "--from", str(saved_run), "-o", str(out), "--json")
    assert res.returncode == 0, res.stderr
    last = res.stdout.strip().splitlines()[-1]
    doc = json.loads(last)
    assert doc["ok"] is True
    assert doc["path"] == str(out) and doc["bytes"] == out.stat().st_size
    assert doc["samples"] == 81
    assert doc["duration_s"] == pytest.approx(2 * np.pi * 30.0 / 10.0)


def test_record_connect_streams_to_a_viewer(saved_run, tmp_path):
    from helpers import listening_viewer, read_received, scalars

    out = tmp_path / "received.rrd"
    with listening_viewer(out) as url:
        res = torquelab("record", "--from", str(saved_run), "--connect", url, "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])["streamed_to"] == url
    v = scalars(read_received(out), "/plots/speed")[2]
    np.testing.assert_array_equal(v, circle_trajectory(speed_mps=10.0, n=81)["speed_mps"])


def test_failed_run_json_last_line(tmp_path):
    res = torquelab("record", "--from", "missing.npz", "-o", "o.rrd", "--json", cwd=tmp_path)
    assert res.returncode == 1
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert doc["ok"] is False and "missing.npz" in doc["error"]


def test_main_returns_status_in_process(saved_run, tmp_path, capsys):
    assert cli.main(["record", "--from", str(saved_run), "-o", str(tmp_path / "a.rrd"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ok"] is True
    assert cli.main(["record", "--from", str(tmp_path / "none.npz"), "-o", str(tmp_path / "b.rrd")]) == 1
    assert cli.main(["record"]) == 2
    assert cli.main(["--help"]) == 0


@pytest.mark.slow
def test_record_solves_when_the_solver_exists(tmp_path):
    _require("core.mintime", "solve", "record --track (solve, then record) untested")
    out, saved = tmp_path / "l90.rrd", tmp_path / "l90.npz"
    res = torquelab("record", "--track", "l90", "--ds-m", "5", "--no-cache", "--save", str(saved),
                    "-o", str(out), "--json", timeout=600,
                    env_extra={"TORQUELAB_CACHE": str(tmp_path / "cache")})
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert doc["ok"] and doc["track_drawn"] and doc["status"] in ("solved", "acceptable")
    import rerun.chunk as rc

    from core.trajectory import Trajectory

    traj = Trajectory.load(saved)
    assert doc["samples"] == traj.n_samples and doc["duration_s"] == pytest.approx(traj.duration_s)
    store = rc.RrdReader(out).store()
    (chunk,) = store.stream().filter(content="/plots/speed", is_static=False).to_chunks()
    np.testing.assert_array_equal(np.asarray(chunk.to_record_batch().column("Scalars:scalars").flatten()),
                                  traj["speed_mps"])
    assert "/world/track/road" in {c.entity_path for c in store.stream().to_chunks()}


def test_record_of_a_solve_that_ended_without_a_result_gives_the_solvers_status(tmp_path):
    """`record --track hairpin --mu 0.05 --json` ended '"status": "error"' where `solve --json` of the
    same scenario says '"status": "infeasible"' (docs/cli.md: the solver's status for a solve that
    ended without a result; found by a user walkthrough). Nothing is written."""
    _require("core.mintime", "solve", "record --track (solve, then record) untested")
    out = tmp_path / "inf.rrd"
    res = torquelab("record", "--track", "hairpin", "--mu", "0.05", "--ds-m", "20", "-o", str(out), "--json",
                    timeout=600, env_extra={"TORQUELAB_CACHE": str(tmp_path / "cache")})
    assert res.returncode == 1, res.stderr
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert not doc["ok"] and doc["status"] == "infeasible", doc
    assert len(error_lines(res.stderr)) == 1 and "ended infeasible" in res.stderr
    assert not out.exists() and list(tmp_path.glob("*.rrd*")) == []


def test_cli_error_carries_an_optional_status():
    assert cliutil.CliError("x").status is None and cliutil.CliError("x", status="timeout").status == "timeout"
    assert str(cliutil.CliError("one line", status="failed")) == "one line"


# -- serve -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_serve_answers_http(tmp_path):
    _require("app.dashboard", "serve", "torquelab serve untested")
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port", str(port)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        status = None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    status = r.status
                    break
            except OSError:
                time.sleep(0.5)
        assert status == 200, proc.stderr.read() if proc.poll() is not None else "no answer"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# -- helpers -----------------------------------------------------------------------------------
class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_draws_only_on_a_terminal():
    pipe = io.StringIO()
    with cliutil.Progress("work", stream=pipe) as bar:
        bar(0.5, "half")
    assert pipe.getvalue() == ""
    tty = _Tty()
    with cliutil.Progress("work", total=4, stream=tty, min_interval_s=0.0) as bar:
        bar.advance(2, "half")
        assert bar.fraction == 0.5
        bar(1.0)
    text = tty.getvalue()
    assert "work [" in text and " 50%" in text and "100%" in text and text.endswith("\n")
    off = _Tty()
    with cliutil.Progress("work", stream=off, enabled=False) as bar:
        bar(0.3)
    assert off.getvalue() == ""


def test_json_helpers_are_strict():
    buf = io.StringIO()
    cliutil.emit_json({"a": np.float64(1.5), "b": float("nan"), "c": np.arange(3), "p": Path("x/y")}, buf)
    assert buf.getvalue().count("\n") == 1
    assert json.loads(buf.getvalue()) == {"a": 1.5, "b": None, "c": [0, 1, 2], "p": "x/y"}


def test_error_classification():
    from core.params import ParameterError
    from core.trajectory import TrajectoryError

    assert cliutil.is_user_error(TrajectoryError("x"))
    assert cliutil.is_user_error(ParameterError("x"))
    assert cliutil.is_user_error(cliutil.CliError("x"))
    assert cliutil.is_user_error(FileNotFoundError(2, "No such file or directory", "a.npz"))
    assert not cliutil.is_user_error(ValueError("a bug in numpy usage"))
    assert not cliutil.is_user_error(KeyError("x"))
    assert cliutil.error_message(FileNotFoundError(2, "No such file or directory", "a.npz")) == \
        "No such file or directory: a.npz"
    assert cliutil.error_message(cliutil.CliError("two\nlines")) == "two lines"
