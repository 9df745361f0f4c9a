"""Online force allocators (safety paper section 5): physics invariants, optimality, bad input.

Physics against physics: B F_xy = F* for feasible demands (eq 27b with z = 0), the friction
circle (eq 8) with the loads of eq (40d), the drive limit of eq (40f) on the wheel-frame force the
tyre force inversion asks the motor for (section 5.7), left/right mirror symmetry,
the polygon's analytic loss 1 - cos(pi/N) at the lateral limit, QP solutions certified by the KKT
conditions without trusting the solver, the per-wheel split agreeing across backends, the SOCP
certified by its conic KKT conditions and approached by QP(N) as N grows.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core import causal
from core.allocation import Allocation, AllocationError, VehicleState, friction_polygon, make_allocator
from core.allocation.inversion import invert_forces
from core.allocation.model import DRIVE_TOL_N
from core.allocation.qp import kkt_residuals
from core.params import load_vehicle
from core.vehicle import VehicleModel

P = load_vehicle("safety2014")
MG = P.mass_kg * P.gravity_mps2
VM = VehicleModel(P)
NAMES = ("pinv-qp", "qp6", "qp12", "socp", "causal")


@pytest.fixture(scope="module")
def allocators():
    return {n: make_allocator(n, P) for n in NAMES}


@pytest.fixture(scope="module")
def osqp_allocators():
    return {n: make_allocator(n, P, backend="osqp") for n in ("pinv-qp", "qp6", "qp12")}


def _random_cases(rng, n, g_level):
    """(demand, state) pairs with |(F_x, F_y)| = g_level m g and a moderate yaw moment."""
    out = []
    for _ in range(n):
        ang = rng.uniform(-math.pi, math.pi)
        mag = g_level * MG * rng.uniform(0.3, 1.0)
        mz = rng.uniform(-0.05, 0.05) * MG
        st = VehicleState(vx_mps=rng.uniform(5.0, 45.0), vy_mps=rng.uniform(-0.5, 0.5),
                          yaw_rate_radps=rng.uniform(-0.5, 0.5), mu=rng.uniform(0.8, 1.1))
        out.append((np.array([mag * math.cos(ang), mag * math.sin(ang), mz]), st))
    return out


def _model_loads(a: Allocation, st: VehicleState) -> np.ndarray:
    """Quasi-static loads of the allocated forces, from core.vehicle directly: the paper's allocation load
    model (eqs 9 and 40d with a = B F / m, no resistance term; the allocators' default)."""
    ax = a.achieved[0] / P.mass_kg
    ay = a.achieved[1] / P.mass_kg
    return np.array(VM.loads(ax, ay)).ravel()


def _motor_force(a: Allocation, st: VehicleState) -> np.ndarray:
    """F_L,i = T_i / r (4,): the wheel-frame longitudinal force the tyre force inversion (section 5.7) asks
    each motor for, the force the drive limit of eq (40f) bounds."""
    return invert_forces(P, a.fx_n, a.fy_n, a.fz_n, st.mu, st.vx_mps, st.vy_mps, st.yaw_rate_radps).f_l_n


def test_resistance_variant_uses_eq_12e_loads():
    """include_resistance=True: the loads follow a = (B F - R(v)) / m (eq 12e) instead."""
    st = VehicleState(vx_mps=40.0, vy_mps=0.5, mu=1.0)
    demand = np.array([2000.0, 3000.0, 400.0])
    a = make_allocator("qp12", P, include_resistance=True).allocate(demand, st, invert=False)
    res = np.array(VM.resistance(st.vx_mps, st.vy_mps)).ravel()
    want = np.array(VM.loads((a.achieved[0] - res[0]) / P.mass_kg, (a.achieved[1] - res[1]) / P.mass_kg)).ravel()
    np.testing.assert_allclose(a.fz_n, want, rtol=0, atol=1e-6)
    assert np.max(np.abs(a.fz_n - _model_loads(a, st))) > 10.0       # drag at 40 m/s moves load to the front


# ----------------------------------------------------------------------------------------------
# Feasible demands are met exactly, inside every limit
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_feasible_demands_met(allocators, name):
    """Below 0.4 g every allocator meets F* (status exact, |z| ~ 1e-7 |F*|) within all limits."""
    alloc = allocators[name]
    rng = np.random.default_rng(11)
    n_met = 0
    for demand, st in _random_cases(rng, 60, 0.4):
        if demand[0] > 0.5 * 4 * alloc.model.drive_limit(st.vx_mps):
            continue   # the motors cannot give it (PINV+QP would miss it already at ~0.25 of the limit)
        n_met += 1
        a = alloc.allocate(demand, st, invert=False)
        assert a.status == "exact", (name, demand, a.message, a.residual)
        np.testing.assert_allclose(P_b() @ a.f_xy, demand, atol=1e-3 * (1 + np.abs(demand).max()) * 1e-2)
        assert np.all(a.friction_use <= 1 + 1e-9)
        assert np.all(_motor_force(a, st) <= alloc.model.drive_limit(st.vx_mps) * (1 + 1e-9) + DRIVE_TOL_N)
        np.testing.assert_allclose(a.fz_n, _model_loads(a, st), rtol=0, atol=1e-6)
        assert np.isclose(a.fz_n.sum(), MG)
    assert n_met >= 30


def P_b():
    from core.vehicle import b_matrix

    return b_matrix(P)


@pytest.mark.parametrize("name", NAMES)
def test_limits_hold_for_infeasible_demands(allocators, name):
    """At 1.2-1.6 g no allocator leaves its limits; the residual is nonzero and reported."""
    alloc = allocators[name]
    rng = np.random.default_rng(5)
    for demand, st in _random_cases(rng, 25, 1.6):
        if np.hypot(*demand[:2]) < 1.2 * st.mu * MG:
            continue
        a = alloc.allocate(demand, st, invert=False)
        assert a.status == "saturated", (name, a.status, a.message)
        assert np.all(a.friction_use <= 1 + 1e-6), (name, a.friction_use)
        assert np.all(a.fz_n >= -1e-6)
        # interior point: ~1e-7 relative
        assert np.all(_motor_force(a, st) <= alloc.model.drive_limit(st.vx_mps) * (1 + 1e-6) + DRIVE_TOL_N)
        assert np.linalg.norm(a.residual[:2]) > 0.1 * st.mu * MG


def test_drive_limit_bounds_traction():
    """Full throttle at 40 m/s: each wheel's F_x is capped at P/v_x = 900 N (eq 40f, Appendix 3)."""
    st = VehicleState(40.0, 0.0, 0.0, 1.0)
    for name in ("pinv-qp", "qp12", "socp", "causal"):
        a = make_allocator(name, P).allocate([0.8 * MG, 0.0, 0.0], st, invert=False)
        assert a.status == "saturated"
        np.testing.assert_allclose(a.fx_n, 36000.0 / 40.0, rtol=1e-6)
    # without motor limits the same demand is met
    a = make_allocator("qp12", P, limits="friction").allocate([0.8 * MG, 0.0, 0.0], st, invert=False)
    assert a.status == "exact"


# ----------------------------------------------------------------------------------------------
# Symmetry
# ----------------------------------------------------------------------------------------------
MIRROR = [1, 0, 3, 2]


@pytest.mark.parametrize("name", NAMES + ("qp5", "qp8"))
def test_mirror_symmetry(name):
    """Mirroring the demand (F_x, -F_y, -M_z) and the state mirrors the allocation (1l <-> 1r, F_y -> -F_y)."""
    alloc = make_allocator(name, P)
    rng = np.random.default_rng(3)
    for demand, st in _random_cases(rng, 12, 1.3):
        a = alloc.allocate(demand, st, invert=True)
        b = alloc.allocate(demand * np.array([1, -1, -1]), st.mirrored(), invert=True)
        scale = 1e-6 * MG
        np.testing.assert_allclose(b.fx_n, a.fx_n[MIRROR], atol=scale)
        np.testing.assert_allclose(b.fy_n, -a.fy_n[MIRROR], atol=scale)
        np.testing.assert_allclose(b.residual, a.residual * np.array([1, -1, -1]), atol=scale)
        np.testing.assert_allclose(b.steer_rad, -a.steer_rad[MIRROR], atol=1e-7)
        assert a.status == b.status
        np.testing.assert_allclose(b.torque_nm, a.torque_nm[MIRROR], atol=1e-4)


# ----------------------------------------------------------------------------------------------
# The polygon
# ----------------------------------------------------------------------------------------------
def test_polygon_geometry():
    """Inscribed: vertices on the unit circle; circumscribed: facets tangent; a facet faces sideways (even N)."""
    for n in (4, 6, 12, 7):
        c, d = friction_polygon(n, "inscribed")
        np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1.0)
        np.testing.assert_allclose(d, math.cos(math.pi / n))
        if n % 2 == 0:
            assert np.any(np.all(np.isclose(c, [0.0, 1.0]), axis=1)) and np.any(np.all(np.isclose(c, [0.0, -1.0]), axis=1))
        # symmetric about the x axis
        mirrored = c * [1, -1]
        assert all(np.any(np.all(np.isclose(c, m), axis=1)) for m in mirrored)
        _, d2 = friction_polygon(n, "circumscribed")
        np.testing.assert_allclose(d2, 1.0)
    with pytest.raises(AllocationError):
        friction_polygon(2)
    with pytest.raises(AllocationError):
        friction_polygon(6, "tangent")


