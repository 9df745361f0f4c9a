"""The dashboard's job runner, worker protocol, run store and solve requests (no browser)."""
from __future__ import annotations

import json
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from helpers import circle_run

from app.dashboard.jobs import CANCELLED, DONE, FAILED, QUEUED, RUNNING, Job, JobPermissionError, JobRunner, stage_words
from app.dashboard.runs import RunStore
from app.dashboard.solvejob import RequestError, SolveRequest
from core.mintime import MinTimeProblem

TESTS = Path(__file__).resolve().parent

# A stand-in worker speaking the protocol of app/dashboard/worker.py: it writes a synthetic
# trajectory (tests/helpers.py), so the runner is tested without the solver.
FAKE_WORKER = textwrap.dedent(f"""
    import json, sys, time, select, os
    sys.path.insert(0, {str(TESTS)!r})
    def send(o):
        sys.stdout.write(json.dumps(o) + "\\n"); sys.stdout.flush()
    send({{"event": "ready"}})
    for line in sys.stdin:
        msg = json.loads(line)
        if msg.get("cmd") == "quit":
            break
        if msg.get("cmd") != "solve":
            continue
        req = msg["request"]
        mode = req["track"]
        job = msg["job"]
        if mode == "die":
            sys.exit(3)
        if mode == "error":
            send({{"event": "error", "job": job, "message": "track 'error': unknown track"}})
            continue
        n = 1000 if mode in ("slow", "stubborn") else 3
        cancelled = False
        for i in range(n):
            send({{"event": "progress", "job": job, "iteration": i, "objective": 10.0 - i, "infeasibility": 10.0 ** -i,
                   "fraction": i / n, "stage": "start 1/1"}})
            time.sleep(0.02)
            if mode != "stubborn" and select.select([sys.stdin], [], [], 0)[0]:
                m = json.loads(sys.stdin.readline())
                if m.get("cmd") == "cancel":
                    cancelled = True
                    break
        if cancelled:
            send({{"event": "done", "job": job, "path": "", "status": "cancelled", "message": "stopped"}})
            continue
        from helpers import circle_run
        p = circle_run(speed_mps=req["v0_kmh"] / 3.6).save(msg["out"])
        send({{"event": "done", "job": job, "path": str(p), "status": "solved", "message": "ok"}})
""")


@pytest.fixture()
def runner(tmp_path):
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE_WORKER)
    events = []
    lock = threading.Lock()

    def on_change(job):
        with lock:
            events.append((job.id, job.state, job.iteration))

    r = JobRunner(on_change, tmp_path / "jobs", worker_cmd=[sys.executable, str(script)], cancel_grace_s=1.0)
    r.events = events
    yield r
    r.stop()


def _wait(job, timeout=30.0):
    end = time.time() + timeout
    while not job.final and time.time() < end:
        time.sleep(0.02)
    assert job.final, f"job {job.id} still {job.state}"


def test_job_done_with_progress(runner):
    job = runner.submit(SolveRequest(v0_kmh=36.0), owner=7)
    _wait(job)
    assert job.state == DONE and job.status == "solved" and Path(job.result_path).exists()
    states = [s for (i, s, _) in runner.events if i == job.id]
    assert states[0] == "queued" and RUNNING in states and states[-1] == DONE
    assert job.fraction == 1.0


def test_jobs_run_one_at_a_time_in_order(runner):
    a = runner.submit(SolveRequest(v0_kmh=30.0), owner=1)
    b = runner.submit(SolveRequest(v0_kmh=40.0), owner=2)
    _wait(b)
    assert a.state == b.state == DONE
    assert a.t_end <= b.t_start + 1e-3


def test_error_is_reported_as_one_line(runner):
    job = runner.submit(SolveRequest(track="error"), owner=1)
    _wait(job)
    assert job.state == FAILED and job.message == "track 'error': unknown track"
    assert "failed:" in job.summary()


