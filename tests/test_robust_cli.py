"""The CLI contract under bad input and signals (issue #15, Deliver 5-8).

In-process (``app.cli.main``) where no solve is needed; real processes for the signals.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import circle_trajectory

from app import cli
from core.trajectory import Trajectory

ROOT = Path(__file__).resolve().parent.parent


def _main(capsys, *argv) -> tuple[int, dict | None, str]:
    rc = cli.main(list(argv))
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    doc = json.loads(lines[-1]) if lines and "--json" in argv else None
    if doc is not None:
        assert doc["ok"] == (rc == 0), (rc, doc)
    return rc, doc, cap.err


@pytest.mark.parametrize("argv", [
    ("solve", "--track", "hairpin", "--powertrain", "warp", "--json"),
    ("solve", "--json"),
    ("solve", "--track", "hairpin", "--out", "", "--json"),
    ("solve", "--track", "hairpin", "--out", "results.json", "--json"),
    ("simulate", "--speed-kmh", "-3", "--json"),
    ("record", "--json", "-o", "x.rrd"),
    ("allocation-bench", "--allocator", "socp", "--backend", "osqp", "--json"),
    ("--json",),
])
def test_usage_errors_end_with_a_json_line(capsys, argv):
    rc, doc, err = _main(capsys, *argv)
    assert rc == 2 and doc["status"] == "usage" and doc["ok"] is False and doc["error"]
    assert "\n" not in doc["error"]


def test_foreign_sidecar_and_special_files_are_refused_before_solving(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    mine = tmp_path / "results.json"
    mine.write_text('{"mine": 1}')
    rc, doc, _ = _main(capsys, "solve", "--track", "hairpin", "--ds", "5", "--out", str(tmp_path / "results"), "--json")
    assert rc == 2 and "not written by TorqueLab" in doc["error"] and mine.read_text() == '{"mine": 1}'
    assert not (tmp_path / "results.npz").exists() and not (tmp_path / "cache").exists()  # refused before the solve
    rc, doc, _ = _main(capsys, "solve", "--track", "hairpin", "--ds", "5", "--out", "/dev/null", "--json")
    assert rc == 2 and "special file" in doc["error"] and not Path("/dev/null.npz").exists()
    (tmp_path / "d.npz").mkdir()
    rc, doc, _ = _main(capsys, "simulate", "--out", str(tmp_path / "d.npz"), "--json")
    assert rc == 2 and "directory" in doc["error"]


@pytest.mark.slow
def test_force_replaces_and_own_outputs_are_replaced_with_a_warning(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    (tmp_path / "results.json").write_text('{"mine": 1}')
    out = str(tmp_path / "results.npz")
    rc, doc, _ = _main(capsys, "solve", "--track", "hairpin", "--ds", "5", "--out", out, "--force", "--json")
    assert rc == 0 and doc["out"] == out and Trajectory.load(out).label.startswith("hairpin")
    rc, doc, err = _main(capsys, "solve", "--track", "hairpin", "--ds", "5", "--out", out, "--json")
    assert rc == 0 and doc["cached"] and f"will replace {out}" in err


def _run_on(tmp_path: Path, track: str) -> Path:
    t = circle_trajectory(speed_mps=10.0, n=41)
    return Trajectory(samples=dict(t.samples), scenario={"kind": "mintime", "track": track, "run_in_m": 0.0},
                      stats=t.stats, label=f"{track} run").save(tmp_path / f"{track}.npz")


def test_warm_start_from_another_road_is_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    run = _run_on(tmp_path, "norisring")
    rc, doc, err = _main(capsys, "solve", "--track", "hairpin", "--warm-start", str(run), "--json")
    assert rc == 1 and "the run is on norisring, not hairpin" in doc["error"]
    assert err.strip().splitlines()[-1].startswith("torquelab: error: --warm-start")


def test_record_from_a_run_on_another_road_is_refused(capsys, tmp_path):
    run = _run_on(tmp_path, "hairpin")
    rc, doc, _ = _main(capsys, "record", "--from", str(run), "--track", "norisring", "-o", str(tmp_path / "x.rrd"),
                       "--json")
    assert rc == 1 and "the run is on hairpin" in doc["error"] and not (tmp_path / "x.rrd").exists()


def test_incomplete_vehicle_file_is_one_line(capsys, tmp_path):
    f = tmp_path / "car.toml"
    f.write_text("mass_kg = 900\n")
    rc, doc, err = _main(capsys, "simulate", "--vehicle", str(f), "--json")
    assert rc == 1 and "incomplete vehicle, missing" in doc["error"] and "base = " in doc["error"]


# -- signals ----------------------------------------------------------------------------------
def _start(tmp_path: Path, *argv: str) -> subprocess.Popen:
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache"), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "app.cli", *argv, "--json"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_until_working(proc: subprocess.Popen, seconds: float, settle_s: float = 0.5) -> None:
    """Let the command get into its work: wait until CasADi is loaded (the imports are done; they take
    from 2 s on an idle machine to over 10 s on a loaded one), then ``settle_s`` more; at most ``seconds``.
    A fixed wait let fast commands finish before the signal on an idle machine."""
    end = time.monotonic() + seconds
    maps = Path(f"/proc/{proc.pid}/maps")
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        try:
            if "casadi" in maps.read_text():
                break
        except OSError:
            pass
        time.sleep(0.05)
    time.sleep(settle_s)
    assert proc.poll() is None, proc.communicate()


@pytest.mark.slow
@pytest.mark.parametrize("argv, sig, files", [
    (("record", "--track", "norisring", "--ds", "3", "--no-cache", "-o", "x.rrd"), signal.SIGINT, ("x.rrd",)),
    (("solve", "--track", "norisring", "--ds", "3", "--no-cache", "--out", "n.npz"), signal.SIGTERM,
     ("n.npz", "n.json")),
    (("allocation-bench", "--no-cache"), signal.SIGINT, ()),
    (("pareto", "--track", "hairpin", "--ds", "5", "--points", "4"), signal.SIGINT, ()),
    (("simulate", "--track", "l90", "--speed-profile", "point-mass", "--allocator", "socp", "--out", "s.npz"),
     signal.SIGTERM, ("s.npz", "s.json")),
    (("sensitivity", "--track", "norisring", "--ds", "3", "--param", "mu,mass", "--out", "z.npz"), signal.SIGTERM,
     ("z.npz", "z.json")),
])
def test_signals_stop_the_command_cleanly(tmp_path, argv, sig, files):
    proc = _start(tmp_path, *argv)
    try:
        _wait_until_working(proc, 60.0)
        for _ in range(4 if sig == signal.SIGINT else 1):  # repeated Ctrl-C: still one clean stop
            proc.send_signal(sig)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), (out, err)
    doc = json.loads(out.strip().splitlines()[-1])
    assert doc == {"ok": False, "status": "cancelled", "signal": sig.name, "error": f"stopped by {sig.name}"}
    assert "Traceback" not in err
    left = sorted(p.name for p in tmp_path.iterdir() if p.name != "cache")
    assert not any(f in left for f in files) and not any(n.endswith(".tmp") for n in left), left


def _children(pid: int) -> set[int]:
    """Every descendant process of ``pid`` (from /proc)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = {int(c) for c in (task / "children").read_text().split()}
            except OSError:
                continue
            todo += sorted(kids - out)
            out |= kids
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_study_run_stops_its_running_pool_cases_and_keeps_the_finished_rows(tmp_path, sig):
    """A pool of two: the hairpin case finishes (its row is kept), the Norisring lap is still solving
    when the signal comes and is killed, not waited for: no row, no run file, no worker left,
    no temporary file; exit 130 / 143 with the cancelled JSON line."""
    study = tmp_path / "st.toml"
    study.write_text('name = "stop"\n[base]\nlimits = "motors"\nds_m = 3.0\n[axes]\ntrack = ["hairpin", "norisring"]\n')
    proc = _start(tmp_path, "study", "run", str(study), "--workers", "2", "--out", "o")
    table = tmp_path / "o" / "results.csv"
    try:
        end = time.monotonic() + 300
        while time.monotonic() < end:  # the hairpin row is in: the lap is still being solved
            assert proc.poll() is None, proc.communicate()
            if table.exists() and len(table.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        workers = _children(proc.pid)
        assert workers, "the pool's worker processes"
        if sig == signal.SIGINT:  # Ctrl-C in a terminal reaches the whole process group
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        t_sig = time.monotonic()
        out, err = proc.communicate(timeout=60)
        gone_s = time.monotonic() - t_sig
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"study run: {sig.name} -> exit {proc.returncode} after {gone_s:.2f} s")
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), (out, err)
    doc = json.loads(out.strip().splitlines()[-1])
    assert doc == {"ok": False, "status": "cancelled", "signal": sig.name, "error": f"stopped by {sig.name}"}
    assert "Traceback" not in err, err
    # the command's children (pool workers, multiprocessing's resource tracker, which exits when it
    # reads its parent's end of file) are gone within 3 s of the command
    end = time.monotonic() + 3.0
    while [p for p in workers if _alive(p)] and time.monotonic() < end:
        time.sleep(0.05)
    assert not [p for p in workers if _alive(p)], "no worker process outlives the command"
    from core.study.table import read_table

    _, rows = read_table(table)
    assert [(r["case"], r["track"], r["ok"]) for r in rows] == [(0, "hairpin", True)]
    assert table.read_text().endswith("\n")
    files = [p.relative_to(tmp_path / "o").as_posix() for p in (tmp_path / "o").rglob("*")]
    assert not [f for f in files if f.endswith(".tmp")], files
    runs = sorted(f for f in files if f.startswith("runs/") and f.endswith(".npz"))
    assert runs == [rows[0]["trajectory"]], runs  # the lap stopped before it was saved


