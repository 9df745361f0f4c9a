"""Two-track model (mintime eqs 1-13 and Appendix 2; safety eqs 1-12 and Appendix 1).

Physics against physics: load transfer sums and moment balances, the paper's printed B matrix,
rigid-body kinematics, mirror symmetry, the coast-down, wheel dynamics, and steady cornering
against the linear bicycle model.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from core import tyre, vehicle
from core.params import load_vehicle
from core.vehicle import VehicleModel

MT = load_vehicle("mintime2014")
SF = load_vehicle("safety2014")
# A vehicle with an uneven roll split that keeps the balance (l2 k_f + l1 k_r)/(l1 + l2) = 1.
SF_SPLIT = SF.replace(name="split", roll_split_front=1.2, roll_split_rear=(2.5 - 1.3 * 1.2) / 1.2)
PRESETS = [MT, SF, SF_SPLIT]
IDS = ["mintime2014", "safety2014", "safety-split"]
MIRROR = [1, 0, 3, 2]  # wheel index under a left/right mirror: 1l <-> 1r, 2l <-> 2r


@pytest.fixture(scope="module", params=PRESETS, ids=IDS)
def vm(request):
    return VehicleModel(request.param)


@pytest.fixture(scope="module")
def vm_mt():
    return VehicleModel(MT)


def _a(x):
    return np.asarray(x, dtype=float)


def _positions(p):
    """Wheel contact points (x forward, y left) in the body frame, order (1l, 1r, 2l, 2r)."""
    a, b, c2 = p.cog_to_front_m, p.cog_to_rear_m, p.track_width_m / 2
    return np.array([a, a, -b, -b]), np.array([c2, -c2, c2, -c2])


def _random_states(rng, n, p, *, slip=0.3, steer=0.5):
    vx = rng.uniform(3.0, 50.0, n)
    x = np.vstack([
        vx,
        rng.uniform(-3.0, 3.0, n),
        rng.uniform(-1.0, 1.0, n),
        vx / p.wheel_radius_m * (1 + rng.uniform(-slip, slip, (4, n))),
    ])
    u = np.vstack([rng.uniform(-800, 800, (4, n)), rng.uniform(-steer, steer, (4, n))])
    return x, u


# --------------------------------------------------------------------------------------------
# Vertical loads (mintime eq 4, safety eq 9)
# --------------------------------------------------------------------------------------------
def test_loads_sum_to_weight_and_balance_moments(vm):
    """Sum F_z = m g; pitch and roll moments of the loads balance the inertial m h a (eq 4 / 9)."""
    p = vm.params
    n = 10_000
    rng = np.random.default_rng(10)
    ax, ay = rng.uniform(-15, 15, n), rng.uniform(-15, 15, n)
    fz = _a(vm.loads.map(n)(ax.reshape(1, -1), ay.reshape(1, -1)))  # 4 x n
    mg = p.mass_kg * p.gravity_mps2
    np.testing.assert_allclose(fz.sum(axis=0), mg, rtol=1e-12)
    xs, ys = _positions(p)
    mh = p.mass_kg * p.cog_height_m
    # Moments about the CoG of the contact forces: sum x_i F_zi = -m h a_x, sum y_i F_zi = -m h a_y.
    np.testing.assert_allclose(xs @ fz, -mh * ax, atol=1e-9 * mg)
    np.testing.assert_allclose(ys @ fz, -mh * ay, atol=1e-9 * mg)


def test_loads_hand_computed_mintime(vm_mt):
    """Mintime Table A1: m = 1100, g = 9.81, a = 1.2, b = 1.3, h = 0.54, c = 1.6; a_x = -5, a_y = 3."""
    # F_z^0 = m g / (2 (a + b)) [b b a a]: 10791 / 5 = 2158.2 -> front 2158.2 * 1.3 = 2805.66, rear 2158.2 * 1.2 = 2589.84
    # A_x = m h / (2 (a + b)) [-1 -1 1 1] = 594 / 5 = 118.8 per m/s^2; times a_x = -5: front +594, rear -594
    # A_y = m h / (c (a + b)) [-b b -a a] = 594 / 4 = 148.5: front 148.5 * 1.3 = 193.05, rear 148.5 * 1.2 = 178.2
    #       times a_y = 3: front -/+579.15, rear -/+534.6
    expected = [
        2805.66 + 594.0 - 579.15,  # 1l = 2820.51
        2805.66 + 594.0 + 579.15,  # 1r = 3978.81
        2589.84 - 594.0 - 534.6,   # 2l = 1461.24
        2589.84 - 594.0 + 534.6,   # 2r = 2530.44
    ]
    np.testing.assert_allclose(_a(vm_mt.loads(-5.0, 3.0)).ravel(), expected, rtol=1e-12)
    np.testing.assert_allclose(_a(vm_mt.loads(0.0, 0.0)).ravel(), MT.static_loads_n, rtol=1e-12)


def test_loads_hand_computed_roll_split():
    """Safety Table A1 with k_f = 1.2, k_r = 0.94 / 1.2: front transfer 1100 * 0.37 * 1.3 * 1.2 / (1.5 * 2.5)."""
    vm = VehicleModel(SF_SPLIT)
    fz0 = _a(vm.loads(0.0, 0.0)).ravel()
    dfz = _a(vm.loads(0.0, 1.0)).ravel() - fz0
    front = 1100 * 0.37 * 1.3 * 1.2 / (1.5 * 2.5)  # 169.312 N per m/s^2
    rear = 1100 * 0.37 * 1.2 * (0.94 / 1.2) / (1.5 * 2.5)  # = 1100 * 0.37 * 0.94 / 3.75 = 102.0213 N per m/s^2
    assert front == pytest.approx(169.312) and rear == pytest.approx(102.02133, rel=1e-6)
    np.testing.assert_allclose(dfz, [-front, front, -rear, rear], rtol=1e-12)
    # The front axle takes the larger share of the lateral transfer, the total is unchanged.
    k1 = VehicleModel(SF)
    dfz1 = _a(k1.loads(0.0, 1.0)).ravel() - _a(k1.loads(0.0, 0.0)).ravel()
    assert dfz[1] > dfz1[1] and dfz[3] < dfz1[3]
    assert dfz[1] + dfz[3] == pytest.approx(dfz1[1] + dfz1[3], rel=1e-12)


def test_load_transfer_signs(vm):
    p = vm.params
    fz0 = _a(vm.loads(0.0, 0.0)).ravel()
    left_turn = _a(vm.loads(0.0, 4.0)).ravel()  # a_y > 0: y points left, the car turns left
    assert left_turn[1] > fz0[1] > left_turn[0]  # right wheels loaded, front axle
    assert left_turn[3] > fz0[3] > left_turn[2]  # rear axle
    braking = _a(vm.loads(-6.0, 0.0)).ravel()
    assert np.all(braking[:2] > fz0[:2]) and np.all(braking[2:] < fz0[2:])
    accel = _a(vm.loads(3.0, 0.0)).ravel()
    assert np.all(accel[:2] < fz0[:2]) and np.all(accel[2:] > fz0[2:])
    # Static split follows the CoG position: front share b / (a + b).
    assert fz0[:2].sum() / fz0.sum() == pytest.approx(p.cog_to_rear_m / p.wheelbase_m)


# --------------------------------------------------------------------------------------------
# Geometry (mintime eqs 3, 5; safety eqs 2, 3, 6)
# --------------------------------------------------------------------------------------------
def test_b_matrix_against_paper():
    """Mintime eq (5) as printed, with a = 1.2, b = 1.3, c/2 = 0.8."""
    printed = np.array([
        [1, 0, 1, 0, 1, 0, 1, 0],
        [0, 1, 0, 1, 0, 1, 0, 1],
        [-0.8, 1.2, 0.8, 1.2, -0.8, -1.3, 0.8, -1.3],
    ])
    np.testing.assert_array_equal(vehicle.b_matrix(MT), printed)
    np.testing.assert_array_equal(VehicleModel(MT).b_matrix, printed)


def test_b_matrix_is_rigid_body_moment(vm):
    """Row 3 of B is the moment x_i F_y - y_i F_x of a force at each contact point."""
    xs, ys = _positions(vm.params)
    b = vm.b_matrix
    np.testing.assert_allclose(b[2, 0::2], -ys)
    np.testing.assert_allclose(b[2, 1::2], xs)


def test_generalised_forces_equal_b_fxy(vm):
    rng = np.random.default_rng(11)
    n = 1000
    fx, fy = rng.normal(0, 2000, (4, n)), rng.normal(0, 2000, (4, n))
    gen = _a(vm.generalised.map(n)(fx, fy))
    fxy = np.empty((8, n))
    fxy[0::2], fxy[1::2] = fx, fy
    np.testing.assert_allclose(gen, vm.b_matrix @ fxy, rtol=1e-12, atol=1e-9)


def test_wheel_velocities_pure_yaw(vm):
    """v_x = v_y = 0, yaw rate r: each contact point moves with r x p_i = (-r y_i, r x_i)."""
    p = vm.params
    xs, ys = _positions(p)
    yaw = 0.7
    vl, vc = (_a(v).ravel() for v in vm.wheel_velocities(0.0, 0.0, yaw, np.zeros(4)))
    np.testing.assert_allclose(vl, -yaw * ys, atol=1e-15)
    np.testing.assert_allclose(vc, yaw * xs, atol=1e-15)
    # Mintime: v_L = [-0.56 0.56 -0.56 0.56] (0.7 * 0.8), v_C = [0.84 0.84 -0.91 -0.91] (0.7 * 1.2, 0.7 * 1.3).
    if p is MT:
        np.testing.assert_allclose(vl, [-0.56, 0.56, -0.56, 0.56], atol=1e-15)
        np.testing.assert_allclose(vc, [0.84, 0.84, -0.91, -0.91], atol=1e-15)
    # Steering rotates the wheel frame, not the velocity: |v| = r |p_i| and v . p_i = 0.
    delta = np.array([0.3, -0.2, 0.1, -0.4])
    vl2, vc2 = (_a(v).ravel() for v in vm.wheel_velocities(0.0, 0.0, yaw, delta))
    np.testing.assert_allclose(np.hypot(vl2, vc2), yaw * np.hypot(xs, ys), rtol=1e-12)
    vx_b = np.cos(delta) * vl2 - np.sin(delta) * vc2  # back to the body frame with W(delta)
    vy_b = np.sin(delta) * vl2 + np.cos(delta) * vc2
    np.testing.assert_allclose(vx_b * xs + vy_b * ys, 0.0, atol=1e-12)


def test_wheel_velocities_translation(vm):
    """Pure v_x: v_L = v cos(delta), v_C = -v sin(delta) (the wheel sees the road at angle -delta)."""
    delta = np.array([0.3, -0.2, 0.1, -0.4])
    vl, vc = (_a(v).ravel() for v in vm.wheel_velocities(20.0, 0.0, 0.0, delta))
    np.testing.assert_allclose(vl, 20 * np.cos(delta), rtol=1e-14)
    np.testing.assert_allclose(vc, -20 * np.sin(delta), rtol=1e-14)
    vl, vc = (_a(v).ravel() for v in vm.wheel_velocities(0.0, 5.0, 0.0, delta))
    np.testing.assert_allclose(vl, 5 * np.sin(delta), rtol=1e-14)
    np.testing.assert_allclose(vc, 5 * np.cos(delta), rtol=1e-14)


def test_rotations_inverse_and_norm():
    rng = np.random.default_rng(12)
    n = 1000
    fl, fc, d = rng.normal(0, 3000, n), rng.normal(0, 3000, n), rng.uniform(-np.pi, np.pi, n)
    fx, fy = (_a(v) for v in vehicle.rotate_to_body(ca.DM(fl), ca.DM(fc), ca.DM(d)))
    fl2, fc2 = (_a(v) for v in vehicle.rotate_to_wheel(ca.DM(fx), ca.DM(fy), ca.DM(d)))
    np.testing.assert_allclose(fl2.ravel(), fl, atol=1e-9)
    np.testing.assert_allclose(fc2.ravel(), fc, atol=1e-9)
    # Safety Remark 2: W(delta) keeps the friction circle.
    np.testing.assert_allclose(np.hypot(fx, fy).ravel(), np.hypot(fl, fc), rtol=1e-12)
    # W(delta) as printed in safety eq (3): [[cos, -sin], [sin, cos]].
    fx1, fy1 = vehicle.rotate_to_body(1.0, 0.0, 0.5)
    assert (float(fx1), float(fy1)) == pytest.approx((math.cos(0.5), math.sin(0.5)))


# --------------------------------------------------------------------------------------------
# Resistance (mintime Appendix 2 with the nu reading of docs/pitfalls.md; safety Appendix 1)
# --------------------------------------------------------------------------------------------
def test_resistance_mintime_appendix2():
    vm = VehicleModel(MT)
    # f_r m g = 0.013 * 1100 * 9.81 = 140.283 N; nu_x = 1.206 / 2 * 0.35 * 1.8 = 0.37989 kg/m -> 0.37989 * 20^2 = 151.956 N
    # nu_y = 1.206 / 2 * 3 * 2.7 = 4.8843 kg/m -> nu_y |v_y| v_y at v_y = 2: 19.5372 N
    r = _a(vm.resistance(20.0, 2.0)).ravel()
    assert r[0] == pytest.approx(140.283 + 151.956, rel=1e-8)
    # |v_y| is smoothed as sqrt(v_y^2 + eps^2), eps = 1e-3 m/s: relative effect eps^2 / (2 v_y^2) ~ 1.3e-7.
    assert r[1] == pytest.approx(19.5372, rel=1e-6)
    assert r[2] == 0.0
    r = _a(vm.resistance(20.0, -2.0)).ravel()  # |v_y| v_y keeps the sign of v_y
    assert r[1] == pytest.approx(-19.5372, rel=1e-6)


def test_resistance_safety_appendix1():
    vm = VehicleModel(SF)
    # f_r m g = 0.004 * 1100 * 9.81 = 43.164 N; rho/2 A_x C_x = 0.603 * 1.6 * 0.35 = 0.33768 -> * 30^2 = 303.912 N
    # rho/2 A_y C_y = 0.603 * 1.6 * 0.7 = 0.67536 -> * 1.5 * 1.5 = 1.51956 N
    r = _a(vm.resistance(30.0, 1.5)).ravel()
    assert r[0] == pytest.approx(43.164 + 303.912, rel=1e-8)
    assert r[1] == pytest.approx(1.51956, rel=1e-6)


def test_resistance_opposes_motion(vm):
    v = np.array([-30.0, -5.0, -0.5, 0.5, 5.0, 30.0])
    r = _a(vm.resistance.map(v.size)(v.reshape(1, -1), v.reshape(1, -1)))
    assert np.all(np.sign(r[0]) == np.sign(v)) and np.all(np.sign(r[1]) == np.sign(v))
    # Odd in the velocity (v is symmetric about zero, so reversing the columns flips its sign).
    np.testing.assert_allclose(r, -r[:, ::-1], rtol=1e-12, atol=0)


# --------------------------------------------------------------------------------------------
# Mirror symmetry
# --------------------------------------------------------------------------------------------
def test_mirror_symmetry_steady_forces(vm):
    """Mirroring (v_y, r, delta, a_y -> negatives, l <-> r) mirrors F_y, M_z and swaps the loads."""
    rng = np.random.default_rng(13)
    n = 500
    vx = rng.uniform(5, 50, n)
    vy, r = rng.uniform(-3, 3, n), rng.uniform(-1, 1, n)
    d, k = rng.uniform(-0.5, 0.5, (4, n)), rng.uniform(-0.3, 0.3, (4, n))
    ax, ay = rng.uniform(-8, 8, n), rng.uniform(-8, 8, n)
    mu = rng.uniform(0.2, 1.5, n)
    f = vm.steady_forces.map(n)
    def row(v):
        return v.reshape(1, -1)
    o = [_a(v) for v in f(row(vx), row(vy), row(r), d, k, row(ax), row(ay), row(mu))]
    m = [_a(v) for v in f(row(vx), row(-vy), row(-r), -d[MIRROR], k[MIRROR], row(ax), row(-ay), row(mu))]
    fz, f_l, f_c, fx, fy, torque, omega, power, gen = o
    fz_m, f_l_m, f_c_m, fx_m, fy_m, torque_m, omega_m, power_m, gen_m = m
    tol = dict(rtol=1e-10, atol=1e-7)
    np.testing.assert_allclose(fz_m, fz[MIRROR], **tol)
    np.testing.assert_allclose(f_l_m, f_l[MIRROR], **tol)
    np.testing.assert_allclose(f_c_m, -f_c[MIRROR], **tol)
    np.testing.assert_allclose(fx_m, fx[MIRROR], **tol)
    np.testing.assert_allclose(fy_m, -fy[MIRROR], **tol)
    np.testing.assert_allclose(torque_m, torque[MIRROR], **tol)
    np.testing.assert_allclose(omega_m, omega[MIRROR], **tol)
    np.testing.assert_allclose(power_m, power[MIRROR], **tol)
    np.testing.assert_allclose(gen_m, gen * np.array([[1.0], [-1.0], [-1.0]]), **tol)
    assert np.abs(gen[1]).max() > 1000 and np.abs(gen[2]).max() > 1000  # not a trivially zero case


def test_mirror_symmetry_body_ode(vm):
    p = vm.params
    rng = np.random.default_rng(14)
    n = 500
    x, u = _random_states(rng, n, p)
    xm = np.vstack([x[0], -x[1], -x[2], x[3:7][MIRROR]])
    um = np.vstack([u[0:4][MIRROR], -u[4:8][MIRROR]])
    f = vm.body_ode.map(n)
    xd, fz, f_l, f_c, gen = (_a(v) for v in f(x, u, 1.0))
    xdm, fzm, f_lm, f_cm, genm = (_a(v) for v in f(xm, um, 1.0))
    tol = dict(rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(xdm, np.vstack([xd[0], -xd[1], -xd[2], xd[3:7][MIRROR]]), **tol)
    np.testing.assert_allclose(fzm, fz[MIRROR], **tol)
    np.testing.assert_allclose(f_lm, f_l[MIRROR], **tol)
    np.testing.assert_allclose(f_cm, -f_c[MIRROR], **tol)
    np.testing.assert_allclose(genm, gen * np.array([[1.0], [-1.0], [-1.0]]), **tol)
    # A straight-ahead, symmetric state stays straight.
    xs = np.array([20.0, 0.0, 0.0, *([20.0 / p.wheel_radius_m * 1.02] * 4)])
    us = np.array([100.0] * 4 + [0.0] * 4)
    xd_s = _a(vm.body_ode(xs, us, 1.0)[0]).ravel()
    assert xd_s[1] == pytest.approx(0.0, abs=1e-12) and xd_s[2] == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------------------------
# The plant: coast-down, wheel dynamics, the algebraic load loop
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [5.0, 10.0, 20.0, 40.0])
def test_coast_down(vm, speed):
    """Zero torque, free-rolling wheels (kappa = 0), straight: v_x' = -(f_r m g + nu_x v^2) / m."""
    p = vm.params
    x = np.array([speed, 0.0, 0.0, *([speed / p.wheel_radius_m] * 4)])
    xd = _a(vm.body_ode(x, np.zeros(8), 1.0)[0]).ravel()
    expected = -(p.rolling_resistance * p.mass_kg * p.gravity_mps2 + p.aero_x * speed**2) / p.mass_kg
    # |v| is smoothed with eps = 1e-3 m/s: relative effect eps^2 / (2 v^2) < 1e-7.
    assert xd[0] == pytest.approx(expected, rel=1e-7)
    np.testing.assert_allclose(xd[1:], 0.0, atol=1e-9)
    if p is MT and speed == 20.0:
        # (140.283 + 151.956) / 1100 = 0.265672 m/s^2
        assert xd[0] == pytest.approx(-292.239 / 1100, rel=1e-7)