def test_cancel_running_and_queued(runner):
    slow = runner.submit(SolveRequest(track="slow"), owner=1)
    queued = runner.submit(SolveRequest(track="slow", v0_kmh=50.0), owner=1)
    end = time.time() + 20
    while slow.state != RUNNING and time.time() < end:
        time.sleep(0.02)
    runner.cancel(queued.id)
    assert queued.state == CANCELLED
    time.sleep(0.2)
    runner.cancel(slow.id)
    _wait(slow)
    assert slow.state == CANCELLED and slow.iteration < 900
    # the worker survives a polite cancel and takes the next job
    nxt = runner.submit(SolveRequest(v0_kmh=20.0), owner=1)
    _wait(nxt)
    assert nxt.state == DONE


def test_only_the_owner_cancels_a_job_others_may_join_it(runner):
    """Per-browser jobs: browser 2 asking for browser 1's identical request joins the job (sees
    its progress and result) but cannot cancel it; browser 2's other job waits in the queue."""
    slow = runner.submit(SolveRequest(track="slow"), owner=1)
    end = time.time() + 20
    while slow.state != RUNNING and time.time() < end:
        time.sleep(0.02)
    assert runner.join(SolveRequest(track="slow"), 2) is slow
    assert slow.concerns(2) and slow.concerns(1) and not slow.concerns(3)
    with pytest.raises(JobPermissionError, match="another browser"):
        runner.cancel(slow.id, by=2)
    assert not slow.cancel_requested
    mine = runner.submit(SolveRequest(v0_kmh=20.0), owner=2)
    assert mine.state == QUEUED and runner.jobs_ahead(mine) == 1
    assert runner.join(SolveRequest(v0_kmh=77.0), 2) is None
    assert runner.cancel(slow.id, by=1)
    _wait(slow)
    _wait(mine)
    assert slow.state == CANCELLED and mine.state == DONE and runner.jobs_ahead(mine) == 0


def test_progress_never_runs_backwards_and_speaks_plainly():
    job = Job(id=1, request=SolveRequest(allocation="causal"), owner=1, state=RUNNING)
    seen = []
    for stage, it, frac in (("point mass 1.00 mu", 40, 0.25), ("from optimal, eps 1", 0, 0.2),
                            ("from optimal, eps 0.25", 10, 0.6)):
        job.stage, job.iteration, job.solver_fraction = stage, it, frac
        seen.append(job.fraction)
    assert seen == sorted(seen) and seen[1] == seen[0]
    job.stage_number, job.n_stages = 2, 3
    assert job.stage_text() == "stage 2 of 3: causal allocation from the optimal run (smoothing 0.25)"
    assert "eps" not in job.summary() and "iteration 10" in job.summary()
    # the objective at the current iterate, named as such and in its unit (it is not the time elapsed)
    job.objective = 9.2567
    assert job.summary().endswith("iteration 10, current estimate 9.257 s of manoeuvre time")
    job.objective, job.objective_unit = 0.02043, "kWh"
    assert job.summary().endswith("iteration 10, current estimate 0.0204 kWh of battery energy")
    assert "so far" not in job.summary()
    assert stage_words("point mass 0.85 mu") == "optimal allocation, starting from a speed guess at 0.85 × μ"
    assert stage_words("closed loop, qp12") == "closed-loop simulation (qp12 allocator)"
    assert stage_words(MinTimeProblem.BUDGET_GUESS_LABEL) == \
        "optimal allocation, starting from a speed guess within the energy budget"
    assert stage_words("from the least energy run") == "starting from the least-energy run"
    assert stage_words("from the minimum time run, eps 0.25") == "starting from the minimum-time run"
    assert stage_words("checking the energy budget: least energy") == "checking the energy budget: least energy"


def test_a_stubborn_worker_is_killed_and_replaced(runner):
    job = runner.submit(SolveRequest(track="stubborn"), owner=1)
    end = time.time() + 20
    while job.iteration < 3 and time.time() < end:
        time.sleep(0.02)
    t = time.time()
    runner.cancel(job.id)
    _wait(job)
    assert job.state == CANCELLED and time.time() - t < 10
    nxt = runner.submit(SolveRequest(v0_kmh=20.0), owner=1)
    _wait(nxt)
    assert nxt.state == DONE


def test_worker_death_fails_the_job_and_recovers(runner):
    job = runner.submit(SolveRequest(track="die"), owner=1)
    _wait(job)
    assert job.state == FAILED and "died" in job.message
    nxt = runner.submit(SolveRequest(v0_kmh=20.0), owner=1)
    _wait(nxt)
    assert nxt.state == DONE


