"""The dashboard's "Drive this run" (issue 16) without a browser: the request, the button's
handler on stand-in widgets, the worker running the closed loop, the figure against the optimum."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from app.dashboard import EXAMPLES_DIR
from app.dashboard.jobs import DONE, JobRunner
from app.dashboard.runs import Run
from app.dashboard.solvejob import RequestError, SolveRequest
from core.trajectory import Trajectory

OPTIMUM = EXAMPLES_DIR / "hairpin-optimal.npz"


def _drive_request(**kw) -> SolveRequest:
    d = dict(track="hairpin", allocation="online qp12", follow=str(OPTIMUM), speed_scale=0.95,
             follow_label="hairpin optimal")
    d.update(kw)
    return SolveRequest(**d)


def test_drive_request_validation_and_label():
    req = _drive_request()
    assert req.closed_loop and "driven by qp12 at 0.95" in req.label
    assert req.key != _drive_request(speed_scale=0.9).key
    assert req.key == _drive_request(follow_label="another name").key
    with pytest.raises(RequestError, match="online allocator"):
        _drive_request(allocation="optimal")
    with pytest.raises(RequestError, match="speed_scale"):
        _drive_request(speed_scale=1.5)
    # the plant and the rear slip rule are part of the request (its label and cache key)
    rich = _drive_request(plant="rich", rear_slip_rule="linear")
    assert rich.key != req.key and "rich plant" in rich.label and "linear rear slip" in rich.label
    assert "plant" not in req.label
    with pytest.raises(RequestError, match="unknown rear slip rule 'cubic'"):
        _drive_request(rear_slip_rule="cubic")
    with pytest.raises(RequestError, match="unknown plant 'richer'"):
        _drive_request(plant="richer")


def _fake_tab(run, tmp_path, alloc="qp6", scale=0.9, plant="design", rule="tyre"):
    """The Drive tab's handler on stand-in widgets and a stand-in session."""
    from app.dashboard.tabs.drive import DriveTab

    submitted = []
    dash = SimpleNamespace(uploads_dir=tmp_path, store=SimpleNamespace(for_request=lambda req: None),
                           submit=lambda req, owner, track: submitted.append(req) or SimpleNamespace(id=1, final=False))
    tab = DriveTab.__new__(DriveTab)
    tab.session = SimpleNamespace(run=run, dash=dash, client_id=3, on_job=lambda job, run: None)
    tab.w_alloc, tab.w_scale = SimpleNamespace(value=alloc), SimpleNamespace(value=scale)
    tab.w_plant, tab.w_rule = SimpleNamespace(value=plant), SimpleNamespace(value=rule)
    tab.w_info, tab.w_plot, tab.job = SimpleNamespace(content=""), None, None
    tab.drive()
    return tab, submitted


def test_drive_button_submits_the_shown_optimum(tmp_path):
    run = Run(key="abc", traj=Trajectory.load(OPTIMUM))
    tab, submitted = _fake_tab(run, tmp_path)
    assert len(submitted) == 1 and tab.job.id == 1
    req = submitted[0]
    assert req.allocation == "online qp6" and req.speed_scale == 0.9 and req.track == "hairpin"
    saved = Trajectory.load(req.follow)          # the worker gets the run as a file
    assert saved.duration_s == pytest.approx(run.traj.duration_s)
    assert req.plant == "design" and req.rear_slip_rule == "tyre"
    tab, submitted = _fake_tab(run, tmp_path, plant="rich", rule="linear")
    assert submitted[0].plant == "rich" and submitted[0].rear_slip_rule == "linear"
    assert "on the rich plant" in tab.w_info.content


def test_a_drive_request_runs_on_its_plant_with_its_rear_slip_rule(monkeypatch):
    """The worker's closed loop gets the request's plant and rear slip rule (the scenario it simulates)."""
    import threading

    from app.dashboard import solvejob
    from core import closedloop

    seen = []
    monkeypatch.setattr(closedloop, "simulate", lambda sc, **kw: seen.append(sc) or Trajectory.load(OPTIMUM))
    solvejob.simulate(_drive_request(plant="rich", rear_slip_rule="linear"), progress=lambda p: None,
                      cancel=threading.Event())
    sc = seen[0]
    assert sc.plant == "rich" and sc.reference.rear_slip_rule == "linear" and sc.reference.policy == "follow-beta"
    assert sc.speed_scale == 0.95 and sc.allocator == "qp12"


def test_drive_button_refuses_a_closed_loop_run(tmp_path):
    from helpers import circle_run

    tab, submitted = _fake_tab(Run(key="k", traj=circle_run()), tmp_path)
    assert not submitted
    assert "show a solved minimum-time run first" in tab.w_info.content and "\n" not in tab.w_info.content


def test_drive_button_refuses_an_axle_differential_run_before_submitting(tmp_path):
    """An axle-diff optimum cannot be driven by the per-wheel allocators: said in the tab at once,
    in one line, nothing submitted (not a failed job in the worker)."""
    import dataclasses

    traj = Trajectory.load(OPTIMUM)
    traj = dataclasses.replace(traj, scenario=dict(traj.scenario, powertrain="axle-diff"))
    tab, submitted = _fake_tab(Run(key="ad", traj=traj), tmp_path)
    assert not submitted and tab.job is None
    assert "axle-diff run cannot be driven in closed loop" in tab.w_info.content
    assert "\n" not in tab.w_info.content


