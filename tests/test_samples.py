"""The Trajectory's sample fields built once (core.samples) and the named vector layouts (core.layout)."""
from __future__ import annotations

import numpy as np
import pytest

from core import vehicle
from core.closedloop import INPUT, STATE, STATE_NAMES
from core.layout import VectorLayout
from core.params import load_vehicle
from core.samples import torque_split_yaw_moment, trajectory_samples
from core.trajectory import SCALAR_FIELDS, WHEEL_FIELDS, Trajectory

P = load_vehicle("safety2014")


def _wheel_state(n, rng):
    steer = rng.uniform(-0.3, 0.3, (n, 4))  # every wheel its own steer (4wim-4ws-indep)
    fl = rng.uniform(-3000, 3000, (n, 4))
    fc = rng.uniform(-3000, 3000, (n, 4))
    return steer, fl, fc


def test_delta_mz_is_the_longitudinal_part_of_the_model_yaw_moment():
    """M_z of B W(delta) F_LC splits into Delta M_z (cos delta_i F_Li through the half track) plus the
    lateral-lever and cornering-force parts; each wheel's own steer counts."""
    rng = np.random.default_rng(1)
    steer, fl, fc = _wheel_state(50, rng)
    fx, fy = (np.asarray(a) for a in vehicle.rotate_to_body(fl, fc, steer))
    mz = np.array([float(vehicle.generalised_forces(fx[k], fy[k], P)[2]) for k in range(50)])
    chi_l, chi_c = vehicle.wheel_offsets(P)
    rest = (-np.sin(steer) * fc) @ chi_l + fy @ chi_c
    dmz = torque_split_yaw_moment(fl, steer, P)
    np.testing.assert_allclose(dmz + rest, mz, rtol=1e-12, atol=1e-9)
    # with left and right steers that differ, a per-axle steer gives another (wrong) moment
    c2 = P.track_width_m / 2
    per_axle = c2 * (np.cos(steer[:, 0]) * (fl[:, 1] - fl[:, 0]) + np.cos(steer[:, 2]) * (fl[:, 3] - fl[:, 2]))
    assert np.max(np.abs(per_axle - dmz)) > 10.0
    # right wheels pushing harder turn the car left (Remark 3.1's 'oversteering' sign)
    assert torque_split_yaw_moment(np.array([[0.0, 1000.0, 0.0, 1000.0]]), np.zeros((1, 4)), P)[0] == pytest.approx(
        2 * 1000.0 * c2)


def test_trajectory_samples_fill_every_field_consistently():
    rng = np.random.default_rng(2)
    n = 6
    steer, fl, fc = _wheel_state(n, rng)
    torque = P.wheel_radius_m * fl
    omega = rng.uniform(10, 50, (n, 4))
    fz = np.full((n, 4), 4000.0)
    one = np.linspace(0.0, 1.0, n)
    s = trajectory_samples(
        P, 0.9, t_s=one, s_m=10 * one, x_m=one, y_m=one, psi_rad=one, n_m=0 * one, vx_mps=20 + one,
        vy_mps=0.1 * one, yaw_rate_radps=0.2 * one, ax_mps2=one, ay_mps2=one, gen_n=rng.normal(size=(n, 3)),
        steer_rad=steer, torque_nm=torque, fz_n=fz, fl_n=fl, fc_n=fc, slip=0.01 * one[:, None] + 0 * fl,
        slip_angle_rad=0 * fl, omega_radps=omega,
    )
    assert set(s) == set(SCALAR_FIELDS) | set(WHEEL_FIELDS)
    Trajectory(samples=s)  # shapes accepted
    np.testing.assert_allclose(s["u_t_nm"], torque.sum(axis=1))
    np.testing.assert_allclose(s["power_w"], torque * omega)
    np.testing.assert_allclose(s["friction_use"], (fl**2 + fc**2) / (0.9 * fz) ** 2)
    np.testing.assert_allclose(np.hypot(s["fx_n_wheel"], s["fy_n_wheel"]), np.hypot(fl, fc))  # a rotation
    np.testing.assert_allclose(s["speed_mps"], np.hypot(20 + one, 0.1 * one))
    tf = torque[:, 0] + torque[:, 1]
    np.testing.assert_allclose(s["gamma1"], torque[:, 1] / tf)


def test_plant_state_layout_names_and_slices():
    assert STATE_NAMES == ("vx", "vy", "r", "omega_fl", "omega_fr", "omega_rl", "omega_rr", "x", "y", "psi")
    assert STATE.size == 10 and STATE["omega"] == slice(3, 7) and STATE.index("psi") == 9
    assert STATE.span("vx", "r") == slice(0, 3) and STATE.span("vx", "omega") == slice(0, 7)
    assert INPUT["steer"] == slice(4, 8)
    from core.plant import LAYOUT

    assert LAYOUT.element_names[: STATE.size] == STATE_NAMES  # the rich plant extends the design plant's state
    with pytest.raises(KeyError):
        STATE.index("omega")
    with pytest.raises(KeyError):
        STATE.span("psi", "vx")
    with pytest.raises(ValueError):
        VectorLayout((("a", 1), ("a", 2)))
