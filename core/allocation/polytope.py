"""Algorithm 2, QP(N): the friction circle as an N-sided polygon (safety paper eqs 39-40).

    min_F  ||R(F*) F_xy||^2 + ||Q (B F_xy - F*)||^2                      (40a, 40b with z eliminated)
    s.t.   C E_i F_xy <= D mu F_z,i,  F_z = f_z,bar(v) + G F_xy           (40c, 40d)
           F_L,i(E_i F_xy) <= min(T/r, P/v_x)                              (40f, in the wheel frame)

F_z > 0 (40e) is implied: a polygon around the origin with D > 0 forces mu F_z,i >= 0. The drive
limit bounds the wheel-frame longitudinal force F_L,i, the motor's (tangent rows and cuts,
:meth:`~.model.AllocationModel.drive_rows`; at zero steer the paper's bound on F_x,i).
The decision variables are scaled, x = F_xy / s with s = m g / 4, so every variable, bound and
row is of order one; the error term of the cost is still ~1e7 times the friction-use term (the
paper's weights), which the default DAQP backend handles exactly.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Allocator, SolveOutput
from .model import friction_polygon
from .qp import INF, make_backend
from .types import AllocationError


def ls_outputs(sym, s: float, q: np.ndarray, w, M, A_rows, bu_rows, ub, lb=None, bl_rows=None) -> dict:
    """The least-squares QP data of :mod:`.qp` (both forms) from its pieces (CasADi).

    ``daqp_bu``/``daqp_bl`` are the bounds as DAQP takes them (simple bounds first, then the rows,
    clipped to +-INF), so the DAQP backend passes the function's output buffers as they are.
    ``bl_rows``: lower bounds of the rows (default none; equal to ``bu_rows`` for an equality,
    DAQP only)."""
    wz = ca.DM(s * s * q ** 2)
    t = sym["fstar"] / s
    H = 2 * (ca.diag(w) + ca.mtimes([M.T, ca.diag(wz), M]))
    f = -2 * ca.mtimes([M.T, ca.diag(wz), t])
    n = w.shape[0]
    lb = ca.DM.ones(n) * -INF if lb is None else lb
    m = A_rows.shape[0]
    return {"w": w, "M": M, "t": t, "wz": wz, "H": H, "f": f, "A": A_rows, "bu": bu_rows, "lb": lb, "ub": ub,
            "daqp_bu": ca.vertcat(ca.fmin(ub, INF), ca.fmin(bu_rows, INF)),
            "daqp_bl": ca.vertcat(ca.fmax(lb, -INF), ca.DM.ones(m) * -INF if bl_rows is None else ca.fmax(bl_rows, -INF))}


class PolytopeQP(Allocator):
    """QP(N) allocator (Algorithm 2).

    Parameters
    ----------
    params : VehicleParams
    n_sides : int
        N, the number of half-spaces per tyre (eq 39); ``qp6`` and ``qp12`` are N = 6 and 12.
    polygon : {"inscribed", "circumscribed"}
        See :func:`~.model.friction_polygon`. Default ``inscribed``: never plans more than a
        tyre's circle, loses up to 1 - cos(pi/N) mid-facet (13.4 % for N = 6, 3.4 % for N = 12).
    rotation_rad : float, optional
        Angle of the first facet normal (default: a facet facing sideways for even N).
    backend : {"daqp", "osqp"}
        QP solver; its options in ``solver_settings``.
    rear_steer : {"free", "zero"}
        ``zero`` (4WIM+2WS) adds the rear tyres' combined-slip curves as two equality rows
        (:meth:`~.model.AllocationModel.rear_rows`; DAQP backend only) and eight rows keeping the rear
        forces within the curve's reach and the linearisation's trust region (:meth:`~.model.AllocationModel.rear_reach_rows`); the rear polygons are then
        circumscribed (the curve lies inside the circle, and its tangent always meets the polygon).
    **kwargs
        Passed to :class:`~.base.Allocator` (limits, q_weights, include_resistance, ...).
    """

    def __init__(self, params, *, n_sides: int = 12, polygon: str = "inscribed", rotation_rad=None,
                 backend: str = "daqp", solver_settings: dict | None = None, **kwargs):
        c, d = friction_polygon(n_sides, polygon, rotation_rad)
        super().__init__(params, **kwargs)
        self.n_sides = int(n_sides)
        self.polygon = polygon
        self.name = f"qp{self.n_sides}"
        self.c, self.d = c, d
        self.backend_name = backend
        m = 4 * self.n_sides + self.model.n_drive_rows     # the polygons (40c) and the drive rows (40f)
        if self.model.rear_fixed:
            if backend != "daqp":
                raise AllocationError(f"{self.name} with the rear steers fixed at zero needs the daqp backend "
                                      f"(equality rows), got {backend!r}")
            m += 2 + 8
        self.backend = make_backend(backend, 8, m, np.ones((m, 8), dtype=bool), **(solver_settings or {}))
        self._compile()

    def _outputs(self) -> dict:
        sym, s, _n = self.model.sym, self.s, self.n_sides
        w = ca.repmat(((s / (sym["mu"] * sym["fz_weight"])) ** 2).T, 2, 1).reshape((8, 1))   # s^2 R^2 (eqs 30-31)
        rows, bus = [], []
        for i in range(4):
            sel = ca.DM.zeros(2, 8)
            sel[0, 2 * i], sel[1, 2 * i + 1] = 1, 1
            # A rear tyre on its curve (rear_steer="zero") stays inside its circle by the curve itself;
            # its polygon only bounds the tangent line, circumscribed so that the line always meets it.
            d = np.ones_like(self.d) if self.model.rear_fixed and i >= 2 else self.d
            # c_k . x_i - mu D_k G_i x <= mu D_k fz_bar_i / s      (eqs 40c-d, scaled by s)
            rows.append(ca.mtimes(ca.DM(self.c), sel) - sym["mu"] * ca.mtimes(ca.DM(d), sym["g"][i, :]))
            bus.append(sym["mu"] * ca.DM(d) * sym["fz_bar"][i] / s)
        ub = ca.SX.ones(8) * INF
        a_d, b_d = self.model.drive_rows(s)                                             # eq (40f), wheel frame
        rows.append(a_d)
        bus.append(b_d)
        bls = None
        if self.model.rear_fixed:          # the rear forces on their combined-slip curves (equalities), in reach
            a_r, b_r = self.model.rear_rows(s)
            a_h, b_h = self.model.rear_reach_rows(s)
            bls = ca.vertcat(ca.DM.ones(4 * self.n_sides + self.model.n_drive_rows) * -INF, b_r, ca.DM.ones(8) * -INF)
            rows += [a_r, a_h]
            bus += [b_r, b_h]
        return ls_outputs(sym, s, self.model.q, w, sym["b"], ca.vertcat(*rows), ca.vertcat(*bus), ub, bl_rows=bls)

    def describe(self) -> dict:
        d = super().describe()
        d.update(n_sides=self.n_sides, polygon=self.polygon, backend=self.backend_name,
                 first_facet_normal_deg=float(np.degrees(np.arctan2(self.c[0, 1], self.c[0, 0]))))
        return d

    def _reset_solver(self) -> None:
        self.backend.reset()

    def _solve(self, d: dict) -> SolveOutput:
        r = self.backend.solve(d, self._data.unchanged)
        return SolveOutput(r.x, r.status, r.message, r.iterations, r.solver_time_s)
