"""Stopping a study and a solve (core.study.run_study's cancel, core.mintime's cancel in the causal
mode's first stage): what was stopped leaves no result behind that looks like one."""
from __future__ import annotations

import threading

from core.study.spec import Axis, Study


def test_cancel_stops_the_study_and_writes_no_row_for_the_stopped_case(tmp_path):
    from core.study.run import run_study as core_run_study
    from core.study.table import read_table

    st = Study(name="cancel", base=(("track", "hairpin"), ("ds_m", 10.0)), axes=(Axis("mu", (0.7, 0.8, 0.9)),),
               continuation="cold")
    stop = threading.Event()
    seen = []

    def progress(p):
        if p.last is not None:
            seen.append(p.last["case"])
            stop.set()  # after the first case

    res = core_run_study(st, tmp_path / "s", executor="serial", cancel=stop, progress=progress)
    assert res.cancelled and not res.ok and res.n_run == 1
    _, rows = read_table(tmp_path / "s" / "results.csv")
    assert [r["case"] for r in rows] == seen == [0]
    # a set cancel stops a running solve at its next iteration: that case gets no row
    its = []
    stop2 = threading.Event()

    def case_progress(p):
        its.append(p.iteration)
        if p.iteration >= 2:
            stop2.set()

    res2 = core_run_study(st, tmp_path / "s", executor="serial", cancel=stop2, case_progress=case_progress)
    assert res2.cancelled and res2.n_run == 0 and max(its) < 10
    assert [r["case"] for r in read_table(tmp_path / "s" / "results.csv")[1]] == [0]
    # nor a file: the stopped case left no "failed" trajectory in runs/ (it is rerun, not a failure)
    assert not list((tmp_path / "s" / "runs").glob("*.failed.*"))
    # resumed without a cancel: the two missing cases run, none is duplicated
    res3 = core_run_study(st, tmp_path / "s", executor="serial")
    assert res3.ok and res3.n_run == 2
    assert [r["case"] for r in read_table(tmp_path / "s" / "results.csv")[1]] == [0, 1, 2]


def test_a_causal_solve_cancelled_in_its_optimal_reference_stage_is_a_cancelled_result():
    """The causal solve starts with the optimal problem (another NLP); stopped there, it used to
    unpack that problem's variables with its own layout (a ValueError instead of a result)."""
    from core.mintime import MinTimeProblem, Scenario

    stop = threading.Event()
    stages = []

    def progress(p):
        stages.append(p.stage)
        if p.iteration >= 2:
            stop.set()

    traj = MinTimeProblem(Scenario(track="hairpin", allocation="causal", ds_m=10.0, mu=0.7)).solve(
        progress=progress, cancel=stop)
    assert stages and not any("eps" in s for s in stages)  # stopped in the reference stage (the causal ones have an eps)
    assert traj.stats.status == "cancelled" and len(traj["s_m"]) > 0
    # the message says where it stopped (the reference iterated), not "before the solver started"
    assert traj.stats.message.startswith("cancelled before any causal start, after ")
    assert "of the optimal reference" in traj.stats.message and traj.stats.iterations >= 1


def test_a_study_that_fails_while_a_case_runs_kills_its_pool_and_returns_at_once(tmp_path):
    """An exception out of the runner (here its progress callback; in the dashboard's worker a
    BrokenPipeError once the dashboard is gone) while another case still solves: the pool's workers
    are killed, as on a stop, instead of close() waiting for that solve to end."""
    import multiprocessing
    import time

    import pytest

    from core.study.run import run_study as core_run_study

    st = Study(name="fail", base=(("ds_m", 3.0),), axes=(Axis("track", ("hairpin", "norisring")),),
               continuation="cold")
    t_raised = []

    def progress(p):
        if p.last is not None:  # the hairpin's row; the Norisring (15-20 s at 3 m) is still solving
            t_raised.append(time.monotonic())
            raise RuntimeError("progress callback failed")

    with pytest.raises(RuntimeError, match="progress callback failed"):
        core_run_study(st, tmp_path / "s", executor="pool", workers=2, progress=progress)
    assert t_raised, "no case finished"
    assert not multiprocessing.active_children()
    runs = tmp_path / "s" / "runs"
    assert not list(runs.glob("*.tmp"))
    # the Norisring case was killed, not waited for: had close() let it finish, its worker would
    # have saved its run next to the hairpin's
    assert len(list(runs.glob("*.npz"))) == 1, sorted(p.name for p in runs.iterdir())


def test_a_case_stopped_in_its_check_solve_leaves_no_run_file(tmp_path, monkeypatch):
    """continuation = "check": a signal during a case's cold check solve saved the case's warm run
    to runs/ (with no row), and the rerun took it "from the result cache", the check never done
    (no cold_time_s). Found by a user walkthrough: SIGTERM 7 s into `study run` of three
    Norisring laps (serial) left two run files for one row."""
    from core.mintime import MinTimeProblem
    from core.study.run import run_study as core_run_study
    from core.study.table import read_table

    st = Study(name="check", base=(("track", "hairpin"), ("ds_m", 10.0)), axes=(Axis("mu", (0.8, 0.9)),),
               continuation="check")
    stop = threading.Event()
    real, calls = MinTimeProblem.solve, []

    def solve(self, **kw):
        calls.append(kw.get("warm_start") is not None)
        if len(calls) == 3:  # case 1's cold check, after its warm solve
            stop.set()
        return real(self, **kw)

    monkeypatch.setattr(MinTimeProblem, "solve", solve)
    res = core_run_study(st, tmp_path / "s", executor="serial", cancel=stop)
    assert calls == [False, True, False] and res.cancelled and res.n_run == 1
    assert [r["case"] for r in read_table(tmp_path / "s" / "results.csv")[1]] == [0]
    assert len(list((tmp_path / "s" / "runs").glob("*.npz"))) == 1  # case 0's run only
    res2 = core_run_study(st, tmp_path / "s", executor="serial")
    row = read_table(tmp_path / "s" / "results.csv")[1][-1]
    assert res2.ok and row["case"] == 1 and row["cold_time_s"] is not None and "result cache" not in row["message"]