def test_solve_request_validation_and_key():
    r = SolveRequest()
    assert SolveRequest.from_dict(r.to_dict()) == r
    assert r.key == SolveRequest(track_label="ignored in the key").key
    assert r.key != SolveRequest(allocation="causal").key
    assert "4wim-2ws" in r.label and "optimal" in r.label
    # the limit set named as one (it read "μ 1 motors · ≤ 0.07 kWh"), and once in the run list
    bud = SolveRequest(limits="motors", energy="budget", energy_kwh=0.07)
    assert bud.label == "hairpin · 4wim-2ws · optimal · 100 km/h · μ 1 · motors limits · ≤ 0.07 kWh"
    from dataclasses import replace as _replace

    from app.dashboard.runs import Run

    t = circle_run()
    run = Run(key="k", traj=_replace(t, scenario=dict(t.scenario, kind="mintime", limits="motors", ds_m=5.0)), index=1,
              request=bud)
    assert run.name.count("limits") == 1 and run.name.endswith("≤ 0.07 kWh · ds 5 m")
    for bad in (dict(powertrain="6wd"), dict(allocation="greedy"), dict(limits="none"), dict(mu=0.0),
                dict(ds_m=-1.0), dict(v0_kmh=1e4)):
        with pytest.raises(RequestError):
            SolveRequest(**bad)


def test_run_store_dedupes_persists_and_caches_figures(tmp_path):
    added = []
    st = RunStore(tmp_path)
    st.on_add(added.append)
    a = circle_run(speed_mps=12.0, label="a")
    b = circle_run(speed_mps=14.0, label="b")
    req = SolveRequest(v0_kmh=43.2)
    ra = st.add(a, request=req)
    assert st.add(a) is ra and len(st) == 1 and added == [ra]
    rb = st.add(b)
    assert [r.index for r in st.list()] == [1, 2]
    assert st.for_request(req) is ra and st.by_title(rb.title) is rb
    f1 = ra.figures_json(rb)
    assert ra.figures_json(rb) is f1 and ra.figures_json(None) is not f1
    fig, js = f1["speed"]
    d = json.loads(js)
    assert d["config"]["displaylogo"] is False and len(d["data"]) == 2
    # a new store finds the persisted runs again, with their requests
    st2 = RunStore(tmp_path)
    assert st2.load_cache() == 2
    assert st2.for_request(req) is not None
    assert {r.traj.label for r in st2.list()} == {"a", "b"}


@pytest.mark.slow
def test_real_worker_solves_and_cancels(tmp_path):
    """The real worker process and core.mintime: a coarse hairpin solves; a causal solve cancels."""
    import os

    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path / "mintime-cache"))
    r = JobRunner(lambda job: None, tmp_path / "jobs", env=env, cancel_grace_s=20.0)
    try:
        ok = r.submit(SolveRequest(track="hairpin", ds_m=10.0), owner=1)
        _wait(ok, timeout=240)
        assert ok.state == DONE and ok.status in ("solved", "acceptable"), ok.message
        from core.trajectory import Trajectory

        traj = Trajectory.load(ok.result_path)
        assert traj.label == ok.request.label
        assert traj.scenario["powertrain"] == "4wim-2ws" and traj.scenario["ds_m"] == 10.0
        assert ok.iteration > 0  # progress arrived from IPOPT's iterations
        assert ok.objective_unit == "s" and 5.0 < ok.objective < 20.0  # the manoeuvre time at the last iterate
        # the worker solves at a lower CPU priority than the dashboard (playback frames come first)
        from app.dashboard.worker import NICE_INCREMENT

        assert os.getpriority(os.PRIO_PROCESS, r._proc.pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + NICE_INCREMENT)
        long = r.submit(SolveRequest(track="hairpin", allocation="causal", ds_m=2.5), owner=1)
        end = time.time() + 120
        while long.iteration < 3 and not long.final and time.time() < end:
            time.sleep(0.05)
        assert not long.final, "the causal solve ended before it could be cancelled"
        t = time.time()
        r.cancel(long.id)
        _wait(long, timeout=60)
        assert long.state == CANCELLED
        # answered by the solver's cancel hook, not by killing the worker after the grace period
        assert time.time() - t < 15 and "restarted" not in long.message
    finally:
        r.stop()