@pytest.mark.slow
def test_drive_runs_in_the_worker_and_compares_with_the_optimum(tmp_path):
    import os

    from app import plots

    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path / "cache"))
    r = JobRunner(lambda job: None, tmp_path / "jobs", env=env)
    try:
        job = r.submit(_drive_request(), owner=1)
        end = time.time() + 600
        while not job.final and time.time() < end:
            time.sleep(0.05)
        assert job.state == DONE and job.status == "simulated", job.message
        traj = Trajectory.load(job.result_path)
    finally:
        r.stop()
    from app.dashboard.tabs.drive import follow_info

    fol = traj.stats.extra["follow"]
    info = follow_info(Run(key="f", traj=traj))
    assert "gap to the optimum" in info
    # the time the gap is taken against is quoted: the optimum's over the distance driven
    assert f"the optimum {fol['optimum_time_s']:.2f} s over the same distance, to 0.5 m before the road's end" in info
    assert fol["time_s"] - fol["gap_s"] == pytest.approx(fol["optimum_time_s"])
    assert traj.stats.extra["outcome"] == "completed"
    assert traj.label == _drive_request().label
    assert fol["speed_scale"] == 0.95 and fol["gap_s"] > 0
    fig = plots.follow_figure(traj)
    gap = next(t for t in fig.data if t.meta["quantity"] == "time_gap_s")
    assert gap.y[-1] == pytest.approx(traj["time_gap_s"][-1])
    with pytest.raises(ValueError, match="follow"):
        plots.follow_figure(Trajectory.load(OPTIMUM))


def _with_energy(traj: Trajectory, net_kwh: float, scenario: dict) -> Trajectory:
    """``traj`` with a battery account spending ``net_kwh`` evenly in time (vehicle mintime2014)."""
    from dataclasses import replace

    import numpy as np

    t = np.asarray(traj["t_s"], float)
    smp = dict(traj.samples)
    smp["battery_energy_j"] = net_kwh * 3.6e6 * t / t[-1]
    smp["loss_energy_j"] = np.zeros((t.size, 4))
    return replace(traj, samples=smp, scenario={**traj.scenario, "vehicle": "mintime2014", **scenario})


def test_a_driven_energy_optimum_says_what_the_closed_loop_left_out():
    """The closed loop applies no energy budget and no battery power limit: driving a budget run,
    the Drive tab states the energy used against the budget and the peak battery power against
    the limit, in red when either is exceeded; nothing for runs without the energy model."""
    from helpers import circle_run

    from app.dashboard.tabs.drive import energy_caveat
    from core.params import load_vehicle

    lim_kw = load_vehicle("mintime2014").energy.battery_discharge_max_w / 1000
    base = circle_run(speed_mps=15.0)
    opt = Run(key="o", traj=_with_energy(base, 0.01, {"energy": {"objective": "time", "budget_kwh": 0.01, "time_s": None}}))
    hot = Run(key="d", traj=_with_energy(base, 0.053, {"kind": "closedloop"}))
    text = energy_caveat(hot, opt)
    peak = 0.053 * 3.6e6 / float(base["t_s"][-1]) / 1000
    assert "no energy budget and no battery power limit" in text and "it used 0.0530 kWh" in text
    assert "within its budget of 0.01 kWh" in text and f"up to {peak:.0f} kW (limit {lim_kw:.0f} kW)" in text
    assert "color:#c0392b" in text  # over the budget: shown as a warning
    cool = Run(key="c", traj=_with_energy(base, 0.005, {"kind": "closedloop"}))
    assert "color:#c0392b" not in energy_caveat(cool, opt)
    assert energy_caveat(hot, Run(key="p", traj=base)) is None and energy_caveat(Run(key="q", traj=base), opt) is None


def test_a_driven_run_that_left_the_road_says_so_in_words():
    """The Drive tab showed '**left_road** · peak path error 10.37 m' for the hairpin at 1.2 x its
    speed: the token, not where or why (found by a user walkthrough)."""
    from dataclasses import replace

    from app.dashboard.runs import Run
    from app.dashboard.tabs.drive import follow_info
    from tests.helpers import circle_run

    t = circle_run(speed_mps=15.0)
    msg = "left_road: CoG 0.9 m beyond the road edge at s = 95.5 m, t = 3.22 s"
    fol = {"gap_s": None, "max_path_error_m": 10.37, "closed": False, "optimum_time_s": 4.06}
    t = replace(t, stats=replace(t.stats, status="simulated", message=msg,
                                 extra={"outcome": "left_road", "follow": fol}))
    info = follow_info(Run(key="f", traj=t))
    assert info == ("**left the road** (CoG 0.9 m beyond the road edge at s = 95.5 m, t = 3.22 s) "
                    "· peak path error 10.37 m"), info
