"""Tyre force inversion (safety paper section 5.7): per-wheel body-frame forces F_xy,i and the
vehicle state -> wheel torque T_i, steer delta_i, slip kappa_i and slip angle alpha_i.

The inverse magic formula gives the slips for a force given in the wheel frame, but the wheel
frame turns with delta_i, and the slip angle is also fixed by the kinematics:
alpha_i = delta_i - beta_i, beta_i = atan2(v_y,i, v_x,i) the direction of the wheel point's
velocity (eqs 5-6). Both must hold at once. With s the combined theoretical slip that gives |F_i|
(it depends on the magnitude only), phi = theta_F - delta the force angle in the wheel frame and
psi = theta_F - beta_i, the tyre model gives tan(alpha) = s sin(phi) / (1 - s cos(phi)), i.e.
alpha = arg(1 - s e^{-i phi}). Consistency alpha = psi - phi then reads arg(e^{i phi} - s) = psi:

    e^{i phi} = s + t e^{i psi},  t = -s cos(psi) + sqrt(1 - s^2 sin^2(psi))   (t > 0 since s < 1)

a closed form (the ray from (s, 0) in direction psi meets the unit circle once). Then
delta = theta_F - phi, (F_L, F_C) = W^-1(delta) F_xy (eq 3), kappa = sigma_L / (1 - sigma_L),
tan(alpha) = sigma_C / (1 - sigma_L) with (sigma_L, sigma_C) = s (F_L, F_C) / |F|; T = r F_L
(eq 27g) and omega = v_L (1 + kappa) / r.

s is found exactly as :func:`core.tyre.invert` does (the rising branch of the magic formula,
Newton on the regularised combined slip), but here the Newton steps are unrolled over the
*forward* model :func:`core.tyre.forces_from_theoretical` as CasADi SX, and the wheel velocities
come from :func:`core.vehicle.wheel_velocities`, so the whole inversion is one compiled function
(a few microseconds, against ~0.4 ms per ``tyre.invert`` call on four wheels here). The tests check
it against ``core.tyre.invert`` and round-trip it through the forward model.

With the rear steers fixed at zero (``rear_steer="zero"``, a 4WIM+2WS car, :mod:`.rear`) the rear
wheels are not inverted this way: their steer is 0, so F_L = F_x (eq 3 at delta = 0) and only the
slip t = kappa / (1 + kappa) is solved, h(t) = F_x / (mu F_z) on the combined-slip curve at the
slip angle the body motion sets (:func:`.rear.solve_slip`); their F_C is the curve's at that t,
and ``lateral_error_n`` says how far it is from the F_y the allocator assumed.

Forward motion is assumed (|beta_i| < pi/2). Below ``V_MIN`` m/s at a wheel the velocity
direction is taken as the body x axis. A steer beyond the steering range is clipped and flagged:
that wheel's force is then not produced exactly (``consistency_rad`` shows by how much).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .. import tyre, vehicle
from ..params import VehicleParams
from . import rear
from .types import AllocationError, WheelCommands

V_MIN = 0.1
"""Wheel-point speed (m/s) below which the velocity direction is taken as the body x axis."""

NEWTON_STEPS = 6
"""Newton steps on the combined slip (from the unregularised closed form; 2-3 suffice)."""

RATIO_MAX = 1.0 - 1e-12
"""Friction use at which a request is treated as saturated (as in core.tyre.invert)."""


def _wrap(a):
    return ca.atan2(ca.sin(a), ca.cos(a))


def _combined_slip(ratio, saturated, b: float, c: float):
    """s in [0, sigma*] with |F(s)| / (mu F_z) = ratio on the rising branch, Newton on the forward model.

    As :func:`core.tyre.invert`: start from the unregularised closed form, keep the iterate on the
    rising branch [0, sigma*] (the regularised peak lies O(eps^2) below mu F_z), and put saturated
    requests at the peak slip sigma*.
    """
    sv = ca.SX.sym("s")
    mag = tyre.forces_from_theoretical(sv, 0, 1.0, 1.0, b, c)[0]     # |F| / (mu F_z) for slip s along L
    g = ca.Function("mag", [sv], [mag, ca.gradient(mag, sv)])
    s_peak = tyre.peak_slip(b, c)
    s = ca.fmin(ca.tan(ca.asin(ratio) / c) / b, s_peak)
    for _ in range(NEWTON_STEPS):
        m, dm = g(s)
        s = ca.fmin(ca.fmax(s - ca.if_else(dm > 0, (m - ratio) / ca.fmax(dm, 1e-300), 0), 0), s_peak)
    return ca.if_else(saturated, s_peak, s)


class TyreInverter:
    """Reusable inversion for one vehicle (one compiled CasADi function evaluated via a buffer).

    ``rear_steer="zero"``: the rear wheels keep delta = 0 and only their slip is solved (see the
    module docstring); :attr:`rear_t` then holds the last call's rear t = kappa / (1 + kappa).
    """

    def __init__(self, params: VehicleParams, rear_steer: str = "free"):
        if rear_steer not in rear.REAR_STEERS:
            raise AllocationError(f"rear_steer must be one of {', '.join(rear.REAR_STEERS)}, got {rear_steer!r}")
        self.params = params
        self.rear_steer = rear_steer
        p = params
        fx, fy, fz = ca.SX.sym("fx", 4), ca.SX.sym("fy", 4), ca.SX.sym("fz", 4)
        mu, vx, vy, r = ca.SX.sym("mu"), ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("r")
        ux, uy = vehicle.wheel_velocities(vx, vy, r, ca.SX.zeros(4), p)     # wheel-point velocity, body frame
        beta = ca.if_else(ca.sqrt(ux ** 2 + uy ** 2) > V_MIN, ca.atan2(uy, ux), 0)
        mag = ca.sqrt(fx ** 2 + fy ** 2)
        theta = ca.atan2(fy, fx)
        cap = mu * ca.fmax(fz, 0)
        util = ca.if_else(cap > 0, mag / ca.fmax(cap, 1e-300), ca.inf)
        saturated = util > RATIO_MAX
        ratio = ca.fmin(util, RATIO_MAX)
        s = ca.vertcat(*[_combined_slip(ratio[i], saturated[i], p.tyre_b, p.tyre_c) for i in range(4)])
        psi = theta - beta
        t = -s * ca.cos(psi) + ca.sqrt(ca.fmax(1 - (s * ca.sin(psi)) ** 2, 0))
        phi = ca.atan2(t * ca.sin(psi), s + t * ca.cos(psi))
        delta_free = _wrap(theta - phi)
        lim = p.max_steer_rad
        steer_limited = ca.fabs(delta_free) > lim
        delta = ca.fmin(ca.fmax(delta_free, -lim), lim)
        f_l, f_c = vehicle.rotate_to_wheel(fx, fy, delta)                     # W^-1(delta) (eq 3)
        nz = mag > 0
        sl = ca.if_else(nz, s * f_l / ca.fmax(mag, 1e-300), 0)
        sc = ca.if_else(nz, s * f_c / ca.fmax(mag, 1e-300), 0)
        kappa = sl / (1 - sl)                      # inverse of tyre.theoretical_slips
        alpha = ca.atan(sc / (1 - sl))
        wrong = ca.fabs(_wrap(alpha - (delta - beta)))
        lateral_error = ca.SX.zeros(4)
        rear_t = ca.SX.zeros(2)
        if rear_steer == "zero":      # delta = 0 at the rear: solve the slip on the combined-slip curve
            tan_a = rear.tan_alpha(vx, vy, r, p)
            delta, f_l, f_c, kappa, alpha = (ca.SX(e) for e in (delta, f_l, f_c, kappa, alpha))
            saturated, steer_limited, wrong = ca.SX(saturated), ca.SX(steer_limited), ca.SX(wrong)
            for j, i in enumerate(rear.REAR):
                cap_i = mu * ca.fmax(fz[i], 0)
                target = ca.if_else(cap_i > 0, fx[i] / ca.fmax(cap_i, 1e-300), 0)
                t_i, miss = rear.solve_slip(target, tan_a[j], p)
                _, g_i = rear.curve(t_i, tan_a[j], p)
                delta[i], f_l[i], f_c[i] = 0, fx[i], cap_i * g_i
                kappa[i], alpha[i] = t_i / (1 - t_i), ca.atan(tan_a[j])
                saturated[i] = ca.logic_or(miss > 1e-6, util[i] > RATIO_MAX)
                steer_limited[i], wrong[i] = 0, 0
                lateral_error[i] = cap_i * g_i - fy[i]
                rear_t[j] = t_i
        consistency = ca.mmax(wrong)
        v_l, _ = vehicle.wheel_velocities(vx, vy, r, delta, p)
        torque = p.wheel_radius_m * f_l
        omega = v_l * (1 + kappa) / p.wheel_radius_m
        outs = {"torque": torque, "delta": delta, "kappa": kappa, "alpha": alpha, "f_l": f_l, "f_c": f_c,
                "omega": omega, "power": torque * omega, "saturated": saturated, "steer_limited": steer_limited,
                "consistency": consistency, "lateral_error": lateral_error, "rear_t": rear_t}
        self.fn = ca.Function("tyre_inversion", [fx, fy, fz, mu, vx, vy, r], list(outs.values()),
                              ["fx", "fy", "fz", "mu", "vx", "vy", "r"], list(outs))
        buf, ev = self.fn.buffer()
        self._in = [np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)]
        for i, a in enumerate(self._in):
            buf.set_arg(i, memoryview(a))
        self._out = {}
        for i, k in enumerate(outs):
            self._out[k] = np.zeros(self.fn.nnz_out(i))
            buf.set_res(i, memoryview(self._out[k]))
        self._buf, self._ev = buf, ev

    def invert(self, fx, fy, fz, mu, vx, vy, yaw_rate) -> WheelCommands:
        """Torques, steers and slips that produce the body-frame forces (fx, fy) (4,) each.

        Parameters
        ----------
        fx, fy : array_like (4,)
            Body-frame tyre forces in N.
        fz : array_like (4,)
            Vertical loads in N.
        mu : float
            Friction peak assumed by the inverse tyre model.
        vx, vy, yaw_rate : float
            Body velocities of the CoG (eq 1).
        """
        self.evaluate(fx, fy, fz, mu, vx, vy, yaw_rate)
        return self.commands()

    def evaluate(self, fx, fy, fz, mu, vx, vy, yaw_rate) -> dict[str, np.ndarray]:
        """The inversion's outputs by name (the buffers, overwritten by the next call), without
        building :class:`~.types.WheelCommands`; arguments as :meth:`invert`."""
        i = self._in
        i[0][:], i[1][:], i[2][:] = fx, fy, fz
        i[3][0], i[4][0], i[5][0], i[6][0] = mu, vx, vy, yaw_rate
        self._ev()
        return self._out

    def commands(self) -> WheelCommands:
        """The :class:`~.types.WheelCommands` of the last :meth:`evaluate`."""
        o = self._out
        cons = float(o["consistency"][0])
        return WheelCommands(torque_nm=o["torque"], steer_rad=o["delta"], kappa=o["kappa"], alpha_rad=o["alpha"],
                             f_l_n=o["f_l"], f_c_n=o["f_c"], omega_radps=o["omega"], power_w=o["power"],
                             saturated=o["saturated"] > 0.5, steer_limited=o["steer_limited"] > 0.5,
                             consistency_rad=cons if math.isfinite(cons) else math.inf,
                             lateral_error_n=o["lateral_error"])

    @property
    def rear_t(self) -> np.ndarray:
        """The last call's rear t = kappa / (1 + kappa) (``rear_steer='zero'``; zeros otherwise) (2,)."""
        return self._out["rear_t"]