def test_a_signal_while_the_program_loads_is_a_clean_stop(tmp_path):
    """SIGINT arriving while app.cli and its imports load (before main() installs its handlers) is kept
    and main() stops at once: exit 130 and the cancelled JSON line, not a KeyboardInterrupt traceback."""
    code = ("import os, signal, sys; sys.argv = ['torquelab', 'solve', '--track', 'hairpin', '--json']; "
            "import app.cli; os.kill(os.getpid(), signal.SIGINT); sys.exit(app.cli.main())")
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 130, r
    assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "cancelled"
    assert "Traceback" not in r.stderr and not (tmp_path / "cache").exists()  # nothing ran


def test_a_signal_after_the_result_line_does_not_change_the_exit_status(tmp_path):
    """A command that reported its result exits with the status that agrees with it even if SIGINT /
    SIGTERM arrives while the interpreter tears down: once main() has returned, the program ignores
    them. (A Python handler left in place is reset to the default action by the interpreter's
    finalisation, so a late signal killed the process: exit 130 after an ``"ok": true`` line,
    seen with ``pareto`` under ``timeout -s INT``.) Only ignored signals stay ignored through the
    finalisation, which is what is checked, then a signal is sent."""
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    for argv, status in ((["--version"], 0), (["pareto", "--track", "nowhere", "--json"], 1)):
        code = (f"import os, signal, sys; sys.argv = ['torquelab', *{argv!r}]; import app.cli; rc = app.cli.main(); "
                "print('ignored', all(signal.getsignal(s) is signal.SIG_IGN for s in (signal.SIGINT, signal.SIGTERM)), "
                "file=sys.stderr); os.kill(os.getpid(), signal.SIGINT); os.kill(os.getpid(), signal.SIGTERM); sys.exit(rc)")
        r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == status and "ignored True" in r.stderr, (argv, r)
        assert "Traceback" not in r.stderr and "KeyboardInterrupt" not in r.stderr
        if status:
            doc = json.loads(r.stdout.strip().splitlines()[-1])
            assert doc["ok"] is False and "nowhere" in doc["error"]


