"""Motion controller and reference (safety paper section 4, eqs 13-26).

Physics against physics: Proposition 4.1's claims on the scalar error system (18), the
linear-regime dynamics (eqs 23-26) against a simulated step, the feedforward (14) and the
input-output linearisation (16) against the model's own equations of motion, and the
path-following reference against the track's geometry.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from core import vehicle
from core.control import (
    ControlError,
    PathFollowingReference,
    ReferenceOptions,
    SlidingModeController,
    SpeedProfile,
    TrackTable,
    law,
    linear_regime,
    lipschitz_eps_bound,
    point_mass_profile,
    reaching_margin,
)
from core.params import load_vehicle
from core.track import load_track

SF = load_vehicle("safety2014")
G = SF.controller
GAINS = {j: (G.k_a[i], G.k_eta[i], G.epsilon[i]) for i, j in enumerate(("x", "y", "psi"))}


def simulate_scalar(k_a, k_eta, eps, e0, eta0, dist, t_end, h=5e-4, integrator="conditional"):
    """RK4 on the scalar error system (18) under the law (19): e' = Delta_a + D(t, e).

    The law is :func:`core.control.law` (checked against this scalar copy at the start, so the test
    exercises the package's law while the loop runs on plain floats). ``integrator='naive'``
    replaces (19c) by a plain integrator eta' = e (a negative control).
    Returns t, e, eta, sigma arrays.
    """
    for e_, eta_ in ((0.3 * eps, 0.1 * eps / k_eta), (5 * eps, -eps / k_eta), (-3 * eps, 0.0)):
        da, etad, sg = law(e_, eta_, k_a, k_eta, eps)
        s_ = min(1.0, max(-1.0, (e_ + k_eta * eta_) / eps))
        assert (float(da), float(etad), float(sg)) == pytest.approx((-k_a * s_, -k_eta * eta_ + eps * s_, e_ + k_eta * eta_))
    naive = integrator == "naive"

    def f(t, e, eta):
        s = min(1.0, max(-1.0, (e + k_eta * eta) / eps))
        return -k_a * s + dist(t, e), (e if naive else -k_eta * eta + eps * s)

    n = int(round(t_end / h))
    es, etas = np.empty(n + 1), np.empty(n + 1)
    e, eta = float(e0), float(eta0)
    es[0], etas[0] = e, eta
    for i in range(n):
        t = i * h
        a1, b1 = f(t, e, eta)
        a2, b2 = f(t + h / 2, e + h / 2 * a1, eta + h / 2 * b1)
        a3, b3 = f(t + h / 2, e + h / 2 * a2, eta + h / 2 * b2)
        a4, b4 = f(t + h, e + h * a3, eta + h * b3)
        e += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        eta += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        es[i + 1], etas[i + 1] = e, eta
    t = np.arange(n + 1) * h
    return t, es, etas, es + k_eta * etas


# ---------------------------------------------------------------------------------------------
# Proposition 4.1
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("channel", ["x", "y", "psi"])
def test_claim1_integrator_stays_in_its_bound(channel):
    """|eta(0)| <= eps/k_eta implies |eta(t)| <= eps/k_eta, whatever the disturbance (claim 1).

    The disturbance is large enough to drive the error far outside the boundary layer, so the
    integrator is pushed against its bound (max |eta| k_eta / eps reaches 0.99) and never crosses it.
    """
    k_a, k_eta, eps = GAINS[channel]
    bound = eps / k_eta
    ratios = []
    for eta0, dist in ((bound, lambda t, e: 3 * k_a * math.sin(0.7 * t)),
                       (-bound, lambda t, e: 2 * k_a),
                       (0.0, lambda t, e: -5 * k_a * math.copysign(1.0, math.sin(2 * t)))):
        _, e, eta, _ = simulate_scalar(k_a, k_eta, eps, 4 * eps, eta0, dist, 8.0)
        ratios.append(np.max(np.abs(eta)) / bound)
    assert max(ratios) <= 1 + 1e-9
    assert max(ratios) > 0.99, "the test must push eta against its bound"


def test_claim1_fails_for_a_plain_integrator():
    """Negative control: replacing (19c) by eta' = e lets eta wind up far past eps/k_eta."""
    k_a, k_eta, eps = GAINS["psi"]
    _, _, eta, _ = simulate_scalar(k_a, k_eta, eps, 4 * eps, 0.0, lambda t, e: 2 * k_a, 4.0,
                                   integrator="naive")
    assert np.max(np.abs(eta)) > 10 * eps / k_eta


@pytest.mark.parametrize("dt", [1e-2, 0.3, 2.0])
def test_claim1_holds_for_the_discrete_controller(dt):
    """The controller's exact ZOH discretisation keeps |eta| <= eps/k_eta for any step."""
    ctl = SlidingModeController(SF)
    rng = np.random.default_rng(3)
    bound = np.array(G.epsilon) / np.array(G.k_eta)
    worst = 0.0
    n = int(math.ceil(6.0 / dt))  # a held large error for 6 s (> 4 time constants 1/k_eta), then noise
    errors = [np.array([5.0, -4.0, 1.0])] * n + [rng.normal(0, 5, 3) for _ in range(200)]
    for e in errors:
        v = e + [20, 0, 0]
        ctl.update(v, [20, 0, 0], [0, 0, 0], dt)
        worst = max(worst, float(np.max(np.abs(ctl.eta) / bound)))
    assert worst <= 1 + 1e-12
    assert worst > 0.9


def test_reaching_condition_of_table_a1():
    """Eq (20), k_a > D_bar + 2 k_eta eps: Table A1 leaves D_bar < 3.36 m/s^2 (y), 1.73 rad/s^2 (psi)
    and fails even for D = 0 on the x channel (2 k_eta eps = 7.48 > k_a = 2.9)."""
    assert reaching_margin(*GAINS["x"]) == pytest.approx(2.9 - 2 * 2.2 * 1.7)
    assert reaching_margin(*GAINS["x"]) < 0
    assert reaching_margin(*GAINS["y"]) == pytest.approx(3.36)
    assert reaching_margin(*GAINS["psi"]) == pytest.approx(1.732)


@pytest.mark.parametrize("channel", ["y", "psi"])
def test_claim2_error_reaches_the_2eps_band(channel):
    """For |D| <= D_bar with k_a > D_bar + 2 k_eta eps (eq 20), the state reaches in finite time
    |e| <= 2 eps with |sigma| <= eps (the boundary layer) and stays there (claim 2, set Xi of eq 21)."""
    k_a, k_eta, eps = GAINS[channel]
    d_bar = 0.9 * reaching_margin(k_a, k_eta, eps)

    def dist(t, e):  # bounded, non-Lipschitz in time (switching) and state-dependent
        return d_bar * (0.6 * math.copysign(1.0, math.sin(3.0 * t)) + 0.4 * math.tanh(5 * e))

    e0 = 12 * eps
    t, e, eta, sigma = simulate_scalar(k_a, k_eta, eps, e0, 0.0, dist, 12.0)
    inside = (np.abs(e) <= 2 * eps + 1e-9) & (np.abs(sigma) <= eps + 1e-9)
    assert not inside[0]
    k = int(np.argmax(inside))
    assert inside[k:].all(), "once in Xi the state must stay there"
    # Reaching time bound from sigma sigma' <= -(k_a - D_bar - 2 k_eta eps)|sigma| outside the layer.
    t_bound = (abs(e0) - eps) / (k_a - d_bar - 2 * k_eta * eps)
    assert t[k] <= t_bound + 1e-3
    # The band is not trivially wide: the disturbance keeps the error well away from zero.
    assert np.max(np.abs(e[k:])) > 0.05 * eps


def test_claim2_fails_when_the_disturbance_exceeds_the_gain():
    """Negative control: a constant D above k_a cannot be rejected (the law is bounded by k_a)."""
    k_a, k_eta, eps = GAINS["psi"]
    _, e, _, _ = simulate_scalar(k_a, k_eta, eps, 0.0, 0.0, lambda t, e: 1.2 * k_a, 6.0)
    assert abs(e[-1]) > 10 * eps


def test_claim3_constant_disturbance_is_rejected():
    """A constant disturbance (Lipschitz, L = 0) with eps below the bound of eq (22): e -> 0, and the
    integrator holds the disturbance: k_a k_eta eta / eps -> D (the PI interpretation, eqs 23-24)."""
    k_a, k_eta, eps = GAINS["psi"]
    assert eps < lipschitz_eps_bound(k_a, k_eta, 0.0)
    d = 0.8 * reaching_margin(k_a, k_eta, eps)
    _, e, eta, _ = simulate_scalar(k_a, k_eta, eps, 3 * eps, 0.0, lambda t, e: d, 6.0)
    assert abs(e[-1]) < 1e-6
    assert k_a * k_eta * eta[-1] / eps == pytest.approx(d, rel=1e-5)


# ---------------------------------------------------------------------------------------------
# Linear regime (eqs 23-26)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("channel", ["x", "y", "psi"])
def test_linear_regime_matches_eq25(channel):
    """Inside the boundary layer the nonlinear law is the PI loop of eq (25): a simulated step
    response equals expm(A t) of lambda^2 + (k_a/eps) lambda + k_a k_eta/eps = 0 (eq 26 with its
    constant term corrected). The printed eq (26), constant term k_a/eps, is far off."""
    k_a, k_eta, eps = GAINS[channel]
    lin = linear_regime(k_a, k_eta, eps)
    e0 = -0.5 * eps
    t, e, eta, sigma = simulate_scalar(k_a, k_eta, eps, e0, 0.0, lambda t, e: 0.0, 6.0)
    assert np.max(np.abs(sigma)) <= eps  # the whole response stays linear
    pred = np.array([(expm(lin["A"] * tk) @ [0.0, e0])[1] for tk in t[::50]])
    assert np.max(np.abs(pred - e[::50])) < 1e-6 * eps
    a_printed = np.array([[0.0, 1.0], [-k_a / eps, -k_a / eps]])
    printed = np.array([(expm(a_printed * tk) @ [0.0, e0])[1] for tk in t[::50]])
    assert np.max(np.abs(printed - e[::50])) > 0.01 * eps
    assert np.allclose(np.poly(lin["A"]), lin["coeffs"])
    assert lin["omega_n"] ** 2 == pytest.approx(k_a * k_eta / eps)


def test_linear_regime_numbers_of_table_a1():
    """omega_n, zeta of Table A1's gains: x 1.94 rad/s, 0.44; y 1.77, 1.26; psi 7.59, 1.22."""
    want = {"x": (1.937, 0.439), "y": (1.767, 1.260), "psi": (7.589, 1.224)}
    for j, (wn, z) in want.items():
        lin = linear_regime(*GAINS[j])
        assert lin["omega_n"] == pytest.approx(wn, abs=2e-3)
        assert lin["zeta"] == pytest.approx(z, abs=2e-3)


# ---------------------------------------------------------------------------------------------
# Feedforward and linearisation against the equations of motion
# ---------------------------------------------------------------------------------------------

def _rigid_body():
    """v' of eq (12a) with the generalised force F as the input, from core.vehicle."""
    v = ca.SX.sym("v", 3)
    f = ca.SX.sym("f", 3)
    return ca.Function("acc", [v, f], [vehicle.body_accelerations(v[0], v[1], v[2], f, SF)])


def test_linearisation_gives_e_dot_equal_delta_a():
    """With F from eq (16) the model's own dynamics give e' = v' - v_r' = Delta_a exactly (eq 17, D = 0)."""
    acc = _rigid_body()
    rng = np.random.default_rng(7)
    ctl = SlidingModeController(SF)
    for _ in range(50):
        v = rng.normal([20, 0, 0], [5, 2, 0.5])
        v_r = rng.normal([20, 0, 0], [5, 2, 0.5])
        v_r_dot = rng.normal(0, 3, 3)
        ctl.eta = rng.uniform(-1, 1, 3) * np.array(G.epsilon) / np.array(G.k_eta)
        out = ctl.update(v, v_r, v_r_dot, 0.0)
        vdot = np.asarray(acc(v, out.force)).ravel()
        np.testing.assert_allclose(vdot - v_r_dot, out.delta_a, atol=1e-9)
        assert np.any(np.abs(out.delta_a) > 0.1)


def test_feedforward_alone_tracks_an_exact_model():
    """D = 0 (the ideal case before eq 14): F = F_r makes v follow a smooth v_r exactly."""
    acc = _rigid_body()
    ctl = SlidingModeController(SF, feedback=False)

    def v_r(t):
        return np.array([20 + 2 * math.sin(0.5 * t), 1.0 * math.sin(1.3 * t), 0.3 * math.sin(0.9 * t)])

    def v_r_dot(t):
        return np.array([math.cos(0.5 * t), 1.3 * math.cos(1.3 * t), 0.27 * math.cos(0.9 * t)])

    def f(t, v):
        return np.asarray(acc(v, ctl.update(v, v_r(t), v_r_dot(t), 0.0).force)).ravel()

    v, h = v_r(0.0), 1e-3
    err = 0.0
    for i in range(4000):
        t = i * h
        k1 = f(t, v)
        k2 = f(t + h / 2, v + h / 2 * k1)
        k3 = f(t + h / 2, v + h / 2 * k2)
        k4 = f(t + h, v + h * k3)
        v = v + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        err = max(err, float(np.max(np.abs(v - v_r(t + h)))))
    assert err < 1e-8
    # ... and is not trivially zero: the resistance and g(v) terms matter.
    ff = ctl.feedforward(v_r(1.0), v_r_dot(1.0))
    assert abs(ff[0] - SF.mass_kg * (v_r_dot(1.0)[0] - v_r(1.0)[1] * v_r(1.0)[2])) > 50.0


def test_controller_rejects_an_initial_integrator_outside_the_bound():
    with pytest.raises(ControlError, match="eta"):
        SlidingModeController(SF, eta=np.array([1.0, 0.0, 0.0]))


# ---------------------------------------------------------------------------------------------
# Reference generation
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dlc():
    return load_track("dlc")


@pytest.fixture(scope="module")
def l90():
    return load_track("l90")


@pytest.mark.parametrize("name", ["dlc", "l90"])
def test_track_table_projection_matches_the_track(name, dlc, l90):
    """The fast local projection agrees with Track.project (and inverts Track.to_world)."""
    tr = dlc if name == "dlc" else l90
    tab = TrackTable(tr)
    rng = np.random.default_rng(1)
    s = rng.uniform(1.0, tr.length_m - 1.0, 200)
    n = rng.uniform(-1.5, 1.5, 200)
    x, y = tr.to_world(s, n)
    for k in range(200):
        sk, nk = tab.project(float(x[k]), float(y[k]), float(s[k] + rng.uniform(-3, 3)))
        assert sk == pytest.approx(s[k], abs=1e-4)
        assert nk == pytest.approx(n[k], abs=1e-4)
    h, kap = tab.heading_curvature(100.0)
    p = tr.at(100.0)
    assert h == pytest.approx(float(p["heading_rad"]), abs=1e-9)
    assert kap == pytest.approx(float(p["curvature_1pm"]), abs=1e-9)


def test_point_mass_profile_on_l90(l90):
    """On the 40 m arc the speed is sqrt(a R); braking and accelerating never exceed a_max."""
    a = 0.6 * 9.81
    prof = point_mass_profile(l90, 25.0, a, a, a)
    mid = prof(l90.length_m / 2)
    assert mid == pytest.approx(math.sqrt(a * 40.0), rel=1e-6)
    assert prof(0.0) == pytest.approx(25.0)
    v = prof.v_mps
    ax = np.diff(v ** 2) / (2 * np.diff(prof.s_m))
    assert np.max(np.abs(ax)) <= a * (1 + 1e-9)
    assert np.max(np.abs(ax)) > 0.99 * a
    ay = v ** 2 * np.abs(l90.curvature_1pm)
    assert np.max(ay) <= a * (1 + 1e-9)


def test_reference_on_the_centre_line_is_the_nominal_motion(l90):
    """On the line with the path heading: v_cmd = [V, 0, V kappa(s+)] (zero slip); off the line to
    the left the yaw command turns right, toward the line."""
    V = 15.0
    ref = PathFollowingReference(l90, SpeedProfile.constant(V), ReferenceOptions())
    s = 100.0  # on the arc
    p = l90.at(s)
    ref.reset(float(p["heading_rad"]))
    v_cmd, *_ = ref.command(float(p["x_m"]), float(p["y_m"]), float(p["heading_rad"]))
    np.testing.assert_allclose(v_cmd, [V, 0.0, V / 40.0], atol=1e-6)
    xl, yl = l90.to_world(s, 0.5)
    v_left, *_ = ref.command(float(xl), float(yl), float(p["heading_rad"]))
    assert v_left[2] < V / 40.0 - 0.05
    # zero-yaw: the translation turns instead, the yaw command holds the initial heading
    ref_y = PathFollowingReference(l90, SpeedProfile.constant(V), ReferenceOptions(policy="zero-yaw"))
    ref_y.reset(0.0)
    v_y, *_ = ref_y.command(float(p["x_m"]), float(p["y_m"]), 0.0)
    lam = float(l90.at(s + V * 0.1)["heading_rad"])
    np.testing.assert_allclose(v_y, [V * math.cos(lam), V * math.sin(lam), 0.0], atol=1e-6)


def test_reference_model_derivative_is_exact(dlc):
    """v_r' = (v_cmd - v_r)/tau, and with a held command the next v_r follows the exact ZOH step."""
    ref = PathFollowingReference(dlc, SpeedProfile.constant(20.0), ReferenceOptions(model_time_constant_s=0.1))
    p = dlc.at(30.0)
    ref.reset(0.0)
    r0 = ref.update(float(p["x_m"]), float(p["y_m"]), 0.0, 0.0)       # initialises v_r = v_cmd
    np.testing.assert_allclose(r0.v_r_dot, 0.0)
    ref.v_r = r0.v_r + np.array([1.0, 0.2, -0.1])
    r1 = ref.update(float(p["x_m"]), float(p["y_m"]), 0.0, 0.01)
    np.testing.assert_allclose(r1.v_r_dot, (r1.v_cmd - r1.v_r) / 0.1)
    np.testing.assert_allclose(ref.v_r, r1.v_cmd + (r1.v_r - r1.v_cmd) * math.exp(-0.1))


def test_sideslip_window():
    o = ReferenceOptions(sideslip_rad=-0.2, sideslip_window_m=(70.0, 130.0))
    assert o.beta(100.0)[0] == pytest.approx(-0.2)
    assert o.beta(60.0) == (0.0, 0.0)
    b, db = o.beta(85.0)
    eps = 1e-6
    assert db == pytest.approx((o.beta(85.0 + eps)[0] - o.beta(85.0 - eps)[0]) / (2 * eps), rel=1e-5)


@pytest.mark.parametrize("kwargs, match", [
    ({"policy": "drift"}, "policy"),
    ({"lookahead_time_s": 0.0}, "lookahead_time_s"),
    ({"sideslip_rad": 0.1, "sideslip_window_m": (5.0, 1.0)}, "sideslip_window_m"),
    ({"policy": "zero-yaw", "sideslip_rad": 0.1, "sideslip_window_m": (1.0, 5.0)}, "zero-slip"),
])
def test_reference_options_are_validated(kwargs, match):
    with pytest.raises(ControlError, match=match):
        ReferenceOptions(**kwargs)


def test_speed_profile_is_validated():
    with pytest.raises(ControlError):
        SpeedProfile.constant(-1.0)
    with pytest.raises(ControlError):
        SpeedProfile(np.array([0.0, 0.0]), np.array([1.0, 2.0]))
