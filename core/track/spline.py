"""Penalised smoothing spline (uniform cubic B-splines) for centre lines from raw points.

See :meth:`core.track.Track.from_points` for the fitting problem it solves.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

# scipy.sparse is imported where a spline is fitted, not with core.track: the dashboard's server
# reads tracks but fits none on its first screen, and the import took a third of a second of its
# start-up, beside the browser drawing that first screen (app/dashboard/firstscreen.py)


def bspline_basis(t: np.ndarray, deriv: int) -> np.ndarray:
    """The four uniform cubic B-spline pieces (or their derivatives in t) at local t in [0, 1]."""
    if deriv == 0:
        return np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3]) / 6
    if deriv == 1:
        return np.stack([-((1 - t) ** 2), 3 * t**2 - 4 * t, -3 * t**2 + 2 * t + 1, t**2]) / 2
    return np.stack([1 - t, 3 * t - 2, 1 - 3 * t, t])


class SmoothingSpline:
    """Planar cubic B-spline c(u) with uniform knots, fitted by penalised least squares."""

    def __init__(self, u: np.ndarray, pts: np.ndarray, period: float | None, length: float, lam: float, h0: float):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        self.period = period
        self.length = length
        self.nk = max(int(round(length / h0)), 4)
        self.h = length / self.nk
        self.nc = self.nk if period is not None else self.nk + 3
        B = self._design(u, 0)
        w = np.full(u.size, length / u.size)
        # integral of c''^2: c'' is linear between knot values D2 c / h^2 (hat functions)
        nd = self.nk if period is not None else self.nk + 1
        rows = np.repeat(np.arange(nd), 3)
        cols = (rows + np.tile([0, 1, 2], nd)) % self.nc
        D2 = sp.csr_matrix((np.tile([1.0, -2.0, 1.0], nd), (rows, cols)), shape=(nd, self.nc))
        diag = np.full(nd, 2.0 / 3.0)
        if period is None:
            diag[[0, -1]] = 1.0 / 3.0
            G = sp.diags([diag, np.full(nd - 1, 1 / 6), np.full(nd - 1, 1 / 6)], [0, 1, -1])
        else:
            G = sp.diags([diag, np.full(nd - 1, 1 / 6), np.full(nd - 1, 1 / 6), [1 / 6], [1 / 6]],
                         [0, 1, -1, nd - 1, -(nd - 1)])
        Pen = (D2.T @ G @ D2) / self.h**3
        A = (B.T @ sp.diags(w) @ B + lam * Pen).tocsc()
        rhs = B.T @ (w[:, None] * pts)
        self.coef = spla.splu(A).solve(np.asarray(rhs))

    def _locate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.period is not None:
            u = np.mod(u, self.period)
        v = u / self.h
        i = np.clip(np.floor(v).astype(int), 0, self.nk - 1)
        return i, v - i

    def _design(self, u: np.ndarray, deriv: int) -> sp.csr_matrix:
        import scipy.sparse as sp

        i, t = self._locate(u)
        vals = bspline_basis(t, deriv).T / self.h**deriv
        cols = (i[:, None] + np.arange(4)[None, :]) % self.nc
        rows = np.repeat(np.arange(u.size), 4)
        return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(u.size, self.nc))

    def __call__(self, u: np.ndarray, deriv: int = 0) -> np.ndarray:
        i, t = self._locate(u)
        vals = bspline_basis(t, deriv) / self.h**deriv  # (4, n)
        cols = (i[None, :] + np.arange(4)[:, None]) % self.nc
        return np.einsum("kn,knd->nd", vals, self.coef[cols])

    def arc_length_table(self, per_knot: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
        """(u, s) at knots refined ``per_knot`` times, by 3-point Gauss-Legendre per sub-interval.

        Also returns min |c'| over the Gauss points (a cusp makes it drop towards 0).
        """
        n = self.nk * per_knot
        ub = np.linspace(0.0, self.length, n + 1)
        du = ub[1] - ub[0]
        g = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
        gw = np.array([5.0, 8.0, 5.0]) / 9.0
        uq = (ub[:-1, None] + du * (g[None, :] + 1) / 2).ravel()
        sp_ = np.linalg.norm(self(uq, 1), axis=1).reshape(n, 3)
        seg = du / 2 * sp_ @ gw
        return ub, np.concatenate([[0.0], np.cumsum(seg)]), float(sp_.min())
