"""The rear axle of a 4WIM+2WS car for the online allocators: rear steers fixed at zero.

The safety paper's allocators (section 5) choose four body-frame tyre forces F_xy,i and the tyre
force inversion (section 5.7) turns each into a torque and a steer. A car that cannot steer its
rear wheels (``4wim-2ws``, mintime eq 13) has delta_3 = delta_4 = 0, so the rear slip angles are
set by the body motion alone, tan(alpha_i) = -v_C,i / |v_L,i| with (v_L, v_C) the wheel point's
velocity (mintime eq 6, safety eq 5, :func:`core.vehicle.slips`), and only the slip ratio
kappa_i is free. With sigma_L = kappa / (1 + kappa) = t and sigma_C = tan(alpha) (1 - t)
(eq 7), the force a rear tyre can produce is the one-parameter *combined-slip curve*

    F_i(t) = mu F_z,i (h(t), g(t)),  (h, g) = sin(C atan(B sigma)) (t, tan(alpha) (1 - t)) / sigma

(eqs 8-9, :func:`core.tyre.forces_from_theoretical`; wheel and body frame coincide at zero
steer, eq 3). The allocators take this curve, linearised at the previous step's t_0 (its
tangent at the current slip angle), as two affine equalities per call:

    n_x F_x,i + n_y F_y,i + n_0 mu F_z,i = 0,   F_z = f_z,bar + G F_xy  (eq 40d)

with (n_x, n_y) the unit normal (-g', h') / |(h', g')| and n_0 = -(n_x h(t_0) + n_y g(t_0)).
Each rear F_x is also kept within the curve's reach at this slip angle,
mu F_z h_lo <= F_x,i <= mu F_z h_hi (the forces at :data:`PEAK_FRACTION` of its braking and
traction peaks' slips, :func:`reach`, within 1 % of the peaks: the tangent line runs on beyond the
curve's ends, and a force there cannot be produced), and within a trust
region around the point of linearisation (:data:`TRUST_H`, a length along the tangent). QP(N) and the SOCP add the equalities as equality rows
and the bounds as eight inequality rows; PINV+QP and the causal rule use the explicit
form F_y,i = m_i F_x,i + k_i mu F_z,i (m = g'/h', k = g - m h; h' > 0 on the rising part of the
curve, see :data:`SLOPE_H_MIN`). The inversion (:class:`RearInverter`) then solves only t
(hence kappa) for the rear wheels with delta = 0: h(t) = F_x,i / (mu F_z,i) by bisection, and
reports the curve's own F_y at that t, so the difference to the allocator's F_y is the
linearisation error (second order in the change of F_x / (mu F_z) since the previous step).
"""
from __future__ import annotations

import casadi as ca

from .. import tyre, vehicle
from ..params import VehicleParams

REAR_STEERS = ("free", "zero")
"""``free``: four independently steered wheels (the safety paper's 4WIM+4WS allocation);
``zero``: the rear steers fixed at zero (4WIM+2WS)."""

POWERTRAIN_REAR_STEER = {"4wim-4ws": "free", "4wim-4ws-indep": "free", "4wim-2ws": "zero"}
"""The powertrains (:data:`core.powertrain.POWERTRAINS`) whose four wheel torques the allocators can
command, and the ``rear_steer`` of each: four free steers, or the rear steers fixed at zero."""

REAR = (2, 3)
"""Wheel indices of the rear axle (order fl, fr, rl, rr)."""

T_MIN, T_MAX = -1.0, 0.5
"""Range of the theoretical longitudinal slip t = kappa / (1 + kappa) searched (kappa in [-0.5, 1])."""

BISECTIONS = 36
"""Bisection steps of :func:`solve_slip` (the slip range 1.5 to ~2e-11)."""

REACH_BISECTIONS = 20
"""Bisection steps of :func:`reach` (a peak's slip to ~1.4e-6; h is flat there, so its value to ~1e-10)."""

TRUST_H = 0.15
"""Trust region of the linearisation, a length along its tangent in F / (mu F_z): |F_x,i / (mu F_z,i)
- h(t_0)| <= TRUST_H cos(theta), theta the tangent's angle to the F_x axis (:data:`TRUST_COS_MIN`),
so the linearisation error stays second order in a bounded step (the closed loop calls every 10 ms)."""