_NO_SOLVER_IN_DASHBOARD = r"""
import json, os, sys, tempfile, time
from pathlib import Path
from app.dashboard.jobs import JobRunner
from app.dashboard.solvejob import SolveRequest
d = Path(tempfile.mkdtemp())
r = JobRunner(lambda job: None, d / "jobs", env=dict(os.environ, TORQUELAB_CACHE=str(d / "cache")))
try:
    job = r.submit(SolveRequest(track="hairpin", ds_m=10.0), owner=1)
    end = time.time() + 240
    while not job.final and time.time() < end:
        time.sleep(0.05)
    worker = r._proc.pid if r._proc is not None else None
    print(json.dumps({"state": job.state, "message": job.message, "worker": worker, "me": os.getpid(),
                      "solver_here": sorted(m for m in ("core.mintime", "core.closedloop") if m in sys.modules)}))
finally:
    r.stop()
"""


@pytest.mark.slow
def test_a_solve_never_runs_in_the_dashboard_process():
    """Why one browser's solve cannot freeze the others' playback: IPOPT runs in the worker
    process; the dashboard process (here a fresh interpreter with the job runner) never even
    imports core.mintime or core.closedloop, so no solver holds its GIL. (casadi itself is
    loaded by ``core/__init__``, but nothing in this process calls it.)"""
    import json
    import subprocess

    res = subprocess.run([sys.executable, "-c", _NO_SOLVER_IN_DASHBOARD], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["state"] == DONE, out["message"]
    assert out["worker"] is not None and out["worker"] != out["me"]
    assert out["solver_here"] == []


def test_worker_whose_dashboard_is_gone_exits_quietly():
    """The dashboard stopped (closed the pipe) while its worker was still starting: the worker's
    "ready" meets a closed pipe and it exits 0 with nothing on stderr (no BrokenPipeError traceback
    in the server log of a `make serve` stopped with Ctrl-C or SIGTERM)."""
    import os
    import subprocess

    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "app.dashboard.worker"], cwd=root, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=str(root)))
    proc.stdout.close()  # the reader is gone before the worker says "ready"
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err.decode()[-2000:]
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()[-2000:]


def test_ctrl_c_reaching_the_worker_leaves_no_traceback(tmp_path):
    """Ctrl-C on `torquelab serve` signals the whole process group: the worker printed a
    KeyboardInterrupt traceback (from its wait for stdin) into the server log while the dashboard
    stopped with 'stopped by SIGINT' (found by a user walkthrough). The dashboard stops it."""
    import os
    import signal
    import subprocess

    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "app.dashboard.worker"], cwd=root, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=str(root), TORQUELAB_CACHE=str(tmp_path / "cache")))
    try:
        assert json.loads(proc.stdout.readline())["event"] == "ready", proc.stderr.read().decode()[-2000:]
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        _, err = proc.communicate(input=b'{"cmd": "quit"}\n', timeout=60)
    finally:
        proc.kill()
        proc.wait(5)
    assert proc.returncode == 0, err.decode()[-2000:]
    assert b"Traceback" not in err and b"KeyboardInterrupt" not in err, err.decode()[-2000:]


def test_a_worker_prestarted_while_the_runner_stops_is_not_left_running(tmp_path):
    """stop() right after prestart() (a dashboard whose start failed, or stopped at once): the
    prestart thread, descheduled before it took the runner's lock, must not start a worker after
    stop() has looked for one to stop."""
    r = JobRunner(lambda job: None, tmp_path / "jobs",
                  worker_cmd=[sys.executable, "-c", "import sys; sys.stdin.read()"])
    real = r._ensure_worker
    started: list = []

    def late():  # the prestart thread runs after stop() (a loaded machine)
        time.sleep(0.5)
        started.append(real())

    r._ensure_worker = late
    r.prestart()
    r.stop()
    time.sleep(1.5)
    try:
        assert started, "the prestart thread did not run"
        assert all(p is None or p.poll() is not None for p in started), "a worker was started after stop()"
        assert r._proc is None
    finally:
        for p in started:
            if p is not None:
                p.kill()
                p.wait(5)


