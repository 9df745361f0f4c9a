"""Driving a minimum-time run in closed loop (core.control.follow, core.closedloop follow=RUN).

Physics checked: following the optimum's racing line at F times its speed on the design plant
takes about the optimum's time divided by F (an exact follower takes exactly that), and the car
stays on the racing line within a stated path error; the flying lap starts at the optimum's state.
Both runs followed here are 4WIM+2WS optima, so they are driven with the rear steers at zero
(core.allocation.rear; more in tests/test_follow_2ws.py).
"""
import dataclasses
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from core.closedloop import ClosedLoopError, ClosedLoopScenario, follow_scenario, simulate
from core.control import PathFollowingReference, ReferenceOptions
from core.control.follow import (
    EXAMPLES_DIR,
    FollowError,
    build_reference,
    check_speed_scale,
    load_run,
    scenario_defaults,
)
from core.track import load_track
from core.trajectory import SolverStats, Trajectory

HAIRPIN = "hairpin-optimal"

PATH_ERROR_HAIRPIN_M = 0.10
"""Stated path error of a QP(12) follower on the hairpin at F = 0.9 (measured 0.04 m with the rear
steers at zero, 0.03 m with four free steers)."""
PATH_ERROR_NORISRING_M = 0.40
"""Stated path error of a QP(12) follower on the Norisring lap at F = 0.9 (measured 0.19 m with the
rear steers at zero, 0.17 m with four free steers)."""
TIME_TOL = 0.12
"""The issue's tolerance: the manoeuvre time within 12 % of the optimum / F."""


@pytest.fixture(scope="module")
def hairpin_run():
    return load_run(HAIRPIN)


@pytest.fixture(scope="module")
def hairpin_follow(hairpin_run):
    return simulate(follow_scenario(HAIRPIN, 0.9, allocator="qp12"), run=hairpin_run)


def test_bundled_name_and_file_load_the_same_run(hairpin_run):
    by_file = load_run(EXAMPLES_DIR / f"{HAIRPIN}.npz")
    assert np.array_equal(by_file["x_m"], hairpin_run["x_m"])
    d = scenario_defaults(hairpin_run)
    assert d["track"] == "hairpin" and d["vehicle"] == "mintime2014" and d["limits"] == "friction"
    assert d["mu_true"] == pytest.approx(1.0)


def test_reference_is_the_racing_line_at_the_scaled_speed(hairpin_run):
    road = load_track("hairpin")
    ref = build_reference(hairpin_run, road, 0.8)
    S = hairpin_run.samples
    # the line passes through the run's nodes (smoothing 1 m on a 2.5 m grid)
    _, n = ref.line.project(S["x_m"], S["y_m"])
    assert np.max(np.abs(n)) < 0.05
    # V(s) = F |v|(s) at the nodes, and the side slip is the run's atan(vy/vx)
    s_nodes = ref.beta_s_m
    assert np.allclose(ref.speed(s_nodes), 0.8 * S["speed_mps"][: s_nodes.size], rtol=1e-9)
    mid = s_nodes.size // 2
    assert ref.beta(float(s_nodes[mid]))[0] == pytest.approx(math.atan2(S["vy_mps"][mid], S["vx_mps"][mid]))
    # t*(s) grows along the line and ends at the optimum's time; the start is the run's state times F
    assert np.all(np.diff(ref.optimum_time_s) > 0)
    assert ref.optimum_time_at(s_nodes[-1]) == pytest.approx(hairpin_run.duration_s)
    assert ref.initial_state["vx"] == pytest.approx(0.8 * S["vx_mps"][0])
    assert ref.initial_state["omega"][3] == pytest.approx(0.8 * S["omega_radps"][0, 3])
    assert ref.initial_state["psi"] == pytest.approx(S["psi_rad"][0])


def test_follow_beta_policy_commands_the_runs_slip_on_the_line(hairpin_run):
    """On the line, heading along it less beta* (course = heading + slip), the command is V [cos beta*, sin beta*] and the yaw rate
    V kappa_line - V beta*' (the course rate of the path minus the slip rate)."""
    ref = build_reference(hairpin_run, load_track("hairpin"), 1.0)
    follower = PathFollowingReference(ref.line, ref.speed, ReferenceOptions(policy="follow-beta"),
                                      beta_profile=ref.beta)
    s = 90.0
    p = ref.line.at(s)
    beta, _ = ref.beta(s)
    v_cmd, s_p, n_p, *_ = follower.command(float(p["x_m"]), float(p["y_m"]), float(p["heading_rad"]) - beta)
    assert abs(n_p) < 1e-6 and s_p == pytest.approx(s, abs=1e-6)
    s_plus = s + float(ref.speed(s)) * 0.1
    V = float(ref.speed(s_plus))
    b_plus, db = ref.beta(s_plus)
    assert v_cmd[0] == pytest.approx(V * math.cos(b_plus))
    assert v_cmd[1] == pytest.approx(V * math.sin(b_plus))
    kap = follower.table.heading_curvature(s_plus)[1]
    assert v_cmd[2] == pytest.approx(V * kap - V * db, abs=1e-9)


