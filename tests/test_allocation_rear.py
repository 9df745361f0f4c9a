"""The online allocators with the rear steers fixed at zero (4WIM+2WS, core.allocation.rear).

Physics checked against physics: the rear steer is exactly 0; the rear forces the allocator
assumes lie on the tyre model's combined-slip curve at the slip angle the body motion sets
(core.tyre.forces at the inversion's kappa and the kinematic alpha of core.vehicle.slips), to
round-off once the linearisation point has converged at a fixed state; the inversion's rear
torque produces the allocated F_x; the solve_slip / reach helpers against a dense scan of the
curve; the demand is still met where it is feasible.
"""
import casadi as ca
import numpy as np
import pytest

from core import tyre, vehicle
from core.allocation import AllocationError, VehicleState, make_allocator, rear
from core.params import load_vehicle

ALLOCATORS = ("pinv-qp", "qp6", "qp12", "socp", "causal")
STATE = VehicleState(vx_mps=25.0, vy_mps=-0.5, yaw_rate_radps=0.3, mu=1.0)
DEMAND = [1500.0, 6000.0, 500.0]
CURVE_TOL = 1e-3
"""|F_y(assumed) - F_C(tyre model)| / (mu F_z) at a converged linearisation point (measured ~1e-7)."""


@pytest.fixture(scope="module")
def params():
    return load_vehicle("safety2014")


def _rear_alpha(params, st):
    _, alpha = vehicle.slips(st.vx_mps, st.vy_mps, st.yaw_rate_radps, ca.DM.zeros(4),
                             ca.DM([0.0, 0.0, 1.0, 1.0]) * st.vx_mps / params.wheel_radius_m, params)
    return np.array(alpha).ravel()[2:]


@pytest.mark.parametrize("name", ALLOCATORS)
def test_rear_steer_is_zero_and_rear_forces_lie_on_the_tyre_curve(params, name):
    alloc = make_allocator(name, params, rear_steer="zero")
    for _ in range(6):        # the same state: the linearisation point converges to the curve
        a = alloc.allocate(DEMAND, STATE)
    cmd = a.commands
    assert np.all(cmd.steer_rad[2:] == 0.0)
    assert np.any(np.abs(cmd.steer_rad[:2]) > 1e-3)           # the front still steers
    alpha = _rear_alpha(params, STATE)                          # the kinematic slip angle at zero steer
    assert cmd.alpha_rad[2:] == pytest.approx(alpha, abs=1e-12)
    fl, fc = tyre.forces(cmd.kappa[2:], alpha, a.fz_n[2:], STATE.mu, params.tyre_b, params.tyre_c)
    cap = STATE.mu * a.fz_n[2:]
    assert np.max(np.abs(np.array(fl).ravel() - a.fx_n[2:]) / cap) < 1e-9      # the torque gives F_x
    assert np.max(np.abs(np.array(fc).ravel() - a.fy_n[2:]) / cap) < CURVE_TOL  # F_y is the curve's
    assert np.max(np.abs(cmd.lateral_error_n[2:]) / cap) < CURVE_TOL
    assert cmd.torque_nm[2:] == pytest.approx(params.wheel_radius_m * a.fx_n[2:])
    if name != "causal":        # an optimiser meets this feasible demand exactly
        assert a.status == "exact", a.message


def test_optimisers_agree_on_a_feasible_demand(params):
    """QP(N), the SOCP and PINV+QP solve the same weighted least-norm problem when no friction limit is active."""
    out = {}
    for name in ("qp12", "socp", "pinv-qp"):
        alloc = make_allocator(name, params, rear_steer="zero")
        for _ in range(6):
            a = alloc.allocate(DEMAND, STATE)
        out[name] = a.f_xy
    assert out["socp"] == pytest.approx(out["qp12"], abs=0.5)
    assert out["pinv-qp"] == pytest.approx(out["qp12"], abs=0.5)


