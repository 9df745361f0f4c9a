"""Numeric data of the allocation problems, derived from :mod:`core.vehicle` (never re-derived).

Everything the allocators need per call is affine in the decision variables except the
resistance forces, so the physics enters as:

* ``B`` (3 x 8): the generalised-force map of eq (2), :func:`core.vehicle.b_matrix`;
* ``G`` (4 x 8) and ``f_z,bar`` (4): the quasi-static loads as a function of the tyre forces,
  F_z = f_z,bar(v) + G F_xy (eq 40d / 27e): ``vertical_loads(cog_accelerations(B F_xy, v))`` from
  the vehicle module. The paper's eqs (27e), (29d), (37d), (40d) leave the resistance forces out of
  the load transfer while its eq (12e) keeps them (docs/pitfalls.md "Slips in the papers' text"); by default we follow the
  allocation equations (``include_resistance=False``, the paper's load model); with
  ``include_resistance=True`` the allocator's loads are the plant's quasi-static loads (its effect
  on the Norisring lap is measured in docs/allocation.md);
* the loads implied by the demand itself, F_z(F*) (eq 31), saturated, for the weights R(F*);
* the drive limit (eq 40f, Appendix 3 eq A4) on each wheel's *wheel-frame* longitudinal force F_L,i,
  the force whose torque T_i = r F_L,i the motor gives (eq A2), as rows of every allocator
  (:meth:`AllocationModel.drive_rows`). The paper reads it in the body frame, W(delta) ~ I (eq A4):
  with a motor fault (a lost motor: bound 0) a steered wheel was still asked for r F_y sin(delta)
  of torque by the tyre force inversion. F_L depends on the force through the steer the inversion
  picks (delta = beta + alpha(F)), and F_L(F_xy,i) is convex, so the rows are its tangents: one at
  zero force (F_L = cos(beta_i) F_x,i + sin(beta_i) F_y,i, beta_i the wheel point's velocity
  direction; at zero steer the paper's F_x,i) and up to :data:`DRIVE_CUTS` cuts per wheel at forces
  where a solve of the same call asked too much, added and solved again (Kelley's cutting-plane
  method) until the inversion's F_L meets the bound to :data:`DRIVE_TOL_N`
  (:meth:`AllocationModel.add_drive_cuts`, the loop of :meth:`.base.Allocator.allocate`). A single
  row at the previous step's steer (cos(delta_prev) F_x + sin(delta_prev) F_y) is a secant of that
  convex function, optimistic away from the previous force: at an active bound the allocator
  flipped a wheel's lateral force every step to gain drive from the tilt, and the steers chattered
  (0.5 rad period-2 swings on the healthy L90, measured), so it is not used (docs/pitfalls.md
  "The drive bound of a steered wheel"). ``drive_bound="body"`` keeps the paper's form.

Each allocator writes its whole per-call problem data (weights, pseudo-inverse, constraint
matrices) as one CasADi SX function of (F*, v_x, v_y, mu, an optional load estimate, the drive cuts) built from
these expressions, and evaluates it through a CasADi function buffer: one call of well under ten
microseconds instead of dozens of small numpy operations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import vehicle
from ..params import VehicleParams
from ..powertrain import MotorLimits, limit_set
from . import rear
from .inversion import V_MIN, drive_tangent_function
from .types import AllocationError, VehicleState

V_MIN_POWER_MPS = 1.0
"""Below this speed the power limit P/v_x (Appendix 3, eq A4) is evaluated at this speed."""

UNLIMITED_N = 1e9
"""Drive limit used when the limit set has no motor limit (N)."""


DRIVE_BOUNDS = ("wheel", "body")
"""Where the drive limit (eq 40f) acts: ``wheel``, on the wheel-frame longitudinal force F_L,i
whose torque the motor gives (tangent rows and cuts, the default); ``body``, on the body-frame F_x,i
(the paper's approximation W(delta) ~ I, Appendix 3 eq A4)."""

DRIVE_CUTS = 6
"""Cuts per wheel of the wheel-frame drive bound in one call (two per solve that asked too much; once
all are used a new one replaces the one with the most slack, :meth:`AllocationModel.add_drive_cuts`)."""

DRIVE_TOL_N = 0.3
"""The wheel-frame drive bound counts as met when the inversion's F_L,i exceeds it by at most this
(N; 0.1 N m of torque at r = 0.3 m)."""

DRIVE_ROUNDS = 12
"""Solves per call at most (each after adding the cuts of the wheels that asked too much). In the
closed loop a call takes one solve, two where a bound is active (up to 8 on the 4WIM+2WS dlc with a
lost motor); 200 random 0.5-1.6 g saturated demands (several wheels at their power limit at once)
took 2.4 on average and at most 10 (measured, QP(12)); a call still above the bound after the last
is flagged ``drive_excess_n``."""

DRIVE_CUT_USE_MAX = 0.9999
"""A cut at a force beyond this friction use |F| / (mu F_z) is placed at the force scaled back to it.
At the peak of the magic formula the combined slip's derivative d s / d|F| is infinite, and so is
F_L's radial slope (its tangent there is vertical; the inversion's saturated branch, s = s_peak,
differentiates another function); a tangent just inside is still a valid cut. Between 0.9999 and
1 F_L still rises by ~15 N (measured at 3.8 kN of load), so a tyre at its friction peak may be asked
that much above its drive bound when the cut cannot separate it (``drive_excess_n``)."""

DRIVE_RAY_NEWTON = 8
"""Newton steps for the point where the ray to a cut-off force meets the drive bound
(:meth:`AllocationModel.add_drive_cuts`); F_L(t F) is convex and rising in t, so from t = 1 they
approach it from outside."""

DRIVE_CUT_SHRINK = 0.25
"""The second cut of a wheel that asked too much is at its force with the component across the
wheel point's velocity times this (:meth:`AllocationModel.add_drive_cuts`)."""

DRIVE_OFF_SCALE = 100.0
"""An unused cut is the row F_x,i <= DRIVE_OFF_SCALE m g / 4 (never active: no tyre force comes near;
a zero row, or one with the 1e9 N of an absent motor limit, made Clarabel call absurd demands primal
infeasible)."""



MAX_POLYGON_SIDES = 1000
"""The largest N of a ``qpN`` polygon: its inscribed loss is 5e-6 of the circle (the exact circle is
``socp``). qp1000 took 1.8 s on allocation-bench's point-mass lap, qp100000 50 s and 1.5 GB, and a
larger N had no bound at all."""


def friction_polygon(n: int, kind: str = "inscribed", rotation_rad: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Half-space description C f <= D of the N-gon approximating the unit friction circle (eq 39).

    Facet k has the outward normal c_k = (cos t_k, sin t_k), t_k = t_0 + 2 pi k / N.

    Parameters
    ----------
    n : int
        Number of half-spaces N (3 to :data:`MAX_POLYGON_SIDES`).
    kind : {"inscribed", "circumscribed"}
        ``inscribed``: vertices on the circle, D = cos(pi/N) (never asks a tyre for more than its
        circle; loses up to 1 - cos(pi/N) of force mid-facet). ``circumscribed``: facets tangent
        to the circle, D = 1 (no force lost, but a tyre may be asked for up to 1/cos(pi/N) of its
        circle at a vertex).
    rotation_rad : float, optional
        t_0. Default: pi/2 for even N (a facet faces sideways, so pure cornering meets a facet and
        the peak lateral loss is exactly 1 - cos(pi/N); N = 6 then has vertices fore and aft, N = 12
        facets on both axes), 0 for odd N (a facet faces forward). Both choices keep the polygon
        symmetric about the x axis, so the allocation is left/right mirror symmetric.

    Returns
    -------
    C : ndarray (N, 2)
    D : ndarray (N,)
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 3 <= n <= MAX_POLYGON_SIDES:
        raise AllocationError(f"polygon needs 3 <= N <= {MAX_POLYGON_SIDES} half-spaces (the exact circle: socp), "
                              f"got {n!r}")
    if kind not in ("inscribed", "circumscribed"):
        raise AllocationError(f"polygon kind must be 'inscribed' or 'circumscribed', got {kind!r}")
    t0 = (math.pi / 2 if n % 2 == 0 else 0.0) if rotation_rad is None else float(rotation_rad)
    t = t0 + 2 * math.pi * np.arange(n) / n
    c = np.column_stack([np.cos(t), np.sin(t)])
    c[np.abs(c) < 1e-15] = 0.0
    d = np.full(n, math.cos(math.pi / n) if kind == "inscribed" else 1.0)
    return c, d


class CompiledFn:
    """A CasADi function evaluated through a buffer: inputs and outputs are fixed numpy arrays.

    Matrix outputs are exposed as C-ordered (rows, cols) views (the function returns their
    transposes densely, whose column-major storage is the row-major matrix).
    """

    def __init__(self, name: str, inputs: list, input_arrays: list[np.ndarray], outputs: dict):
        exprs, self.shapes = [], {}
        for k, e in outputs.items():
            e = ca.SX(e)
            self.shapes[k] = e.shape
            exprs.append(ca.densify(e.T) if e.shape[1] > 1 else ca.densify(e))
        self.fn = ca.Function(name, inputs, exprs, [str(i) for i in range(len(inputs))], list(outputs))
        buf, ev = self.fn.buffer()
        for i, a in enumerate(input_arrays):
            if a.size != self.fn.nnz_in(i):
                raise AllocationError(f"{name}: input {i} has {a.size} entries, expected {self.fn.nnz_in(i)}")
            buf.set_arg(i, memoryview(a))
        self.out: dict[str, np.ndarray] = {}
        for i, (k, shp) in enumerate(self.shapes.items()):
            flat = np.zeros(shp[0] * shp[1])
            buf.set_res(i, memoryview(flat))
            self.out[k] = flat if shp[1] == 1 else flat.reshape(shp)
        self._buf, self._ev = buf, ev

    def __call__(self) -> dict[str, np.ndarray]:
        self._ev()
        return self.out


@dataclass
class CallInput:
    """The repaired input of one call (internal)."""

    fstar: np.ndarray
    vx: float
    vy: float
    yaw_rate: float
    mu: float
    issues: list


INPUT_NAMES = ("fstar", "vx", "vy", "yaw_rate", "mu", "fz_est", "use_est", "fx_scale", "fx_offset",
               "cut_gx", "cut_gy", "cut_gz", "cut_c", "cut_on")
"""The per-call inputs of every compiled function of a model, in order (``rear_t0`` and
``rear_trust`` follow with ``rear_steer='zero'``); their buffers are :attr:`AllocationModel.input_buffers`."""


class AllocationModel:
    """Symbolic building blocks and per-call input handling for one vehicle, limit set and weighting.

    Parameters
    ----------
    params : VehicleParams
    limits : str or MotorLimits
        ``motors`` (Table A1: 777 N m and 36 kW per wheel, eq 40f) or ``friction`` (no motor limit).
    q_weights : (3,) floats, optional
        Diagonal of Q in ||Q z||^2 (eq 27a); default ``params.controller.q_weights`` = (1, 1, 5).
    include_resistance : bool
        Whether the load transfer uses (F - R(v)) / m (eq 12e) or F / m (eqs 27e, 40d; the default).
    fz_weight_bounds : (float, float)
        Saturation of the loads in R(F*) (eq 31) as fractions of the mean static load m g / 4:
        "we may saturate the calculation of the vertical forces ... avoiding negative or excessive
        vertical loads". Default (0.05, 3.0).
    rear_steer : {"free", "zero"}
        ``free``: four independently steered wheels (4WIM+4WS, safety section 2); ``zero``: the
        rear steers are fixed at zero (4WIM+2WS) and the rear tyres' forces lie on their
        combined-slip curve at the slip angle the body motion sets, linearised at the previous
        step (:mod:`.rear`; :meth:`rear_rows`, :meth:`rear_explicit`).
    drive_bound : {"wheel", "body"}
        :data:`DRIVE_BOUNDS`: the drive limit on the wheel-frame F_L,i (default) or, as the paper's
        eq (A4), on the body-frame F_x,i.

    Attributes
    ----------
    sym : dict
        Inputs ``fstar`` (3), ``vx``, ``vy``, ``yaw_rate``, ``mu``, ``fz_est`` (4), ``use_est`` (0/1) and
        the expressions ``fz_bar`` (4), ``g`` (4 x 8, dF_z/dF_xy), ``fz_weight`` (4), ``fx_max`` (4, per
        wheel: the bound on the wheel-frame longitudinal force F_L,i, N), ``drive_a`` (:attr:`n_drive_rows` x 8)
        and ``drive_b`` (:attr:`n_drive_rows`, N): the drive rows drive_a F_xy <= drive_b (:meth:`drive_rows`), ``b``.
    drive_rows_per_wheel, n_drive_rows : int
        Rows of each wheel's drive bound (1 with ``drive_bound='body'``, else 1 + :data:`DRIVE_CUTS`: the
        tangent at zero force, then the cuts; :meth:`wheel_drive_rows`) and of all four.
    inputs : list of ndarray
        The buffers every compiled function of this model reads, in the order of :data:`INPUT_NAMES`.
    input_buffers : dict
        The same buffers by name.
    """

    def __init__(self, params: VehicleParams, *, limits: str | MotorLimits = "motors",
                 q_weights=None, include_resistance: bool = False,
                 fz_weight_bounds: tuple[float, float] = (0.05, 3.0), rear_steer: str = "free",
                 drive_bound: str = "wheel"):
        self.params = params
        if rear_steer not in rear.REAR_STEERS:
            raise AllocationError(f"rear_steer must be one of {', '.join(rear.REAR_STEERS)}, got {rear_steer!r}")
        if drive_bound not in DRIVE_BOUNDS:
            raise AllocationError(f"drive_bound must be one of {', '.join(DRIVE_BOUNDS)}, got {drive_bound!r}")
        self.rear_steer = rear_steer
        self.drive_bound = drive_bound
        self.drive_rows_per_wheel = 1 if drive_bound == "body" else 1 + DRIVE_CUTS
        self.n_drive_rows = 4 * self.drive_rows_per_wheel
        self.limits = limit_set(limits, params) if isinstance(limits, str) else limits
        q = params.controller.q_weights if q_weights is None else tuple(float(v) for v in q_weights)
        if len(q) != 3 or not all(math.isfinite(v) and v > 0 for v in q):
            raise AllocationError(f"q_weights must be three positive numbers, got {q_weights!r}")
        self.q = np.array(q)
        self.include_resistance = bool(include_resistance)
        lo, hi = fz_weight_bounds
        if not 0 < lo < hi:
            raise AllocationError(f"fz_weight_bounds must satisfy 0 < low < high, got {fz_weight_bounds!r}")
        self.b = vehicle.b_matrix(params)
        self.scale_n = params.mass_kg * params.gravity_mps2 / 4
        """Force scale of the decision variables: the mean static wheel load m g / 4."""
        self.fz_weight_lo = lo * self.scale_n
        self.fz_weight_hi = hi * self.scale_n
        t = self.limits.torque_max_nm
        self.fx_torque_n = UNLIMITED_N if t is None else t / params.wheel_radius_m
        self.power_w = math.inf if self.limits.power_max_w is None else self.limits.power_max_w
        self._build_symbols()
        self._loads_fn = ca.Function("loads_at", [self._fxy_sym, self.sym["vx"], self.sym["vy"]], [self._fz_of_fxy])
        # the drive cuts of the call (wheel-frame bound): each wheel's cut points F0 (N), and the loads the
        # inversion reads them at (the wheel's load at the solve that made its latest cut)
        self._cut_fx, self._cut_fy = np.zeros((4, DRIVE_CUTS)), np.zeros((4, DRIVE_CUTS))
        self._cut_fz = np.full(4, self.scale_n)
        self._cut_fn = self._drive_fl_fn = None
        if self.drive_bound == "wheel":       # built here, so that no allocation call pays for it
            self._drive_fl_fn = drive_tangent_function(params, rear_steer)
            self._cut_fn = self._drive_fl_fn.map(DRIVE_CUTS)
        buf = self.input_buffers
        self._cut_gx, self._cut_gy = buf["cut_gx"].reshape(4, DRIVE_CUTS), buf["cut_gy"].reshape(4, DRIVE_CUTS)
        self._cut_gz = buf["cut_gz"].reshape(4, DRIVE_CUTS)
        self._cut_c, self._cut_on = buf["cut_c"].reshape(4, DRIVE_CUTS), buf["cut_on"].reshape(4, DRIVE_CUTS)

    # ------------------------------------------------------------------------------
    def _build_symbols(self) -> None:
        p = self.params
        fstar = ca.SX.sym("fstar", 3)
        vx, vy, yaw_rate, mu = ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("yaw_rate"), ca.SX.sym("mu")
        fz_est, use_est = ca.SX.sym("fz_est", 4), ca.SX.sym("use_est")
        rear_t0, rear_trust = ca.SX.sym("rear_t0", 2), ca.SX.sym("rear_trust", 2)
        fx_scale, fx_offset = ca.SX.sym("fx_scale", 4), ca.SX.sym("fx_offset", 4)
        nc = 4 * DRIVE_CUTS     # the cuts, wheel by wheel: entry i DRIVE_CUTS + j is wheel i's cut j
        cut_gx, cut_gy, cut_gz, cut_c, cut_on = (ca.SX.sym(n, nc) for n in ("cut_gx", "cut_gy", "cut_gz", "cut_c", "cut_on"))
        k = 1.0 if self.include_resistance else 0.0

        def loads(gen):
            # R(0, 0) = 0 exactly, so k = 0 gives the paper's F / m form of eq (40d).
            ax, ay = vehicle.cog_accelerations(gen, vx * k, vy * k, p)
            return vehicle.vertical_loads(ax, ay, p)

        fxy = ca.SX.sym("fxy", 8)
        fz_model = loads(vehicle.generalised_forces(fxy[0::2], fxy[1::2], p))
        g_model = ca.jacobian(fz_model, fxy)
        if ca.depends_on(g_model, ca.vertcat(fxy, vx, vy)):
            raise AllocationError("vertical_loads is not affine in the tyre forces; the allocators assume eq (40d)")
        fz_off = ca.substitute(fz_model, fxy, ca.DM.zeros(8))
        self._fxy_sym, self._fz_of_fxy = fxy, fz_model
        fz_bar = ca.if_else(use_est > 0.5, fz_est, fz_off)
        g = (1 - use_est) * g_model
        fz_dem = ca.if_else(use_est > 0.5, fz_est, loads(fstar))           # eq (31)
        fz_weight = ca.fmin(ca.fmax(fz_dem, self.fz_weight_lo), self.fz_weight_hi)
        fx_max = ca.fmin(self.fx_torque_n, self.power_w / ca.fmax(vx, V_MIN_POWER_MPS)) if math.isfinite(self.power_w) \
            else ca.SX(self.fx_torque_n)
        # Per-wheel drive bound (eq 40f); motor faults (core.faults) scale it or replace it by a held torque,
        # which the motor holds only within its own limits (as the plant, core.plant)
        fx_max = ca.fmin(ca.fmax(fx_scale * fx_max + fx_offset, -fx_max), fx_max)
        # ... on the wheel-frame longitudinal force F_L,i (the motor torque is T_i = r F_L,i, eqs 3, A2): the
        # tangent of F_L(F_xy,i) at zero force, where the inversion steers along the wheel point's velocity
        # (delta_i = beta_i), then the cuts F_L(F0, F_z0) + grad F_L (F - F0, F_z - F_z0) <= fx_max with the loads
        # F_z = f_z,bar + G F_xy of eq (40d), linear in F_xy (.inversion.drive_tangent_function).
        # A rear wheel of 4WIM+2WS has delta = 0: F_L = F_x; "body": the paper's F_x,i (eq A4).
        ux, uy = vehicle.wheel_velocities(vx, vy, yaw_rate, ca.DM.zeros(4), p)
        beta = ca.if_else(ca.sqrt(ux ** 2 + uy ** 2) > V_MIN, ca.atan2(uy, ux), 0)
        drive_a = ca.SX.zeros(self.n_drive_rows, 8)
        drive_b = ca.SX.zeros(self.n_drive_rows)
        for i in range(4):
            row = self.wheel_drive_rows(i).start
            fixed_wheel = self.drive_bound == "body" or (self.rear_steer == "zero" and i in rear.REAR)
            if fixed_wheel:
                drive_a[row, 2 * i] = 1.0
            else:
                drive_a[row, 2 * i], drive_a[row, 2 * i + 1] = ca.cos(beta[i]), ca.sin(beta[i])
            drive_b[row] = fx_max[i]
            for j in range(self.drive_rows_per_wheel - 1):      # an unused cut: F_x,i <= DRIVE_OFF_SCALE m g / 4
                e = i * DRIVE_CUTS + j
                on = 0.0 if fixed_wheel else cut_on[e]
                drive_a[row + 1 + j, :] = on * cut_gz[e] * g[i, :]
                drive_a[row + 1 + j, 2 * i] += on * cut_gx[e] + (1 - on)
                drive_a[row + 1 + j, 2 * i + 1] += on * cut_gy[e]
                drive_b[row + 1 + j] = ca.if_else(on > 0.5, fx_max[i] - cut_c[e] - cut_gz[e] * fz_bar[i],
                                                  DRIVE_OFF_SCALE * self.scale_n)
        self.sym = {"fstar": fstar, "vx": vx, "vy": vy, "yaw_rate": yaw_rate, "mu": mu, "fz_est": fz_est, "use_est": use_est,
                    "fz_bar": fz_bar, "g": g, "fz_weight": fz_weight, "fx_max": fx_max, "drive_a": drive_a,
                    "drive_b": drive_b, "b": ca.DM(self.b), "rear_t0": rear_t0}
        syms = {"fstar": fstar, "vx": vx, "vy": vy, "yaw_rate": yaw_rate, "mu": mu, "fz_est": fz_est, "use_est": use_est,
                "fx_scale": fx_scale, "fx_offset": fx_offset, "cut_gx": cut_gx, "cut_gy": cut_gy, "cut_gz": cut_gz,
                "cut_c": cut_c,
                "cut_on": cut_on}
        names = INPUT_NAMES + (("rear_t0", "rear_trust") if self.rear_steer == "zero" else ())
        if self.rear_steer == "zero":
            self.sym["rear"] = rear.tangent(rear_t0, rear.tan_alpha(vx, vy, yaw_rate, p), p, rear_trust)
            syms["rear_t0"], syms["rear_trust"] = rear_t0, rear_trust
        self._in_syms = [syms[k] for k in names]
        self.input_buffers = {k: np.zeros(syms[k].numel()) for k in names}
        self.input_buffers["fx_scale"][:] = 1.0
        if self.rear_steer == "zero":
            self.input_buffers["rear_trust"][:] = 1.0
        self._rear_step = np.zeros(2)      # the last change of each rear wheel's linearisation slip
        self.inputs = list(self.input_buffers.values())

    def wheel_drive_rows(self, i: int) -> slice:
        """The rows of wheel i (0..3) among the :attr:`n_drive_rows` of :meth:`drive_rows`."""
        return slice(i * self.drive_rows_per_wheel, (i + 1) * self.drive_rows_per_wheel)

    @property
    def rear_fixed(self) -> bool:
        """True when the rear steers are fixed at zero (``rear_steer='zero'``)."""
        return self.rear_steer == "zero"

    def set_rear_slip(self, t) -> None:
        """The rear wheels' t = kappa / (1 + kappa) to linearise the next call's curve at (2,), and
        the trust region each wheel's next step gets (:data:`.rear.TRUST_SHRINK`): halved when the
        slip turned back (its step against the previous one's sign), doubled back towards 1 otherwise."""
        t = np.asarray(t, float)
        t0, trust = self.input_buffers["rear_t0"], self.input_buffers["rear_trust"]
        step = t - t0
        back = (step * self._rear_step < 0) & (np.abs(step) > rear.TRUST_STEP_MIN)
        trust[:] = np.where(back, np.maximum(trust * rear.TRUST_SHRINK, rear.TRUST_SCALE_MIN),
                            np.minimum(trust / rear.TRUST_SHRINK, 1.0))
        self._rear_step = np.where(np.abs(step) > rear.TRUST_STEP_MIN, step, self._rear_step)
        t0[:] = t

    def reset_rear_slip(self) -> None:
        """Linearise the rear curve at zero slip with the whole trust region again (a new manoeuvre)."""
        self.input_buffers["rear_t0"][:] = 0.0
        self.input_buffers["rear_trust"][:] = 1.0
        self._rear_step = np.zeros(2)

    def rear_rows(self, s: float):
        """The rear curve's equalities in the scaled variables x = F_xy / s: ``a x = b`` (2 x 8, 2).

        n_x x_x,i + n_y x_y,i + n_0 mu (f_z,bar,i / s + G_i x) = 0 for i = rl, rr (:mod:`.rear`, eq 40d).
        """
        sym = self.sym
        r = sym["rear"]
        rows, rhs = [], []
        for j, i in enumerate(rear.REAR):
            e = ca.SX.zeros(1, 8)
            e[2 * i], e[2 * i + 1] = r["nx"][j], r["ny"][j]
            rows.append(e + r["n0"][j] * sym["mu"] * sym["g"][i, :])
            rhs.append(-r["n0"][j] * sym["mu"] * sym["fz_bar"][i] / s)
        return ca.vertcat(*rows), ca.vertcat(*rhs)

    def rear_reach_rows(self, s: float):
        """The rear forces within the curve's reach and the trust region: ``a x <= b`` (8 x 8, 8), scaled.

        Per rear wheel i: x_x,i - h_hi,i mu (f_z,bar,i / s + G_i x) <= 0 and h_lo,i mu (...) - x_x,i <= 0
        (:func:`.rear.reach`), and +-(x_x,i - h0,i mu (...)) <= trust_i mu (...) (:data:`.rear.TRUST_H` along the tangent);
        the loads by eq (40d).
        """
        sym = self.sym
        r = sym["rear"]
        rows, rhs = [], []
        for j, i in enumerate(rear.REAR):
            mg, mfz = sym["mu"] * sym["g"][i, :], sym["mu"] * sym["fz_bar"][i] / s
            for bound, sgn in ((r["h_hi"][j], 1.0), (r["h_lo"][j], -1.0)):
                e = ca.SX.zeros(1, 8)
                e[2 * i] = sgn
                rows.append(e - sgn * bound * mg)
                rhs.append(sgn * bound * mfz)
            for sgn in (1.0, -1.0):        # sgn (x_x,i - h0 mu F_z,i / s) <= trust mu F_z,i / s
                e = ca.SX.zeros(1, 8)
                e[2 * i] = sgn
                coef = sgn * r["h0"][j] + r["trust"][j]
                rows.append(e - coef * mg)
                rhs.append(coef * mfz)
        return ca.vertcat(*rows), ca.vertcat(*rhs)

    def rear_explicit(self, s: float):
        """The rear lateral forces as an affine map of the other six: x = T y + c (scaled units).

        y = (x_x,fl, x_y,fl, x_x,fr, x_y,fr, x_x,rl, x_x,rr); the rear x_y,i solve
        x_y,i = m_i x_x,i + k_i mu (f_z,bar,i / s + G_i x) (the explicit form of :mod:`.rear`).
        Returns (T (8 x 6), c (8)) as CasADi SX.
        """
        sym = self.sym
        r = sym["rear"]
        free = [0, 1, 2, 3, 4, 6]
        ry = [5, 7]
        g = sym["g"]
        # rows: x_y,i - k_i mu G_i[ry] x_ry = m_i x_x,i + k_i mu (fz_bar_i/s + G_i[free] x_free)
        a = ca.SX.zeros(2, 2)
        rhs_y = ca.SX.zeros(2, 6)
        rhs_c = ca.SX.zeros(2)
        for j, i in enumerate(rear.REAR):
            kmu = r["k"][j] * sym["mu"]
            for jj, col in enumerate(ry):
                a[j, jj] = (1.0 if jj == j else 0.0) - kmu * g[i, col]
            for ff, col in enumerate(free):
                rhs_y[j, ff] = kmu * g[i, col] + (r["m"][j] if col == 2 * i else 0.0)
            rhs_c[j] = kmu * sym["fz_bar"][i] / s
        ainv = ca.inv(a)
        ty = ca.mtimes(ainv, rhs_y)
        cy = ca.mtimes(ainv, rhs_c)
        T = ca.SX.zeros(8, 6)
        c = ca.SX.zeros(8)
        for ff, col in enumerate(free):
            T[col, ff] = 1.0
        for jj, col in enumerate(ry):
            T[col, :] = ty[jj, :]
            c[col] = cy[jj]
        return T, c

    def drive_rows(self, s: float):
        """The per-wheel drive bounds in the scaled variables x = F_xy / s: ``a x <= b`` (:attr:`n_drive_rows` x 8, :attr:`n_drive_rows`).

        Eq (40f) (eqs 29f, 37e) on the wheel-frame longitudinal force F_L,i = [1 0] W^-1(delta_i) F_xy,i
        (eq 3) at the steer the tyre force inversion picks for that force (section 5.7): per wheel its
        tangent at zero force, cos(beta_i) x_x,i + sin(beta_i) x_y,i <= fx_max_i / s (beta_i the
        wheel point's velocity direction; the paper's x_x,i at zero steer), then its
        :data:`DRIVE_CUTS` cuts (an unused one: x_x,i <= :data:`DRIVE_OFF_SCALE`), in the order of
        :meth:`wheel_drive_rows`; with ``drive_bound='body'`` one row per wheel, x_x,i <= fx_max_i / s (the
        paper's eq A4). Linear in x, so every allocator keeps its QP or SOCP structure.
        """
        sym = self.sym
        return sym["drive_a"], sym["drive_b"] / s

    def drive_force(self, fxy_n):
        """F_L,i (4,), N, for body-frame tyre forces F_xy (8, N, CasADi), the force the drive bound
        limits: as the tyre force inversion asks it (:func:`.inversion.drive_tangent_function`, at the
        loads f_z,bar + G F_xy of eq 40d) with ``drive_bound='wheel'``, F_x,i with ``'body'``.

        Exact where :meth:`drive_rows` are its tangents: for the SOCP's polish, which solves the KKT
        system of the exact bound. A force of exactly zero is read as 1e-6 N forward (the inversion's
        direction atan2(F_y, F_x) has no derivative there).
        """
        sym = self.sym
        if self.drive_bound == "body":
            return fxy_n[0::2]
        if self._drive_fl_fn is None:
            self._drive_fl_fn = drive_tangent_function(self.params, self.rear_steer)
        fz = sym["fz_bar"] + ca.mtimes(sym["g"], fxy_n)
        fx, fy = fxy_n[0::2], fxy_n[1::2]
        fx = ca.if_else(fx ** 2 + fy ** 2 > 0, fx, 1e-6)
        return self._drive_fl_fn(fx, fy, fz, sym["mu"], sym["vx"], sym["vy"], sym["yaw_rate"])[0]

    def drive_scale(self, fx, fy):
        """Per wheel the largest k in [0, 1] with k F_xy,i within its drive rows (CasADi, N; (4,)).

        For the rule-based allocators (the causal rule, the fallback), which scale a tyre force down
        along its direction to meet the drive limit (eq 40f) as it stands in :meth:`drive_rows`, the
        other wheels' forces (in a cut's load term) held.
        """
        a, b = self.sym["drive_a"], self.sym["drive_b"]
        fxy = ca.SX.zeros(8)
        fxy[0::2], fxy[1::2] = fx, fy
        out = []
        for i in range(4):
            k = ca.SX(1.0)
            rows = self.wheel_drive_rows(i)
            for row in range(rows.start, rows.stop):
                own = a[row, 2 * i] * fx[i] + a[row, 2 * i + 1] * fy[i]
                room = b[row] - (ca.mtimes(a[row, :], fxy) - own)
                k = ca.fmin(k, ca.if_else(own > room, ca.fmax(room, 0) / ca.fmax(own, 1e-9), 1.0))
            out.append(k)
        return ca.vertcat(*out)

    def pseudo_inverse_expr(self):
        """F_xy^0 = W^-1 B' (B W^-1 B')^-1 F* (eq 33) in N, W = R'R = diag(1/(mu F_z,i)^2) (mu cancels)."""
        s = self.sym
        winv = ca.repmat(s["fz_weight"].T, 2, 1).reshape((8, 1)) ** 2
        bw = s["b"] * ca.repmat(winv.T, 3, 1)
        lam = ca.solve(ca.mtimes(bw, s["b"].T), s["fstar"])
        return ca.mtimes(bw.T, lam)

    def compile(self, name: str, outputs: dict, extra_inputs: list | None = None,
                extra_arrays: list | None = None) -> CompiledFn:
        """A buffered function of the model's inputs (plus extras) returning ``outputs``."""
        return CompiledFn(name, self._in_syms + (extra_inputs or []), self.inputs + (extra_arrays or []), outputs)

    # ------------------------------------------------------------------------------
    def loads_at(self, f_xy, vx: float, vy: float) -> np.ndarray:
        """Quasi-static loads for tyre forces F_xy (8,) at speed (v_x, v_y) (eq 40d) (model, no estimate)."""
        return np.array(self._loads_fn(np.asarray(f_xy, dtype=float), vx, vy)).ravel()

    def drive_limit(self, vx: float) -> float:
        """min(T/r, P/v_x) (eq 40f, Appendix 3 eq A4), the bound on a healthy wheel's F_L,i (:meth:`drive_rows`)."""
        return min(self.fx_torque_n, self.power_w / max(vx, V_MIN_POWER_MPS))

    def set_wheel_limits(self, scale=None, offset_n=None) -> None:
        """Per-wheel drive bounds F_L,i <= scale_i min(T/r, P/v_x) + offset_i (eq 40f with motor faults, on
        the wheel-frame longitudinal force of :meth:`drive_rows`), clipped to +-min(T/r, P/v_x): a held
        torque is held only within the motor's limits.

        ``scale`` 1 and ``offset_n`` 0 (the default, a healthy car); a lost motor: scale 0; a derated
        one: scale F; a motor stuck at T_s: scale 0, offset T_s / r (:meth:`core.faults.FaultSchedule.allocator_limits`).
        Holds for every later call until changed.
        """
        sc = np.ones(4) if scale is None else np.asarray(scale, float).reshape(-1)
        off = np.zeros(4) if offset_n is None else np.asarray(offset_n, float).reshape(-1)
        if sc.shape != (4,) or off.shape != (4,) or not (np.all(np.isfinite(sc)) and np.all(np.isfinite(off))):
            raise AllocationError("wheel limits need four finite scales and four finite offsets")
        if np.any(sc < 0):
            raise AllocationError(f"drive-limit scales must be non-negative, got {sc.tolist()}")
        self.input_buffers["fx_scale"][:] = sc
        self.input_buffers["fx_offset"][:] = off

    # ------------------------------------------------------------------------------
    @property
    def drive_cuts_used(self) -> bool:
        """Whether the drive bound takes cuts (``drive_bound='wheel'``: the inversion checks every solve)."""
        return self.drive_bound == "wheel"

    def reset_drive_cuts(self) -> None:
        """Forget every drive cut (every call starts without)."""
        self._cut_on[:] = 0.0

    def update_drive_cuts(self, wheels=None) -> None:
        """Evaluate the cuts (all wheels', or those of ``wheels``) at the state in the input buffers.

        A cut is stored as its point F0 and read at the wheel's load F_z0 of its latest cut: the tangent
        plane F_L(F0, F_z0) + dF_L/dF (F - F0) + dF_L/dF_z (F_z - F_z0) of the inversion's F_L
        (:func:`.inversion.drive_tangent_function`) at the call's speeds and mu, the loads F_z of eq
        (40d) (affine in the forces, so the row stays linear; a load held at F_z0 cut off forces the
        bound allows under the load transfer they cause: QP(48) left a rear wheel 33 % below it, measured).
        """
        on = self._cut_on > 0.5
        rows = np.flatnonzero(on.any(axis=1)) if wheels is None else np.flatnonzero(np.asarray(wheels) & on.any(axis=1))
        if rows.size == 0:
            return
        buf = self.input_buffers
        fz = np.repeat(self._cut_fz[:, None], DRIVE_CUTS, axis=1)
        f_l, gx, gy, gz = (np.array(v) for v in self._cut_fn(
            self._cut_fx, self._cut_fy, fz, buf["mu"][0], buf["vx"][0], buf["vy"][0], buf["yaw_rate"][0]))
        good = np.isfinite(f_l) & np.isfinite(gx) & np.isfinite(gy) & np.isfinite(gz)
        for i in rows:
            sel = on[i] & good[i]
            self._cut_gx[i] = np.where(sel, gx[i], 0.0)
            self._cut_gy[i] = np.where(sel, gy[i], 0.0)
            self._cut_gz[i] = np.where(sel, gz[i], 0.0)
            self._cut_c[i] = np.where(sel, f_l[i] - gx[i] * self._cut_fx[i] - gy[i] * self._cut_fy[i] - gz[i] * fz[i], 0.0)
            self._cut_on[i] = np.where(on[i] & ~good[i], 0.0, self._cut_on[i])

    def add_drive_cuts(self, wheels, fx_n, fy_n, fz_n, bound_n, velocity_dir) -> None:
        """Cut the force F of each wheel in ``wheels`` (bool (4,)) off: (fx_n, fy_n) (4,), N, whose F_L
        exceeds ``bound_n`` (4,), N, read at the loads fz_n (4,); ``velocity_dir`` (4, 2): each wheel
        point's velocity direction (cos, sin beta_i), the first of its :meth:`drive_rows`.

        Two cuts per wheel (in unused slots, else in place of those with the most slack at F), each
        a tangent where the ray from zero force to a point meets the bound, F_L(t P) = bound (a
        supporting line of the feasible set: it cuts P off however steep F_L is there; Newton on
        the convex, rising F_L(t P), :data:`DRIVE_RAY_NEWTON` steps; at P itself, within
        :data:`DRIVE_CUT_USE_MAX` of the friction circle, where the bound is not positive and zero
        force is no inner point):

        * P = F;
        * P = F with its component across the wheel point's velocity shrunk by :data:`DRIVE_CUT_SHRINK`:
          the usual way a solve asks too much is a force tilted against the velocity (the tangents met
          so far leave that tilt free to gain drive, while the true bound curves down there by the
          induced drag of a slip angle, ~F_n^2 / cornering stiffness). With tangents at F alone each
          solve halved that tilt (two tangents of a parabola meet midway: 7-8 solves a call at the
          Norisring's power limits, measured).
        """
        wheels = np.asarray(wheels, dtype=bool)
        fx_n, fy_n, fz_n, bound_n = (np.asarray(v, dtype=float) for v in (fx_n, fy_n, fz_n, bound_n))
        vel = np.asarray(velocity_dir, dtype=float)
        along = vel[:, 0] * fx_n + vel[:, 1] * fy_n
        across = (-vel[:, 1] * fx_n + vel[:, 0] * fy_n) * DRIVE_CUT_SHRINK
        buf = self.input_buffers
        cap = DRIVE_CUT_USE_MAX * buf["mu"][0] * np.maximum(fz_n, 0.0)
        # a full wheel's new cuts replace those with the most slack at F (the least use to this solve)
        slack = np.where(self._cut_on > 0.5, -(self._cut_gx * fx_n[:, None] + self._cut_gy * fy_n[:, None]
                                               + self._cut_gz * fz_n[:, None] + self._cut_c), -np.inf)
        for px, py in ((fx_n, fy_n), (along * vel[:, 0] - across * vel[:, 1], along * vel[:, 1] + across * vel[:, 0])):
            mag = np.hypot(px, py)
            t = np.where(mag > cap, cap / np.where(mag > 0, mag, 1.0), 1.0)
            ray = wheels & (bound_n > 0)
            for _ in range(DRIVE_RAY_NEWTON if ray.any() else 0):
                f_l, gx, gy, _gz = (np.array(v).ravel() for v in self._drive_fl_fn(
                    t * px, t * py, fz_n, buf["mu"][0], buf["vx"][0], buf["vy"][0], buf["yaw_rate"][0]))
                slope = gx * px + gy * py                            # d F_L(t P) / dt
                move = ray & (f_l > bound_n) & (slope > 0) & np.isfinite(f_l) & np.isfinite(slope)
                if not move.any():
                    break
                t = np.where(move, np.clip(t - (f_l - bound_n) / np.where(move, slope, 1.0), 0.0, 1.0), t)
            for i in np.flatnonzero(wheels):
                free = np.flatnonzero(self._cut_on[i] < 0.5)
                j = int(free[0]) if free.size else int(np.argmax(slack[i]))
                self._cut_fx[i, j], self._cut_fy[i, j] = t[i] * px[i], t[i] * py[i]
                self._cut_on[i, j] = 1.0
                slack[i, j] = -np.inf                     # not replaced by this call's second cut
        self._cut_fz[wheels] = fz_n[wheels]
        self.update_drive_cuts(wheels)

    def load_inputs(self, demand, state: VehicleState, *, keep_cuts: bool = False) -> CallInput:
        """Repair the input (never raises on values) and write it into the shared input buffers.

        The drive cuts are dropped (each call cuts from its own solves, so its answer never depends on
        the calls before), unless ``keep_cuts`` (a diagnostic re-evaluation of the last call's data)."""
        issues: list[str] = []
        f = np.array(demand, dtype=float).reshape(-1)
        if f.shape != (3,):
            raise AllocationError(f"demand must have three components [Fx, Fy, Mz], got shape {f.shape}")
        if not (math.isfinite(f[0]) and math.isfinite(f[1]) and math.isfinite(f[2])):
            issues.append("nan_demand")
            f = np.where(np.isfinite(f), f, 0.0)
        vx, vy, r = float(state.vx_mps), float(state.vy_mps), float(state.yaw_rate_radps)
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(r)):
            issues.append("nan_state")
            vx, vy, r = (v if math.isfinite(v) else 0.0 for v in (vx, vy, r))
        mu = float(state.mu)
        if not (math.isfinite(mu) and mu > 0):
            issues.append("nonpositive_mu")
            mu = 0.0
        inp = self.input_buffers
        inp["fstar"][:] = f
        inp["vx"][0], inp["vy"][0], inp["yaw_rate"][0], inp["mu"][0] = vx, vy, r, mu
        if state.fz_n is None:
            inp["use_est"][0] = 0.0
        else:
            est = np.array(state.fz_n, dtype=float).reshape(-1)
            if est.shape != (4,):
                raise AllocationError(f"fz_n must have four loads, got shape {est.shape}")
            if not (np.all(np.isfinite(est)) and np.all(est >= 0)):
                issues.append("negative_load")
                est = np.where(np.isfinite(est) & (est > 0), est, 0.0)
            inp["fz_est"][:] = est
            inp["use_est"][0] = 1.0
        if keep_cuts:
            self.update_drive_cuts()
        else:
            self.reset_drive_cuts()
        return CallInput(f, vx, vy, r, mu, issues)
