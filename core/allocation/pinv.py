"""Algorithm 1, PINV+QP: fix the tyre force angles by the weighted pseudo-inverse, then a QP on
the magnitudes (safety paper eqs 32-37).

Step 1 (eq 33): F_xy^0 = W^-1 B' (B W^-1 B')^-1 F*, W = R'R, gives the angles theta_i.
Step 2 (eq 37), with F_xy = H(theta) rho (eq 35):

    min_rho ||R H rho||^2 + ||Q (B H rho - F*)||^2
    s.t.    0 <= rho_i <= mu F_z,i,  F_z = f_z,bar(v) + G H rho          (37c, 37d)
            F_L,i(H_i rho_i) <= min(T/r, P/v_x)                           (37e, in the wheel frame)

(37e) bounds the wheel-frame longitudinal force F_L,i, the motor's (tangent rows and cuts,
:meth:`~.model.AllocationModel.drive_rows`; at zero steer the paper's cos(theta_i) rho_i).
Variables scaled as rho / s (s = m g / 4). Where the pseudo-inverse gives a wheel no force its
direction is undefined; the column of H is then (numerically) zero and that wheel stays unused.

With the rear steers fixed at zero (``rear_steer="zero"``, 4WIM+2WS, :mod:`.rear`) the rear
lateral forces are no decision variables: F_xy = T y + c with y the front forces and the rear
F_x (:meth:`~.model.AllocationModel.rear_explicit`). Step 1 is the same weighted least-norm
problem over y (its KKT system, the pseudo-inverse of eq 33 restricted to the curve); step 2
keeps the front directions and lets each rear F_x take any sign: F_xy = T H rho + c. The rear
forces are bounded along their tangents by the circumscribed 12-gon of eq (39) (the curve
itself lies inside the circle; their magnitude is no variable here), the curve's reach and the
linearisation's trust region (:meth:`~.model.AllocationModel.rear_reach_rows`), and the cost and rows are given to DAQP in dense form.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Allocator, SolveOutput
from .model import friction_polygon
from .polytope import ls_outputs
from .qp import INF, make_backend
from .types import AllocationError

REAR_SIDES = 12
"""Sides of the polygon that keeps a rear force inside its circle with ``rear_steer='zero'``."""


class PinvQP(Allocator):
    """PINV+QP allocator (Algorithm 1). ``backend`` and ``solver_settings`` as for QP(N)."""

    name = "pinv-qp"

    def __init__(self, params, *, backend: str = "daqp", solver_settings: dict | None = None, **kwargs):
        super().__init__(params, **kwargs)
        self.backend_name = backend
        if self.model.rear_fixed:
            if backend != "daqp":
                raise AllocationError(f"pinv-qp with the rear steers fixed at zero needs the daqp backend "
                                      f"(dense cost), got {backend!r}")
            m = 2 + 2 * REAR_SIDES + 8 + self.model.n_drive_rows
            self.backend = make_backend(backend, 4, m, np.ones((m, 4), dtype=bool), **(solver_settings or {}))
            self._compile()
            return
        m = 4 + self.model.n_drive_rows
        mask = np.zeros((m, 4), dtype=bool)
        mask[:4, :] = True                       # friction rows: dense through G H
        if self.model.drive_cuts_used:           # drive-limit rows: wheel i's, and its cuts' load terms (G H)
            mask[4:, :] = True
        else:                                    # the paper's cos(theta_i) rho_i <= fx_max_i
            mask[4:, :] = np.eye(4, dtype=bool)
        extra = {}
        if backend == "osqp":
            extra["m_mask"] = np.ones((3, 4), dtype=bool)
        self.backend = make_backend(backend, 4, m, mask, **extra, **(solver_settings or {}))
        self._compile()

    def _outputs_rear_fixed(self) -> dict:
        """Algorithm 1 with the rear forces on their combined-slip curves (see the module docstring)."""
        sym, s = self.model.sym, self.s
        T, c = self.model.rear_explicit(s)
        wdiag = ca.repmat(((s / (sym["mu"] * sym["fz_weight"])) ** 2).T, 2, 1).reshape((8, 1))   # s^2 R^2
        wz = ca.DM(s * s * self.model.q ** 2)
        b = sym["b"]
        t = sym["fstar"] / s
        # step 1: min (Ty + c)' W (Ty + c)  s.t.  B (T y + c) = t   (eq 33 on the curve)
        tw = T.T * ca.repmat(wdiag.T, 6, 1)
        kkt = ca.blockcat([[2 * ca.mtimes(tw, T), ca.mtimes(b, T).T], [ca.mtimes(b, T), ca.SX.zeros(3, 3)]])
        rhs = ca.vertcat(-2 * ca.mtimes(tw, c), t - ca.mtimes(b, c))
        y0 = ca.solve(kkt, rhs)[:6]
        f0 = ca.mtimes(T, y0) + c
        tiny = 1e-9
        hy = ca.SX.zeros(6, 4)
        for i in range(2):
            mag = ca.sqrt(y0[2 * i] ** 2 + y0[2 * i + 1] ** 2 + tiny ** 2)
            hy[2 * i, i] = y0[2 * i] / mag
            hy[2 * i + 1, i] = y0[2 * i + 1] / mag
        hy[4, 2], hy[5, 3] = 1.0, 1.0
        hm = ca.mtimes(T, hy)                                                     # x = hm rho + c
        wh = hm.T * ca.repmat(wdiag.T, 4, 1)
        bh = ca.mtimes(b, hm)
        e = ca.mtimes(b, c) - t
        H = 2 * (ca.mtimes(wh, hm) + ca.mtimes([bh.T, ca.diag(wz), bh]) + 1e-12 * ca.SX.eye(4))
        f = 2 * (ca.mtimes(wh, c) + ca.mtimes([bh.T, ca.diag(wz), e]))
        g = sym["g"]
        rows, bus = [], []
        for i in range(2):      # front: rho_i <= mu F_z,i / s   (37c-d)
            r = ca.SX.zeros(1, 4)
            r[i] = 1.0
            rows.append(r - sym["mu"] * ca.mtimes(g[i, :], hm))
            bus.append(sym["mu"] * (sym["fz_bar"][i] / s + ca.mtimes(g[i, :], c)))
        cpoly, dpoly = friction_polygon(REAR_SIDES, "circumscribed")
        for i in (2, 3):        # rear: along its tangent, inside the circumscribed polygon (eq 39)
            sel = ca.DM.zeros(2, 8)
            sel[0, 2 * i], sel[1, 2 * i + 1] = 1, 1
            cs = ca.mtimes(ca.DM(cpoly), sel)
            rows.append(ca.mtimes(cs, hm) - sym["mu"] * ca.mtimes(ca.DM(dpoly), ca.mtimes(g[i, :], hm)))
            bus.append(sym["mu"] * ca.DM(dpoly) * (sym["fz_bar"][i] / s + ca.mtimes(g[i, :], c)) - ca.mtimes(cs, c))
        a_h, b_h = self.model.rear_reach_rows(s)           # rear F_x within the curve's reach and the trust region
        rows.append(ca.mtimes(a_h, hm))
        bus.append(b_h - ca.mtimes(a_h, c))
        a_d, b_d = self.model.drive_rows(s)   # drive limits: F_L,i = a_d (hm rho + c) <= fx_max   (37e)
        rows.append(ca.mtimes(a_d, hm))
        bus.append(b_d - ca.mtimes(a_d, c))
        A = ca.vertcat(*rows)
        bu = ca.vertcat(*bus)
        lb = ca.vertcat(0, 0, -INF, -INF)
        ub = ca.DM.ones(4) * INF
        m = A.shape[0]
        return {"H": H, "f": f, "A": A, "bu": bu, "lb": lb, "ub": ub,
                "daqp_bu": ca.vertcat(ub, ca.fmin(bu, INF)), "daqp_bl": ca.vertcat(lb, ca.DM.ones(m) * -INF),
                "hdir": hm, "hoff": c, "f0_curve": f0}

    def _outputs(self) -> dict:
        if self.model.rear_fixed:
            return self._outputs_rear_fixed()
        sym, s = self.model.sym, self.s
        f0 = self.model.pseudo_inverse_expr()
        tiny = (1e-9 * s) ** 2
        hdir = ca.SX.zeros(8, 4)
        for i in range(4):
            mag = ca.sqrt(f0[2 * i] ** 2 + f0[2 * i + 1] ** 2 + tiny)
            hdir[2 * i, i] = f0[2 * i] / mag
            hdir[2 * i + 1, i] = f0[2 * i + 1] / mag
        # ||R H rho||^2 (eq 37a); the 1e-12 keeps H positive definite for a wheel the pseudo-inverse leaves unused
        w = (s / (sym["mu"] * sym["fz_weight"])) ** 2 * (ca.sum1(hdir ** 2).T + 1e-12)
        M = ca.mtimes(sym["b"], hdir)
        a_fric = ca.SX.eye(4) - sym["mu"] * ca.mtimes(sym["g"], hdir)           # rho_i - mu G_i H rho <= mu fz_bar_i
        a_d, b_d = self.model.drive_rows(s)
        a_drive = ca.mtimes(a_d, hdir)                                          # F_L,i(H_i rho_i) <= fx_max
        bu = ca.vertcat(sym["mu"] * sym["fz_bar"] / s, b_d)
        out = ls_outputs(sym, s, self.model.q, w, M, ca.vertcat(a_fric, a_drive), bu, ca.DM.ones(4) * INF,
                         lb=ca.DM.zeros(4))                                        # rho >= 0 (37c)
        out["hdir"] = hdir
        return out

    def describe(self) -> dict:
        d = super().describe()
        d.update(backend=self.backend_name)
        return d

    def _reset_solver(self) -> None:
        self.backend.reset()

    def _solve(self, d: dict) -> SolveOutput:
        r = self.backend.solve(d, self._data.unchanged)
        hdir = d["hdir"]
        x = hdir @ r.x + d["hoff"] if self.model.rear_fixed else hdir @ r.x
        return SolveOutput(x, r.status, r.message, r.iterations, r.solver_time_s, extra={"rho_n": r.x * self.s})