def drive_tangent_function(params: VehicleParams, rear_steer: str = "free") -> ca.Function:
    """The wheel-frame longitudinal force the inversion gives a body-frame force, and its derivatives.

    ``(fx, fy, fz (4), mu, vx, vy, r) -> (f_l, df_l/dfx, df_l/dfy, df_l/dfz)`` (4 each, wheel i's
    depending on its own force and load only): F_L,i = [1 0] W^-1(delta_i) F_xy,i (eq 3) at the steer delta_i the inversion
    picks for that force (section 5.7), so T_i = r F_L,i (eq A2) is the torque it will ask. F_L is a
    convex function of F_xy,i at fixed load (checked in tests/test_allocation_drive.py), so
    F_L(F0) + grad F_L(F0) (F - F0) <= F_L(F) everywhere: the tangent at any F0 is a valid outer cut
    of the drive bound F_L <= min(T/r, P/v_x) (eq 40f; :mod:`.model`).
    """
    inv = TyreInverter(params, rear_steer)
    fx, fy, fz = ca.SX.sym("fx", 4), ca.SX.sym("fy", 4), ca.SX.sym("fz", 4)
    mu, vx, vy, r = ca.SX.sym("mu"), ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("r")
    f_l = inv.fn(fx=fx, fy=fy, fz=fz, mu=mu, vx=vx, vy=vy, r=r)["f_l"]
    return ca.Function("drive_tangent", [fx, fy, fz, mu, vx, vy, r],
                       [f_l, ca.diag(ca.jacobian(f_l, fx)), ca.diag(ca.jacobian(f_l, fy)), ca.diag(ca.jacobian(f_l, fz))],
                       ["fx", "fy", "fz", "mu", "vx", "vy", "r"], ["f_l", "dfl_dfx", "dfl_dfy", "dfl_dfz"])


def invert_forces(params: VehicleParams, fx, fy, fz, mu, vx, vy, yaw_rate, rear_steer: str = "free") -> WheelCommands:
    """One-off tyre force inversion (see :class:`TyreInverter`)."""
    return TyreInverter(params, rear_steer).invert(fx, fy, fz, mu, vx, vy, yaw_rate)