def test_following_the_hairpin_at_0p9_keeps_the_line_and_the_scaled_time(hairpin_follow, hairpin_run):
    traj = hairpin_follow
    ex = traj.stats.extra
    f = ex["follow"]
    assert ex["outcome"] == "completed", traj.stats.message
    assert f["time_s"] == pytest.approx(f["scaled_optimum_time_s"], rel=TIME_TOL)
    assert abs(f["gap_to_scaled_pct"]) < 100 * TIME_TOL
    assert f["gap_s"] > 0          # slower than the optimum itself (it drives at 0.9 of its speed)
    assert f["max_path_error_m"] < PATH_ERROR_HAIRPIN_M
    # samples: s_m/n_m on the road's centre line like the run's, the path error against the line
    assert np.max(np.abs(traj["path_error_m"])) == pytest.approx(f["max_path_error_m"])
    n_run = np.interp(traj["s_m"], hairpin_run["s_m"], hairpin_run["n_m"])
    assert np.max(np.abs(traj["n_m"] - n_run)) < PATH_ERROR_HAIRPIN_M + 0.1
    # the time gap along s ends at the reported gap (to the 10 ms sampling)
    assert traj["time_gap_s"][-1] == pytest.approx(f["gap_s"], abs=0.02)
    assert traj.scenario["follow"] == HAIRPIN and traj.scenario["speed_scale"] == 0.9
    assert traj.scenario["powertrain"] == "4wim-2ws" and np.all(traj["steer_cmd_rad"][:, 2:] == 0.0)


def test_saved_follow_run_round_trips(hairpin_follow, tmp_path):
    p = hairpin_follow.save(tmp_path / "f.npz")
    back = Trajectory.load(p)
    assert back.stats.extra["follow"]["gap_s"] == pytest.approx(hairpin_follow.stats.extra["follow"]["gap_s"])
    assert np.array_equal(back["path_error_m"], hairpin_follow["path_error_m"])


@pytest.mark.slow
def test_following_the_norisring_lap_at_0p9_with_qp12():
    """A flying lap of the closed Norisring (mintime Section 5.3 with motor limits) on the design plant."""
    from core.mintime import Scenario, solve

    run = solve(Scenario(track="norisring", ds_m=3.0, limits="motors"))
    assert run.stats.status in ("solved", "acceptable")
    traj = simulate(follow_scenario(run, 0.9, allocator="qp12", follow="norisring-ds3-motors"), run=run)
    ex = traj.stats.extra
    f = ex["follow"]
    assert ex["outcome"] == "completed", traj.stats.message
    assert traj.scenario["powertrain"] == "4wim-2ws" and np.all(traj["steer_cmd_rad"][:, 2:] == 0.0)
    assert f["closed"] and f["distance_m"] >= f["line_length_m"]
    assert f["time_s"] == pytest.approx(run.duration_s / 0.9, rel=TIME_TOL)
    assert f["max_path_error_m"] < PATH_ERROR_NORISRING_M
    # the lap starts at the optimum's state at s = 0 (speeds times 0.9)
    assert traj["vx_mps"][0] == pytest.approx(0.9 * run["vx_mps"][0])
    assert traj["x_m"][0] == pytest.approx(run["x_m"][0]) and traj["y_m"][0] == pytest.approx(run["y_m"][0])


# -- bad input: one-line errors ------------------------------------------------------------------

@pytest.mark.parametrize("scale", [0.0, -0.5, 1.21, math.nan, math.inf, True, "0.9"])
def test_speed_scale_outside_0_1p2_is_refused(scale):
    with pytest.raises(FollowError, match="speed scale"):
        check_speed_scale(scale)
    with pytest.raises(ValueError, match="speed scale"):
        ClosedLoopScenario(track="hairpin", follow=HAIRPIN, speed_scale=scale)


def test_a_run_of_another_track_is_refused(hairpin_run):
    with pytest.raises(FollowError, match="solved on 'hairpin', not on 'l90'"):
        build_reference(hairpin_run, load_track("l90"), 0.9)
    with pytest.raises(FollowError, match="not on 'l90'"):
        simulate(follow_scenario(HAIRPIN, 0.9, track="l90"), run=hairpin_run)


def test_a_run_whose_line_is_not_on_the_track_is_refused(hairpin_run):
    S = dict(hairpin_run.samples)
    S["x_m"] = S["x_m"] + 3.0         # same name, another place
    moved = Trajectory(samples=S, scenario=hairpin_run.scenario, stats=hairpin_run.stats)
    with pytest.raises(FollowError, match="another track"):
        build_reference(moved, load_track("hairpin"), 0.9)


