"""The exact friction circle: the allocation problem (32) with the cone (29c) as a second-order
cone program, solved by Clarabel (interior point), the accuracy reference of the QP allocators.

    min_F  ||R(F*) F_xy||^2 + ||Q (B F_xy - F*)||^2
    s.t.   ||E_i F_xy||_2 <= mu F_z,i,  F_z = f_z,bar(v) + G F_xy       (29c, 29d)
           F_L,i(E_i F_xy) <= min(T/r, P/v_x)                          (29f, read with P / v_x, wheel frame)

Clarabel's form is min 0.5 x'Px + q'x s.t. A x + s = b, s in K, with K = {0}^3 x R+^4 x (SOC_3)^4
here (slack form, x = F_xy / s scaled as for the QPs; see :class:`SocpAllocator`), R+ holding the
drive rows on the wheel-frame longitudinal force F_L,i (tangent rows and cuts,
:meth:`~.model.AllocationModel.drive_rows`). One solver object is kept and its data updated in place
(presolve, chordal decomposition and zero dropping off, so the sparsity pattern with its explicit
zeros stays fixed). Clarabel can stop at ``AlmostSolved``; every answer is checked against the
conic KKT conditions (:func:`conic_kkt`) and accepted only if they hold.

With the rear steers fixed at zero (``rear_steer="zero"``, 4WIM+2WS, :mod:`.rear`) the rear tyres'
combined-slip curves (linearised at the previous step) are two more rows of the zero cone,
K = {0}^5 x ..., and two equalities with free multipliers in the polish's KKT system.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .base import Allocator, SolveOutput
from .polytope import ls_outputs
from .qp import csc_pattern

BIG = 1e6
"""Stand-in for an absent drive limit in the cone data, scaled units (~2.7e9 N)."""

POLISH_DRIVE_EXCESS_N = 5.0
"""With the wheel-frame drive bound Clarabel's answer is polished (on the exact bound, see
:meth:`SocpAllocator.polish`) once it asks no motor more than this beyond its bound (N); until then the
base loop adds cuts and solves again."""


@dataclass(frozen=True)
class ConicKKT:
    """Relative residuals of the conic optimality conditions (scaled variables)."""

    primal: float
    """||A x + s - b||_inf / (1 + ||b||_inf)."""
    dual: float
    """||P x + q + A' z||_inf / (1 + ||P x||_inf + ||q||_inf)."""
    gap: float
    """|s' z| / (1 + |x' P x| + |q' x|)."""
    cone_s: float
    """Worst violation of s in K (SOC: ||s_1:|| - s_0; R+: -s_j), relative to (1 + ||s||)."""
    cone_z: float
    """Worst violation of z in the dual cone K* (free on the zero cone, K elsewhere)."""

    @property
    def worst(self) -> float:
        return max(self.primal, self.dual, self.gap, self.cone_s, self.cone_z)

    def ok(self, tol: float = 1e-6) -> bool:
        return self.worst <= tol


def _cone_violation(v: np.ndarray, n_zero: int, n_nonneg: int, soc_dims: list[int], dual: bool) -> float:
    """Violation of v in K (primal: the zero cone is {0}) or K* (dual: the zero cone's dual is free)."""
    worst = 0.0 if dual else float(np.max(np.abs(v[:n_zero]), initial=0.0))
    worst = max(worst, float(np.max(-v[n_zero:n_zero + n_nonneg], initial=0.0)))
    k = n_zero + n_nonneg
    for d in soc_dims:
        worst = max(worst, float(np.linalg.norm(v[k + 1:k + d]) - v[k]))
        k += d
    return max(worst, 0.0) / (1.0 + float(np.max(np.abs(v), initial=0.0)))