def test_a_worker_whose_dashboard_died_mid_solve_stops_the_solve(tmp_path):
    """The dashboard is gone (killed: its ends of the pipes closed) while the worker solves: the
    worker stops the solve at its next iteration and exits, instead of solving on for nobody (a
    failed progress report only switched the reports off)."""
    import os
    import subprocess

    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "app.dashboard.worker"], cwd=root, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=str(root), TORQUELAB_CACHE=str(tmp_path / "cache")))
    try:  # (an empty result cache: the lap is solved, not read)
        req = {"track": "norisring", "allocation": "optimal", "ds_m": 3.0}  # 15-20 s of IPOPT
        proc.stdin.write((json.dumps({"cmd": "solve", "job": 1, "request": req,
                                      "out": str(tmp_path / "job1.npz")}) + "\n").encode())
        proc.stdin.flush()
        while True:
            line = proc.stdout.readline()
            assert line, proc.stderr.read().decode()[-2000:]
            ev = json.loads(line).get("event")
            assert ev in ("ready", "progress"), line
            if ev == "progress":
                break
        proc.stdin.close()  # the dashboard is gone
        proc.stdout.close()
        t0 = time.monotonic()
        proc.wait(timeout=120)
        waited = time.monotonic() - t0
        err = proc.stderr.read()
    finally:
        proc.kill()
        proc.wait(5)
    assert waited < 5.0, f"the worker solved on for {waited:.1f} s"
    assert proc.returncode == 0, err.decode()[-2000:]
    assert b"Traceback" not in err, err.decode()[-2000:]


def test_a_refused_request_is_one_line_in_the_server_log_a_bug_keeps_its_traceback(tmp_path):
    """The worker's stderr is the server log: the project's own one-line errors (a refused
    request, an energy budget below the least energy) are one line there too; an unexpected
    error still gets its traceback for the developer."""
    import os
    import subprocess

    root = Path(__file__).resolve().parent.parent
    msgs = [{"cmd": "solve", "job": 1, "request": {"track": "hairpin", "ds_m": -3.0}, "out": str(tmp_path / "1.npz")},
            {"cmd": "solve", "job": 2, "kind": "sensitivity", "request": {"track": "hairpin", "ds_m": 10.0}},
            {"cmd": "quit"}]
    proc = subprocess.run([sys.executable, "-m", "app.dashboard.worker"], cwd=root, capture_output=True, timeout=240,
                          input="".join(json.dumps(m) + "\n" for m in msgs).encode(),
                          env=dict(os.environ, PYTHONPATH=str(root), TORQUELAB_CACHE=str(tmp_path / "cache")))
    events = [json.loads(x) for x in proc.stdout.decode().splitlines() if x.startswith("{")]
    errors = {e["job"]: e["message"] for e in events if e.get("event") == "error"}
    assert "ds_m" in errors[1] and "internal error" not in errors[1], errors
    err = proc.stderr.decode()
    refused = [ln for ln in err.splitlines() if "job 1:" in ln]
    assert len(refused) == 1 and "ds_m" in refused[0], err[-2000:]
    # job 2 lacks its "out" (a KeyError: a bug of the caller, not a one-line error of ours)
    assert "internal error" in errors[2], errors
    assert err.count("Traceback") == 1, err[-3000:]


def test_a_failed_upload_job_names_the_track_as_the_user_does(tmp_path):
    """The core names an uploaded track by its stored file (``86745e63bd-oval``); the status line
    says ``oval.csv``, the name the user gave it."""
    req = SolveRequest(track=str(tmp_path / "86745e63bd-oval.csv"), track_label="oval.csv", energy="budget",
                       energy_kwh=0.01)
    job = Job(id=1, request=req, owner=1, state=FAILED,
              message="energy budget 0.01 kWh is below the least energy found for 86745e63bd-oval 4wim-2ws "
                      "optimal friction: 0.0201 kWh")
    assert job.summary() == ("failed: energy budget 0.01 kWh is below the least energy found for oval.csv 4wim-2ws "
                             "optimal friction: 0.0201 kWh")
    plain = Job(id=2, request=SolveRequest(track="hairpin"), owner=1, state=FAILED, message="hairpin: refused")
    assert plain.summary() == "failed: hairpin: refused"