@pytest.mark.parametrize("n", [4, 6, 8, 12, 24])
def test_polygon_lateral_loss_is_one_minus_cos_pi_over_n(n):
    """Pure cornering at the limit, F* = (0, mu m g, 0) at rest speed (no resistance): the exact circle
    meets it, the inscribed N-gon with a sideways facet reaches exactly cos(pi/N) of it."""
    st = VehicleState(0.0, 0.0, 0.0, 1.0)
    demand = [0.0, MG, 0.0]
    qp = make_allocator(f"qp{n}", P).allocate(demand, st, invert=False)
    assert qp.status == "saturated"
    loss = qp.residual[1] / MG
    assert loss == pytest.approx(1 - math.cos(math.pi / n), rel=1e-6, abs=1e-9)
    assert abs(qp.residual[0]) < 1e-6 * MG and abs(qp.residual[2]) < 1e-6 * MG
    socp = make_allocator("socp", P).allocate(demand, st, invert=False)
    assert abs(socp.residual[1]) < 1e-5 * MG
    circ = make_allocator(f"qp{n}", P, polygon="circumscribed").allocate(demand, st, invert=False)
    assert abs(circ.residual[1]) < 1e-6 * MG
    np.testing.assert_allclose(circ.friction_use, 1.0, atol=1e-6)


