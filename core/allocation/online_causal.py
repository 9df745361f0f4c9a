"""The mintime paper's causal gamma rule (eqs 22, 25) as an online force allocator.

The rule itself lives in :mod:`core.causal` (written once over CasADi, shared with the
minimum-time problem's ``causal`` mode); this module only wraps it behind the allocator interface:

1. the force direction of Lemma 4.1 is that of the CoG acceleration a = (F* - R(v)) / m, and the
   load estimate is the quasi-static model (eq 4) at that acceleration, or the external estimate;
2. the front steer delta_1 of eq (25a) is the kinematic steer of the front axle, the direction of
   the front wheel points' velocity (the allocator runs before the steers exist; the slip angle
   it neglects is a few degrees);
3. the torque sum u_T = r F_x* is split by eq (22); with the small-steer approximation of
   Appendix 3 (T_i = r F_x,i, W(delta) ~ I) the longitudinal tyre forces are F_x,i = T_i / r;
4. the rule says nothing about lateral forces: they are chosen to meet F_y* and M_z* exactly,
   split front/rear by the two equations of B and left/right in proportion to the loads
   (gamma1, gamma2, as Lemma 4.1 does for the whole force);
5. limits are then applied per wheel, as a causal allocator would: the tyre force scaled down until
   it meets the drive rows of the wheel-frame longitudinal force F_L,i (:meth:`~.model.AllocationModel.drive_rows`,
   the drive limit min(T/r, P/v_x)), then the whole tyre force scaled into mu F_z,i, the loads iterated to
   the quasi-static loads of the allocated forces (twelve passes: the load loop gain is ~h/c, so the last pass changes the loads by ~1e-8).

Whatever is left unmet is the residual; nothing is optimised, so there is no solver to fail.

With the rear steers fixed at zero (``rear_steer="zero"``, 4WIM+2WS, :mod:`.rear`) the rear lateral
forces are not chosen: each is its tyre's combined-slip curve at the rear F_x and load,
F_y,i = m_i F_x,i + k_i mu F_z,i (linearised at the previous step), and the front axle's lateral
force (split by gamma1) is the Q-weighted least-squares fit of F_y* and M_z* that is left. In the
limit passes a rear F_x is cut to the curve's reach and the linearisation's trust region.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .. import causal, vehicle
from .base import Allocator, SolveOutput


class CausalAllocator(Allocator):
    """Online gamma-rule allocator. ``eps`` and ``width`` are the causal module's smoothing of gamma0."""

    name = "causal"

    def __init__(self, params, *, eps: float = causal.GAMMA0_EPS, width: float = causal.SAT_WIDTH, passes: int = 12, **kwargs):
        super().__init__(params, **kwargs)
        self.eps, self.width, self.passes = float(eps), float(width), int(passes)
        self._compile()

    def describe(self) -> dict:
        d = super().describe()
        d.update(gamma0_eps=self.eps, sat_width=self.width, load_passes=self.passes)
        return d

    def _outputs(self) -> dict:
        p = self.params
        sym = self.model.sym
        b = sym["b"]
        fstar, vx, vy, r, mu = sym["fstar"], sym["vx"], sym["vy"], sym["yaw_rate"], sym["mu"]
        res = vehicle.resistance(vx, vy, p) if self.model.include_resistance else ca.DM.zeros(3)
        ax = (fstar[0] - res[0]) / p.mass_kg
        ay = (fstar[1] - res[1]) / p.mass_kg
        fz_dem = ca.if_else(sym["use_est"] > 0.5, sym["fz_est"], vehicle.vertical_loads(ax, ay, p))
        fz_dem = ca.fmax(fz_dem, 1e-3 * self.s)
        ux, uy = vehicle.wheel_velocities(vx, vy, r, ca.DM.zeros(4), p)
        delta1 = ca.atan2(uy[0] + uy[1], ca.fmax(ux[0] + ux[1], 1e-3))            # kinematic front steer
        g0, g1, g2 = causal.gamma_ratios(ax, ay, fz_dem, delta1, 0, self.eps, self.width)
        share = causal.shares(g0, g1, g2)                                           # T_i / u_T (eq 22)
        fx = share * fstar[0]                                                       # T_i / r with u_T = r F_x*
        base = ca.SX.zeros(8)
        base[0::2] = fx
        e_f, e_r = ca.SX.zeros(8), ca.SX.zeros(8)
        e_f[1], e_f[3] = 1 - g1, g1
        e_r[5], e_r[7] = 1 - g2, g2
        m2 = ca.horzcat(ca.mtimes(b[1:, :], e_f), ca.mtimes(b[1:, :], e_r))       # [B_y; B_psi] [e_f e_r]
        rear_fixed = self.model.rear_fixed
        if rear_fixed:
            rr = sym["rear"]

            def rear_fy(fx_r, fz_r):         # the curve's lateral force at F_x and F_z (explicit form)
                return rr["m"] * fx_r + rr["k"] * mu * fz_r

            rear_y = ca.SX.zeros(8)
            rear_y[5], rear_y[7] = rear_fy(fx[2:], fz_dem[2:])[0], rear_fy(fx[2:], fz_dem[2:])[1]
            mf = ca.mtimes(b[1:, :], e_f)
            q2 = ca.DM(self.model.q[1:] ** 2)
            res_f = fstar[1:] - ca.mtimes(b[1:, :], base + rear_y)
            lat_f = ca.dot(mf, q2 * res_f) / ca.dot(mf, q2 * mf)                   # least squares, Q-weighted
            fxy = base + rear_y + lat_f * e_f
        else:
            lat = ca.solve(m2, fstar[1:] - ca.mtimes(b[1:, :], base))
            fxy = base + lat[0] * e_f + lat[1] * e_r
        # Limits: drive limit on F_L (eq 40f, wheel frame), then each tyre into its friction circle at the
        # quasi-static loads.
        fxl = fxy[0::2]
        fyl = fxy[1::2]
        k_drive = self.model.drive_scale(fxl, fyl)
        fxl, fyl = fxl * k_drive, fyl * k_drive
        fx_req, fy_req = fxl, fyl
        fz = fz_dem
        # the drive rows are read again at each pass's forces and loads (a cut's load term couples the
        # wheels): where one binds, a wheel keeps that factor on its request (a rear wheel on its curve
        # keeps its F_x clip instead)
        free = ca.DM([1.0, 1.0, 0.0, 0.0]) if rear_fixed else ca.DM.ones(4)
        k_drive_keep = ca.SX.ones(4)
        for _ in range(self.passes):
            mag = ca.sqrt(fx_req ** 2 + fy_req ** 2)
            cap = mu * ca.fmax(fz, 0)
            k = ca.fmin(ca.if_else(mag > cap, cap / ca.fmax(mag, 1e-9), 1), k_drive_keep)
            fxl, fyl = fx_req * k, fy_req * k
            if rear_fixed:                   # rear: F_x within the curve's reach and trust region, F_y on the curve
                cr = cap[2:]
                hi = ca.fmin(rr["h_hi"], rr["h0"] + rr["trust"]) * cr
                lo = ca.fmax(rr["h_lo"], rr["h0"] - rr["trust"]) * cr
                fx_r = ca.fmin(ca.fmax(fx_req[2:], lo), hi)
                fy_r = rear_fy(fx_r, fz[2:])
                fxl = ca.vertcat(fxl[:2], fx_r)
                fyl = ca.vertcat(fyl[:2], fy_r)
            cur = ca.SX.zeros(8)
            cur[0::2], cur[1::2] = fxl, fyl
            fz = sym["fz_bar"] + ca.mtimes(sym["g"], cur)
            k_d = self.model.drive_scale(fxl, fyl)
            k_drive_keep = ca.if_else(free * k_d < free, ca.fmin(k_drive_keep, k * k_d), k_drive_keep)
        k_last = 1 - free + free * self.model.drive_scale(fxl, fyl)
        fxl, fyl = fxl * k_last, fyl * k_last
        xs = ca.SX.zeros(8)
        xs[0::2], xs[1::2] = fxl / self.s, fyl / self.s
        return {"xs": xs, "gamma": ca.vertcat(g0, g1, g2), "delta1": delta1}

    def _solve(self, d: dict) -> SolveOutput:
        x = np.array(d["xs"], dtype=float)
        return SolveOutput(x, "ok", "gamma rule (eqs 22, 25)", 0, 0.0,
                           extra={"gamma": np.array(d["gamma"]), "delta_front_rad": float(d["delta1"][0])})