def conic_kkt(P, q, A, b, x, s, z, n_zero: int, n_nonneg: int, soc_dims: list[int]) -> ConicKKT:
    """Check (x, s, z) against the KKT conditions of min 0.5 x'Px + q'x s.t. Ax + s = b, s in K,
    K = {0}^n_zero x R+^n_nonneg x SOC(soc_dims).

    P is the full symmetric matrix. The conditions are a certificate: a triple that meets them is
    optimal whichever solver produced it.
    """
    P = np.asarray(P, dtype=float)
    A = np.asarray(A, dtype=float)
    px = P @ x
    primal = float(np.max(np.abs(A @ x + s - b))) / (1.0 + float(np.max(np.abs(b))))
    dual = float(np.max(np.abs(px + q + A.T @ z))) / (1.0 + float(np.max(np.abs(px))) + float(np.max(np.abs(q))))
    gap = abs(float(s @ z)) / (1.0 + abs(float(x @ px)) + abs(float(q @ x)))
    return ConicKKT(primal, dual, gap, _cone_violation(s, n_zero, n_nonneg, soc_dims, False),
                    _cone_violation(z, n_zero, n_nonneg, soc_dims, True))


class SocpAllocator(Allocator):
    """Exact friction-circle allocator (eq 32 with eq 29c), Clarabel.

    Posed in slack form, like OSQP's QPs (see :mod:`.qp`): variables [x (8); u (3)] with the
    allocation error z = u / sqrt(w_z), cost x' diag(w) x + u'u (P diagonal), M x + z = t as a zero
    cone. The eliminated form (dense P with entries up to ~1e8) made Clarabel stop at
    ``AlmostSolved`` with per-wheel forces off by up to ~100 N on 1 in 10 saturated demands
    (measured); the slack form solves all of them (``Solved``) with the split good to ~3e-3 N.

    The per-wheel split is decided by the friction-use term, ~1e-7 of the error term, so an
    interior-point answer certified by the usual relative KKT residuals can still have its split
    off by tens of newtons at saturation (the large multipliers of the active cones cancel to
    ~1e-9 relative only). Each answer is therefore *polished*: the active set read from Clarabel's
    point (cones with slack below ``active_tol`` of mu F_z, drive limits likewise) defines an
    equality-constrained problem whose KKT system (cones squared, ||F_i||^2 = (mu F_z,i)^2) is
    solved by Newton from Clarabel's point; the result is accepted only if it is feasible, its
    multipliers have the right sign and its stationarity residual is small in the null space of
    B as well as overall (:meth:`SocpAllocator.polish`). A Clarabel answer that cannot be polished
    is returned with status ``inaccurate`` (its objective is right to the solver's tolerance, its
    split is not certified).

    ``solver_settings`` override Clarabel settings (defaults: tolerances 1e-9, max_iter 100,
    static regularisation 1e-12 instead of 1e-8, which made Clarabel stop at ``AlmostSolved`` on
    2 % of saturated demands; infeasibility tolerances 1e-12, since the problem is always feasible
    (F_xy = 0) and at 5 g demands the default 1e-8 made Clarabel declare it primal infeasible).
    ``kkt_tol`` is the acceptance threshold of :func:`conic_kkt`.
    """

    name = "socp"

    SETTINGS = dict(verbose=False, presolve_enable=False, input_sparse_dropzeros=False,
                    chordal_decomposition_enable=False, max_iter=100, tol_gap_abs=1e-9, tol_gap_rel=1e-9,
                    tol_feas=1e-9, tol_ktratio=1e-7, direct_solve_method="qdldl",
                    static_regularization_constant=1e-12, tol_infeas_abs=1e-12, tol_infeas_rel=1e-12)
    N_ZERO = 3
    N_NONNEG = 4
    SOC_DIMS = [3, 3, 3, 3]

    def __init__(self, params, *, solver_settings: dict | None = None, kkt_tol: float = 1e-6,
                 active_tol: float = 1e-5, polish: bool = True, **kwargs):
        super().__init__(params, **kwargs)
        import clarabel

        if self.model.rear_fixed and type(self) is not SocpAllocator:
            from .types import AllocationError

            raise AllocationError("the cutting-plane SOCP backend does not take the rear steers fixed at zero; "
                                  "use backend='clarabel'")
        ne = 2 if self.model.rear_fixed else 0
        nh = 8 if self.model.rear_fixed else 0         # the rear reach and trust rows (.model.rear_reach_rows)
        nd = self.model.n_drive_rows                   # the drive rows (.model.drive_rows)
        self.N_ZERO = 3 + ne
        self.N_NONNEG = nd + nh
        self._ne, self._nh, self._nd = ne, nh, nd

        self.active_tol = float(active_tol)
        self.polish_enabled = bool(polish)
        self._clarabel = clarabel
        self._settings = dict(self.SETTINGS)
        self._settings.update(solver_settings or {})
        self.kkt_tol = float(kkt_tol)
        nv, m = 11, 3 + ne + nd + nh + 12
        k0 = 3 + ne + nd + nh                             # first cone row
        mask = np.zeros((m, nv), dtype=bool)
        mask[:3, :8] = True                               # M = B (scaled)
        mask[:3, 8:] = np.eye(3, dtype=bool)              # z = u / sqrt(w_z)
        mask[3:3 + ne, :8] = True                         # the rear curves (rear_steer="zero")
        mask[3 + ne + nd:k0, :8] = True                   # their reach and trust region
        if self.model.drive_cuts_used:
            mask[3 + ne:3 + ne + nd, :8] = True           # drive limits on F_L,i (a cut's load term: G)
        else:
            mask[3 + ne + np.arange(4), 2 * np.arange(4)] = True    # the paper's x_x,i <= fx_max_i / s
        for i in range(4):
            mask[k0 + 3 * i, :8] = True                   # -mu G_i (explicit zeros with a load estimate)
            mask[k0 + 3 * i + 1, 2 * i] = True
            mask[k0 + 3 * i + 2, 2 * i + 1] = True
        self._a_idx, self._a_ptr, self._a_flat = csc_pattern(mask)
        self._p_idx, self._p_ptr, self._p_flat = csc_pattern(np.eye(nv, dtype=bool))
        self._solver = None
        self._last_ax = None
        self._compile()
        self._compile_polish()

    def _compile_polish(self) -> None:
        """The KKT residual of the squared-cone problem on a given active set, and its Jacobian."""
        sym, s = self.model.sym, self.s
        ne, nd = self._ne, 4 + self._nh
        x, lam, nu = ca.SX.sym("x", 8), ca.SX.sym("lam", 4), ca.SX.sym("nu", nd)
        eta = ca.SX.sym("eta", ne)
        act_f, act_d = ca.SX.sym("act_f", 4), ca.SX.sym("act_d", nd)
        w = ca.repmat(((s / (sym["mu"] * sym["fz_weight"])) ** 2).T, 2, 1).reshape((8, 1))
        wz = ca.DM(s * s * self.model.q ** 2)
        t = sym["fstar"] / s
        e = ca.mtimes(sym["b"], x) - t
        cost = ca.sum1(w * x ** 2) + ca.sum1(wz * e ** 2)
        cap = sym["mu"] * (sym["fz_bar"] / s + ca.mtimes(sym["g"], x))            # mu F_z,i / s
        c_f = 0.5 * (x[0::2] ** 2 + x[1::2] ** 2 - cap ** 2)                    # <= 0, squared cone
        # <= 0, the drive limit (eq 29f) itself, not its tangent rows: on the wheel-frame F_L as the inversion
        # asks it (.model.drive_force), so a polished answer meets it exactly whatever cuts Clarabel saw
        b_d = sym["fx_max"] / s
        c_d = self.model.drive_force(s * x) / s - b_d
        if self._nh:                                                               # <= 0, rear reach and trust
            a_h, b_h = self.model.rear_reach_rows(s)
            c_d = ca.vertcat(c_d, ca.mtimes(a_h, x) - b_h)
        lag = cost + ca.dot(lam, c_f) + ca.dot(nu, c_d)
        c_e = ca.SX.zeros(0)
        if ne:                                                                     # the rear curves, = 0
            a_r, b_r = self.model.rear_rows(s)
            c_e = ca.mtimes(a_r, x) - b_r
            lag = lag + ca.dot(eta, c_e)
        r_x = ca.gradient(lag, x)
        r = ca.vertcat(r_x, act_f * c_f + (1 - act_f) * lam, act_d * c_d + (1 - act_d) * nu, c_e)
        z = ca.vertcat(x, lam, nu, eta)
        # stationarity in the null space of B (where only the friction-use term lives) and its scale
        u_svd, _, vt = np.linalg.svd(self.model.b)
        null = ca.DM(vt[3:].T)                                                     # (8, 5)
        r_null = ca.mtimes(null.T, r_x)
        scale_null = ca.mmax(ca.fabs(2 * w * x))                                  # size of the friction-use gradient
        self._pol_in = [np.zeros(8), np.zeros(4), np.zeros(nd), np.zeros(4), np.zeros(nd), np.zeros(ne)]
        self._pol = self.model.compile("socp_polish", {"r": r, "J": ca.jacobian(r, z), "c_f": c_f, "c_d": c_d,
                                                       "drive_bound": b_d,
                                                       "c_e": c_e if ne else ca.SX.zeros(1),
                                                       "cap": cap, "r_null": r_null, "scale_null": scale_null,
                                                       "grad_scale": ca.fmax(ca.mmax(ca.fabs(2 * w * x)),
                                                                             ca.mmax(ca.fabs(2 * ca.mtimes(sym["b"].T, wz * e))))},
                                       [x, lam, nu, act_f, act_d, eta], self._pol_in)

    def polish(self, x0: np.ndarray, max_newton: int = 10, max_rounds: int = 6) -> tuple[np.ndarray | None, dict]:
        """Newton on the KKT system of an active set, starting from Clarabel's point x0 (scaled).

        The active set is read from x0 (slack below ``active_tol``) and corrected by a few
        primal-dual active-set rounds: a violated inactive constraint is added, an active one with a
        negative multiplier dropped. Returns (x or None, report). The model inputs must hold the
        current call (as inside :meth:`allocate`).
        """
        xi, lam, nu, act_f, act_d, eta = self._pol_in
        ne, nd = self._ne, 4 + self._nh
        xi[:] = x0
        lam[:] = 0.0
        nu[:] = 0.0
        eta[:] = 0.0
        act_f[:] = 1.0
        act_d[:] = 1.0
        o = self._pol()
        cap = o["cap"].copy()
        dscale = np.ones(nd)
        dscale[:4] = np.abs(o["drive_bound"])                              # fx_max / s (the rear rows: O(1))
        act_f[:] = (cap - np.hypot(x0[0::2], x0[1::2]) <= self.active_tol * np.maximum(cap, 1e-9)).astype(float)
        act_d[:] = (-o["c_d"] <= self.active_tol * np.maximum(dscale, 1e-9)).astype(float)
        rep: dict = {"rounds": 0, "newton_steps": 0}
        for rnd in range(max_rounds):
            rep["rounds"] = rnd + 1
            if np.any((act_f > 0) & (cap < 1e-6)):
                return None, dict(rep, reason="active cone at its apex (wheel lift)", ok=False)
            xi[:] = x0
            lam[:] = 0.0
            nu[:] = 0.0
            eta[:] = 0.0
            o = self._pol()
            cols = np.concatenate([8 + np.flatnonzero(act_f), 12 + np.flatnonzero(act_d),
                                   12 + nd + np.arange(ne)]).astype(int)
            if cols.size:    # multipliers of the active constraints by least squares at x0
                y, *_ = np.linalg.lstsq(o["J"][:8, cols], -o["r"][:8], rcond=None)
                z = np.zeros(4 + nd + ne)
                z[cols - 8] = y
                lam[:], nu[:] = z[:4], z[4:4 + nd]
                eta[:] = z[4 + nd:]
            for _ in range(max_newton):
                o = self._pol()
                try:
                    step = np.linalg.solve(o["J"], -o["r"])
                except np.linalg.LinAlgError:
                    return None, dict(rep, reason="singular KKT matrix", ok=False)
                xi += step[:8]
                lam += step[8:12]
                nu += step[12:12 + nd]
                eta += step[12 + nd:]
                rep["newton_steps"] += 1
                if np.max(np.abs(step[:8])) < 1e-11 and np.max(np.abs(step[8:])) < 1e-9 * (1.0 + np.max(np.abs(step[8:]) + np.abs(np.concatenate([lam, nu, eta])))):
                    break
            o = self._pol()
            viol_f = np.where(act_f > 0, -np.inf, o["c_f"] / np.maximum(o["cap"], 1e-9) ** 2 * 2)
            viol_d = np.where(act_d > 0, -np.inf, o["c_d"])
            neg_f = np.where(act_f > 0, lam, np.inf)
            neg_d = np.where(act_d > 0, nu, np.inf)
            worst_v = max(viol_f.max(), viol_d.max())
            worst_n = min(neg_f.min(), neg_d.min())
            if worst_v > 1e-12:
                if viol_f.max() >= viol_d.max():
                    act_f[int(np.argmax(viol_f))] = 1.0
                else:
                    act_d[int(np.argmax(viol_d))] = 1.0
                continue
            if worst_n < -1e-9 * (1.0 + max(np.max(np.abs(lam)), np.max(np.abs(nu)))):
                if neg_f.min() <= neg_d.min():
                    act_f[int(np.argmin(neg_f))] = 0.0
                else:
                    act_d[int(np.argmin(neg_d))] = 0.0
                continue
            break
        r = o["r"]
        rep.update(
            stationarity=float(np.max(np.abs(r[:8]))) / max(1.0, float(o["grad_scale"][0])),
            stationarity_null=float(np.max(np.abs(o["r_null"]))) / max(1e-9, float(o["scale_null"][0])),
            primal=float(max(np.max(o["c_f"] / np.maximum(o["cap"], 1e-9) ** 2 * 2), np.max(o["c_d"]),
                             np.max(np.abs(o["c_e"])) if ne else 0.0)),
            min_multiplier=float(min(np.min(lam[act_f > 0], initial=0.0), np.min(nu[act_d > 0], initial=0.0))),
            active_cones=int(act_f.sum()), active_drive=int(act_d.sum()),
        )
        good = (rep["stationarity"] < 1e-6 and rep["stationarity_null"] < 1e-5 and rep["primal"] < 1e-10
                and rep["min_multiplier"] > -1e-9 and bool(np.all(o["cap"] > -1e-12)) and bool(np.all(np.isfinite(xi))))
        rep["ok"] = bool(good)
        return (xi.copy() if good else None), rep

    def _outputs(self) -> dict:
        sym, s = self.model.sym, self.s
        w = ca.repmat(((s / (sym["mu"] * sym["fz_weight"])) ** 2).T, 2, 1).reshape((8, 1))
        ls = ls_outputs(sym, s, self.model.q, w, sym["b"], ca.SX.zeros(0, 8), ca.SX.zeros(0, 1), ca.SX.zeros(8))
        sz = 1.0 / np.sqrt(np.array(ls["wz"]).ravel())
        ne, nh, nd = self._ne, self._nh, self._nd
        k0 = 3 + ne + nd + nh
        a = ca.SX.zeros(k0 + 12, 11)
        b = ca.SX.zeros(k0 + 12)
        a[:3, :8] = sym["b"]
        a[:3, 8:] = ca.diag(ca.DM(sz))
        b[:3] = ls["t"]                                                     # M x + z = t
        if ne:                                                              # the rear curves (zero cone)
            a_r, b_r = self.model.rear_rows(s)
            a[3:3 + ne, :8] = a_r
            b[3:3 + ne] = b_r
            a_h, b_h = self.model.rear_reach_rows(s)                        # their reach, trust region (R+)
            a[3 + ne + nd:k0, :8] = a_h
            b[3 + ne + nd:k0] = b_h
        a_d, b_d = self.model.drive_rows(s)
        a[3 + ne:3 + ne + nd, :8] = a_d                                     # eq (29f) on F_L,i
        b[3 + ne:3 + ne + nd] = ca.fmin(b_d, BIG)
        for i in range(4):
            a[k0 + 3 * i, :8] = -sym["mu"] * sym["g"][i, :]                # s_0 = mu F_z,i / s   (29c-d)
            b[k0 + 3 * i] = sym["mu"] * sym["fz_bar"][i] / s
            a[k0 + 3 * i + 1, 2 * i] = -1.0                                # s_1 = x_xi
            a[k0 + 3 * i + 2, 2 * i + 1] = -1.0                            # s_2 = x_yi
        pdiag = ca.vertcat(2 * w, 2 * ca.DM.ones(3))
        return {"H": ls["H"], "f": ls["f"], "Pdiag": pdiag, "Acone": a, "bcone": b}

    def describe(self) -> dict:
        d = super().describe()
        d.update(backend="clarabel", kkt_tol=self.kkt_tol)
        return d

    def _reset_solver(self) -> None:
        self._solver = None

    def _solve(self, d: dict) -> SolveOutput:
        pdiag, A, b = d["Pdiag"], d["Acone"], d["bcone"]
        q = np.zeros(11)
        ax = A.ravel()[self._a_flat]
        cl = self._clarabel
        try:
            if self._solver is None:
                st = cl.DefaultSettings()
                for k, v in self._settings.items():
                    setattr(st, k, v)
                Pm = sp.csc_matrix((pdiag.copy(), self._p_idx, self._p_ptr), shape=(11, 11))
                Am = sp.csc_matrix((ax, self._a_idx, self._a_ptr), shape=A.shape)
                cones = ([cl.ZeroConeT(self.N_ZERO), cl.NonnegativeConeT(self.N_NONNEG)]
                         + [cl.SecondOrderConeT(k) for k in self.SOC_DIMS])
                self._solver = cl.DefaultSolver(Pm, q, Am, b.copy(), cones, st)
                self._last_ax = ax.copy()
            elif np.array_equal(ax, self._last_ax):       # A changes only with mu or the load-estimate mode
                self._solver.update(P=pdiag.copy(), b=b.copy())
            else:
                self._solver.update(P=pdiag.copy(), A=ax, b=b.copy())
                self._last_ax = ax.copy()
            sol = self._solver.solve()
        except Exception as exc:
            self._solver = None
            return SolveOutput(np.zeros(8), "failed", f"clarabel raised {type(exc).__name__}: {exc}")
        y = np.array(sol.x, dtype=float)
        status = str(sol.status)
        finite = bool(np.all(np.isfinite(y)))
        x = y[:8]
        extra = {"clarabel_status": status}

        def certificate() -> ConicKKT:
            k = conic_kkt(np.diag(pdiag), q, A, b, y, np.array(sol.s, dtype=float), np.array(sol.z, dtype=float),
                          self.N_ZERO, self.N_NONNEG, self.SOC_DIMS)
            extra["kkt"] = k
            return k

        if not finite or status not in ("Solved", "AlmostSolved", "MaxIterations", "InsufficientProgress", "MaxTime"):
            self._solver = None
            return SolveOutput(x, "failed", f"clarabel {status}", int(sol.iterations), float(sol.solve_time), extra)
        msg = f"clarabel {status}"
        if self.polish_enabled and self.model.drive_cuts_used:
            # Clarabel solved the drive bound's tangent rows (an outer approximation); polishing on the exact
            # bound from far outside it can end at another KKT point (its load coupling is not convex), so
            # the base loop cuts first and the polish starts once the exact bound is nearly met
            xi = self._pol_in[0]
            xi[:] = x
            excess_n = float(np.max(self._pol()["c_d"][:4])) * self.s
            if excess_n > POLISH_DRIVE_EXCESS_N:
                extra["drive_pending"] = True
                return SolveOutput(x, "inaccurate", msg + f"; not polished: a motor asked {excess_n:.1f} N beyond its "
                                   "bound (cut again)", int(sol.iterations), float(sol.solve_time), extra)
        if self.polish_enabled:
            xp, rep = self.polish(x)
            extra["polish"] = rep
            if xp is not None:
                extra["polish_shift_n"] = float(np.max(np.abs(xp - x))) * self.s
                return SolveOutput(xp, "ok", msg + f"; polished ({rep['newton_steps']} Newton steps)",
                                   int(sol.iterations), float(sol.solve_time), extra)
            msg += f"; polish rejected ({rep.get('reason', 'checks failed')}); KKT worst residual {certificate().worst:.1e}"
            return SolveOutput(x, "inaccurate", msg, int(sol.iterations), float(sol.solve_time), extra)
        kkt = certificate()
        st = "ok" if kkt.ok(self.kkt_tol) else "inaccurate"
        return SolveOutput(x, st, msg + f"; KKT worst residual {kkt.worst:.1e}", int(sol.iterations), float(sol.solve_time), extra)

    def certify(self, demand, state) -> ConicKKT:
        """Clarabel's conic KKT residuals for one call (diagnostics; the polish has its own checks)."""
        self.polish_enabled, keep = False, self.polish_enabled
        try:
            a = self.allocate(demand, state, invert=False)
        finally:
            self.polish_enabled = keep
        return a.extra["kkt"]
