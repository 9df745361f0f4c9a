"""Small QP backends with persistent workspaces, and a solver-independent KKT check.

Every allocation QP here (eqs 37 and 40 with the slack z eliminated, as the paper does) is a
weighted least-squares problem in scaled variables x:

    minimise  x' diag(w) x + (M x - t)' diag(w_z) (M x - t)
    s.t.      lb <= x <= ub,   A x <= bu

(w: friction-use weights s^2 / (mu F_z)^2, M: map to the generalised force in units of s,
t = F*/s, w_z = s^2 Q^2). The allocators' compiled data functions return both this structure and
its dense form H = 2 (diag(w) + M' diag(w_z) M), f = -2 M' diag(w_z) t. Backends:

* :class:`DaqpBackend`: DAQP (dual active set, dense) on (H, f). Exact to round-off on these sizes,
  unaffected by the conditioning (H's eigenvalues span ~1 to ~1e8 with the paper's weights).
* :class:`OsqpBackend`: OSQP 1.x (ADMM), the design card's choice. On the dense (H, f) form ADMM is
  hopeless here: at eps 1e-9 and 10^4 iterations the per-wheel split is still off by 20-400 N, and
  polishing is skipped or fails (measured). So OSQP solves the equivalent *slack* form
  [x; z] with P = 2 diag(w, w_z) (diagonal), M x + z = t as equality rows, whose polishing step
  (solving the KKT system of the detected active set) succeeds far more often: where it does, the
  split agrees with DAQP to ~1e-5 N (~1e-3 N at saturation). At and beyond the friction limit ADMM
  still often runs out of iterations first; those answers are flagged ``inaccurate``. One
  workspace is set up once with an explicit CSC structure (explicit zeros kept), then updated in
  place and warm-started from the previous solution.

:func:`kkt_residuals` checks a point against the optimality conditions of the dense form without
trusting any solver's multipliers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.sparse as sp

from .types import AllocationError

INF = 1e30
"""Stand-in for an absent bound (both backends treat |b| >= 1e30 as infinite)."""


@dataclass
class QPResult:
    """What a backend returns."""

    x: np.ndarray
    """Primal solution (scaled variables)."""
    status: str
    """``ok``, ``inaccurate`` or ``failed``."""
    message: str
    """The solver's own status text."""
    iterations: int
    solver_time_s: float
    """The solver's own timer (NaN if it has none)."""


