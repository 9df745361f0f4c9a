"""The causal torque-allocation rule of the mintime paper (eqs 22, 25, 26), written once.

de Castro et al. 2014, Section 4: with the driver's torque sum u_T (eq 13), the front steer
delta_1 and the accelerations (a_x, a_y) (or a load estimate F_z), the wheel torques are

    T_1l = u_T g0 (1 - g1),   T_1r = u_T g0 g1,
    T_2l = u_T (1 - g0)(1 - g2),   T_2r = u_T (1 - g0) g2                      (eq 22)

with the left/right ratios from the loads (eq 25b; eq 26b with eq 4)

    g1 = F_z1r / (F_z1l + F_z1r),   g2 = F_z2r / (F_z2l + F_z2r)

and the front/rear ratio (eq 25a; Lemma 4.1 with all tyre forces along the CoG force
direction phi, cos phi : sin phi = a_x : a_y)

    g0 = F_zf N_f / (F_zf N_f + F_zr N_r),
    N_f = a_x cos delta_1 + a_y sin delta_1,   N_r = a_x cos delta_2 + a_y sin delta_2,

F_zf, F_zr the axle loads. With delta_2 = 0 this is the paper's eq (25a) exactly; delta_2
(rear steer, 4WIM + 4WS) generalises it the same way Lemma 4.1 does. docs/pitfalls.md ("Slips in the papers'
text") lists the typo fixed here: the rear axle load of eq (26b) is proportional to g a + h a_x (eq 4),
not g b + h a_x.

The pole of g0 and how it is treated
------------------------------------
Write D = (F_zf N_f + F_zr N_r) / (F_zf + F_zr) (an acceleration) and
N = F_zf N_f / (F_zf + F_zr), so g0 = N / D. Besides the removable 0/0 on a straight at zero
acceleration, D has a real zero where a_x (cos delta_1 + F_zr/F_zf) = -a_y sin delta_1: mild
braking mid-corner. There front and rear wheels would push in opposite directions with equal
and opposite torque, so u_T -> 0 while the torques stay finite and g0 = T_front/u_T -> +-inf.
The paper clips g0 to [-1, 1] (Section 4.2), which then jumps from +1 to -1 across the pole:
a discontinuity in the constraints of the causal minimum-time problem and a torque step in
an online allocator.

Here the rule is kept exactly where the paper's rule is not clipped, and made C1 through
the pole, with one width eps (dimensionless) that can be used as a continuation parameter:

* where |D| >= eps |N| the quotient N / D is used as it is (for eps <= 1 this covers the
  whole normal range |g0| <= 1, straight lines and coasting included: no distortion there);
* where |D| < eps |N| (the exact ratio would exceed 1/eps in magnitude: more torque on one
  axle than u_T itself, the other axle pulling the opposite way) N / D = 1/q with q = D / N
  is replaced by the odd cubic (2 (q/eps) - (q/eps)^3) / eps, which meets 1/q with the same
  value and slope at q = +-eps and passes through 0 at the pole (all torque to the rear
  axle, where u_T is nearly zero anyway) instead of through infinity;
* the clip to [-1, 1] is a smooth saturation
  sat(x) = (sqrt((x + 1)^2 + w^2) - sqrt((x - 1)^2 + w^2)) / 2 (w = :data:`SAT_WIDTH`),
  which tends to the paper's clip as w -> 0 (error below w^2/4 for |x| <= 1 - w).

So the result differs from the paper's clipped rule only where |D| < eps |N|, and there it
moves from +1 through 0 to -1 smoothly instead of jumping; eps -> 0 and w -> 0 recover the
paper's rule and its jump. eps_0 = 1e-3 m/s^2 settles a = 0 (N = D = 0) exactly.
:data:`GAMMA0_EPS` (0.25: only where the exact front share would exceed 4 u_T) is what the
minimum-time problem's causal mode imposes and what an online allocator should use; the
``continuation`` start of ``core.mintime`` passes through wider passages
(:data:`GAMMA0_EPS_CONTINUATION`) first. Measured (docs/reproduction.md): on the hairpin and
on Monaco the causal time moves by less than 0.05 % between eps = 1 and eps = 0.1.

Everything below is written over CasADi symbols (SX or MX, or plain numbers); the
``casadi.Function`` wrappers (:func:`causal_function`, :func:`ratio_function`) evaluate it
numerically and vectorise with ``.map(n)``. Wheel order (1l, 1r, 2l, 2r).
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca

from core.params import VehicleParams
from core.vehicle import vertical_loads

GAMMA0_EPS = 0.25
"""Half-width eps (in D / N) of the smooth passage of gamma0 through its pole (module docstring)."""
GAMMA0_EPS_CONTINUATION = (1.0, 0.5, GAMMA0_EPS)
"""The eps sequence of the causal minimum-time problem's ``continuation`` start."""
GAMMA0_EPS_ABS = 1e-3
"""Absolute floor eps_0 of the regularised denominator, m/s^2 (only matters at a = 0)."""
SAT_WIDTH = 0.02
"""Width w of the smooth saturation of gamma0 to [-1, 1] (dimensionless)."""


