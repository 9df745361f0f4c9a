"""Algorithm 1, PINV+QP: fix the tyre force angles by the weighted pseudo-inverse, then a QP on
the magnitudes (safety paper eqs 32-37).

Step 1 (eq 33): F_xy^0 = W^-1 B' (B W^-1 B')^-1 F*, W = R'R, gives the angles theta_i.
Step 2 (eq 37), with F_xy = H(theta) rho (eq 35):

    min_rho ||R H rho||^2 + ||Q (B H rho - F*)||^2
    s.t.    0 <= rho_i <= mu F_z,i,  F_z = f_z,bar(v) + G H rho          (37c, 37d)
            cos(theta_i) rho_i <= min(T/r, P/v_x)                         (37e)

Variables scaled as rho / s (s = m g / 4). Where the pseudo-inverse gives a wheel no force its
direction is undefined; the column of H is then (numerically) zero and that wheel stays unused.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Allocator, SolveOutput
from .polytope import ls_outputs
from .qp import INF, make_backend


class PinvQP(Allocator):
    """PINV+QP allocator (Algorithm 1). ``backend`` and ``solver_settings`` as for QP(N)."""

    name = "pinv-qp"

    def __init__(self, params, *, backend: str = "daqp", solver_settings: dict | None = None, **kwargs):
        super().__init__(params, **kwargs)
        mask = np.zeros((8, 4), dtype=bool)
        mask[:4, :] = True                       # friction rows: dense through G H
        mask[4:, :] = np.eye(4, dtype=bool)      # drive-limit rows
        self.backend_name = backend
        extra = {}
        if backend == "osqp":
            extra["m_mask"] = np.ones((3, 4), dtype=bool)
        self.backend = make_backend(backend, 4, 8, mask, **extra, **(solver_settings or {}))
        self._compile()

    def _outputs(self) -> dict:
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
        a_drive = ca.diag(ca.vertcat(*[hdir[2 * i, i] for i in range(4)]))      # cos(theta_i) rho_i <= fx_max
        bu = ca.vertcat(sym["mu"] * sym["fz_bar"] / s, sym["fx_max"] / s)
        out = ls_outputs(sym, s, self.model.q, w, M, ca.vertcat(a_fric, a_drive), bu, ca.DM.ones(4) * INF,
                         lb=ca.DM.zeros(4))                                        # rho >= 0 (37c)
        out["hdir"] = hdir
        return out

    def describe(self) -> dict:
        d = super().describe()
        d.update(backend=self.backend_name)
        return d

    def reset(self) -> None:
        self.backend.reset()

    def _solve(self, d: dict) -> SolveOutput:
        r = self.backend.solve(d, self._data.unchanged)
        hdir = d["hdir"]
        return SolveOutput(hdir @ r.x, r.status, r.message, r.iterations, r.solver_time_s,
                           extra={"rho_n": r.x * self.s})