def test_free_rear_steer_is_unchanged_and_steers_the_rear(params):
    a = make_allocator("qp12", params).allocate(DEMAND, STATE)
    assert np.any(np.abs(a.commands.steer_rad[2:]) > 1e-3)
    assert np.all(a.commands.lateral_error_n == 0.0)


@pytest.mark.parametrize("name", ["qp12", "socp"])
def test_saturated_demand_keeps_the_rear_on_its_curve(params, name):
    """Far beyond the friction limit the rear still gives only what its curve gives (within the
    linearisation's trust region per call), and every tyre stays inside its circle."""
    alloc = make_allocator(name, params, rear_steer="zero")
    st = VehicleState(vx_mps=20.0, vy_mps=-0.8, yaw_rate_radps=0.5, mu=1.0)
    for _ in range(20):
        a = alloc.allocate([9000.0, 12000.0, 3000.0], st)
    assert a.status == "saturated"
    assert np.all(a.commands.steer_rad[2:] == 0.0)
    cap = a.fz_n[2:]
    assert np.max(np.abs(a.commands.lateral_error_n[2:]) / cap) < CURVE_TOL
    assert np.all(a.friction_use <= 1.0 + 1e-6)


def test_solve_slip_and_reach_against_a_dense_scan(params):
    t, x, ta = ca.SX.sym("t"), ca.SX.sym("x"), ca.SX.sym("ta")
    ts, miss = rear.solve_slip(x, ta, params)
    solve = ca.Function("s", [x, ta], [ts, miss])
    lo, hi, t_lo, t_hi = rear.reach(ta, params)
    reach = ca.Function("r", [ta], [lo, hi, t_lo, t_hi])
    h, _ = rear.curve(t, ta, params)
    hf = ca.Function("h", [t, ta], [h])
    grid = np.linspace(rear.T_MIN, rear.T_MAX, 30001)
    for a_deg in (0.0, 2.0, -5.0, 10.0):
        tan_a = np.tan(np.radians(a_deg))
        hv = np.array(hf(grid, tan_a)).ravel()
        i_lo, i_hi = int(np.argmin(hv)), int(np.argmax(hv))
        r = [float(v) for v in reach(tan_a)]
        assert r[0] == pytest.approx(hv[i_lo], abs=1e-6) and r[1] == pytest.approx(hv[i_hi], abs=1e-6)
        assert r[2] == pytest.approx(grid[i_lo], abs=1e-3) and r[3] == pytest.approx(grid[i_hi], abs=1e-3)
        for target in np.linspace(0.98 * r[0], 0.98 * r[1], 15):
            tt, m = (float(v) for v in solve(target, tan_a))
            assert m < 1e-9
            assert tt == pytest.approx(np.interp(target, hv[i_lo:i_hi + 1], grid[i_lo:i_hi + 1]), abs=1e-3)
        tt, m = (float(v) for v in solve(1.2, tan_a))          # out of reach: the traction peak, flagged
        assert tt == pytest.approx(r[3], abs=1e-6) and m > 0.1


