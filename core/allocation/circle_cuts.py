"""The exact friction circle by cutting planes on DAQP: the SOCP of :mod:`.socp` (eq 32 with the
cone 29c) solved as a sequence of QPs, each a polygon of tangents to the circles.

    min_F  ||R(F*) F_xy||^2 + ||Q (B F_xy - F*)||^2
    s.t.   c(theta)' E_i F_xy <= mu F_z,i,  F_z = f_z,bar(v) + G F_xy     for every kept theta   (29c-d, outer)
           F_L,i(E_i F_xy) <= min(T/r, P/v_x)                                                     (29f, wheel frame)

Every tangent half-space c(theta)' f <= mu F_z of a circle |f| <= mu F_z contains it, so each QP is
an outer approximation and its optimum costs no more than the SOCP's. After a solve, each wheel
whose force leaves its circle by more than ``tol`` (relative to mu F_z) gets the tangent at its
force's angle, which cuts the current point off; the QP is solved again from DAQP's last working
set, until no wheel is outside (Kelley's method for this problem). Per wheel there are 8 fixed
tangents (a circumscribed octagon: the problem stays bounded) and ``n_cuts`` moving ones, which
are kept from call to call: the next demand along a lap needs nearly the same tangents, so most
calls take one or two solves.

The answer is the last QP's optimum: it lies at most ``tol`` outside a circle (default 1e-9 of
mu F_z), where the SOCP optimum lies on it. :meth:`CircleCutsAllocator.kkt` checks a point
against the SOCP's own optimality conditions (stationarity with least-squares multipliers of the
active cones and drive limits, overall and in the null space of B, and feasibility), the residual
benchmarks/allocation.py and the tests report; Clarabel (:class:`.socp.SocpAllocator`) stays the
reference. Where DAQP cycles on a cut set (nearly parallel late tangents with a drive limit active,
about one in four of the unfeasible Norisring demands, none of the limit ones), or where a call
needs more than ``max_rounds`` solves, the call is solved by the reference SOCP instead
(``extra["reference_solve"]``), so the answer never depends on either.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .base import SolveOutput
from .qp import INF
from .socp import SocpAllocator

N_FIXED = 8
"""Fixed tangents per wheel (a circumscribed octagon, a facet facing forward)."""


class CircleCutsAllocator(SocpAllocator):
    """Exact friction-circle allocator by cutting planes on DAQP (``make_allocator("socp", p, backend="cuts")``).

    Parameters
    ----------
    params : VehicleParams
    n_cuts : int
        Moving tangents per wheel, kept between calls (default 6).
    tol : float
        A wheel counts as inside its circle when |F_i| - mu F_z,i <= tol mu F_z,i (default 1e-9: the
        per-wheel forces then agree with the SOCP optimum to ~0.1 N on the Norisring cases; the angle
        between the last tangents, hence the force direction, converges like sqrt(tol)).
    max_rounds : int
        QP solves per call before the call is handed to the reference SOCP (default 30).
    solver_settings : dict, optional
        DAQP settings (as for the QP allocators).
    **kwargs
        Passed to :class:`~.base.Allocator` (limits, q_weights, include_resistance, ...).
    """

    name = "socp"

    def __init__(self, params, *, n_cuts: int = 6, tol: float = 1e-9, max_rounds: int = 30,
                 solver_settings: dict | None = None, **kwargs):
        import daqp

        self.n_cuts, self.tol, self.max_rounds = int(n_cuts), float(tol), int(max_rounds)
        if self.n_cuts < 1 or not (0 < self.tol < 1e-2) or self.max_rounds < 1:
            from .types import AllocationError

            raise AllocationError(f"cutting planes need n_cuts >= 1, 0 < tol < 1e-2, max_rounds >= 1; "
                                  f"got {n_cuts!r}, {tol!r}, {max_rounds!r}")
        super().__init__(params, polish=True, **kwargs)
        self._daqp = daqp
        self._opts = {"primal_tol": 1e-10, "iter_limit": 1000}
        self._opts.update(solver_settings or {})
        k = N_FIXED + self.n_cuts
        self.k = k
        fixed = 2 * math.pi * np.arange(N_FIXED) / N_FIXED
        moving = math.pi / N_FIXED + 2 * math.pi * np.arange(self.n_cuts) / self.n_cuts
        self._theta = np.tile(np.concatenate([fixed, moving]), (4, 1))          # (4, k) tangent angles
        self._next = np.zeros(4, dtype=int)                                      # ring position of the next cut
        # rows: the 4 k tangents (wheel by wheel), then the drive rows (eq 29f, .model.drive_rows);
        # DAQP's bounds: the 8 simple bounds (none), then the rows
        nd = self.model.n_drive_rows
        self._a = np.zeros((4 * k + nd, 8))
        self._a_cuts = self._a[:4 * k]
        self._a_drive = self._a[4 * k:]
        self._bu = np.full(8 + 4 * k + nd, INF)
        self._bu_rows = self._bu[8:8 + 4 * k].reshape(4, k)                     # mu F_z,bar,i / s per tangent
        self._bu_drive = self._bu[8 + 4 * k:]                                   # the drive bounds / s
        self._bl = np.full(8 + 4 * k + nd, -INF)
        self._model = None

    def _outputs(self) -> dict:
        sym, s = self.model.sym, self.s
        _, b_d = self.model.drive_rows(s)
        out = super()._outputs()                       # the conic data, for the reference solve
        out.update({"drive_bu": ca.fmin(b_d, INF), "mu_g": sym["mu"] * sym["g"], "cap0": sym["mu"] * sym["fz_bar"] / s})
        return out

    def describe(self) -> dict:
        d = super().describe()
        d.update(backend="cuts", n_cuts=self.n_cuts, tol=self.tol)
        return d

    def _reset_solver(self) -> None:
        self._model = None

    def _rows(self, mu_g: np.ndarray, wheels) -> None:
        """Rows c(theta)' x_i - mu G_i x of the given wheels' tangents into the constraint matrix."""
        k, a, th = self.k, self._a_cuts, self._theta
        for i in wheels:
            blk = a[i * k:(i + 1) * k]
            blk[:] = -mu_g[i]
            blk[:, 2 * i] += np.cos(th[i])
            blk[:, 2 * i + 1] += np.sin(th[i])

    def _solve(self, d: dict) -> SolveOutput:
        k = self.k
        mu_g, cap0 = d["mu_g"], d["cap0"]
        rebuilt = "mu_g" not in self._data.unchanged or self._model is None
        if rebuilt:                      # mu or the load model changed: every tangent row again
            self._rows(mu_g, range(4))   # (otherwise the rows are current: cuts are written in place)
        if not np.array_equal(self._a_drive, d["drive_a"]):     # the steers of the drive rows changed
            self._a_drive[:] = d["drive_a"]
            rebuilt = True
        bu = self._bu
        self._bu_drive[:] = d["drive_bu"]
        self._bu_rows[:] = cap0[:, None]
        H, f, A = d["H"], d["f"], self._a
        iters, solver_t, rounds = 0, 0.0, 0
        try:
            if self._model is not None:
                self._model.update(H, f, A if rebuilt else None, bu)
            while True:
                if self._model is None:
                    self._model = self._daqp.Model()
                    self._model.setup(H.copy(), f.copy(), A, bu, self._bl)
                    st = self._model.settings
                    st.update(self._opts)
                    self._model.settings = st
                x, _fval, flag, info = self._model.solve()
                rounds += 1
                iters += info["iterations"]
                solver_t += info["solve_time"]
                if flag != 1 or not math.isfinite(float(x @ x)):
                    # Late cuts a few 1e-5 rad apart, with a drive limit active, can make the active-set
                    # method cycle (exitflag -2; about one in four unfeasible Norisring demands): the
                    # call is then solved by the reference SOCP (Clarabel, polished) instead.
                    self._model = None
                    return self._reference(d, f"daqp exitflag {flag} in cut round {rounds}", rounds, iters)
                xy = x.reshape(4, 2)
                mag = np.hypot(xy[:, 0], xy[:, 1])
                cap = cap0 + mu_g @ x
                out = mag - cap > self.tol * np.maximum(cap, 1e-9)
                if not out.any():
                    return SolveOutput(x, "ok", f"daqp cutting planes: {rounds} QP solves", iters, solver_t,
                                       extra={"cut_rounds": rounds})
                if rounds >= self.max_rounds:          # not converged: the reference answers this call
                    worst = float(np.max((mag - cap) / np.maximum(cap, 1e-9)))
                    return self._reference(d, f"{rounds} cut rounds, a wheel still {worst:.1e} outside its circle",
                                           rounds, iters)
                wheels = np.flatnonzero(out)
                lam = np.abs(info["lam"][8:8 + 4 * k]).reshape(4, k)[:, N_FIXED:]
                for i in wheels:
                    # the tangent at the force's angle, in place of an inactive moving cut (the oldest of them),
                    # else of the oldest: keeping only the active ones avoids piles of nearly parallel cuts
                    order = (self._next[i] + np.arange(self.n_cuts)) % self.n_cuts
                    free = order[lam[i, order] == 0.0]
                    j = int(free[0]) if free.size else int(order[0])
                    self._next[i] = (j + 1) % self.n_cuts
                    j += N_FIXED
                    self._theta[i, j] = math.atan2(xy[i, 1], xy[i, 0])
                    r = i * k + j                      # the cut's row (the drive rows follow the 4 k cuts)
                    A[r] = -mu_g[i]
                    A[r, 2 * i] += math.cos(self._theta[i, j])
                    A[r, 2 * i + 1] += math.sin(self._theta[i, j])
                if self._model is not None:
                    self._model.update(None, None, A)
        except Exception as exc:  # a broken workspace must not escape: rebuild next call
            self._model = None
            return SolveOutput(np.zeros(8), "failed", f"daqp raised {type(exc).__name__}: {exc}", iters, solver_t)

    def _reference(self, d: dict, why: str, rounds: int, iters: int) -> SolveOutput:
        """This call solved by the reference SOCP (Clarabel, polished), saying why."""
        ref = SocpAllocator._solve(self, d)
        ref.message = f"{why}; reference SOCP: {ref.message}"
        ref.iterations += iters
        ref.extra["cut_rounds"] = rounds
        ref.extra["reference_solve"] = True
        return ref

    def kkt(self, demand, state) -> dict:
        """The SOCP's optimality conditions at this allocator's answer for one call (diagnostics).

        Returns the relative stationarity residual (overall and in the null space of B, with
        least-squares multipliers of the cones and drive limits found active within ``active_tol``),
        the largest relative circle violation and the smallest multiplier; see
        :meth:`.socp.SocpAllocator.polish` for the same quantities after Newton polishing.
        """
        a = self.allocate(demand, state, invert=False)
        x = a.f_xy / self.s
        xi, lam, nu, act_f, act_d, eta = self._pol_in  # eta: rear-curve rows (none: cuts refuse rear_steer="zero")
        xi[:] = x
        lam[:] = 0.0
        nu[:] = 0.0
        eta[:] = 0.0
        act_f[:] = 1.0
        act_d[:] = 1.0
        o = self._pol()
        cap = o["cap"].copy()
        fxm = o["drive_bound"]
        act_f[:] = (cap - np.hypot(x[0::2], x[1::2]) <= self.active_tol * np.maximum(cap, 1e-9)).astype(float)
        act_d[:] = (-o["c_d"] <= self.active_tol * np.maximum(np.abs(fxm), 1e-9)).astype(float)
        o = self._pol()
        cols = np.concatenate([8 + np.flatnonzero(act_f), 12 + np.flatnonzero(act_d)]).astype(int)
        y = np.zeros(0)
        r = o["r"][:8].copy()
        if cols.size:
            y, *_ = np.linalg.lstsq(o["J"][:8, cols], -o["r"][:8], rcond=None)
            r = o["r"][:8] + o["J"][:8, cols] @ y
        u_svd, _, vt = np.linalg.svd(self.model.b)
        r_null = vt[3:] @ r
        return {"stationarity": float(np.max(np.abs(r))) / max(1.0, float(o["grad_scale"][0])),
                "stationarity_null": float(np.max(np.abs(r_null))) / max(1e-9, float(o["scale_null"][0])),
                "circle_violation": float(np.max((np.hypot(x[0::2], x[1::2]) - cap) / np.maximum(cap, 1e-9))),
                "min_multiplier": float(np.min(y, initial=0.0)), "active": int(cols.size), "status": a.status}
