"""The per-wheel drive bound on the wheel-frame longitudinal force (safety eq 40f with eqs 3 and A2).

A motor gives the torque T_i = r F_L,i, F_L,i = [1 0] W^-1(delta_i) F_xy,i the longitudinal force
in the wheel frame at the steer the tyre force inversion picks (section 5.7). The paper bounds the
body-frame F_x,i instead (eq A4, W(delta) ~ I): with a lost motor a steered wheel was still asked
for ~r F_y sin(delta) (64 N m on the 80 km/h dlc), which the plant never gave. Physics checked
against physics: F_L is convex in the tyre force (so its tangents are valid cuts); a lost, derated
or stuck motor is asked for no more than it can give, in steered closed-loop runs, by every
allocator; the plant then delivers what was asked; a healthy car driving straight is allocated
as before (the wheel frame is the body frame at zero steer).
"""
from __future__ import annotations

import numpy as np
import pytest

from core.allocation import VehicleState, make_allocator
from core.allocation.inversion import drive_tangent_function, invert_forces
from core.allocation.model import DRIVE_TOL_N
from core.closedloop import ClosedLoopScenario, simulate
from core.params import load_vehicle

P = load_vehicle("safety2014")
MG = P.mass_kg * P.gravity_mps2
TOL_NM = DRIVE_TOL_N * P.wheel_radius_m * (1 + 1e-9)
"""The allocator's tolerance on a motor's torque (0.09 N m)."""
DETECT_S = 0.05
"""The closed loop's default fault detection delay (ClosedLoopScenario.fault_detect_s)."""


def test_wheel_frame_longitudinal_force_is_convex_in_the_tyre_force():
    """F_L(F2) >= F_L(F1) + grad F_L(F1) (F2 - F1) for random pairs within 97 % of the friction circle
    (the property that makes every tangent a valid cut of the drive bound)."""
    g = drive_tangent_function(P)
    rng = np.random.default_rng(3)
    for _ in range(400):
        vx, vy, r = rng.uniform(5.0, 55.0), rng.normal(0.0, 1.0), rng.normal(0.0, 0.3)
        fz = rng.uniform(1000.0, 5000.0, 4)
        f1, f2 = (rng.uniform(0, 0.97, 4) * fz * np.exp(1j * rng.uniform(0, 2 * np.pi, 4)) for _ in range(2))
        fl1, gx, gy, _gz = (np.array(v).ravel() for v in g(f1.real, f1.imag, fz, 1.0, vx, vy, r))
        fl2 = np.array(g(f2.real, f2.imag, fz, 1.0, vx, vy, r)[0]).ravel()
        assert np.all(fl1 + gx * (f2.real - f1.real) + gy * (f2.imag - f1.imag) <= fl2 + 1e-6)


@pytest.mark.parametrize("name", ["qp12", "socp", "pinv-qp", "causal", "socp-cuts"])
def test_a_lost_motor_is_asked_for_no_torque_at_any_steer(name):
    """One call, the car cornering (v_y, r != 0, the front wheels steer): the torque the inversion asks of
    the lost front-left motor is within the tolerance of zero, and the body-frame bound would not be."""
    kw = {"backend": "cuts"} if name == "socp-cuts" else {}
    alloc = make_allocator("socp" if name == "socp-cuts" else name, P, **kw)
    body = make_allocator("socp" if name == "socp-cuts" else name, P, drive_bound="body", **kw)
    st = VehicleState(vx_mps=20.0, vy_mps=0.4, yaw_rate_radps=0.35, mu=1.0)
    demand = np.array([3000.0, 6000.0, 800.0])
    for a in (alloc, body):
        a.set_wheel_limits(scale=[0.0, 1.0, 1.0, 1.0])
    got, old = alloc.allocate(demand, st), body.allocate(demand, st)
    assert abs(got.commands.steer_rad[0]) > 0.01 or name in ("pinv-qp", "causal")
    assert got.torque_nm[0] <= TOL_NM, got.torque_nm
    if name not in ("pinv-qp", "causal"):           # these two leave the wheel without force at all here
        assert np.hypot(got.fx_n[0], got.fy_n[0]) > 100.0   # the lost wheel still corners
        assert old.torque_nm[0] > 5.0, old.torque_nm         # what the body-frame bound asked


