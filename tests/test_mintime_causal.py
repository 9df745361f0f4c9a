"""The causal allocation rule (mintime eqs 22, 25, 26) in core/causal.py."""
import math

import numpy as np
import pytest

from core import causal
from core.params import load_vehicle
from core.vehicle import VehicleModel

P = load_vehicle("mintime2014")
F = causal.causal_function(P)


def _eval(u_t, ax, ay, d1, d2=0.0, eps=causal.GAMMA0_EPS):
    t, g = F(u_t, ax, ay, d1, d2, eps)
    return np.array(t).ravel(), np.array(g).ravel()


def test_torques_sum_to_u_t_and_follow_eq22():
    rng = np.random.default_rng(1)
    for _ in range(20):
        u, ax, ay, d = rng.uniform(-2000, 2000), rng.uniform(-9, 5), rng.uniform(-9, 9), rng.uniform(-0.5, 0.5)
        t, (g0, g1, g2) = _eval(u, ax, ay, d)
        assert t.sum() == pytest.approx(u, rel=1e-12, abs=1e-9)
        assert t[1] == pytest.approx(u * g0 * g1)
        assert t[2] == pytest.approx(u * (1 - g0) * (1 - g2))


def test_left_right_ratios_are_eq26b_with_the_typo_fixed():
    g, a, b, h, c = P.gravity_mps2, P.cog_to_front_m, P.cog_to_rear_m, P.cog_height_m, P.track_width_m
    for ax, ay in [(-6.0, 4.0), (3.0, -7.0), (0.0, 9.0)]:
        _, (_, g1, g2) = _eval(500.0, ax, ay, 0.1)
        assert g1 == pytest.approx((g * b / 2 - h / 2 * ax + h * b / c * ay) / (g * b - h * ax), rel=1e-12)
        # rear axle load is proportional to g a + h a_x (eq 4), not g b + h a_x as printed
        assert g2 == pytest.approx((g * a / 2 + h / 2 * ax + h * a / c * ay) / (g * a + h * ax), rel=1e-12)


def test_straight_line_is_the_ideal_braking_distribution():
    """Remark 4.2: delta = 0 gives gamma0 = F_zf / (F_zf + F_zr)."""
    g, a, b, h = P.gravity_mps2, P.cog_to_front_m, P.cog_to_rear_m, P.cog_height_m
    for ax in (-9.0, -4.0, -1.0, 1.0, 4.0):
        _, (g0, g1, g2) = _eval(-800.0, ax, 0.0, 0.0)
        assert g0 == pytest.approx((g * b - h * ax) / (g * (a + b)), rel=2e-3)
        assert g1 == pytest.approx(0.5) and g2 == pytest.approx(0.5)


def test_rule_reproduces_lemma_4_1_at_the_friction_limit():
    """With every tyre force along phi at mu F_z (eq 24a), T_i = r F_Li is what the rule returns."""
    vm = VehicleModel(P)
    mu = 1.0
    for phi, d1 in [(math.radians(200), 0.15), (math.radians(120), 0.1), (math.radians(60), 0.05), (math.radians(-30), -0.1)]:
        amag = 9.0
        ax, ay = amag * math.cos(phi), amag * math.sin(phi)
        fz = np.array(vm.loads(ax, ay)).ravel()
        delta = np.array([d1, d1, 0.0, 0.0])
        fl = mu * fz * (np.cos(delta) * math.cos(phi) + np.sin(delta) * math.sin(phi))
        t_lemma = P.wheel_radius_m * fl
        t, _ = _eval(t_lemma.sum(), ax, ay, d1, 0.0, 1e-6)
        np.testing.assert_allclose(t, t_lemma, rtol=2e-3, atol=0.5)


def test_rear_steer_generalisation_reduces_to_the_paper_and_matches_lemma():
    vm = VehicleModel(P)
    phi, d1, d2 = math.radians(150), 0.12, -0.08
    ax, ay = 8 * math.cos(phi), 8 * math.sin(phi)
    fz = np.array(vm.loads(ax, ay)).ravel()
    delta = np.array([d1, d1, d2, d2])
    t_lemma = P.wheel_radius_m * fz * np.cos(delta - phi)
    t, _ = _eval(t_lemma.sum(), ax, ay, d1, d2, 1e-6)
    np.testing.assert_allclose(t, t_lemma, rtol=2e-3, atol=0.5)


def test_pole_is_smooth_bounded_and_exact_where_unclipped():
    ay, d1 = 8.0, 0.1
    axs = np.linspace(-1.0, 0.0, 20001)  # crosses the pole: D = 0 <=> ax (cos d + F_zr/F_zf) = -ay sin d
    fn = F.map(axs.size)
    g_prod = np.array(fn(100.0, axs, ay, d1, 0.0, causal.GAMMA0_EPS)[1])[0]
    g_paper = np.array(fn(100.0, axs, ay, d1, 0.0, 0.0)[1])[0]  # unregularised quotient, clipped
    assert np.all(np.abs(g_prod) <= 1.0) and np.all(np.abs(g_paper) <= 1.0 + 1e-12)
    # the paper's clip jumps from +1 to -1 between two grid points; the production rule moves little
    assert np.max(np.abs(np.diff(g_paper))) > 1.5
    assert np.max(np.abs(np.diff(g_prod))) < 0.01
    # where the paper's ratio is not clipped the production rule is the paper's rule
    free = np.abs(g_paper) < 0.95
    assert free.sum() > 1000
    np.testing.assert_allclose(g_prod[free], g_paper[free], atol=3e-3)
    # it passes through 0 at the pole (all torque to the rear, instead of +-inf)
    i_pole = int(np.argmax(np.abs(np.diff(g_paper))))
    assert abs(g_prod[i_pole]) < 0.05
    # wider passages (continuation) are smooth too and agree away from the pole
    g_wide = np.array(fn(100.0, axs, ay, d1, 0.0, 1.0)[1])[0]
    assert np.max(np.abs(np.diff(g_wide))) < 0.01
    np.testing.assert_allclose(g_wide[free], g_paper[free], atol=3e-3)


def test_ratios_from_torques_inverts_eq22():
    t, g = _eval(900.0, 4.0, -5.0, -0.1)
    g_back = causal.ratios_from_torques(t)
    np.testing.assert_allclose(g_back, g, rtol=1e-12)
    g0, g1, g2 = causal.ratios_from_torques(np.zeros((3, 4)))
    assert np.all(np.isnan(g0)) and np.all(np.isnan(g1))


def test_ratio_function_with_external_loads_matches():
    vm = VehicleModel(P)
    fz = np.array(vm.loads(-3.0, 6.0)).ravel()
    g_a = np.array(causal.ratio_function()(-3.0, 6.0, fz, 0.1, 0.0, causal.GAMMA0_EPS)).ravel()
    _, g_b = _eval(1.0, -3.0, 6.0, 0.1)
    np.testing.assert_allclose(g_a, g_b, rtol=1e-12)