def test_circumscribed_polygon_reports_friction_use_above_one():
    """Braking past the limit along a vertex of the circumscribed hexagon: the plan asks each tyre
    for 1/cos(pi/6) = 1.155 of its circle, and friction_use says so."""
    st = VehicleState(0.0, 0.0, 0.0, 1.0)
    a = make_allocator("qp6", P, polygon="circumscribed").allocate([-1.5 * MG, 0.0, 0.0], st, invert=True)
    np.testing.assert_allclose(a.friction_use, 1 / math.cos(math.pi / 6), rtol=1e-6)
    assert np.all(a.commands.saturated)
    inscribed = make_allocator("qp6", P).allocate([-1.5 * MG, 0.0, 0.0], st, invert=False)
    np.testing.assert_allclose(inscribed.friction_use, 1.0, rtol=1e-6)   # a vertex of the inscribed one is on the circle


def test_qpn_approaches_socp():
    """The QP(N) optimum tends to the exact-circle optimum: the gap shrinks with N."""
    rng = np.random.default_rng(8)
    socp = make_allocator("socp", P)
    gaps = {n: [] for n in (6, 12, 24, 48)}
    qps = {n: make_allocator(f"qp{n}", P) for n in gaps}
    for demand, st in _random_cases(rng, 15, 1.3):
        ref = socp.allocate(demand, st, invert=False).achieved
        for n, q in qps.items():
            gaps[n].append(np.abs(q.allocate(demand, st, invert=False).achieved - ref).max())
    worst = [max(gaps[n]) for n in gaps]
    assert all(a > b for a, b in zip(worst, worst[1:])), worst
    assert worst[-1] < 2 * (1 - math.cos(math.pi / 48)) * 1.6 * MG


