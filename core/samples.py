"""The Trajectory's sample fields, built once from the model's own functions.

The minimum-time solution (:mod:`core.mintime.output`) and the closed-loop simulation
(:mod:`core.closedloop`) both end with the same quantities per sample: the pose, the body
velocities and accelerations, the generalised force B F_xy and, per wheel, the steer, torque,
load, tyre forces in the wheel frame, slips and wheel speed. :func:`trajectory_samples` turns them
into every field of :data:`core.trajectory.SCALAR_FIELDS` and :data:`~core.trajectory.WHEEL_FIELDS`,
deriving the rest with :mod:`core.vehicle` and :mod:`core.causal` (no second copy of the physics):

* body-frame tyre forces F_xy,i = W(delta_i) [F_Li, F_Ci] (mintime eq 5, :func:`core.vehicle.rotate_to_body`);
* the yaw moment of the torque split, Delta M_z = sum_i chi_Li cos(delta_i) F_Li (mintime Fig. 5:
  the moment of the longitudinal tyre forces about the CoG through the track lever, each wheel
  with its own steer, so it is right for ``4wim-4ws-indep`` too; chi_L from
  :func:`core.vehicle.wheel_offsets`);
* u_T = sum T_i (eq 13), power T_i omega_i, friction use eta^2 = (F_L^2 + F_C^2) / (mu F_z)^2
  (mintime Fig. 11), the allocation ratios of eq (22) (the causal rule's own, or those implied by
  the torques, :func:`core.causal.ratios_from_torques`).
"""
from __future__ import annotations

import numpy as np

from . import vehicle
from .causal import ratios_from_torques
from .params import VehicleParams
from .trajectory import SCALAR_FIELDS, WHEEL_FIELDS


def torque_split_yaw_moment(fl_n, steer_rad, params: VehicleParams) -> np.ndarray:
    """Delta M_z = sum_i chi_Li cos(delta_i) F_Li per sample (N m; arrays (N, 4) -> (N,)).

    The yaw moment the left/right difference of the longitudinal tyre forces makes through the
    half track (mintime Fig. 5, Remark 3.1): positive (oversteering, to the left) when the right
    wheels push harder. Each wheel's own steer delta_i (right for independent steering).
    """
    chi_l, _ = vehicle.wheel_offsets(params)
    fl = np.atleast_2d(np.asarray(fl_n, float))
    return (np.cos(np.atleast_2d(np.asarray(steer_rad, float))) * fl) @ chi_l


def trajectory_samples(
    params: VehicleParams,
    mu: float,
    *,
    t_s, s_m, x_m, y_m, psi_rad, n_m,
    vx_mps, vy_mps, yaw_rate_radps, ax_mps2, ay_mps2,
    gen_n,
    steer_rad, torque_nm, fz_n, fl_n, fc_n, slip, slip_angle_rad, omega_radps,
    gamma=None,
) -> dict[str, np.ndarray]:
    """Every Trajectory sample field from the model's state and outputs (N samples).

    Parameters
    ----------
    params : VehicleParams
        The vehicle (track width for Delta M_z).
    mu : float
        Peak friction coefficient the tyre forces were computed with (friction use).
    t_s, s_m, x_m, y_m, psi_rad, n_m : array_like, (N,)
        Time, arc length, CoG position and yaw, lateral offset from the centre line.
    vx_mps, vy_mps, yaw_rate_radps, ax_mps2, ay_mps2 : array_like, (N,)
        Body velocities and the CoG accelerations (body frame) that drive the load transfer.
    gen_n : array_like, (N, 3)
        Generalised force [F_x, F_y, M_z] = B F_xy (mintime eq 5).
    steer_rad, torque_nm, fz_n, fl_n, fc_n, slip, slip_angle_rad, omega_radps : array_like, (N, 4)
        Per wheel (fl, fr, rl, rr): steer, applied torque, load, longitudinal and cornering tyre
        forces (wheel frame), longitudinal slip kappa, slip angle, wheel speed.
    gamma : tuple of three arrays (N,), optional
        The allocation ratios (gamma0, gamma1, gamma2) of the causal rule; default: those implied
        by the torques (NaN where undefined).

    Returns
    -------
    dict
        Exactly the names of :data:`~core.trajectory.SCALAR_FIELDS` ((N,) arrays) and
        :data:`~core.trajectory.WHEEL_FIELDS` ((N, 4) arrays).
    """
    w = {k: np.atleast_2d(np.asarray(v, float)) for k, v in (
        ("steer_rad", steer_rad), ("torque_nm", torque_nm), ("fz_n", fz_n), ("fl_n", fl_n), ("fc_n", fc_n),
        ("slip", slip), ("slip_angle_rad", slip_angle_rad), ("omega_radps", omega_radps))}
    gen = np.atleast_2d(np.asarray(gen_n, float))
    fx, fy = (np.asarray(a) for a in vehicle.rotate_to_body(w["fl_n"], w["fc_n"], w["steer_rad"]))
    torque, omega = w["torque_nm"], w["omega_radps"]
    g0, g1, g2 = ratios_from_torques(torque) if gamma is None else (np.asarray(g, float) for g in gamma)
    vx, vy = np.asarray(vx_mps, float), np.asarray(vy_mps, float)
    scalars = {
        "t_s": t_s, "s_m": s_m, "x_m": x_m, "y_m": y_m, "psi_rad": psi_rad, "n_m": n_m,
        "vx_mps": vx, "vy_mps": vy, "yaw_rate_radps": yaw_rate_radps, "ax_mps2": ax_mps2, "ay_mps2": ay_mps2,
        "speed_mps": np.hypot(vx, vy), "fx_n": gen[:, 0], "fy_n": gen[:, 1], "mz_nm": gen[:, 2],
        "delta_mz_nm": torque_split_yaw_moment(w["fl_n"], w["steer_rad"], params),
        "u_t_nm": torque.sum(axis=1), "gamma0": g0, "gamma1": g1, "gamma2": g2,
    }
    wheels = {
        **w, "fx_n_wheel": fx, "fy_n_wheel": fy, "power_w": torque * omega,
        "friction_use": (w["fl_n"] ** 2 + w["fc_n"] ** 2) / (mu * w["fz_n"]) ** 2,
    }
    out = {k: np.asarray(v, float) for k, v in {**scalars, **wheels}.items()}
    assert set(out) == set(SCALAR_FIELDS) | set(WHEEL_FIELDS), "trajectory_samples out of step with the Trajectory fields"
    return out


__all__ = ["torque_split_yaw_moment", "trajectory_samples"]