def test_a_healthy_car_driving_straight_is_allocated_as_before():
    """At zero steer the wheel frame is the body frame: full throttle on a straight at 40 m/s (every
    motor at its power limit P / v_x, eq 40f) and braking give the same forces under both bounds."""
    st = VehicleState(40.0, 0.0, 0.0, 1.0)
    for name in ("pinv-qp", "qp6", "qp12", "socp", "causal"):
        wheel, body = make_allocator(name, P), make_allocator(name, P, drive_bound="body")
        for demand in ([0.8 * MG, 0.0, 0.0], [0.3 * MG, 0.0, 0.0], [-0.9 * MG, 0.0, 0.0]):
            a, b = wheel.allocate(demand, st), body.allocate(demand, st)
            assert a.status == b.status
            np.testing.assert_allclose(a.f_xy, b.f_xy, rtol=0, atol=1e-6)
            assert np.all(np.abs(a.commands.steer_rad) < 1e-9)          # zero steer (to round-off)
        np.testing.assert_allclose(wheel.allocate([0.8 * MG, 0, 0], st).fx_n, 36000.0 / 40.0, rtol=1e-9)


def _told(traj):
    return traj.samples["t_s"] >= DETECT_S - 1e-9


@pytest.mark.parametrize("allocator,powertrain", [("qp12", "4wim-4ws"), ("socp", "4wim-4ws"),
                                                  ("pinv-qp", "4wim-4ws"), ("qp12", "4wim-2ws")])
def test_lost_motor_in_a_steered_closed_loop_run(allocator, powertrain):
    """The 80 km/h dlc with the front-left motor lost from the start: once the allocator is told, the
    inversion asks that wheel for no drive torque (at most 0.09 N m; its friction brake may still
    brake it), the plant delivers what was asked, and the wheel does steer."""
    tr = simulate(ClosedLoopScenario(track="dlc", allocator=allocator, powertrain=powertrain,
                                     faults=("fl:lost@0",)))
    s, told = tr.samples, _told(tr)
    assert tr.stats.extra["outcome"] == "completed"
    cmd, got = s["torque_cmd_nm"][told, 0], s["torque_nm"][told, 0]
    assert cmd.max() <= TOL_NM, cmd.max()                    # was 64 N m (qp12) with the body-frame bound
    assert np.max(np.abs(got - np.minimum(cmd, 0.0))) <= TOL_NM     # the plant gives it: the allocation holds
    assert np.abs(s["steer_cmd_rad"][told, 0]).max() > 0.02


def test_derated_and_stuck_motors_are_asked_within_their_limits():
    """A derated motor (F = 0.05: at its limit through the whole dlc while it steers) is asked at most F
    times its torque and power limit min(T, P r / v_x); a motor stuck at 100 N m at most 100 N m on the
    point-mass L90 (the body-frame bound asked 63 N m and 7 N m too much)."""
    tr = simulate(ClosedLoopScenario(track="dlc", faults=("fl:derated:0.05@0",)))
    s, told = tr.samples, _told(tr)
    limit = np.minimum(P.motor_torque_max_nm, P.motor_power_max_w * P.wheel_radius_m / np.maximum(s["vx_mps"], 1.0))
    excess = (s["torque_cmd_nm"][:, 0] - 0.05 * limit)[told]
    assert excess.max() <= TOL_NM, excess.max()
    at_limit = told & (s["torque_cmd_nm"][:, 0] > 0.05 * limit - 1.0)
    assert at_limit.sum() > 100 and np.abs(s["steer_cmd_rad"][at_limit, 0]).max() > 0.05
    tr = simulate(ClosedLoopScenario(track="l90", speed_profile="point-mass", faults=("fl:stuck:100@0",)))
    s, told = tr.samples, _told(tr)
    assert s["torque_cmd_nm"][told, 0].max() <= 100.0 + TOL_NM


