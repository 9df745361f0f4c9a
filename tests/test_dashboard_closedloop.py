"""Closed-loop options of the dashboard: plant, controller and a motor fault in the request, the fault time in the plots."""
from __future__ import annotations

import pytest

from app import plots
from app.dashboard.solvejob import RequestError, SolveRequest, closed_loop_scenario
from core.closedloop import ClosedLoopScenario, simulate


def test_request_carries_plant_controller_and_fault():
    req = SolveRequest(track="dlc", allocation="online qp12", v0_kmh=80.0, plant="rich", controller="driver-2ws",
                       fault="rl:lost@2")
    sc = closed_loop_scenario(req)
    assert (sc.plant, sc.controller, sc.faults) == ("rich", "driver-2ws", ("rl:lost@2",))
    assert SolveRequest(track="dlc", allocation="online qp12", limits="motors", fault="rl:derated:0.5@1").fault
    assert closed_loop_scenario(SolveRequest(track="dlc", allocation="online qp12")).faults == ()
    for kw, word in [({"fault": "xx:lost@1"}, "wheel"), ({"fault": "rl:derated:3@1"}, r"\[0, 1\]"),
                     ({"plant": "carsim"}, "plant"), ({"controller": "human"}, "controller"),
                     ({"fault": "rl:lost@1", "allocation": "online causal"}, "causal"),
                     ({"fault": "rl:derated:0.5@1"}, "choose Limits 'motors'")]:   # (friction limits: no effect)
        with pytest.raises(RequestError, match=word):
            SolveRequest(**{"track": "dlc", "allocation": "online qp12", **kw})


def test_closed_loop_labels_name_the_plant_the_driver_and_the_fault():
    """A healthy design-plant run and an rl:lost@2 rich-plant run were both listed (and ranked) as
    'dlc · online qp12 · closed loop · 80 km/h · μ 1' (found by a user walkthrough)."""
    base = {"track": "dlc", "allocation": "online qp12", "v0_kmh": 80.0, "mu": 1.0}
    assert SolveRequest(**base).label == "dlc · online qp12 · closed loop · 80 km/h · μ 1"
    faulted = SolveRequest(**base, plant="rich", fault="rl:lost@2").label
    assert faulted == "dlc · online qp12 · closed loop · 80 km/h · μ 1 · rich plant · fault rl:lost@2"
    assert SolveRequest(**base, controller="driver-2ws").label.startswith("dlc · driver-2ws · closed loop")


def test_fault_time_is_marked_in_the_plots():
    tr = simulate(ClosedLoopScenario(faults=("rl:lost@0.2",), duration_s=0.5))
    assert plots.fault_times(tr)[0][0] == pytest.approx(0.2)
    for x in ("t", "s"):
        fig = plots.torque_figure(tr, x=x)
        marks = [sh for sh in fig.layout.shapes if sh.label.text == "fault rl:lost"]
        assert len(marks) == 1
        want = 0.2 if x == "t" else plots.fault_times(tr)[0][1]
        assert marks[0].x0 == pytest.approx(want)
    healthy = simulate(ClosedLoopScenario(duration_s=0.3))
    assert plots.fault_times(healthy) == []


def test_low_friction_closed_loop_plans_within_the_friction():
    """The GUI offers mu down to 0.2: the point-mass profile then plans at mu g (at 0.6 g it was refused)."""
    for mu, want in ((1.0, 0.6), (0.6, 0.6), (0.4, 0.4), (0.2, 0.2)):
        sc = closed_loop_scenario(SolveRequest(track="hairpin", allocation="online qp12", v0_kmh=60.0, mu=mu))
        assert sc.accel_max_g == pytest.approx(want) and sc.accel_max_g <= sc.mu_estimate
    # planned within the grip, the car completes the corner on a 0.4 road (slower than on a dry one)
    wet = simulate(closed_loop_scenario(SolveRequest(track="l90", allocation="online qp12", v0_kmh=60.0, mu=0.4)))
    dry = simulate(closed_loop_scenario(SolveRequest(track="l90", allocation="online qp12", v0_kmh=60.0, mu=1.0)))
    assert wet.stats.extra["outcome"] == "completed" and dry.stats.extra["outcome"] == "completed"
    assert wet.duration_s > dry.duration_s
    assert float(wet["friction_use"].max()) <= 1.0 + 1e-6


def test_a_driver_run_is_named_by_its_driver_in_sentences_and_legends():
    """The driver-2ws run was '#4 online qp12 (spun)' in every legend and '#4 online qp12 ⟲ spun at
    s = 129 m: no reference time' in the Runs tab: no allocator runs in it (found by a user walkthrough)."""
    from dataclasses import replace

    from app.dashboard.runs import Run
    from tests.helpers import circle_run

    t = circle_run(speed_mps=15.0)
    sc = {k: v for k, v in t.scenario.items() if k != "allocation"} | {"kind": "closedloop", "allocator": "qp12",
                                                                        "controller": "driver-2ws"}
    assert Run(key="k4", traj=replace(t, scenario=sc), index=4).short == "#4 driver-2ws"
    sc = dict(sc, controller="sliding-mode")
    assert Run(key="k3", traj=replace(t, scenario=sc), index=3).short == "#3 online qp12"