def csc_pattern(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSC structure of a boolean mask.

    Returns (row indices, column pointers, flat C-order positions of the entries in CSC order),
    so ``dense.ravel()[flat]`` are the CSC values of a dense matrix with this pattern, zeros kept.
    """
    mask = np.asarray(mask, dtype=bool)
    col, row = np.nonzero(mask.T)           # sorted by column, then row: CSC order
    indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=0))]).astype(np.int64)
    flat = row * mask.shape[1] + col
    return row.astype(np.int64), indptr, flat


class QPBackend:
    """Interface: ``solve(data) -> QPResult`` for fixed sizes (n variables, m rows of A)."""

    name = "?"

    def __init__(self, n: int, m: int, a_mask: np.ndarray | None = None, **settings):
        self.n, self.m = int(n), int(m)
        self.a_mask = np.ones((self.m, self.n), dtype=bool) if a_mask is None else np.asarray(a_mask, dtype=bool)
        if self.a_mask.shape != (self.m, self.n):
            raise AllocationError(f"constraint pattern must be {(self.m, self.n)}, got {self.a_mask.shape}")
        self.settings = settings

    def solve(self, d: dict, unchanged: frozenset = frozenset()) -> QPResult:  # pragma: no cover - interface
        """Solve the QP of the data ``d``; ``unchanged`` names entries equal to the previous call's."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget warm-start information."""


class DaqpBackend(QPBackend):
    """DAQP dual active-set solver through one persistent ``daqp.Model`` (``update`` then ``solve``).

    Settings: ``primal_tol`` (default 1e-10 in the scaled variables, ~3e-7 N), ``iter_limit``, and
    any other DAQP setting. DAQP keeps its working set between calls, so consecutive calls start
    from the previous active set. If DAQP stops without a solution (cycling, exitflag -2, seen on
    QP(64) with drive limits active) the QP is solved again from scratch with proximal
    regularisation (``eps_prox = retry_eps_prox``, 1e-12), which gets through.
    """

    name = "daqp"

    def __init__(self, n, m, a_mask=None, **settings):
        super().__init__(n, m, a_mask, **settings)
        import daqp

        self._daqp = daqp
        self._model = None
        self._opts = {"primal_tol": 1e-10, "iter_limit": 1000}
        self.retry_eps_prox = float(self._opts.pop("retry_eps_prox", 1e-12))
        self._opts.update(settings)
        self.retry_eps_prox = float(self._opts.pop("retry_eps_prox", self.retry_eps_prox))
        self._bu = np.empty(self.n + self.m)
        self._bl = np.empty(self.n + self.m)
        self._bl[self.n:] = -INF

    def reset(self) -> None:
        self._model = None

    def solve(self, d: dict, unchanged: frozenset = frozenset()) -> QPResult:
        n = self.n
        if "daqp_bu" in d:                 # the bounds stacked and clipped by the compiled data function
            bu, bl = d["daqp_bu"], d["daqp_bl"]
        else:
            bu, bl = self._bu, self._bl
            np.minimum(d["ub"], INF, out=bu[:n])
            np.minimum(d["bu"], INF, out=bu[n:])
            np.maximum(d["lb"], -INF, out=bl[:n])
        H, f, A = d["H"], d["f"], d["A"]
        try:
            if self._model is None:
                self._model = self._daqp.Model()
                self._model.setup(H.copy(), f.copy(), A.copy(), bu.copy(), bl.copy())
                st = self._model.settings
                st.update(self._opts)
                self._model.settings = st
            else:
                # Only what changed is handed over (each array costs a Python-level conversion); the
                # workspace keeps pointing at the previous array of an unchanged entry, whose values
                # are the current ones. DAQP recomputes A R^-1 whenever H changes.
                self._model.update(H, f, None if "A" in unchanged else A, bu,
                                   None if "daqp_bl" in unchanged and bl is d.get("daqp_bl") else bl)
            x, _fval, flag, info = self._model.solve()
        except Exception as exc:  # a broken workspace must not escape: rebuild next call
            self._model = None
            return QPResult(np.zeros(n), "failed", f"daqp raised {type(exc).__name__}: {exc}", 0, math.nan)
        iters = info["iterations"]
        solver_t = info["solve_time"]
        msg = f"daqp exitflag {flag}"
        finite = math.isfinite(float(x @ x))           # NaN or inf anywhere in x
        if flag not in (1, 2) or not finite:
            # Degenerate active sets (many near-parallel facets, e.g. N = 64 with drive limits active)
            # can make the dual active-set method cycle (exitflag -2). A proximal-point solve from a
            # fresh workspace gets through; the persistent model is rebuilt on the next call.
            self._model = None
            try:
                opts = dict(self._opts)
                opts["eps_prox"] = self.retry_eps_prox
                x2, _f, flag2, info2 = self._daqp.solve(H, f, A, bu, bl, **opts)
                iters += int(info2["iterations"])
                solver_t += float(info2["solve_time"])
                msg += f"; retried with proximal regularisation: exitflag {flag2}"
                if flag2 in (1, 2):
                    x, flag = np.array(x2, dtype=float), flag2
                    finite = bool(np.all(np.isfinite(x)))
            except Exception as exc:
                msg += f"; retry raised {type(exc).__name__}"
        if flag == 1 and finite:
            status = "ok"
        elif flag in (2, -4) and finite:   # soft optimum / iteration limit
            status = "inaccurate"
        else:
            status = "failed"
            self._model = None
        return QPResult(x, status, msg, iters, solver_t)


class OsqpBackend(QPBackend):
    """OSQP 1.x on the slack form (see the module docstring), one persistent workspace.

    Variables [x (n); u (3)] with the allocation error z = zs u; P = 2 diag(w, w_z zs^2); rows
    [I 0] (bounds on x), [M diag(zs)] = t (equality), [A 0] <= bu. ``z_scaling="raw"`` (zs = 1,
    default) or ``"unit"`` (zs = 1/sqrt(w_z), so the u block of P is 2 I; better from cold starts,
    worse than raw along a lap with warm starts, measured). Default settings, chosen on the
    Norisring lap: ``eps_abs = eps_rel = 1e-6`` (ADMM only has to find the active set; polishing
    then solves its KKT system, which is what makes the split accurate), ``rho = 0.1``,
    ``polishing`` with 5 refinement steps, ``max_iter = 4000`` (bounds the worst case at a few
    ms; at the friction limit ADMM often needs more on this conditioning, and the answer is then
    flagged ``inaccurate``), ``warm_starting`` on, infeasibility tolerances 1e-10 (the problem is
    always feasible; the defaults made OSQP declare it infeasible at the limit).
    The answer counts as ``ok`` only if OSQP reports ``solved`` *and* polishing succeeded.
    ``escalate``: when a solve ends without a successful polish, continue it (warm) at
    ``escalate_eps`` (1e-9) before giving up; off by default (it doubles the worst case and
    rarely rescues the split).
    ``fast_path`` uses OSQP's compiled extension object directly for ``update``/``solve`` (same
    calls as the public ``OSQP.update``/``solve`` without their Python bookkeeping, which costs
    ~50 us per call here); it falls back to the public API if the attribute layout differs.
    """

    name = "osqp"

    DEFAULTS = dict(eps_abs=1e-6, eps_rel=1e-6, polishing=True, polish_refine_iter=5, max_iter=4000,
                    verbose=False, warm_starting=True, adaptive_rho=True, rho=0.1, check_termination=25,
                    eps_prim_inf=1e-10, eps_dual_inf=1e-10)

    def __init__(self, n, m, a_mask=None, *, m_mask: np.ndarray | None = None, fast_path: bool = True,
                 escalate: bool = False, escalate_eps: float = 1e-9, z_scaling: str = "raw", **settings):
        super().__init__(n, m, a_mask, **settings)
        import osqp

        if z_scaling not in ("unit", "raw"):
            raise AllocationError(f"z_scaling must be 'unit' or 'raw', got {z_scaling!r}")
        self.z_scaling = z_scaling
        self.escalate, self.escalate_eps = bool(escalate), float(escalate_eps)
        self._osqp = osqp
        self._opts = dict(self.DEFAULTS)
        self._opts.update(settings)
        self.fast_path = bool(fast_path)
        nv = self.n + 3
        mm = np.ones((3, self.n), dtype=bool) if m_mask is None else np.asarray(m_mask, dtype=bool)
        full = np.zeros((self.n + 3 + self.m, nv), dtype=bool)
        full[: self.n, : self.n] = np.eye(self.n, dtype=bool)
        full[self.n: self.n + 3, : self.n] = mm
        full[self.n: self.n + 3, self.n:] = np.eye(3, dtype=bool)
        full[self.n + 3:, : self.n] = self.a_mask
        self._a_idx, self._a_ptr, self._a_flat = csc_pattern(full)
        self._dense = np.zeros(full.shape)
        self._dense[: self.n, : self.n] = np.eye(self.n)
        self._zs = None
        self._nrow = full.shape[0]
        self._pdiag = np.empty(nv)
        self._q = np.zeros(nv)
        self._l = np.empty(self._nrow)
        self._u = np.empty(self._nrow)
        self._l[self.n + 3:] = -INF
        self._solver = None
        self._ext = None

    def reset(self) -> None:
        self._solver = None
        self._ext = None

    def _run(self):
        if self._ext is not None:
            self._ext.solve()
            info = self._ext.info
            x = np.array(self._ext.solution.x[: self.n], dtype=float)
            return str(info.status), int(info.iter), float(info.run_time), int(info.status_polish), x
        res = self._solver.solve(raise_error=False)
        i = res.info
        return str(i.status), int(i.iter), float(i.run_time), int(i.status_polish), np.array(res.x[: self.n], dtype=float)

    def solve(self, d: dict, unchanged: frozenset = frozenset()) -> QPResult:
        n = self.n
        if self._zs is None:
            wz = np.asarray(d["wz"], dtype=float)
            self._zs = 1.0 / np.sqrt(wz) if self.z_scaling == "unit" else np.ones(3)   # z = zs u
            self._pz = 2.0 * wz * self._zs ** 2
            self._dense[n: n + 3, n:] = np.diag(self._zs)
        self._dense[n: n + 3, :n] = d["M"]
        self._dense[n + 3:, :n] = d["A"]
        ax = self._dense.ravel()[self._a_flat]
        self._pdiag[:n] = 2.0 * d["w"]
        self._pdiag[n:] = self._pz
        np.maximum(d["lb"], -INF, out=self._l[:n])
        np.minimum(d["ub"], INF, out=self._u[:n])
        self._l[n: n + 3] = d["t"]
        self._u[n: n + 3] = d["t"]
        np.minimum(d["bu"], INF, out=self._u[n + 3:])
        try:
            if self._solver is None:
                nv = n + 3
                P = sp.csc_matrix((self._pdiag.copy(), np.arange(nv), np.arange(nv + 1)), shape=(nv, nv))
                A = sp.csc_matrix((ax, self._a_idx, self._a_ptr), shape=(self._nrow, nv))
                s = self._osqp.OSQP()
                s.setup(P, self._q, A, self._l.copy(), self._u.copy(), **self._opts)
                self._solver = s
                self._ext = getattr(s, "_solver", None) if self.fast_path else None
                if self._ext is not None and not all(hasattr(self._ext, a) for a in ("update_data_vec", "update_data_mat", "solve", "solution", "info")):
                    self._ext = None
            elif self._ext is not None:
                self._ext.update_data_vec(q=None, l=self._l, u=self._u)
                self._ext.update_data_mat(P_x=self._pdiag, P_i=None, A_x=ax, A_i=None)
            else:
                self._solver.update(Px=self._pdiag, l=self._l, u=self._u, Ax=ax)
            st, it, rt, pol, x = self._run()
            if not (st == "solved" and pol == 1) and self.escalate:
                # The ADMM stopped without a polishable active set (typically at the friction limit):
                # continue from where it is at the tight tolerance, then restore the settings.
                self._solver.update_settings(eps_abs=self.escalate_eps, eps_rel=self.escalate_eps)
                st2, it2, rt2, pol2, x2 = self._run()
                self._solver.update_settings(eps_abs=self._opts["eps_abs"], eps_rel=self._opts["eps_rel"])
                it, rt = it + it2, rt + rt2
                if st2 == "solved" or st != "solved":
                    st, pol, x = st2, pol2, x2
        except Exception as exc:
            self.reset()
            return QPResult(np.zeros(n), "failed", f"osqp raised {type(exc).__name__}: {exc}", 0, math.nan)
        finite = bool(np.all(np.isfinite(x)))
        if finite and st == "solved" and pol == 1:
            status = "ok"
        elif finite and st in ("solved", "solved inaccurate", "maximum iterations reached", "run time limit reached"):
            status = "inaccurate"      # ADMM accuracy only: the per-wheel split may be off
        else:
            status = "failed"
            self.reset()
        return QPResult(x, status, f"osqp {st} (polish {pol})", it, rt)


BACKENDS = {"daqp": DaqpBackend, "osqp": OsqpBackend}


def make_backend(name: str, n: int, m: int, a_mask=None, **settings) -> QPBackend:
    """A backend by name (``daqp`` or ``osqp``)."""
    try:
        cls = BACKENDS[name]
    except KeyError:
        raise AllocationError(f"unknown QP backend {name!r}; choose one of: {', '.join(BACKENDS)}") from None
    return cls(n, m, a_mask, **settings)


@dataclass(frozen=True)
class KKTReport:
    """Optimality check of a QP point (in the scaled variables of the problem)."""

    primal_violation: float
    """max(0, A x - bu, x - ub, lb - x)."""
    stationarity: float
    """min over sign-feasible multipliers of the active constraints of ||H x + f + A_act' y||_inf,
    relative to max(1, ||H x||_inf, ||f||_inf)."""
    n_active: int
    """Constraints taken as active (slack below ``active_tol``)."""
    stationarity_split: float = 0.0
    """With ``w`` and ``M`` given: the residual's component in the null space of M (the directions
    that move force between wheels without changing B F_xy, where only the friction-use term acts),
    relative to the size of that term there. This is what certifies the per-wheel split: the
    overall residual is dominated by the ~1e7 times larger error term."""

    def ok(self, tol: float = 1e-6) -> bool:
        return self.primal_violation <= tol and self.stationarity <= tol and self.stationarity_split <= 100 * tol


def kkt_residuals(H, f, A, bu, lb, ub, x, *, active_tol: float = 1e-7, w=None, M=None) -> KKTReport:
    """Check x against the KKT conditions of min 0.5 x'Hx + f'x s.t. lb <= x <= ub, A x <= bu.

    The multipliers are not taken from a solver: constraints with slack below ``active_tol`` form
    the active set and nonnegative multipliers minimising the stationarity residual are found by
    NNLS, so a wrong solver answer cannot certify itself. For a convex QP, a feasible point with
    zero stationarity residual is a global optimum. With the least-squares pieces ``w`` and ``M``
    (H = 2 diag(w) + 2 M' W_z M) the residual is split into the range of M' and its null space and
    each part weighted by its own scale (see :attr:`KKTReport.stationarity_split`).
    """
    H, f, A = (np.asarray(v, dtype=float) for v in (H, f, A))
    x = np.asarray(x, dtype=float)
    bu, lb, ub = (np.asarray(v, dtype=float) for v in (bu, lb, ub))
    n = x.size
    ax = A @ x
    viol = max(0.0, float(np.max(ax - bu, initial=-np.inf)), float(np.max(x - ub)), float(np.max(lb - x)))
    grad = H @ x + f
    cols = []
    for j in range(A.shape[0]):
        if bu[j] < INF and bu[j] - ax[j] <= active_tol * max(1.0, abs(bu[j])):
            cols.append(A[j])
    for i in range(n):
        if ub[i] < INF and ub[i] - x[i] <= active_tol * max(1.0, abs(ub[i])):
            e = np.zeros(n)
            e[i] = 1.0
            cols.append(e)
        if lb[i] > -INF and x[i] - lb[i] <= active_tol * max(1.0, abs(lb[i])):
            e = np.zeros(n)
            e[i] = -1.0
            cols.append(e)
    scale = max(1.0, float(np.max(np.abs(H @ x))), float(np.max(np.abs(f))))
    if M is not None:
        _, sv, vt = np.linalg.svd(np.asarray(M, dtype=float))
        rank = int(np.sum(sv > 1e-12 * sv[0]))
        basis = vt                                   # rows: range(M') first, then null(M)
        small = max(1e-12, float(np.max(np.abs(2 * np.asarray(w) * x))))      # size of the friction-use gradient
        weights = np.concatenate([np.full(rank, 1.0 / scale), np.full(n - rank, 1.0 / small)])
    else:
        basis, rank, small = np.eye(n), n, 1.0
        weights = np.full(n, 1.0 / scale)
    g_t = weights * (basis @ grad)
    if cols:
        Mt = weights[:, None] * (basis @ np.column_stack(cols))
        y, _ = scipy.optimize.nnls(Mt, -g_t, maxiter=50 * Mt.shape[1])
        res = g_t + Mt @ y
    else:
        res = g_t
    split = float(np.max(np.abs(res[rank:]), initial=0.0))
    overall = float(np.max(np.abs(res[:rank]), initial=0.0))
    return KKTReport(viol, overall, len(cols), split)
