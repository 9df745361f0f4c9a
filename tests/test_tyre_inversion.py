"""Tyre force inversion (safety paper section 5.7): per-wheel F_xy + vehicle state -> torque, steer, slip.

Round trips through the forward model of core.vehicle (steady-state wheel, T = r F_L), agreement
with core.tyre.invert, the kinematic consistency alpha_i = delta_i - beta_i, limiting cases
(zero force, saturated force, steering limit) and the full chain allocator -> inversion -> plant.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core import tyre
from core.allocation import TyreInverter, VehicleState, make_allocator
from core.params import load_vehicle
from core.vehicle import VehicleModel

P = load_vehicle("safety2014")
VM = VehicleModel(P)
INV = TyreInverter(P)
MG = P.mass_kg * P.gravity_mps2


def _col(v):
    return np.asarray(v, dtype=float).reshape(-1)


def _forward(vx, vy, r, delta, kappa, ax, ay, mu):
    out = VM.steady_forces(vx, vy, r, delta, kappa, ax, ay, mu)
    names = VM.steady_forces.name_out()
    return {k: _col(v) for k, v in zip(names, out)}


def _random_state(rng):
    vx = rng.uniform(3.0, 60.0)
    return vx, rng.uniform(-0.1, 0.1) * vx, rng.uniform(-0.6, 0.6)


def test_round_trip_through_the_forward_model():
    """Random forces inside the circles and random states: invert, then the plant's steady-state
    forces at the returned (delta, kappa) reproduce F_xy to 1e-6 N, and T = r F_L."""
    rng = np.random.default_rng(0)
    worst = 0.0
    n_checked = 0
    for _ in range(300):
        vx, vy, r = _random_state(rng)
        ax, ay = rng.uniform(-8, 8), rng.uniform(-8, 8)
        mu = rng.uniform(0.3, 1.2)
        fz = _col(VM.loads(ax, ay))
        if np.any(fz <= 100):
            continue
        use = rng.uniform(0.0, 0.999, 4)
        ang = rng.uniform(-math.pi, math.pi, 4)
        fx, fy = use * mu * fz * np.cos(ang), use * mu * fz * np.sin(ang)
        cmd = INV.invert(fx, fy, fz, mu, vx, vy, r)
        if np.any(cmd.steer_limited):
            continue
        n_checked += 1
        assert not np.any(cmd.saturated)
        f = _forward(vx, vy, r, cmd.steer_rad, cmd.kappa, ax, ay, mu)
        worst = max(worst, np.abs(f["fx"] - fx).max(), np.abs(f["fy"] - fy).max())
        np.testing.assert_allclose(f["torque"], cmd.torque_nm, atol=1e-6)
        np.testing.assert_allclose(cmd.torque_nm, P.wheel_radius_m * cmd.f_l_n, atol=1e-9)
        np.testing.assert_allclose(f["omega"], cmd.omega_radps, rtol=1e-12, atol=1e-9)
        assert cmd.consistency_rad < 1e-12
    assert n_checked > 150
    assert worst < 1e-6, worst


def test_agrees_with_core_tyre_invert():
    """The compiled inversion's slips equal core.tyre.invert's for the wheel-frame forces it chose."""
    rng = np.random.default_rng(1)
    for _ in range(100):
        vx, vy, r = _random_state(rng)
        fz = rng.uniform(800, 6000, 4)
        mu = rng.uniform(0.3, 1.2)
        use = rng.uniform(0.0, 1.3, 4)           # some beyond the circle
        ang = rng.uniform(-math.pi, math.pi, 4)
        fx, fy = use * mu * fz * np.cos(ang), use * mu * fz * np.sin(ang)
        cmd = INV.invert(fx, fy, fz, mu, vx, vy, r)
        ref = tyre.invert(cmd.f_l_n, cmd.f_c_n, fz, mu, P.tyre_b, P.tyre_c)
        np.testing.assert_allclose(cmd.kappa, ref.kappa, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cmd.alpha_rad, ref.alpha_rad, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(cmd.saturated, ref.saturated)


def test_slip_angle_matches_the_wheel_velocity():
    """alpha_i = delta_i - atan2(v_C, v_L) at delta = 0 (eqs 5-6), evaluated with core.vehicle."""
    vx, vy, r = 25.0, 1.2, 0.4
    fz = _col(VM.loads(0.0, 5.0))
    fx, fy = np.array([-300.0, 500.0, -100.0, 800.0]), np.array([900.0, 2500.0, 700.0, 2200.0])
    cmd = INV.invert(fx, fy, fz, 1.0, vx, vy, r)
    ux, uy = (_col(v) for v in VM.wheel_velocities(vx, vy, r, np.zeros(4)))
    np.testing.assert_allclose(cmd.alpha_rad, cmd.steer_rad - np.arctan2(uy, ux), atol=1e-12)
    vl, vc = (_col(v) for v in VM.wheel_velocities(vx, vy, r, cmd.steer_rad))
    np.testing.assert_allclose(np.tan(cmd.alpha_rad), -vc / vl, rtol=1e-9)


def test_zero_force_aligns_the_wheel_with_its_velocity():
    vx, vy, r = 20.0, -0.5, 0.3
    cmd = INV.invert(np.zeros(4), np.zeros(4), np.full(4, 2500.0), 1.0, vx, vy, r)
    ux, uy = (_col(v) for v in VM.wheel_velocities(vx, vy, r, np.zeros(4)))
    np.testing.assert_allclose(cmd.steer_rad, np.arctan2(uy, ux), atol=1e-12)
    np.testing.assert_allclose(cmd.kappa, 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd.torque_nm, 0.0, atol=1e-12)


def test_saturation_and_steer_limit_are_flagged():
    fz = np.full(4, 2500.0)
    cmd = INV.invert(np.array([0.0, 0.0, 3000.0, 0.0]), np.array([2600.0, 100.0, 0.0, 0.0]), fz, 1.0, 20.0, 0.0, 0.0)
    np.testing.assert_array_equal(cmd.saturated, [True, False, True, False])
    sp = tyre.peak_slip(P.tyre_b, P.tyre_c)
    assert cmd.kappa[2] == pytest.approx(sp / (1 - sp), rel=1e-12)      # pure traction at the peak slip
    # a large sideways force at low speed from a yaw rate that points the wheel velocity far off
    cmd = INV.invert(np.zeros(4), np.array([2000.0, 0.0, 0.0, 0.0]), fz, 1.0, 1.0, 0.0, 2.0)
    assert cmd.steer_limited[0] and abs(cmd.steer_rad[0]) == pytest.approx(P.max_steer_rad)
    assert cmd.consistency_rad > 1e-3


def test_mirror_symmetry_of_the_inversion():
    fz = np.array([2000.0, 3500.0, 1800.0, 3200.0])
    fx, fy = np.array([-200.0, 400.0, 100.0, 600.0]), np.array([1200.0, 2400.0, 900.0, 2000.0])
    a = INV.invert(fx, fy, fz, 1.0, 22.0, 0.4, 0.3)
    m = [1, 0, 3, 2]
    b = INV.invert(fx[m], -fy[m], fz[m], 1.0, 22.0, -0.4, -0.3)
    np.testing.assert_allclose(b.steer_rad, -a.steer_rad[m], atol=1e-12)
    np.testing.assert_allclose(b.torque_nm, a.torque_nm[m], atol=1e-9)
    np.testing.assert_allclose(b.kappa, a.kappa[m], atol=1e-12)


@pytest.mark.parametrize("name", ["pinv-qp", "qp12", "socp", "causal"])
def test_allocation_to_plant_round_trip(name):
    """Allocate, invert, then drive the plant's steady-state tyre model with the commands at the
    allocation's own accelerations: the plant produces the allocated forces, so B F_xy = F* holds
    at the plant for a feasible demand. The allocator uses the plant's loads (eq 12e, the
    ``include_resistance`` variant; its default is the paper's eq 40d without R(v))."""
    alloc = make_allocator(name, P, include_resistance=True)
    st = VehicleState(28.0, 0.6, 0.35, 1.0)
    demand = np.array([-3000.0, 7000.0, 400.0])
    a = alloc.allocate(demand, st, invert=True)
    assert a.status == "exact"
    res = _col(VM.resistance(st.vx_mps, st.vy_mps))
    ax, ay = (a.achieved[0] - res[0]) / P.mass_kg, (a.achieved[1] - res[1]) / P.mass_kg
    f = _forward(st.vx_mps, st.vy_mps, st.yaw_rate_radps, a.steer_rad, a.commands.kappa, ax, ay, st.mu)
    np.testing.assert_allclose(f["fz"], a.fz_n, atol=1e-6)
    np.testing.assert_allclose(f["fx"], a.fx_n, atol=1e-5)
    np.testing.assert_allclose(f["fy"], a.fy_n, atol=1e-5)
    np.testing.assert_allclose(f["gen"], demand, atol=1e-3)
    np.testing.assert_allclose(f["torque"], a.torque_nm, atol=1e-6)