TRUST_COS_MIN = 0.2
"""Floor of cos(theta) in the trust region (at most five times narrower in F_x than TRUST_H). Near a
traction or braking peak the tangent turns towards the F_y axis: there a step of TRUST_H in F_x moved
F_y by several times as much along the tangent, off the curve, which bends fast there. On the hairpin
at F = 0.9 the rear-left wheel's slip then jumped between two such tangents at every call (kappa
0.12 <-> 0.29 every 10 ms, the F_y assumed up to 0.23 mu F_z off the curve)."""

PEAK_FRACTION = 0.85
"""The linearisation point t_0 is kept within this fraction of the traction and braking peaks'
slips: at a peak the tangent turns vertical (dh/dt = 0), F_x would be pinned there and F_y free
along it."""

TRUST_SHRINK = 0.5
"""Adaptive trust region: a rear wheel whose linearisation slip turned back since the previous call
(its step against the previous step's sign) gets this fraction of its trust region for the next,
and one whose slip went on gets it back (divided by it, up to the whole). Linearised at the previous
call's slip, a saturated allocation with a rear tyre near the top of its lateral force jumped to the
far side of the curve's tangent at every call: on Monaco at F = 0.9 (QP(6)) the rear-left slip at a
fixed state and demand alternated between 0 and -0.02 and its F_x between 0 and -530 N for good,
and the second differences of the torque commands exceeded 100 N m in 2228 of 3498 calls (257 with
four free steers)."""

TRUST_SCALE_MIN = 1.0 / 64.0
"""Smallest fraction of the trust region (:data:`TRUST_SHRINK`)."""

TRUST_STEP_MIN = 1e-6
"""A change of the linearisation slip t smaller than this is no step (neither turns back nor goes on)."""

SLOPE_H_MIN = 1e-3
"""Floor of dh/dt in the explicit form F_y = m F_x + k mu F_z (the curve's tangent turns
vertical at the traction and braking peaks)."""


def tan_alpha(vx, vy, yaw_rate, p: VehicleParams):
    """tan(alpha_i) of the rear wheels at zero steer, (2,): -v_C / |v_L| (eq 5, as the plant)."""
    v_l, v_c = vehicle.wheel_velocities(vx, vy, yaw_rate, ca.DM.zeros(4), p)
    v_ls = vehicle.smooth_abs(v_l)
    return ca.vertcat(*[-v_c[i] / v_ls[i] for i in REAR])


def curve(t, tan_a, p: VehicleParams):
    """(h, g): the normalised rear-tyre force F / (mu F_z) at theoretical slip t and slip angle tan_a."""
    return tyre.forces_from_theoretical(t, tan_a * (1 - t), 1.0, 1.0, p.tyre_b, p.tyre_c)


def reach(tan_a, p: VehicleParams):
    """(h_lo, h_hi, t_lo, t_hi): the braking and traction peaks of h at this slip angle and where
    they are (one wheel, CasADi SX).

    dh/dt > 0 between the two peaks and < 0 beyond them, so :data:`REACH_BISECTIONS` bisection steps
    on its sign in [0, T_MAX] and [T_MIN, 0] find them. F_x,i / (mu F_z,i) outside [h_lo, h_hi]
    cannot be produced at zero steer and this slip angle.
    """
    ts = ca.SX.sym("t")
    ta = ca.SX.sym("ta")
    h, _ = curve(ts, ta, p)
    hf = ca.Function("rear_h", [ts, ta], [h, ca.jacobian(h, ts)])
    out = []
    for lo, hi, sgn in ((0.0, T_MAX, 1.0), (0.0, -T_MIN, -1.0)):
        lo, hi = ca.SX(lo), ca.SX(hi)
        for _ in range(REACH_BISECTIONS):
            mid = 0.5 * (lo + hi)
            _, dh = hf(sgn * mid, tan_a)
            rising = dh > 0
            lo = ca.if_else(rising, mid, lo)
            hi = ca.if_else(rising, hi, mid)
        t_pk = sgn * 0.5 * (lo + hi)
        out.append((hf(t_pk, tan_a)[0], t_pk))
    return out[1][0], out[0][0], out[1][1], out[0][1]