# ----------------------------------------------------------------------------------------------
# Optimality certificates and cross-backend agreement
# ----------------------------------------------------------------------------------------------
def _mixed_cases(seed):
    rng = np.random.default_rng(seed)
    return _random_cases(rng, 10, 0.5) + _random_cases(rng, 10, 1.0) + _random_cases(rng, 10, 1.6)


@pytest.mark.parametrize("name", ["pinv-qp", "qp6", "qp12"])
@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_qp_solutions_satisfy_kkt(name, backend, allocators, osqp_allocators):
    """Each QP answer (both backends) is feasible and stationary with sign-correct multipliers (NNLS),
    also in the null space of B where only the friction-use term decides the split."""
    alloc = allocators[name] if backend == "daqp" else osqp_allocators[name]
    n_ok = 0
    for demand, st in _mixed_cases(21):
        a = alloc.allocate(demand, st, invert=False)
        if backend == "osqp" and a.status == "inaccurate":
            continue        # OSQP stopped without a polished active set and says so (see the next test)
        assert a.status in ("exact", "saturated"), a.message
        n_ok += 1
        d = alloc.data(demand, st)
        x = a.extra["rho_n"] / alloc.s if name == "pinv-qp" else a.f_xy / alloc.s
        rep = kkt_residuals(d["H"], d["f"], d["A"], d["bu"], d["lb"], d["ub"], x, active_tol=1e-6, w=d["w"], M=d["M"])
        assert rep.primal_violation < (1e-9 if backend == "daqp" else 1e-6), rep   # 1e-6 scaled = 2.7 mN
        assert rep.stationarity < 1e-6, rep
        assert rep.stationarity_split < 1e-4, rep     # the per-wheel split, on its own scale
    # OSQP ends without a polished active set on 8-10 of these 30 (4-5 with the paper's body-frame drive
    # bound: the wheel-frame bound's rows and its re-solves after a cut give ADMM more chances to stop early)
    assert n_ok >= (30 if backend == "daqp" else 18)


@pytest.mark.parametrize("name", ["pinv-qp", "qp6", "qp12"])
def test_per_wheel_split_agrees_across_backends(name, allocators, osqp_allocators):
    """Where OSQP (slack form, polished) reports success its per-wheel forces equal DAQP's, not just
    the total: within 0.05 N on every wheel (measured ~1e-5 N typical, ~1e-3 N at saturation). At
    and beyond the friction limit OSQP may stop without a polished active set; it then says
    ``inaccurate`` (its split can be off by ~100 N), which must stay the minority here."""
    worst, n_ok = 0.0, 0
    cases = _mixed_cases(33)
    for demand, st in cases:
        a = allocators[name].allocate(demand, st, invert=False)
        b = osqp_allocators[name].allocate(demand, st, invert=False)
        assert a.ok
        if b.ok:
            n_ok += 1
            worst = max(worst, np.abs(a.f_xy - b.f_xy).max())
        else:
            assert b.status == "inaccurate", b.message
    assert worst < 0.05, worst
    assert n_ok >= 0.75 * len(cases)


