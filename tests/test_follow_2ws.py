"""Driving a 4WIM+2WS minimum-time run with the rear steers at zero (issue 16 item 1).

Physics checked against physics: the closed loop that follows a ``4wim-2ws`` run commands a rear
steer of exactly 0 at every step; the rear lateral force the allocator assumes is the tyre
model's (core.tyre.forces) at the slip the inversion commands and the slip angle the plant
realises at that instant, within a stated tolerance; the 2WS side-slip reference keeps the rear
slip angle at F^2 times the optimum's; a ``4wim-4ws`` choice keeps four free steers; a powertrain
the allocators cannot drive is a one-line error. The hairpin and Norisring laps at F = 0.9 with
QP(12) (the issue's 12 % test) are in tests/test_follow.py, now driven with the rear steer at zero.
"""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from core import tyre
from core.closedloop import ClosedLoopError, ClosedLoopScenario, follow_scenario, simulate
from core.control.follow import FollowError, build_reference, load_run, scenario_defaults
from core.params import load_vehicle
from core.track import load_track

HAIRPIN = "hairpin-optimal"
REAR_FY_MEDIAN = 0.005
"""Stated tolerance: median over the run of |F_y assumed - F_C(tyre model at the realised alpha)| /
(mu F_z) on the rear wheels (measured 1.5e-4 on the bundled hairpin run at F = 0.9)."""
REAR_FY_MAX = 0.08
"""... and its maximum (measured 0.059, 99th percentile 0.028: the linearisation error within the
trust region when the rear slip moves fast, e.g. at the onset of braking)."""


@pytest.fixture(scope="module")
def run():
    return load_run(HAIRPIN)


@pytest.fixture(scope="module")
def follow_2ws(run):
    return simulate(follow_scenario(HAIRPIN, 0.9, allocator="qp12"), run=run)


def test_a_2ws_run_is_driven_as_2ws(run, follow_2ws):
    assert run.scenario["powertrain"] == "4wim-2ws"
    assert scenario_defaults(run)["powertrain"] == "4wim-2ws"
    assert follow_2ws.scenario["powertrain"] == "4wim-2ws"
    assert follow_2ws.stats.extra["outcome"] == "completed", follow_2ws.stats.message


def test_every_rear_steer_command_is_exactly_zero(follow_2ws):
    assert np.all(follow_2ws["steer_cmd_rad"][:, 2:] == 0.0)
    assert np.all(follow_2ws["steer_rad"][:, 2:] == 0.0)            # and the plant's rear wheels never steer
    assert np.max(np.abs(follow_2ws["steer_cmd_rad"][:, :2])) > 0.05  # the front does


def test_assumed_rear_lateral_force_is_the_tyre_models_at_the_realised_slip_angle(follow_2ws):
    tr = follow_2ws
    sc = ClosedLoopScenario(**{k: v for k, v in tr.scenario.items() if k in ClosedLoopScenario.__dataclass_fields__
                               and k != "reference"})
    p = load_vehicle(sc.vehicle)
    fz = tr["fz_alloc_n"][:, 2:]
    _, fc = tyre.forces(tr["kappa_cmd"][:, 2:], tr["slip_angle_rad"][:, 2:], fz, sc.mu_estimate, p.tyre_b, p.tyre_c)
    rel = np.abs(np.asarray(fc) - tr["fy_alloc_n"][:, 2:]) / (sc.mu_estimate * fz)
    assert np.median(rel) < REAR_FY_MEDIAN
    assert np.max(rel) < REAR_FY_MAX
    assert np.max(np.abs(tr["fy_alloc_n"][:, 2:])) > 0.3 * np.max(fz)  # the rear carries real lateral force


def test_a_4ws_choice_keeps_four_free_steers(run):
    tr = simulate(follow_scenario(HAIRPIN, 0.9, allocator="qp12", powertrain="4wim-4ws", duration_s=3.0), run=run)
    assert np.max(np.abs(tr["steer_cmd_rad"][:, 2:])) > 1e-3
    four = dataclasses.replace(run, scenario={**run.scenario, "powertrain": "4wim-4ws"})
    assert scenario_defaults(four)["powertrain"] == "4wim-4ws"


def test_2ws_side_slip_reference_keeps_the_rear_slip_angle_at_f_squared(run):
    road = load_track("hairpin")
    F = 0.8
    free = build_reference(run, road, F)
    zero = build_reference(run, road, F, rear_steer_zero=True)
    S = run.samples
    alpha_r = np.mean(S["slip_angle_rad"][:, 2:4], axis=1)[: zero.beta_rad.size]
    assert np.allclose(free.beta_rad, np.arctan2(S["vy_mps"], S["vx_mps"])[: free.beta_rad.size])
    # beta_r = beta* + (1 - F^2) alpha_r*: the rear slip angle l_r r / v - beta_r becomes F^2 alpha_r*
    assert np.allclose(zero.beta_rad - free.beta_rad, (1 - F * F) * alpha_r)
    assert np.max(np.abs(alpha_r)) > np.radians(2)
    assert zero.initial_state["vy"] == pytest.approx(zero.initial_state["vx"] * np.tan(zero.beta_rad[0]))
    one = build_reference(run, road, 1.0, rear_steer_zero=True)
    assert np.array_equal(one.beta_rad, build_reference(run, road, 1.0).beta_rad)


def test_a_powertrain_the_allocators_cannot_drive_is_refused(run):
    diff = dataclasses.replace(run, scenario={**run.scenario, "powertrain": "axle-diff"})
    with pytest.raises(FollowError, match="axle-diff run cannot be driven") as exc:
        scenario_defaults(diff, "diff.npz")
    assert "\n" not in str(exc.value)
    with pytest.raises(ClosedLoopError, match="cannot be driven in closed loop"):
        ClosedLoopScenario(track="l90", powertrain="axle-diff")


def test_open_manoeuvres_keep_four_free_steers_unless_2ws():
    base = dict(track="l90", speed_profile="point-mass", speed_kmh=60.0, duration_s=1.5)
    four = simulate(ClosedLoopScenario(**base))
    assert four.scenario["powertrain"] == "4wim-4ws"
    two = simulate(ClosedLoopScenario(**base, powertrain="4wim-2ws"))
    assert np.all(two["steer_cmd_rad"][:, 2:] == 0.0)
    assert "2WS" in two.label and "2WS" not in four.label


def test_cli_follow_uses_the_runs_powertrain():
    def cli(*args):
        r = subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--follow", HAIRPIN, "--speed-scale", "0.9",
                            "--json", *args], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    assert cli()["powertrain"] == "4wim-2ws"
    assert cli("--powertrain", "4wim-4ws")["powertrain"] == "4wim-4ws"