def test_a_run_whose_times_span_nothing_is_refused(hairpin_run):
    """A solved run with every time 0 (loads: times do not decrease) ended `simulate --follow` in a
    traceback, 'ZeroDivisionError: float division by zero' in the lap's comparison with it (found by
    a user walkthrough)."""
    S = dict(hairpin_run.samples)
    S["t_s"] = np.zeros_like(S["t_s"])
    flat = Trajectory(samples=S, scenario=hairpin_run.scenario, stats=hairpin_run.stats)
    with pytest.raises(FollowError, match=r"run: its times span 0.0 s; a minimum-time run takes a positive time"):
        scenario_defaults(flat)
    with pytest.raises(FollowError, match="times span 0.0 s"):
        simulate(follow_scenario(HAIRPIN, 0.9), run=flat)


def test_a_non_minimum_time_run_is_refused(hairpin_follow, hairpin_run):
    with pytest.raises(FollowError, match="not a minimum-time run"):
        build_reference(hairpin_follow, load_track("hairpin"), 0.9)
    failed = dataclasses.replace(hairpin_run, stats=SolverStats(status="failed", message="Maximum_Iterations_Exceeded"))
    with pytest.raises(FollowError, match="only an optimum"):
        build_reference(failed, load_track("hairpin"), 0.9)


def test_follow_beta_needs_a_run():
    with pytest.raises(ClosedLoopError, match="follow-beta"):
        ClosedLoopScenario(track="l90", reference=ReferenceOptions(policy="follow-beta"))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "app.cli", "simulate", *args], capture_output=True, text=True,
                          timeout=300)


def test_cli_follow_reports_time_and_gap():
    r = _cli("--follow", HAIRPIN, "--speed-scale", "0.9", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ok"] and res["outcome"] == "completed"
    assert res["gap_s"] == pytest.approx(res["follow"]["gap_s"]) and res["gap_s"] > 0
    assert res["follow"]["optimum_time_s"] == pytest.approx(8.71, abs=0.02)


@pytest.mark.parametrize("args, code, needle", [
    (("--follow", HAIRPIN, "--speed-scale", "1.5"), 2, "(0, 1.2]"),
    (("--follow", HAIRPIN, "--speed-scale", "0"), 2, "positive"),
    (("--follow", HAIRPIN, "--track", "l90"), 1, "not on 'l90'"),
    (("--follow", "no-such-run"), 1, "not found"),
    # exit 2 as every option that does not apply (--accel-max-g without the point-mass profile); it was
    # exit 1, and '--speed-scale 1' without --follow passed without a word (found by a user walkthrough)
    (("--speed-scale", "0.9"), 2, "--speed-scale 0.9 needs --follow"),
    (("--speed-scale", "1"), 2, "--speed-scale 1 needs --follow"),
])
def test_cli_follow_bad_input(args, code, needle, capsys):
    from app import cli

    assert cli.main(["simulate", *args]) == code
    err = capsys.readouterr().err
    assert needle in err.strip().splitlines()[-1], err
    if code == 1:
        assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, err


def test_cli_follow_of_a_closed_loop_run_is_one_line(hairpin_follow, tmp_path, capsys):
    from app import cli

    out = hairpin_follow.save(tmp_path / "closed-loop.npz")
    assert cli.main(["simulate", "--follow", str(out)]) == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "not a minimum-time run" in lines[0] and "closed-loop.npz" in lines[0]


def test_a_driven_run_is_labelled_with_its_controller_plant_and_fault():
    """'--follow hairpin-optimal --controller driver-2ws' was labelled '... x1 qp12 2WS follow-beta' (no
    allocator runs) and a followed run's plant and faults were left out (found by a user walkthrough)."""
    beta = ReferenceOptions(policy="follow-beta")
    sc = ClosedLoopScenario(track="hairpin", follow=HAIRPIN, reference=beta, controller="driver-2ws", powertrain="4wim-2ws")
    assert sc.label() == "hairpin following hairpin-optimal x1 driver-2ws follow-beta"
    sc = ClosedLoopScenario(track="hairpin", follow=HAIRPIN, reference=beta, powertrain="4wim-2ws", plant="rich",
                            faults=("rl:lost@3",))
    assert sc.label() == "hairpin following hairpin-optimal x1 qp12 2WS follow-beta plant rich rl:lost@3"


def test_cli_a_driven_run_that_left_the_road_says_how_far_its_optimum_is_quoted():
    """'optimum 4.06 s, left_road: left_road: CoG ...' for the hairpin optimum of 8.70 s: the optimum
    over the distance driven, unsaid, and the outcome twice (found by a user walkthrough)."""
    r = _cli("--follow", HAIRPIN, "--speed-scale", "1.2")
    assert r.returncode == 1
    line = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("optimum"))
    assert re.fullmatch(r"  optimum \d+\.\d\d s over the \d+\.\d m of the line driven, no gap \(left_road: CoG .*\)", line), line