def test_osqp_public_api_path_matches_fast_path():
    """The OSQP backend's direct extension calls and the public OSQP.update/solve give the same answers."""
    fast = make_allocator("qp12", P, backend="osqp")
    slow = make_allocator("qp12", P, backend="osqp", solver_settings={"fast_path": False})
    for demand, st in _mixed_cases(5)[:12]:
        a = fast.allocate(demand, st, invert=False)
        b = slow.allocate(demand, st, invert=False)
        assert a.status == b.status
        np.testing.assert_allclose(a.f_xy, b.f_xy, atol=1e-9)


def test_socp_certified_and_matches_qp_for_interior_demands(allocators):
    """Clarabel's conic KKT certificate holds and every answer is polished (Newton on the active
    set, checked); when no friction limit binds the SOCP and QP(12) coincide."""
    socp, qp = allocators["socp"], allocators["qp12"]
    for demand, st in _mixed_cases(44):
        a = socp.allocate(demand, st, invert=False)
        assert a.ok, a.message
        assert socp.certify(demand, st).worst < 1e-6
        assert a.extra["polish"]["ok"] and a.extra["polish"]["stationarity_null"] < 1e-5
        if a.status == "exact" and a.friction_use.max() < 0.9:
            b = qp.allocate(demand, st, invert=False)
            # 0.05 N: where a drive bound binds, QP(12) meets it to its cuts' tolerance (0.3 N of F_L),
            # the polished SOCP exactly
            np.testing.assert_allclose(a.f_xy, b.f_xy, atol=5e-2)


def test_pinv_qp_is_the_weighted_pseudo_inverse_when_unconstrained(allocators):
    """Algorithm 1 step 1 (eq 33) computed independently: F0 = W^-1 B'(B W^-1 B')^-1 F*, W = diag(1/(mu F_z)^2)."""
    from core.vehicle import b_matrix

    b = b_matrix(P)
    st = VehicleState(20.0, 0.0, 0.1, 1.0)
    demand = np.array([1500.0, 2500.0, 300.0])
    fz = np.array(VM.loads(demand[0] / P.mass_kg, demand[1] / P.mass_kg)).ravel()     # eq 31 with eq 40d's loads
    winv = np.repeat(fz, 2) ** 2
    f0 = winv * (b.T @ np.linalg.solve((b * winv) @ b.T, demand))
    a = allocators["pinv-qp"].allocate(demand, st, invert=False)
    np.testing.assert_allclose(a.f_xy, f0, atol=1e-3)
    q = allocators["qp12"].allocate(demand, st, invert=False)     # same cost, no active constraint
    np.testing.assert_allclose(q.f_xy, f0, atol=1e-3)


