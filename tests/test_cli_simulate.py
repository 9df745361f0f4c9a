"""`torquelab simulate`: the closed-loop command end to end."""
import json
import re
import subprocess
import sys

import pytest

from core.trajectory import Trajectory


def _run(*args):
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300)


def test_simulate_dlc_json_and_saved_run(tmp_path):
    out = tmp_path / "dlc.npz"
    r = _run("simulate", "--track", "dlc", "--speed-kmh", "60", "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ok"] and res["outcome"] == "completed"
    assert res["cone_hits"] == 0
    assert res["max_friction_use"] <= 1.0 + 1e-6
    traj = Trajectory.load(out)
    assert traj.stats.status == "simulated"
    # The saved run is the one reported: same duration and it reaches the end of the track.
    assert traj.duration_s == pytest.approx(res["manoeuvre_time_s"])
    assert traj["s_m"][-1] == pytest.approx(res["final_s_m"])


@pytest.mark.parametrize("args, needle", [
    (("--track", "norisring"), "open track"),
    (("--track", "nowhere"), "nowhere"),
    # the value and the wheel named (were "mu_true and mu_estimate must not exceed 2", "at most one fault per
    # wheel"; found by a user walkthrough)
])
def test_simulate_bad_input_is_one_line(args, needle):
    r = _run("simulate", *args)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("torquelab: error:") and needle in lines[0], r.stderr


@pytest.mark.parametrize("args, needle", [
    # (were refused by the scenario, exit 1, as "mu_true must not exceed 2", while --mu 0 was a usage
    # error without the range; found by a user walkthrough)
    (("--mu", "3"), "argument --mu: must lie in (0, 2], got '3'"),
    (("--mu-estimate", "2.5"), "argument --mu-estimate: must lie in (0, 2], got '2.5'"),
    (("--mu", "0"), "argument --mu: must lie in (0, 2], got '0'"),
])
def test_simulate_friction_outside_its_range_is_a_usage_error(args, needle):
    r = _run("simulate", *args, "--json")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == f"torquelab simulate: error: {needle}", r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"ok": False, "status": "usage", "error": needle}


def test_simulate_usage_error_exits_2():
    r = _run("simulate", "--allocator", "magic")
    assert r.returncode == 2


@pytest.mark.parametrize("opt", [("--allocator", "socp"), ("--feedforward-only",), ("--powertrain", "4wim-2ws")])
def test_sliding_mode_options_with_the_driver_are_usage_errors(opt):
    """'--controller driver-2ws --feedforward-only' ran the driver unchanged and labelled it 'FF-only';
    '--allocator socp' was ignored (found by a user walkthrough)."""
    r = _run("simulate", "--controller", "driver-2ws", *opt)
    assert r.returncode == 2 and f"{opt[0]}: the sliding-mode controller's option" in r.stderr, r.stderr


def test_accel_max_g_is_only_for_the_point_mass_profile():
    """'--accel-max-g 0.1' with the constant speed profile ran without a word (it was ignored)."""
    r = _run("simulate", "--accel-max-g", "0.1")
    assert r.returncode == 2 and "--accel-max-g 0.1: the acceleration radius of the point-mass speed profile; " \
        "the constant profile has none" in r.stderr, r.stderr
    from app.cmd_simulate import ACCEL_MAX_G_DEFAULT
    from core.closedloop import ClosedLoopScenario

    assert ACCEL_MAX_G_DEFAULT == ClosedLoopScenario.accel_max_g  # the CLI's default is the scenario's


def test_recording_a_closed_loop_run_that_hit_cones_says_so_in_json(tmp_path):
    """'record --from' of a dlc run with 26 cones hit gave '"ok": true, "status": "simulated"' and no
    word that the run failed; the text line said '✖ failed' (found by a user walkthrough)."""
    run = tmp_path / "cones.npz"
    r = _run("simulate", "--speed-kmh", "60", "--mu", "0.35", "--mu-estimate", "1.0", "--out", str(run))
    assert r.returncode == 1 and run.exists(), r.stderr
    r = _run("record", "--from", str(run), "-o", str(tmp_path / "cones.rrd"), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["outcome"] == "failed" and doc["status"] == "simulated"


def test_a_double_lane_change_with_cones_hit_is_not_called_completed():
    """'dlc 60 km/h mu 0.35 (est. 1) ...: completed in 8.40 s' and '"outcome": "completed"' beside
    '"ok": false' and 26 cones hit; the study table's word for it is 'cones_hit' (found by a user
    walkthrough)."""
    args = ("simulate", "--speed-kmh", "60", "--mu", "0.35", "--mu-estimate", "1.0")
    r = _run(*args)
    assert r.returncode == 1
    first = r.stdout.splitlines()[0]
    assert re.search(r": cones_hit at t = 8\.40 s \(simulated in", first), first
    r = _run(*args, "--json")
    assert r.returncode == 1
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert not doc["ok"] and doc["outcome"] == "cones_hit" and doc["cone_hits"] > 0
    assert "cones hit" in doc["message"] and not doc["message"].startswith("completed"), doc["message"]


def test_a_run_that_left_the_road_is_not_given_a_manoeuvre_time():
    """'l90 80 km/h mu 1 qp12 zero-slip: left_road in 5.96 s' read as a time for the corner (found by a
    user walkthrough)."""
    r = _run("simulate", "--track", "l90")
    assert r.returncode == 1
    first = r.stdout.splitlines()[0]
    assert re.search(r": left_road at t = \d+\.\d\d s \(simulated in", first), first
    r = _run("simulate", "--speed-kmh", "60")
    assert re.search(r": completed in 8\.40 s \(simulated in", r.stdout.splitlines()[0]), r.stdout


def test_a_derated_fault_with_friction_limits_is_a_usage_error():
    """As docs/cli.md says of bad faults: exit 2 (found by a user walkthrough)."""
    r = _run("simulate", "--limits", "friction", "--fault", "rr:derated:0.3@1")
    assert r.returncode == 2 and "--fault rr:derated:0.3@1: a derating scales the motor limits" in r.stderr, r.stderr


def test_two_faults_on_one_wheel_are_a_usage_error():
    """A bad --fault, exit 2 as `solve --fault rl:derated:0 --fault rl:derated:0.5` gives; simulate
    exited 1 ('"status": "error"') for the same mistake (found by a user walkthrough)."""
    r = _run("simulate", "--fault", "rl:lost@1", "--fault", "rl:derated:0.5@2", "--json")
    assert r.returncode == 2, r.stderr
    assert "--fault: at most one fault per wheel: rl has 2 (rl:lost@1, rl:derated:0.5@2)" in r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "usage"