def test_killed_workers_leave_no_partial_run_files(tmp_path):
    """What a study removes after killing its workers: temporary files of an atomic write and an npz
    whose sidecar never came; whole pairs and other files stay."""
    from core.study.run import _remove_partial_files

    runs = tmp_path / "runs"
    runs.mkdir()
    keep = ["mintime-aaaa.npz", "mintime-aaaa.json", "notes.txt", ".hidden"]
    drop = [".mintime-bbbb.npz.0123456789ab.tmp", ".mintime-bbbb.json.ba9876543210.tmp", "mintime-cccc.npz"]
    for name in keep + drop:
        (runs / name).write_bytes(b"x")
    _remove_partial_files(runs)
    assert sorted(p.name for p in runs.iterdir()) == sorted(keep)
    _remove_partial_files(tmp_path / "missing")  # no runs directory yet: nothing to do


def test_solver_running_is_true_only_inside_the_nlp_solve():
    """The signal handler waits for IPOPT only while the solver call runs (mintime's solver_running):
    true in IPOPT's iteration callback (the progress hook), false before and after."""
    from core.mintime import MinTimeProblem, Scenario
    from core.mintime.problem import solver_running

    seen = []
    prob = MinTimeProblem(Scenario(track="hairpin", ds_m=10.0))
    assert not solver_running()
    traj = prob.solve(progress=lambda p: seen.append(solver_running()))
    assert traj.stats.status == "solved" and seen and all(seen) and not solver_running()


def test_an_output_under_a_file_is_a_usage_error_before_solving(capsys, tmp_path, monkeypatch):
    """--out afile/run.npz: refused before the solve, naming the file in the way (it was found by the
    save after the solve, as 'File exists: afile')."""
    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    (tmp_path / "afile").write_text("x")
    rc, doc, err = _main(capsys, "solve", "--track", "hairpin", "--ds", "10", "--out", str(tmp_path / "afile" / "sub" / "x.npz"),
                         "--json")
    assert rc == 2 and doc["status"] == "usage" and f"{tmp_path / 'afile'} is a file, not a folder" in doc["error"]
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_full_stdout_is_one_line_on_stderr(tmp_path):
    """`solve --json > /dev/full` ended in two tracebacks (OSError: [Errno 28] No space left on device,
    the result line and then the error line written to the same full stdout); found by a user walkthrough."""
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "app.cli", "solve", "--track", "hairpin", "--ds", "10", "--json"],
                           stdout=full, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == ["torquelab: error: No space left on device"]
    with open("/dev/full", "w") as full:  # a usage error: exit 2 (was 1 and a traceback)
        r = subprocess.run([sys.executable, "-m", "app.cli", "solve", "--json"], stdout=full, stderr=subprocess.PIPE,
                           text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "torquelab solve: error: the following arguments are required: --track"