def test_tangent_reach_stops_short_of_the_peaks_and_trust_runs_along_the_tangent(params):
    """The reach the allocators are given is the curve's force at PEAK_FRACTION of each peak's slip
    (within 1 % of the peak, on the rising branch where the inversion's slip follows the force), and
    the trust region bounds the step along the tangent: |delta h| <= TRUST_H cos(theta), floored."""
    t0, ta = ca.SX.sym("t0", 2), ca.SX.sym("ta", 2)
    tg = rear.tangent(t0, ta, params)
    f = ca.Function("tg", [t0, ta], [tg["h_lo"], tg["h_hi"], tg["trust"], tg["dh"], tg["dg"], tg["t0"]])
    lo, hi, t_lo, t_hi = rear.reach(ta[0], params)
    peaks = ca.Function("pk", [ta], [lo, hi, t_lo, t_hi])
    for a_deg in (0.0, 2.0, -5.0, 10.0):
        tan_a = np.tan(np.radians(a_deg))
        p_lo, p_hi, pt_lo, pt_hi = (float(v) for v in peaks([tan_a, tan_a]))
        for t_start in (0.0, 0.5 * pt_hi, 2.0 * pt_hi, 2.0 * pt_lo):
            h_lo, h_hi, trust, dh, dg, t_lin = (np.array(v).ravel() for v in f([t_start, 0.0], [tan_a, tan_a]))
            assert p_hi * 0.99 <= h_hi[0] < p_hi and p_lo < h_lo[0] <= p_lo * 0.99
            cos = abs(dh[0]) / np.hypot(dh[0], dg[0])
            assert trust[0] == pytest.approx(rear.TRUST_H * max(rear.TRUST_COS_MIN, cos), rel=1e-9)
            assert rear.PEAK_FRACTION * pt_lo - 1e-12 <= t_lin[0] <= rear.PEAK_FRACTION * pt_hi + 1e-12
    # near the traction peak the tangent turns towards F_y: the step in F_x is narrower than TRUST_H
    *_, trust, dh, dg, _ = (np.array(v).ravel() for v in f([1.0, 0.0], [np.tan(np.radians(2.0))] * 2))
    assert trust[0] < 0.8 * rear.TRUST_H


SATURATED_STATE = VehicleState(vx_mps=17.94, vy_mps=1.593, yaw_rate_radps=-0.408, mu=1.0)
SATURATED_DEMAND = [398.0, -7657.0, 8113.0]
"""A state and demand of the Monaco chicane at F = 0.9 (QP(6), mintime2014, motor limits) where the
demand is out of reach and a rear tyre sits near the top of its lateral force."""


@pytest.mark.parametrize("name", ["pinv-qp", "qp6", "qp12", "socp"])
@pytest.mark.parametrize("adaptive", [True, False])
def test_the_rear_linearisation_settles_at_a_fixed_saturated_state(name, adaptive, monkeypatch):
    """Called again and again with the same state and demand, the allocator's rear linearisation slip
    settles: the adaptive trust region (rear.TRUST_SHRINK) halves a wheel's step each time it turns
    back. Without it (TRUST_SHRINK = 1) the slip jumps to the far side of the tangent at every call."""
    if not adaptive:
        monkeypatch.setattr(rear, "TRUST_SHRINK", 1.0)
    alloc = make_allocator(name, load_vehicle("mintime2014"), rear_steer="zero", limits="motors", drive_bound="body")
    t0 = []
    for _ in range(40):
        a = alloc.allocate(SATURATED_DEMAND, SATURATED_STATE)
        t0.append(alloc.model.input_buffers["rear_t0"].copy())
    assert a.status == "saturated"
    late = np.abs(np.diff(np.array(t0)[-11:], axis=0)).max()
    if adaptive:
        assert late < 2e-3
        assert np.all(alloc.model.input_buffers["rear_trust"] < 1.0)     # it did shrink on the way
        alloc.reset()
        assert np.all(alloc.model.input_buffers["rear_trust"] == 1.0)
        assert np.all(alloc.model.input_buffers["rear_t0"] == 0.0)
    else:
        assert late > 1e-2


@pytest.mark.parametrize("name, options, needle", [
    ("qp12", {"backend": "osqp"}, "needs the daqp backend"),
    ("pinv-qp", {"backend": "osqp"}, "needs the daqp backend"),
    ("socp", {"backend": "cuts"}, "cutting-plane"),
    ("qp12", {"rear_steer": "half"}, "rear_steer must be"),
])
def test_unsupported_combinations_are_one_line_errors(params, name, options, needle):
    kw = {"rear_steer": "zero", **options}
    with pytest.raises(AllocationError, match=needle) as exc:
        make_allocator(name, params, **kw)
    assert "\n" not in str(exc.value)