def test_an_outcome_token_is_not_repeated_after_its_badge():
    from dataclasses import replace

    from app.outcome import outcome_of

    r = circle_run(speed_mps=15.0)
    left = replace(r, stats=replace(r.stats, extra={"outcome": "left_road"}, message="left_road: CoG +6.5 m off the road"))
    assert outcome_of(left).detail == "CoG +6.5 m off the road"
    spun = replace(r, stats=replace(r.stats, extra={"outcome": "spun"}, message="heading +91 deg off"))
    assert outcome_of(spun).detail == "heading +91 deg off"


def test_runs_under_other_conditions_are_compared_with_a_caveat():
    """Entry speed, friction and an energy bound are conditions of a run's time: a time compared
    across them says so; the same conditions compare plainly (the car and its allocation are
    what is compared)."""
    from app.dashboard.runs import Run
    from app.dashboard.tabs.runs import time_difference_text

    def run(i, v=15.0, mu=1.0, energy=None):
        t = circle_run(speed_mps=v, mu=mu)
        sc = dict(t.scenario, kind="mintime", v0_kmh=100.0 if v == 15.0 else 87.0)
        if energy is not None:
            sc["energy"] = {"objective": "time", "budget_kwh": energy, "time_s": None}
        from dataclasses import replace

        return Run(key=f"k{i}", traj=replace(t, scenario=sc), index=i)

    a, b = run(1), run(2, v=15.0)
    assert a.conditions == {"entry speed": "100 km/h", "μ": "1"} and a.conditions_against(b) == ""
    assert "not like for like" not in time_difference_text(a, b)
    c = run(3, v=14.0, mu=0.8, energy=0.01)
    assert a.conditions_against(c) == ("entry speed 87 km/h against 100 km/h; μ 0.8 against 1; energy model on against "
                                       "none; energy budget ≤ 0.01 kWh against none")
    assert a.plot_name == "#1 optimal" and c.plot_name == "#3 optimal ≤ 0.01 kWh"  # legends tell a family apart
    text = time_difference_text(a, c)
    assert "slower than #1" in text and text.endswith("(not like for like: " + a.conditions_against(c) + ")")
    # the energy model without a budget is a condition too: its battery power limits can set the time
    # (hairpin, friction limits: 9.023 s with them, 8.714 s without), so a plain run is no like for like
    from dataclasses import replace

    t4 = run(4).traj
    d = Run(key="k4", traj=replace(t4, scenario={**t4.scenario, "energy": {"objective": "time", "budget_kwh": None,
                                                                        "time_s": None}}), index=4)
    assert a.conditions_against(d) == "energy model on against none"
    assert time_difference_text(a, d).endswith("(not like for like: energy model on against none)")


def test_a_family_run_of_another_powertrain_names_it():
    """A run family holds several powertrains: "#1 optimal is 0.306 s slower than #2 optimal" (and
    legends "#1 optimal", "#2 optimal") hid that #1 had axle motors. The default powertrain stays unsaid."""
    from dataclasses import replace

    from app.dashboard.runs import DEFAULT_POWERTRAIN, Run
    from app.dashboard.tabs.runs import time_difference_text
    from core.mintime import Scenario

    assert DEFAULT_POWERTRAIN == Scenario.__dataclass_fields__["powertrain"].default

    def run(i, pt, v=15.0):
        t = circle_run(speed_mps=v)
        sc = dict(t.scenario, kind="mintime", v0_kmh=100.0, powertrain=pt, allocation="optimal")
        return Run(key=f"k{i}", traj=replace(t, scenario=sc), index=i)

    axle, fwim, ws4 = run(1, "axle-diff", 14.0), run(2, "4wim-2ws"), run(3, "4wim-4ws")
    assert (axle.short, fwim.short, ws4.short) == ("#1 axle-diff optimal", "#2 optimal", "#3 4wim-4ws optimal")
    assert axle.plot_name == "#1 axle-diff optimal"
    assert time_difference_text(fwim, axle).startswith("#1 axle-diff optimal is ")


