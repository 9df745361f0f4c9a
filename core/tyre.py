"""Simplified magic-formula tyre with theoretical (combined) slips, and its inverse.

mintime eqs (6)-(10) and safety eqs (5)-(8): with longitudinal slip kappa and slip angle alpha,

    sigma_L = kappa / (1 + kappa),   sigma_C = tan(alpha) / (1 + kappa),   sigma = |(sigma_L, sigma_C)|
    F(sigma) = mu F_z sin(C atan(B sigma))
    F_L = sigma_L / sigma F,         F_C = sigma_C / sigma F,

so F_L^2 + F_C^2 = F^2 <= (mu F_z)^2 (eq 10, the friction circle). mintime's D is mu.

The forward model is written once over CasADi expressions (it serves the optimiser) and is
wrapped as :func:`tyre_function`; :func:`invert` (safety section 5.7) is the numeric inverse
used by the online allocators. sigma is regularised as sqrt(sigma_L^2 + sigma_C^2 + eps^2)
so that derivatives exist at zero slip (docs/pitfalls.md "Zero slip"); the inverse accounts for it
exactly, so forward(invert(F)) == F to round-off.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

SIGMA_EPS = 1e-5
"""Regularisation of the combined slip at zero slip (dimensionless)."""


def theoretical_slips(kappa, tan_alpha):
    """Theoretical slips (mintime eq 7, safety eq 7's preamble): returns (sigma_L, sigma_C)."""
    return kappa / (1 + kappa), tan_alpha / (1 + kappa)


def forces_from_theoretical(sigma_l, sigma_c, fz, mu, b, c):
    """Tyre forces (F_L, F_C) from theoretical slips (mintime eqs 8-9, safety eq 7).

    Works on CasADi symbols and numbers alike.
    """
    sigma = ca.sqrt(sigma_l**2 + sigma_c**2 + SIGMA_EPS**2)
    f = mu * fz * ca.sin(c * ca.atan(b * sigma))
    return sigma_l / sigma * f, sigma_c / sigma * f


def forces(kappa, alpha, fz, mu, b, c):
    """Tyre forces (F_L, F_C) from slip kappa and slip angle alpha (mintime eqs 6-9)."""
    sl, sc = theoretical_slips(kappa, ca.tan(alpha))
    return forces_from_theoretical(sl, sc, fz, mu, b, c)


@lru_cache(maxsize=32)
def tyre_function(b: float, c: float) -> ca.Function:
    """``casadi.Function('tyre', [kappa, alpha, fz, mu], [F_L, F_C])`` for one wheel.

    Use ``.map(n)`` to evaluate many wheels at once.
    """
    k, a, fz, mu = (ca.SX.sym(n) for n in ("kappa", "alpha", "fz", "mu"))
    fl, fc = forces(k, a, fz, mu, b, c)
    return ca.Function("tyre", [k, a, fz, mu], [fl, fc], ["kappa", "alpha", "fz", "mu"], ["f_l", "f_c"])


def peak_slip(b: float, c: float) -> float:
    """The combined slip sigma at which F(sigma) peaks: atan(B sigma) = pi / (2 C)."""
    if c <= 1.0:
        return float("inf")
    return float(np.tan(np.pi / (2 * c)) / b)


@dataclass(frozen=True)
class TyreInverse:
    """Result of :func:`invert` (arrays broadcast from the inputs)."""

    kappa: np.ndarray
    """Longitudinal slip that yields the force."""
    alpha_rad: np.ndarray
    """Slip angle that yields the force."""
    saturated: np.ndarray
    """True where |F| exceeded mu F_z and was scaled back onto the friction circle."""
    utilisation: np.ndarray
    """|F| / (mu F_z) as requested (before any scaling)."""


def invert(f_l, f_c, fz, mu, b: float, c: float) -> TyreInverse:
    """Slip and slip angle that produce the force (F_L, F_C) (safety paper section 5.7).

    The force magnitude fixes the combined slip on the rising branch of the magic formula,
    sigma = tan(asin(|F| / (mu F_z)) / C) / B, and its direction fixes (sigma_L, sigma_C);
    then kappa = sigma_L / (1 - sigma_L) and tan(alpha) = sigma_C / (1 - sigma_L).
    Requests beyond the circle are scaled onto it and flagged ``saturated``.

    Parameters
    ----------
    f_l, f_c : array_like
        Longitudinal and cornering tyre forces in N (wheel LC frame).
    fz : array_like
        Vertical loads in N (> 0).
    mu : array_like
        Peak friction coefficient.
    b, c : float
        Magic-formula B and C.
    """
    f_l, f_c, fz, mu = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (f_l, f_c, fz, mu)))
    cap = mu * fz
    mag = np.hypot(f_l, f_c)
    util = np.divide(mag, cap, out=np.full_like(mag, np.inf), where=cap > 0)
    sat = util > 1.0 - 1e-12
    ratio = np.clip(util, 0.0, 1.0 - 1e-12)
    # Regularised sigma_r = sqrt(s^2 + eps^2): magnitude |F| = s / sigma_r * cap * sin(C atan(B sigma_r)).
    # Solve for s by Newton from the unregularised guess; converges in two or three steps.
    # The iterate is kept on the rising branch [0, sigma*]: the regularised peak lies O(eps^2) below
    # mu F_z, so for requests within that band of the circle Newton would otherwise step past the peak.
    s_peak = peak_slip(b, c)
    s = np.minimum(np.tan(np.arcsin(ratio) / c) / b, s_peak)
    for _ in range(6):
        sr = np.sqrt(s * s + SIGMA_EPS**2)
        g = s / sr * np.sin(c * np.arctan(b * sr)) - ratio
        dsr = s / sr
        dg = (SIGMA_EPS**2 / sr**3) * np.sin(c * np.arctan(b * sr)) + s / sr * np.cos(c * np.arctan(b * sr)) * c * b / (1 + (b * sr) ** 2) * dsr
        s = np.clip(s - np.divide(g, dg, out=np.zeros_like(g), where=dg > 0), 0.0, s_peak)
    s = np.where(sat, s_peak, s)
    with np.errstate(invalid="ignore", divide="ignore"):
        ul = np.where(mag > 0, f_l / np.where(mag > 0, mag, 1.0), 0.0)
        uc = np.where(mag > 0, f_c / np.where(mag > 0, mag, 1.0), 0.0)
    sl, sc = s * ul, s * uc
    kappa = sl / (1.0 - sl)
    alpha = np.arctan(sc / (1.0 - sl))
    return TyreInverse(kappa=kappa, alpha_rad=alpha, saturated=sat, utilisation=util)
