"""Trajectory.friction_coefficient: the mu the dashboard and the recordings draw circles with."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import circle_trajectory

from core.params import VehicleParams
from core.trajectory import Trajectory


def _with(traj: Trajectory, scenario: dict, **samples) -> Trajectory:
    return Trajectory(samples={**traj.samples, **samples}, scenario=scenario, stats=traj.stats, label=traj.label)


def test_scenario_mu_wins():
    t = circle_trajectory(p=VehicleParams().replace(mu_max=0.7))
    assert t.friction_coefficient() == pytest.approx(0.7)            # vehicle.mu_max of the scenario
    assert _with(t, {"mu": 0.55}).friction_coefficient() == 0.55      # an explicit road mu first
    assert _with(t, {"mu_true": 0.4, "mu_estimate": 1.0}).friction_coefficient() == 0.4  # closed loop


def test_mu_from_the_samples_inverts_the_friction_use():
    """eta^2 = |F|^2 / (mu F_z)^2 (circle_run builds it with mu = 0.7): the inversion gives 0.7 back."""
    t = _with(circle_trajectory(p=VehicleParams().replace(mu_max=0.7)), {"mu": None})
    assert t.friction_coefficient() == pytest.approx(0.7, rel=1e-9)
    # NaN samples are skipped
    fu = np.array(t["friction_use"])
    fu[:5] = np.nan
    assert _with(t, {}, friction_use=fu).friction_coefficient() == pytest.approx(0.7, rel=1e-9)


def test_no_force_no_scenario_gives_the_default():
    t = circle_trajectory()
    zero = np.zeros_like(t["fl_n"])
    t0 = _with(t, {}, fl_n=zero, fc_n=zero, friction_use=zero)
    assert t0.friction_coefficient(default=0.9) == 0.9


def test_scene_and_recording_agree():
    from app.recording import _infer_mu
    from app.scene import estimate_mu

    t = _with(circle_trajectory(p=VehicleParams().replace(mu_max=0.8)), {"mu": 0.8})
    assert estimate_mu(t) == _infer_mu(t, VehicleParams()) == 0.8