def test_a_minimum_time_run_with_a_motor_fault_names_it():
    """A lost motor's run and the healthy one, compared: "#2 optimal is 0.4 s slower than #1 optimal"
    did not say which had the fault; both are on the same road under the same conditions."""
    from dataclasses import replace

    from app.dashboard.runs import Run
    from app.dashboard.solvejob import SolveRequest
    from app.dashboard.tabs.runs import time_difference_text

    def run(i, faults, v):
        t = circle_run(speed_mps=v)
        sc = dict(t.scenario, kind="mintime", v0_kmh=100.0, allocation="optimal", limits="motors",
                  **({"faults": list(faults)} if faults else {}))
        req = SolveRequest(limits="motors", fault=faults[0] if faults else "")
        return Run(key=f"k{i}", traj=replace(t, scenario=sc), index=i, request=req)

    healthy, lost = run(1, (), 15.0), run(2, ("rl:lost",), 14.0)
    assert (healthy.short, lost.short) == ("#1 optimal", "#2 optimal (fault rl:lost)")
    assert "· fault rl:lost" in lost.name and "fault" not in healthy.name
    assert lost.conditions == healthy.conditions   # ranked together: the fault is the car's
    assert time_difference_text(healthy, lost).startswith("#2 optimal (fault rl:lost) is ")


def test_least_energy_runs_are_ranked_and_compared_by_energy():
    """Runs under a time bound (``--time-s``) all take the bound's time: they are ranked by the energy
    they used ("Least energy on ..."), and compared by it ("uses 0.0040 kWh more"), not as times
    ("as fast as" every one of them); minimum-time runs keep their time ranking."""
    from dataclasses import replace
    from types import SimpleNamespace

    from app.dashboard.runs import Run
    from app.dashboard.tabs.runs import RunsTab, minimises_energy, time_difference_text

    def run(i, energy_kwh, time_s=None, duration=9.3):
        t = circle_run(speed_mps=15.0)
        sc = dict(t.scenario, kind="mintime", v0_kmh=100.0,
                  energy={"objective": "energy" if time_s else "time", "budget_kwh": None, "time_s": time_s})
        st = replace(t.stats, extra={**(t.stats.extra or {}), "energy_kwh": energy_kwh})
        tr = replace(t, scenario=sc, stats=st)
        tr = replace(tr, samples={**tr.samples, "t_s": tr.samples["t_s"] * (duration / tr.duration_s)})
        return Run(key=f"k{i}", traj=tr, index=i, track=road)

    from helpers import CircleTrack

    road = CircleTrack()
    a, b, c = run(1, 0.0871, 9.3), run(2, 0.0831, 9.3), run(3, 0.0950, 9.3)
    fast = run(4, 0.1500, None, duration=8.9)
    assert minimises_energy(a) and not minimises_energy(fast) and b.energy_kwh == 0.0831
    text = time_difference_text(a, b)
    assert text.startswith("#2 optimal uses 0.0040 kWh less than #1 optimal (0.0831 kWh against 0.0871 kWh, 4.59 %")
    assert "as fast as" not in text
    assert time_difference_text(a, run(5, 0.08712, 9.3)).startswith("#5 optimal uses as much energy as #1 optimal")
    assert "not like for like" in time_difference_text(a, fast)  # a time bound against none: times, with the caveat

    store = SimpleNamespace(list=lambda: [a, b, c, fast])
    tab = RunsTab.__new__(RunsTab)
    tab.session = SimpleNamespace(run=a, dash=SimpleNamespace(store=store))
    tab.w_ranking = SimpleNamespace(content="")
    tab._show_ranking()
    lines = tab.w_ranking.content.split("  \n")
    assert lines[0].startswith("**Least energy on") and "time bound ≤ 9.3 s" in lines[0]
    assert [ln.split(" · #")[1].split()[0] for ln in lines[1:4]] == ["2", "1", "3"]  # least energy first
    assert lines[1].startswith("1. 0.0831 kWh · 9.300 s")
    assert "1 completed run on this road under other conditions" in tab.w_ranking.content
    tab.session.run = fast
    tab._show_ranking()
    assert tab.w_ranking.content.startswith("**Fastest on")