def smooth_clip(x, width: float = SAT_WIDTH):
    """Smooth saturation of ``x`` to [-1, 1]: ((x+1)^2 + w^2)^(1/2)/2 - ((x-1)^2 + w^2)^(1/2)/2.

    ``width = 0`` gives the hard clip (fmin/fmax), which also accepts +-inf.
    """
    if width == 0:
        return ca.fmin(ca.fmax(x, -1), 1)
    return 0.5 * (ca.sqrt((x + 1) ** 2 + width**2) - ca.sqrt((x - 1) ** 2 + width**2))


def gamma0(ax, ay, fz_front, fz_rear, delta_front, delta_rear=0, eps=GAMMA0_EPS, width: float = SAT_WIDTH):
    """Front/rear torque ratio gamma0 (mintime eq 25a, generalised to rear steer), smoothed.

    Parameters
    ----------
    ax, ay : CasADi expression or float
        CoG accelerations in the body frame, m/s^2 (the force direction of Lemma 4.1).
    fz_front, fz_rear : CasADi expression or float
        Axle loads F_z1l + F_z1r and F_z2l + F_z2r, N.
    delta_front, delta_rear : CasADi expression or float
        Steer angles of the front and rear wheels, rad (rear 0 for 2WS, as in the paper).
    eps : float
        Half-width of the smooth passage through the pole, in D / N (0 gives the unregularised
        quotient N / D, clipped).
    width : float
        Width of the smooth saturation to [-1, 1] (0 gives the paper's hard clip).
    """
    n_f = ax * ca.cos(delta_front) + ay * ca.sin(delta_front)
    n_r = ax * ca.cos(delta_rear) + ay * ca.sin(delta_rear)
    total = fz_front + fz_rear
    num = fz_front * n_f / total
    den = (fz_front * n_f + fz_rear * n_r) / total
    e0 = GAMMA0_EPS_ABS**2
    quotient = num * den / (den**2 + e0)  # N / D, used where |D| >= eps |N| (no pole there)
    if isinstance(eps, (int, float)) and eps == 0:
        return smooth_clip(quotient, width)
    q = den * num / (num**2 + e0) / eps  # (D / N) / eps, in (-1, 1) on the other branch
    through_pole = (2 * q - q**3) / eps  # C1 continuation of N / D = 1 / (D / N) through D = 0
    return smooth_clip(ca.if_else(ca.fabs(den) >= eps * ca.fabs(num), quotient, through_pole), width)


def gamma_ratios(ax, ay, fz, delta_front, delta_rear=0, eps=GAMMA0_EPS, width: float = SAT_WIDTH):
    """(gamma0, gamma1, gamma2) from accelerations and a vertical-load estimate (eqs 25a-b).

    ``fz`` is the 4-vector (1l, 1r, 2l, 2r) of the load estimate (eq 4 or a richer model);
    gamma1 = F_z1r/(F_z1l + F_z1r), gamma2 = F_z2r/(F_z2l + F_z2r) (eq 25b).
    """
    ff = fz[0] + fz[1]
    fr = fz[2] + fz[3]
    g0 = gamma0(ax, ay, ff, fr, delta_front, delta_rear, eps, width)
    return g0, fz[1] / ff, fz[3] / fr


def gamma_ratios_from_accelerations(ax, ay, delta_front, params: VehicleParams, delta_rear=0,
                                    eps=GAMMA0_EPS, width: float = SAT_WIDTH):
    """(gamma0, gamma1, gamma2) with the quasi-static loads of eq (4) (the paper's eq 26).

    Equivalent to eq (26) with the gamma2 denominator read as g a + h a_x.
    """
    return gamma_ratios(ax, ay, vertical_loads(ax, ay, params), delta_front, delta_rear, eps, width)