def test_the_drive_cuts_leave_no_history():
    """An allocation depends on its own call only: after other demands (and their cuts) the same call
    gives a fresh allocator's answer."""
    st = VehicleState(30.0, 0.5, 0.3, 1.0)
    demand = np.array([0.6 * MG, 0.5 * MG, 500.0])
    used, fresh = make_allocator("qp12", P), make_allocator("qp12", P)
    for d in ([0.7 * MG, -0.4 * MG, -300.0], [0.2 * MG, 0.6 * MG, 0.0]):
        used.allocate(d, st)
    a, b = used.allocate(demand, st), fresh.allocate(demand, st)
    assert a.extra["drive_rounds"] > 1                       # the bound is active and was cut
    np.testing.assert_allclose(a.f_xy, b.f_xy, rtol=0, atol=1e-6)
    c = invert_forces(P, a.fx_n, a.fy_n, a.fz_n, st.mu, st.vx_mps, st.vy_mps, st.yaw_rate_radps)
    assert np.all(c.f_l_n <= make_allocator("qp12", P).model.drive_limit(st.vx_mps) + DRIVE_TOL_N)


def test_the_closed_loop_takes_the_papers_bound_unless_a_motor_is_faulty():
    """A healthy car's closed loop allocates with the paper's body-frame bound (eq 40f / A4: its
    margins and speed, docs/bridge.md); a run with motor faults with the wheel-frame bound. The run
    says which (``stats.extra["drive_bound"]``)."""
    from core.closedloop import drive_bound

    assert drive_bound(ClosedLoopScenario(track="dlc")) == "body"
    assert drive_bound(ClosedLoopScenario(track="dlc", faults=("fl:lost@1",))) == "wheel"
    healthy = simulate(ClosedLoopScenario(track="dlc"))
    assert healthy.stats.extra["drive_bound"] == "body"
    faulty = simulate(ClosedLoopScenario(track="dlc", faults=("fl:lost@0",)))
    assert faulty.stats.extra["drive_bound"] == "wheel"


def test_a_lost_motor_s_wheel_keeps_its_lateral_force_only_under_the_qps():
    """docs/pitfalls.md "A lost motor under PINV+QP and the causal rule": asked for traction, PINV+QP and
    the causal rule drop a lost motor's wheel altogether (Algorithm 1's direction from eq 33 has it drive;
    the causal rule's fixed ratios), QP(N) and the SOCP keep its braked lateral force and deliver more
    of the demand. A characterisation of the paper's methods: if PINV+QP learns to keep the wheel, this
    test says so and the page must be changed with it."""
    import numpy as np

    from core.allocation import VehicleState, make_allocator
    from core.params import load_vehicle

    p = load_vehicle("safety2014")
    st = VehicleState(vx_mps=20.0, vy_mps=0.0, yaw_rate_radps=0.3, mu=1.0)
    out = {}
    for name in ("pinv-qp", "causal", "qp12", "socp"):
        a = make_allocator(name, p, limits="motors")
        a.set_wheel_limits(np.array([0.0, 1.0, 1.0, 1.0]), np.zeros(4))
        out[name] = (a.allocate([3000.0, 6000.0, 300.0], st), a.allocate([6000.0, 3000.0, 0.0], st))
    for name in ("pinv-qp", "causal"):
        r = out[name][0]
        assert abs(r.fx_n[0]) < 1.0 and abs(r.fy_n[0]) < 1.0            # the lost wheel: no force at all
    for name in ("qp12", "socp"):
        r = out[name][0]
        assert r.fx_n[0] <= 1.0 and r.fy_n[0] > 300.0                   # braked, and carrying lateral force
        assert r.commands.torque_nm[0] <= 0.05                          # the lost motor gives nothing (to round-off)
        assert np.max(np.abs(r.residual)) < 1.0
        assert abs(out[name][1].residual[1]) < 0.5 * abs(out["pinv-qp"][1].residual[1])
