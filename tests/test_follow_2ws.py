"""Driving a 4WIM+2WS minimum-time run with the rear steers at zero (issue 16 item 1).

Physics checked against physics: the closed loop that follows a ``4wim-2ws`` run commands a rear
steer of exactly 0 at every step; the rear lateral force the allocator assumes is the tyre
model's (core.tyre.forces) at the slip the inversion commands and the slip angle the plant
realises at that instant, within a stated tolerance; the 2WS side-slip reference puts each rear
tyre where it gives F^2 times the optimum's force (F^2 times its slip angle in the linear range, on the
rising branch of the curve past the peak); a ``4wim-4ws`` choice keeps four free steers; a powertrain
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
from core.control.follow import FollowError, build_reference, load_run, rear_slip_angle_at_scale, scenario_defaults
from core.params import load_vehicle
from core.track import load_track

HAIRPIN = "hairpin-optimal"
REAR_FY_MEDIAN = 0.005
"""Stated tolerance: median over the run of |F_y assumed - F_C(tyre model at the realised alpha)| /
(mu F_z) on the rear wheels (measured 1.9e-5 on the bundled hairpin run at F = 0.9)."""
REAR_FY_MAX = 0.08
"""... and its maximum (measured 0.030, 99th percentile 0.005: the linearisation error within the
trust region when the rear slip moves fast; 0.23 with the tyre-curve side-slip reference before the
reach stopped short of the peaks and the trust region ran along the tangent and adapted, 0.059 with
the former reference)."""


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


def _force(kappa, alpha, p):
    """|F| / (mu F_z) and the force's direction of the controller's tyre at (kappa, alpha)."""
    fl, fc = tyre.forces(kappa, alpha, 1.0, 1.0, p.tyre_b, p.tyre_c)
    fl, fc = np.asarray(fl, float).ravel(), np.asarray(fc, float).ravel()
    return np.hypot(fl, fc), np.arctan2(fc, fl)


@pytest.mark.parametrize("F", [0.5, 0.8, 0.9, 0.98, 1.1])
def test_rear_slip_angle_at_scale_gives_f_squared_times_the_force(F):
    """At the returned slip angle (and the slip ratio along the same theoretical slip direction) the
    tyre model gives F^2 times the force, in the same direction, on the rising branch of its curve
    (a force above the peak: the peak)."""
    p = load_vehicle("mintime2014")
    kappa = np.array([0.0, 0.0, 0.0, -0.17, 0.12, 0.005, 0.0])
    alpha = np.radians([0.5, -4.0, 9.0, 8.0, 11.0, 14.7, 25.0])   # linear range .. past the peak (12.2 deg)
    a_new = rear_slip_angle_at_scale(kappa, alpha, F, p.tyre_b, p.tyre_c)
    assert np.all(np.sign(a_new) == np.sign(alpha))
    # the theoretical slip vector sigma = (kappa, tan alpha) / (1 + kappa) (eq 7) scaled by r: sigma_L' = r sigma_L,
    # tan(alpha') = r sigma_C / (1 - r sigma_L), so r = tan(alpha') / (sigma_C + sigma_L tan(alpha')), kappa' from sigma_L'
    s_l, s_c = kappa / (1 + kappa), np.tan(alpha) / (1 + kappa)
    r = np.tan(a_new) / (s_c + s_l * np.tan(a_new))
    k_new = r * s_l / (1 - r * s_l)
    f0, d0 = _force(kappa, alpha, p)
    f1, d1 = _force(k_new, a_new, p)
    peak_sigma = np.tan(np.pi / (2 * p.tyre_c)) / p.tyre_b
    assert np.allclose(f1, np.minimum(F * F * f0, 1.0), rtol=1e-6, atol=1e-9)
    assert np.allclose(d1, d0, atol=1e-6)
    assert np.all(r * np.hypot(s_l, s_c) <= peak_sigma * (1 + 1e-9))  # the rising branch
    lin = np.abs(alpha) < np.radians(1)                               # linear range: F^2 alpha
    assert np.allclose(a_new[lin], F * F * alpha[lin], rtol=0.02)


def test_2ws_side_slip_reference_gives_the_rear_f_squared_times_the_force(run):
    road = load_track("hairpin")
    F = 0.8
    free = build_reference(run, road, F)
    zero = build_reference(run, road, F, rear_steer_zero=True)
    S = run.samples
    p = load_vehicle(run.scenario["vehicle"])
    alpha = S["slip_angle_rad"][:, 2:4]
    alpha_f = rear_slip_angle_at_scale(S["slip"][:, 2:4], alpha, F, p.tyre_b, p.tyre_c)
    n = zero.beta_rad.size
    assert np.allclose(free.beta_rad, np.arctan2(S["vy_mps"], S["vx_mps"])[: free.beta_rad.size])
    # beta_r = beta* + alpha_r* - alpha_r(F): the rear slip angle l_r r / v - beta_r becomes alpha_r(F)
    assert np.allclose(zero.beta_rad - free.beta_rad, (np.mean(alpha, axis=1) - np.mean(alpha_f, axis=1))[:n])
    assert np.max(np.abs(alpha)) > np.radians(2)
    # near the limit (the hairpin run is there almost everywhere) less than a linear tyre's F^2 alpha_r*
    # (the linear range: test_rear_slip_angle_at_scale_gives_f_squared_times_the_force)
    big = np.max(np.abs(alpha), axis=1) > np.radians(6)
    assert big.any() and np.all(np.abs(alpha_f[big]) < F * F * np.abs(alpha[big]))
    assert zero.initial_state["vy"] == pytest.approx(zero.initial_state["vx"] * np.tan(zero.beta_rad[0]))
    one = build_reference(run, road, 1.0, rear_steer_zero=True)
    assert np.array_equal(one.beta_rad, build_reference(run, road, 1.0).beta_rad)
    # the controller's tyre is the one passed (the run's vehicle's by default)
    soft = build_reference(run, road, F, rear_steer_zero=True, tyre_bc=(p.tyre_b * 0.7, p.tyre_c))
    assert not np.allclose(soft.beta_rad, zero.beta_rad)
    # the former rule, a linear tyre's: the rear slip angle F^2 alpha_r*
    lin = build_reference(run, road, F, rear_steer_zero=True, rear_slip_rule="linear")
    assert np.allclose(lin.beta_rad - free.beta_rad, ((1 - F * F) * np.mean(alpha, axis=1))[:n])
    with pytest.raises(FollowError, match="unknown rear slip rule 'quadratic'"):
        build_reference(run, road, F, rear_steer_zero=True, rear_slip_rule="quadratic")


def test_the_rear_slip_rule_is_a_reference_option_and_a_cli_flag(run):
    from core.control import ControlError, ReferenceOptions

    with pytest.raises(ControlError, match="unknown rear slip rule 'quadratic'; choose one of: tyre, linear"):
        ReferenceOptions(rear_slip_rule="quadratic")
    sc = follow_scenario(HAIRPIN, 0.8, allocator="qp12", duration_s=1.0,
                         reference=ReferenceOptions(policy="follow-beta", rear_slip_rule="linear"))
    assert sc.to_dict()["reference"]["rear_slip_rule"] == "linear"     # part of the scenario (and its cache key)
    runs = {rule: simulate(dataclasses.replace(sc, reference=ReferenceOptions(policy="follow-beta", rear_slip_rule=rule)),
                           run=run) for rule in ("tyre", "linear")}
    assert not np.allclose(runs["tyre"]["vy_ref_mps"], runs["linear"]["vy_ref_mps"])   # the side-slip references differ
    out = subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--follow", HAIRPIN, "--speed-scale", "0.8",
                          "--rear-slip-rule", "linear", "--json"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["ok"] is True
    import argparse

    from app.cli import build_parser

    sub = next(a for a in build_parser()[0]._actions if isinstance(a, argparse._SubParsersAction))
    sim = next(a for a in sub.choices["simulate"]._actions if "--rear-slip-rule" in a.option_strings)
    from core.control.reference import REAR_SLIP_RULES

    assert tuple(sim.choices) == REAR_SLIP_RULES and sim.default == "tyre"   # the CLI's choices are core's
    bad = subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--follow", HAIRPIN, "--rear-slip-rule", "cubic"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--rear-slip-rule" in bad.stderr.strip().splitlines()[-1]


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