def test_body_ode_internals(vm):
    """body_ode against its parts computed independently: slips (eq 6), tyre (eqs 7-9), loads (12e),
    B F_xy (eq 5), Newton in the body frame (safety eq 4) and J w' = T - r F_L (safety eq 12f)."""
    p = vm.params
    rng = np.random.default_rng(15)
    n = 2000
    x, u = _random_states(rng, n, p)
    mu = 0.9
    xd, fz, f_l, f_c, gen = (_a(v) for v in vm.body_ode.map(n)(x, u, mu))
    vx, vy, r, om = x[0], x[1], x[2], x[3:7]
    torque, delta = u[0:4], u[4:8]
    vl, vc = (_a(v) for v in VehicleModel(p).wheel_velocities.map(n)(vx.reshape(1, -1), vy.reshape(1, -1), r.reshape(1, -1), delta))
    kappa = (om * p.wheel_radius_m - vl) / vl
    alpha = np.arctan(-vc / vl)
    fn = tyre.tyre_function(p.tyre_b, p.tyre_c).map(4 * n)
    fl_ref, fc_ref = (_a(v).reshape(4, n) for v in fn(kappa.reshape(1, -1), alpha.reshape(1, -1), fz.reshape(1, -1), mu))
    scale = mu * fz
    assert np.all(np.abs(f_l - fl_ref) <= 1e-6 * scale)
    assert np.all(np.abs(f_c - fc_ref) <= 1e-6 * scale)
    # Generalised force from the rotated tyre forces.
    fx = np.cos(delta) * f_l - np.sin(delta) * f_c
    fy = np.sin(delta) * f_l + np.cos(delta) * f_c
    fxy = np.empty((8, n))
    fxy[0::2], fxy[1::2] = fx, fy
    np.testing.assert_allclose(gen, vm.b_matrix @ fxy, rtol=1e-10, atol=1e-6)
    # The loads satisfy the algebraic loop F_z = F_z^0 + A (F - R) / m exactly (safety eq 12e).
    res = _a(vm.resistance.map(n)(vx.reshape(1, -1), vy.reshape(1, -1)))
    ax, ay = (gen[0] - res[0]) / p.mass_kg, (gen[1] - res[1]) / p.mass_kg
    fz_loop = _a(vm.loads.map(n)(ax.reshape(1, -1), ay.reshape(1, -1)))
    lifted = (fz_loop < 1.0).any(axis=0)
    assert lifted.mean() < 0.05
    np.testing.assert_allclose(fz[:, ~lifted], fz_loop[:, ~lifted], rtol=0, atol=1e-6)
    # Newton in the body frame with the centripetal terms g(v) = [-v_y r, v_x r, 0].
    np.testing.assert_allclose(xd[0], ax + vy * r, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(xd[1], ay - vx * r, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(xd[2], gen[2] / p.yaw_inertia_kgm2, rtol=1e-10, atol=1e-9)
    # Wheel dynamics.
    np.testing.assert_allclose(xd[3:7], (torque - p.wheel_radius_m * f_l) / p.wheel_inertia_kgm2, rtol=1e-10, atol=1e-6)


def test_load_loop_hard_case(vm_mt):
    """Rear wheels braked at kappa = -0.3 in a 25 m/s turn: the returned loads close the loop.

    With the former four fixed-point passes the loop residual here was 7.8 N (0.2 % of F_z1r).
    """
    p = MT
    v = 25.0
    x = np.array([v, -1.0, 0.5, v / 0.3, v / 0.3, v / 0.3 * 0.7, v / 0.3 * 0.7])
    u = np.array([0, 0, 0, 0, 0.1, 0.1, 0.0, 0.0])
    xd, fz, f_l, f_c, gen = (_a(a).ravel() for a in vm_mt.body_ode(x, u, 1.0))
    res = _a(vm_mt.resistance(x[0], x[1])).ravel()
    fz_loop = _a(vm_mt.loads((gen[0] - res[0]) / p.mass_kg, (gen[1] - res[1]) / p.mass_kg)).ravel()
    np.testing.assert_allclose(fz, fz_loop, atol=1e-6)
    assert abs(fz - _a(vm_mt.loads(0.0, 0.0)).ravel()).max() > 500  # real load transfer in play


def test_steady_wheel_relations(vm):
    """steady_forces: T = r F_L (mintime eq 11 read correctly), omega = v_L (1 + kappa) / r, P = T omega;
    forces from the tyre with tan(alpha) = -v_C / v_L (eq 6) and loads from eq (4)."""
    p = vm.params
    rng = np.random.default_rng(16)
    n = 1000
    def row(v):
        return v.reshape(1, -1)
    vx, vy, r = rng.uniform(5, 50, n), rng.uniform(-3, 3, n), rng.uniform(-1, 1, n)
    d, k = rng.uniform(-0.5, 0.5, (4, n)), rng.uniform(-0.3, 0.3, (4, n))
    ax, ay, mu = rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(0.2, 1.5, n)
    fz, f_l, f_c, fx, fy, torque, omega, power, gen = (
        _a(v) for v in vm.steady_forces.map(n)(row(vx), row(vy), row(r), d, k, row(ax), row(ay), row(mu)))
    np.testing.assert_allclose(torque, p.wheel_radius_m * f_l, rtol=1e-12, atol=1e-9)
    vl, vc = (_a(v) for v in vm.wheel_velocities.map(n)(row(vx), row(vy), row(r), d))
    np.testing.assert_allclose(omega, vl * (1 + k) / p.wheel_radius_m, rtol=1e-12)
    np.testing.assert_allclose(power, torque * omega, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(fz, _a(vm.loads.map(n)(row(ax), row(ay))), rtol=1e-12)
    fn = tyre.tyre_function(p.tyre_b, p.tyre_c).map(4 * n)
    mu4 = np.broadcast_to(mu, (4, n))
    fl_ref, fc_ref = (_a(v).reshape(4, n) for v in fn(row(k.ravel()), row(np.arctan(-vc / vl).ravel()), row(fz.ravel()), row(mu4.ravel())))
    np.testing.assert_allclose(f_l, fl_ref, rtol=1e-10, atol=1e-7)
    np.testing.assert_allclose(f_c, fc_ref, rtol=1e-10, atol=1e-7)


def test_steady_forces_is_body_ode_equilibrium(vm):
    """Wheels at the steady state of steady_forces (omega, T = r F_L) have omega' = 0 in body_ode,
    when the accelerations fed to steady_forces are the ones body_ode's loads imply."""
    p = vm.params
    rng = np.random.default_rng(17)
    lambda v: np.asarray(v).reshape(1, -1)
    for _ in range(20):
        vx, vy, r = rng.uniform(5, 40), rng.uniform(-2, 2), rng.uniform(-0.8, 0.8)
        d, k = rng.uniform(-0.3, 0.3, 4), rng.uniform(-0.1, 0.1, 4)
        vl, _vc = (_a(v).ravel() for v in vm.wheel_velocities(vx, vy, r, d))
        om = vl * (1 + k) / p.wheel_radius_m
        x = np.r_[vx, vy, r, om]
        _xd, fz, f_l, _fc, gen = (_a(v).ravel() for v in vm.body_ode(x, np.r_[np.zeros(4), d], 1.0))
        res = _a(vm.resistance(vx, vy)).ravel()
        ax, ay = (gen[0] - res[0]) / p.mass_kg, (gen[1] - res[1]) / p.mass_kg
        o = [_a(v).ravel() for v in vm.steady_forces(vx, vy, r, d, k, ax, ay, 1.0)]
        # body_ode divides the slip by a smoothed |v_L| (eps = 1e-3 m/s): relative differences
        # eps^2 / (2 v_L^2) < 1e-8, so 1e-7 here.
        np.testing.assert_allclose(o[0], fz, rtol=1e-7)  # same loads
        np.testing.assert_allclose(o[1], f_l, rtol=1e-7, atol=1e-6)  # same F_L
        np.testing.assert_allclose(o[6], om, rtol=1e-12)  # same omega
        xd = _a(vm.body_ode(x, np.r_[o[5], d], 1.0)[0]).ravel()
        # r F_L / J is O(10^3) rad/s^2 here; the wheels are in equilibrium to 1e-8 of that.
        np.testing.assert_allclose(xd[3:7], 0.0, atol=1e-5)


def test_earth_frame_matches_body_frame():
    """mintime eq (1) in the earth frame vs safety eq (4) in the body frame: same inertial acceleration."""
    p = MT
    rng = np.random.default_rng(18)
    for _ in range(20):
        psi, vx, vy, r = rng.uniform(-np.pi, np.pi), rng.uniform(5, 40), rng.uniform(-2, 2), rng.uniform(-1, 1)
        gen = ca.DM(rng.normal(0, 3000, 3))
        acc_e = _a(vehicle.earth_accelerations(psi, vx, vy, gen, p)).ravel()
        acc_b = _a(vehicle.body_accelerations(vx, vy, r, gen, p)).ravel()
        # Inertial acceleration in the body frame: (v_x' - v_y r, v_y' + v_x r), rotated by psi.
        ib = np.array([acc_b[0] - vy * r, acc_b[1] + vx * r])
        rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
        np.testing.assert_allclose(acc_e[:2], rot @ ib, rtol=1e-12, atol=1e-12)
        assert acc_e[2] == pytest.approx(acc_b[2], rel=1e-12)


# --------------------------------------------------------------------------------------------
# Symbolic and numeric evaluation agree
# --------------------------------------------------------------------------------------------
def test_symbolic_numeric_agree(vm_mt):
    p = MT
    vm = vm_mt
    rng = np.random.default_rng(19)
    n = 50
    vx, vy, r = rng.uniform(5, 40, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)
    d, k = rng.uniform(-0.4, 0.4, (4, n)), rng.uniform(-0.2, 0.2, (4, n))
    ax, ay, mu = rng.uniform(-8, 8, n), rng.uniform(-8, 8, n), rng.uniform(0.3, 1.2, n)
    # 1) the plain block on SX symbols, numbers substituted afterwards
    s = {nm: ca.SX.sym(nm) for nm in ("vx", "vy", "r", "ax", "ay", "mu")}
    sd, sk = ca.SX.sym("d", 4), ca.SX.sym("k", 4)
    expr = vehicle.steady_wheel_forces(s["vx"], s["vy"], s["r"], sd, sk, s["ax"], s["ay"], s["mu"], p)
    out = ca.vertcat(expr["fz"], expr["f_l"], expr["f_c"], expr["gen"])
    syms = ca.vertcat(s["vx"], s["vy"], s["r"], sd, sk, s["ax"], s["ay"], s["mu"])
    sub = np.hstack([
        _a(ca.evalf(ca.substitute(out, syms, ca.DM(np.r_[vx[i], vy[i], r[i], d[:, i], k[:, i], ax[i], ay[i], mu[i]]))))
        for i in range(n)
    ])
    # 2) the casadi.Function, one call per sample
    single = np.hstack([
        np.vstack([_a(o) for j, o in enumerate(vm.steady_forces(vx[i], vy[i], r[i], d[:, i], k[:, i], ax[i], ay[i], mu[i])) if j in (0, 1, 2, 8)])
        for i in range(n)
    ])
    # 3) the mapped Function, all samples at once
    def row(v):
        return v.reshape(1, -1)
    o = vm.steady_forces.map(n)(row(vx), row(vy), row(r), d, k, row(ax), row(ay), row(mu))
    mapped = np.vstack([_a(o[j]) for j in (0, 1, 2, 8)])
    # 4) the plain block called directly on numbers (DM)
    direct = np.hstack([
        _a(ca.vertcat(*(lambda e: (e["fz"], e["f_l"], e["f_c"], e["gen"]))(
            vehicle.steady_wheel_forces(vx[i], vy[i], r[i], ca.DM(d[:, i]), ca.DM(k[:, i]), ax[i], ay[i], mu[i], p))))
        for i in range(n)
    ])
    for other in (single, mapped, direct):
        np.testing.assert_allclose(other, sub, rtol=1e-12, atol=1e-8)
    assert np.abs(sub).max() > 1000


def test_body_ode_mx_and_map_agree(vm_mt):
    """body_ode called on MX symbols (as an NLP would) gives the numbers of the direct call and of map."""
    rng = np.random.default_rng(20)
    n = 64
    x, u = _random_states(rng, n, MT)
    xs, us = ca.MX.sym("x", 7), ca.MX.sym("u", 8)
    g = ca.Function("g", [xs, us], [vm_mt.body_ode(xs, us, 0.8)[0]])
    via_mx = np.hstack([_a(g(x[:, i], u[:, i])) for i in range(n)])
    direct = np.hstack([_a(vm_mt.body_ode(x[:, i], u[:, i], 0.8)[0]) for i in range(n)])
    mapped = _a(vm_mt.body_ode.map(n)(x, u, 0.8)[0])
    np.testing.assert_allclose(via_mx, direct, rtol=1e-13, atol=1e-10)
    np.testing.assert_allclose(mapped, direct, rtol=1e-13, atol=1e-10)


# --------------------------------------------------------------------------------------------
# Steady cornering vs the linear bicycle model
# --------------------------------------------------------------------------------------------
def _steady_turn(vm, speed, delta):
    """Steady state of body_ode at v_x = speed, front steer delta, equal torques that hold the speed.

    Unknowns z = (v_y, r, omega(4), T_total); equations x' = 0 (7). Solved by casadi's Newton rootfinder.
    """
    p = vm.params
    z = ca.SX.sym("z", 7)
    x = ca.vertcat(speed, z[0], z[1], z[2:6])
    u = ca.vertcat(z[6] / 4 * ca.DM.ones(4), ca.DM([delta, delta, 0, 0]))
    rf = ca.rootfinder("turn", "newton", ca.Function("res", [z], [vm.body_ode(x, u, p.mu_max)[0]]),
                       {"abstol": 1e-10, "max_iter": 50})
    z0 = np.r_[0.0, speed * delta / p.wheelbase_m, np.full(4, speed / p.wheel_radius_m), 100.0]
    zs = _a(rf(z0)).ravel()
    res = _a(vm.body_ode(np.r_[speed, zs[:6]], np.r_[np.full(4, zs[6] / 4), delta, delta, 0, 0], p.mu_max)[0])
    assert np.abs(res).max() < 1e-8
    return zs


def _bicycle(p, speed):
    """Linear bicycle model with axle cornering stiffness C = mu F_z,axle B C = 2 mu F_z,wheel B C.

    r / delta = v / (L (1 + K v^2)), K = m (b C_r - a C_f) / (L^2 C_f C_r);
    beta / delta = (b - m v^2 a / (L C_r)) / (L (1 + K v^2)).
    """
    bc = p.tyre_b * p.tyre_c
    fz = p.static_loads_n
    cf = 2 * p.mu_max * fz[0] * bc
    cr = 2 * p.mu_max * fz[2] * bc
    a, b, L, m = p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m, p.mass_kg
    k = m * (b * cr - a * cf) / (L**2 * cf * cr)
    yaw_gain = speed / (L * (1 + k * speed**2))
    beta_gain = (b - m * speed**2 * a / (L * cr)) / (L * (1 + k * speed**2))
    return yaw_gain, beta_gain, k


@pytest.mark.parametrize(
    "speed, delta_deg, tol_yaw, tol_beta",
    [
        # Tolerances. The linear model drops the tyre's curvature (sin(C atan(x)) vs C x loses
        # x^2 (1/3 + C^2/6) of force: 1 % at a_y = 0.28 g, B alpha = 0.18), the drive slip that holds
        # the speed against drag (sigma_C = tan(alpha) / (1 + kappa), kappa ~ 0.3 %), F_L sin(delta),
        # lateral drag and load transfer (second order here: the forces are proportional to the
        # loads). The yaw-rate gain is insensitive to them (measured within 0.5 %): allowed 3 %,
        # 1 % at a quarter degree. The side-slip gain b r/v - alpha_r is a difference that amplifies
        # alpha_r's errors by about 1.6 (measured 2.4-3.6 % at 1 degree): allowed 5 %; at a quarter
        # degree the curvature part shrinks 16-fold but the drive-slip part (~0.4 %) does not
        # (measured 0.6-0.9 %): allowed 1.5 %.
        (15.0, 1.0, 0.03, 0.05),
        (20.0, 1.0, 0.03, 0.05),
        (20.0, 0.25, 0.01, 0.015),
    ],
)
@pytest.mark.parametrize("params", [MT, SF], ids=["mintime2014", "safety2014"])
def test_steady_cornering_matches_bicycle(params, speed, delta_deg, tol_yaw, tol_beta):
    vm = VehicleModel(params)
    delta = math.radians(delta_deg)
    zs = _steady_turn(vm, speed, delta)
    vy, r = zs[0], zs[1]
    yaw_gain, beta_gain, k = _bicycle(params, speed)
    # Same B, C on both axles and C_axle proportional to the static axle load make the linear car
    # neutral-steer (K = 0): r / delta = v / L. The model must reproduce it at small angles.
    assert k == pytest.approx(0.0, abs=1e-12)
    assert r / delta == pytest.approx(yaw_gain, rel=tol_yaw)
    assert (vy / speed) / delta == pytest.approx(beta_gain, rel=tol_beta)
    assert r > 0 and zs[6] > 0  # a left turn, drive torque holds the speed