def tangent(t0, tan_a, p: VehicleParams, trust_scale=1.0) -> dict:
    """The curve's point and tangent at t0 (elementwise on the two rear wheels, CasADi SX).

    Returns h0, g0, dh, dg (d/dt), the unit normal nx, ny and n0 of the equality
    nx F_x + ny F_y + n0 mu F_z = 0, and the explicit form's slope m and offset k
    (F_y = m F_x + k mu F_z), the curve's reach h_lo, h_hi (:func:`reach`), the point of
    linearisation t0 (kept off the peaks, :data:`PEAK_FRACTION`) and the trust region's half-width
    in h (:data:`TRUST_H`, :data:`TRUST_COS_MIN`, times ``trust_scale``, per wheel: :data:`TRUST_SHRINK`).
    """
    ts = ca.SX.sym("t")
    ta = ca.SX.sym("ta")
    h, g = curve(ts, ta, p)
    fn = ca.Function("rear_curve", [ts, ta], [h, g, ca.jacobian(h, ts), ca.jacobian(g, ts)])
    out: dict = {k: [] for k in ("h0", "g0", "dh", "dg", "nx", "ny", "n0", "m", "k", "h_lo", "h_hi", "t0", "trust")}
    scale = trust_scale if isinstance(trust_scale, (ca.SX, ca.DM)) else ca.DM([trust_scale, trust_scale])
    for i in range(2):
        _, _, t_lo, t_hi = reach(tan_a[i], p)
        # the reach asked of the allocators: the curve's force at PEAK_FRACTION of each peak's slip
        # where the inversion's slip still follows the force (at the peak itself dh/dt = 0: a request a
        # hair below or above it moved the slip between 0.15 and 0.29 from one call to the next)
        out["h_lo"].append(fn(PEAK_FRACTION * t_lo, tan_a[i])[0])
        out["h_hi"].append(fn(PEAK_FRACTION * t_hi, tan_a[i])[0])
        t_lin = ca.fmin(ca.fmax(t0[i], PEAK_FRACTION * t_lo), PEAK_FRACTION * t_hi)
        out["t0"].append(t_lin)
        h0, g0, dh, dg = fn(t_lin, tan_a[i])
        norm = ca.sqrt(dh ** 2 + dg ** 2 + 1e-30)
        nx, ny = -dg / norm, dh / norm
        m = dg / ca.fmax(dh, SLOPE_H_MIN)
        # |delta h| within TRUST_H along the tangent, times the wheel's adaptive scale (TRUST_SHRINK)
        trust = TRUST_H * ca.fmax(TRUST_COS_MIN, ca.fabs(dh) / norm) * scale[i]
        for key, val in (("h0", h0), ("g0", g0), ("dh", dh), ("dg", dg), ("nx", nx), ("ny", ny),
                         ("n0", -(nx * h0 + ny * g0)), ("m", m), ("k", g0 - m * h0), ("trust", trust)):
            out[key].append(val)
    return {k: ca.vertcat(*v) for k, v in out.items()}


def solve_slip(target, tan_a, p: VehicleParams):
    """t with h(t) = target for one rear wheel (CasADi SX), on the rising branch of the curve.

    h(0) = 0 and h rises to a traction peak for t > 0 and falls to a braking peak for t < 0,
    beyond which it turns back. With u = |t| on the target's side, the predicate
    "sign * h(sign * u) >= |target| or the curve has turned back at u" is monotone in u, so
    :data:`BISECTIONS` bisection steps find the root, or the peak where the target is out of
    reach (a saturated request). Returns (t, |h(t) - target|).
    """
    ts = ca.SX.sym("t")
    ta = ca.SX.sym("ta")
    h, _ = curve(ts, ta, p)
    hf = ca.Function("rear_h", [ts, ta], [h, ca.jacobian(h, ts)])
    sgn = ca.if_else(target >= 0, 1.0, -1.0)
    lo, hi = 0.0 * target, ca.if_else(target >= 0, T_MAX, -T_MIN)
    goal = ca.fabs(target)
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        hv, dh = hf(sgn * mid, tan_a)
        ok = ca.logic_or(sgn * hv >= goal, dh < 0)
        hi = ca.if_else(ok, mid, hi)
        lo = ca.if_else(ok, lo, mid)
    t = sgn * hi
    hv, _ = hf(t, tan_a)
    return t, ca.fabs(hv - target)