def test_causal_longitudinal_split_follows_the_gamma_rule(allocators):
    """F_x,i / F_x* are the eq (22) shares with gamma from eq (25) at the kinematic front steer."""
    st = VehicleState(25.0, 0.3, 0.25, 1.0)
    demand = np.array([-4000.0, 3000.0, 200.0])
    a = allocators["causal"].allocate(demand, st, invert=False)
    assert a.status == "exact"
    g0, g1, g2 = a.extra["gamma"].ravel()
    share = np.array([g0 * (1 - g1), g0 * g1, (1 - g0) * (1 - g2), (1 - g0) * g2])
    np.testing.assert_allclose(a.fx_n, share * demand[0], rtol=1e-9)
    ax, ay = demand[0] / P.mass_kg, demand[1] / P.mass_kg      # the allocators' default load model (eq 40d)
    fz = np.array(VM.loads(ax, ay)).ravel()
    ref = causal.ratio_function()(ax, ay, fz, a.extra["delta_front_rad"], 0.0, causal.GAMMA0_EPS)
    np.testing.assert_allclose(a.extra["gamma"].ravel(), np.array(ref).ravel(), rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# Bad input: a status and a best-effort allocation, never an exception
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_bad_input_gives_status_not_exception(allocators, name):
    alloc = allocators[name]
    st = VehicleState(20.0, 0.0, 0.1, 1.0)
    a = alloc.allocate([np.nan, 3000.0, 100.0], st)
    assert a.status == "invalid_input" and "nan_demand" in a.input_issues
    assert np.all(np.isfinite(a.f_xy)) and abs(a.achieved[1] - 3000.0) < 1.0    # the finite part is met
    a = alloc.allocate([1000.0, 2000.0, 0.0], VehicleState(20.0, 0.0, 0.1, 0.0))
    assert a.status == "invalid_input" and "nonpositive_mu" in a.input_issues
    np.testing.assert_array_equal(a.f_xy, 0.0)
    np.testing.assert_allclose(a.residual, [1000.0, 2000.0, 0.0])
    a = alloc.allocate([1000.0, 2000.0, 0.0], VehicleState(20.0, 0.0, 0.1, -0.5))
    assert a.status == "invalid_input" and np.all(a.f_xy == 0)
    a = alloc.allocate([1000.0, 2000.0, 0.0], VehicleState(20.0, 0.0, 0.1, float("nan")))
    assert a.status == "invalid_input"
    est = (3000.0, -200.0, 2500.0, 2600.0)
    a = alloc.allocate([1000.0, 2000.0, 0.0], VehicleState(20.0, 0.0, 0.1, 1.0, fz_n=est))
    assert a.status == "invalid_input" and "negative_load" in a.input_issues
    assert np.all(np.isfinite(a.f_xy)) and abs(a.fx_n[1]) < 1e-6 and abs(a.fy_n[1]) < 1e-6   # that wheel gets nothing
    a = alloc.allocate([5.0 * MG, 5.0 * MG, 1e5], st)          # absurdly infeasible
    assert a.status == "saturated" and np.all(a.friction_use <= 1 + 1e-6)
    a = alloc.allocate([1000.0, 0.0, 0.0], VehicleState(float("nan"), 0.0, 0.0, 1.0))
    assert a.status == "invalid_input" and np.all(np.isfinite(a.f_xy))
    with pytest.raises(AllocationError):
        alloc.allocate([1.0, 2.0], st)


def test_external_load_estimate_is_used(allocators):
    """With fz_n given, the friction limits are mu F_z,i of the estimate, whatever the forces."""
    est = (1000.0, 4000.0, 1000.0, 4000.0)
    st = VehicleState(20.0, 0.0, 0.0, 1.0, fz_n=est)
    a = allocators["socp"].allocate([0.0, 1.5 * MG, 0.0], st, invert=False)
    np.testing.assert_allclose(a.fz_n, est)
    np.testing.assert_allclose(np.hypot(a.fx_n, a.fy_n), est, rtol=1e-6)


def test_zero_demand_zero_forces(allocators):
    for _name, alloc in allocators.items():
        a = alloc.allocate([0.0, 0.0, 0.0], VehicleState(15.0, 0.0, 0.0, 1.0))
        assert a.status == "exact"
        np.testing.assert_allclose(a.f_xy, 0.0, atol=1e-6)


def test_result_is_frozen(allocators):
    a = allocators["qp12"].allocate([1000.0, 0.0, 0.0], VehicleState(15.0, 0.0, 0.0, 1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.status = "exact"
    with pytest.raises(ValueError):
        a.fx_n[0] = 1.0


def test_unknown_names():
    with pytest.raises(AllocationError):
        make_allocator("qp2", P)
    with pytest.raises(AllocationError):
        make_allocator("lp", P)
    with pytest.raises(AllocationError):
        make_allocator("qp12", P, backend="cvxgen")