def torques_from_ratios(u_t, g0, g1, g2):
    """Wheel torques (1l, 1r, 2l, 2r) from the torque sum and the ratios (eq 22)."""
    return ca.vertcat(u_t * g0 * (1 - g1), u_t * g0 * g1, u_t * (1 - g0) * (1 - g2), u_t * (1 - g0) * g2)


def shares(g0, g1, g2):
    """The torque shares T_i / u_T (eq 22 with u_T = 1): a 4-vector summing to 1."""
    return torques_from_ratios(1, g0, g1, g2)


def ratios_from_torques(torque, floor_nm: float = 1.0):
    """Allocation ratios implied by four wheel torques (eq 22 inverted).

    gamma0 = (T_1l + T_1r)/u_T, gamma1 = T_1r/(T_1l + T_1r), gamma2 = T_2r/(T_2l + T_2r).
    Returns numpy arrays; NaN where a denominator is below ``floor_nm`` in magnitude (the ratio
    is undefined there). ``torque`` has shape (N, 4) or (4,).
    """
    import numpy as np

    t = np.atleast_2d(np.asarray(torque, dtype=float))
    ut = t.sum(axis=1)
    tf = t[:, 0] + t[:, 1]
    tr = t[:, 2] + t[:, 3]

    def ratio(a, b):
        out = np.full(a.shape, np.nan)
        ok = np.abs(b) >= floor_nm
        out[ok] = a[ok] / b[ok]
        return out

    g = (ratio(tf, ut), ratio(t[:, 1], tf), ratio(t[:, 3], tr))
    if np.ndim(torque) == 1:
        return tuple(float(x[0]) for x in g)
    return g


@lru_cache(maxsize=16)
def _causal_function(params: VehicleParams, width: float) -> ca.Function:
    u_t, ax, ay, d1, d2, eps = (ca.SX.sym(n) for n in ("u_t", "ax", "ay", "delta_front", "delta_rear", "eps"))
    g0, g1, g2 = gamma_ratios_from_accelerations(ax, ay, d1, params, d2, eps, width)
    return ca.Function(
        "causal_allocation", [u_t, ax, ay, d1, d2, eps], [torques_from_ratios(u_t, g0, g1, g2), ca.vertcat(g0, g1, g2)],
        ["u_t", "ax", "ay", "delta_front", "delta_rear", "eps"], ["torque", "gamma"],
    )


def causal_function(params: VehicleParams, width: float = SAT_WIDTH) -> ca.Function:
    """``Function('causal_allocation', [u_t, ax, ay, delta_front, delta_rear, eps], [torque(4), gamma(3)])``.

    The whole causal rule with the eq (4) load estimate, for numeric use (online allocation,
    tests, plots). Pass ``eps=GAMMA0_EPS`` for the production rule, ``delta_rear=0`` for 2WS.
    Vectorise with ``.map(n)``.

    Example::

        f = causal_function(load_vehicle("mintime2014"))
        torque, gamma = f(800.0, 3.0, 6.0, 0.05, 0.0, GAMMA0_EPS)
    """
    return _causal_function(params, float(width))


@lru_cache(maxsize=4)
def ratio_function(width: float = SAT_WIDTH) -> ca.Function:
    """``Function('causal_ratios', [ax, ay, fz(4), delta_front, delta_rear, eps], [gamma(3)])``.

    The ratios from an external vertical-load estimate (eq 25), for an online allocator with
    its own load observer.
    """
    ax, ay, d1, d2, eps = (ca.SX.sym(n) for n in ("ax", "ay", "delta_front", "delta_rear", "eps"))
    fz = ca.SX.sym("fz", 4)
    g = gamma_ratios(ax, ay, fz, d1, d2, eps, width)
    return ca.Function("causal_ratios", [ax, ay, fz, d1, d2, eps], [ca.vertcat(*g)],
                       ["ax", "ay", "fz", "delta_front", "delta_rear", "eps"], ["gamma"])


__all__ = [
    "GAMMA0_EPS", "GAMMA0_EPS_CONTINUATION", "SAT_WIDTH", "smooth_clip", "gamma0", "gamma_ratios",
    "gamma_ratios_from_accelerations", "torques_from_ratios", "shares", "ratios_from_torques",
    "causal_function", "ratio_function",
]
