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
* the drive limit F_x,i <= min(T/r, P/v_x) (eq 40f, Appendix 3 eq A4).

Each allocator writes its whole per-call problem data (weights, pseudo-inverse, constraint
matrices) as one CasADi SX function of (F*, v_x, v_y, mu, an optional load estimate) built from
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
from .types import AllocationError, VehicleState

V_MIN_POWER_MPS = 1.0
"""Below this speed the power limit P/v_x (Appendix 3, eq A4) is evaluated at this speed."""

UNLIMITED_N = 1e9
"""Drive limit used when the limit set has no motor limit (N)."""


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

    Attributes
    ----------
    sym : dict
        Inputs ``fstar`` (3), ``vx``, ``vy``, ``yaw_rate``, ``mu``, ``fz_est`` (4), ``use_est`` (0/1) and the
        expressions ``fz_bar`` (4), ``g`` (4 x 8, dF_z/dF_xy), ``fz_weight`` (4), ``fx_max`` (4, per wheel), ``b``.
    inputs : list of ndarray
        The buffers every compiled function of this model reads.
    """

    def __init__(self, params: VehicleParams, *, limits: str | MotorLimits = "motors",
                 q_weights=None, include_resistance: bool = False,
                 fz_weight_bounds: tuple[float, float] = (0.05, 3.0), rear_steer: str = "free"):
        self.params = params
        if rear_steer not in rear.REAR_STEERS:
            raise AllocationError(f"rear_steer must be one of {', '.join(rear.REAR_STEERS)}, got {rear_steer!r}")
        self.rear_steer = rear_steer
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

    # ------------------------------------------------------------------------------
    def _build_symbols(self) -> None:
        p = self.params
        fstar = ca.SX.sym("fstar", 3)
        vx, vy, yaw_rate, mu = ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("yaw_rate"), ca.SX.sym("mu")
        fz_est, use_est = ca.SX.sym("fz_est", 4), ca.SX.sym("use_est")
        rear_t0 = ca.SX.sym("rear_t0", 2)
        fx_scale, fx_offset = ca.SX.sym("fx_scale", 4), ca.SX.sym("fx_offset", 4)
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
        self.sym = {"fstar": fstar, "vx": vx, "vy": vy, "yaw_rate": yaw_rate, "mu": mu, "fz_est": fz_est, "use_est": use_est,
                    "fz_bar": fz_bar, "g": g, "fz_weight": fz_weight, "fx_max": fx_max, "b": ca.DM(self.b),
                    "rear_t0": rear_t0}
        self._in_syms = [fstar, vx, vy, yaw_rate, mu, fz_est, use_est, fx_scale, fx_offset]
        self.inputs = [np.zeros(3), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(4), np.zeros(1),
                       np.ones(4), np.zeros(4)]
        if self.rear_steer == "zero":
            self.sym["rear"] = rear.tangent(rear_t0, rear.tan_alpha(vx, vy, yaw_rate, p), p)
            self._in_syms.append(rear_t0)
            self.inputs.append(np.zeros(2))

    @property
    def rear_fixed(self) -> bool:
        """True when the rear steers are fixed at zero (``rear_steer='zero'``)."""
        return self.rear_steer == "zero"

    def set_rear_slip(self, t) -> None:
        """The rear wheels' t = kappa / (1 + kappa) to linearise the next call's curve at (2,)."""
        self.inputs[9][:] = t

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
        (:func:`.rear.reach`), and +-(x_x,i - h0,i mu (...)) <= TRUST_H mu (...) (:data:`.rear.TRUST_H`);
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
            for sgn in (1.0, -1.0):        # sgn (x_x,i - h0 mu F_z,i / s) <= TRUST_H mu F_z,i / s
                e = ca.SX.zeros(1, 8)
                e[2 * i] = sgn
                coef = sgn * r["h0"][j] + rear.TRUST_H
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
        """F_x,i <= min(T/r, P/v_x) (eq 40f, Appendix 3 eq A4)."""
        return min(self.fx_torque_n, self.power_w / max(vx, V_MIN_POWER_MPS))

    def set_wheel_limits(self, scale=None, offset_n=None) -> None:
        """Per-wheel drive bounds F_x,i <= scale_i min(T/r, P/v_x) + offset_i (eq 40f with motor faults),
        clipped to +-min(T/r, P/v_x): a held torque is held only within the motor's limits.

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
        self.inputs[7][:] = sc
        self.inputs[8][:] = off

    def load_inputs(self, demand, state: VehicleState) -> CallInput:
        """Repair the input (never raises on values) and write it into the shared input buffers."""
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
        inp = self.inputs
        inp[0][:] = f
        inp[1][0], inp[2][0], inp[3][0], inp[4][0] = vx, vy, r, mu
        if state.fz_n is None:
            inp[6][0] = 0.0
        else:
            est = np.array(state.fz_n, dtype=float).reshape(-1)
            if est.shape != (4,):
                raise AllocationError(f"fz_n must have four loads, got shape {est.shape}")
            if not (np.all(np.isfinite(est)) and np.all(est >= 0)):
                issues.append("negative_load")
                est = np.where(np.isfinite(est) & (est > 0), est, 0.0)
            inp[5][:] = est
            inp[6][0] = 1.0
        return CallInput(f, vx, vy, r, mu, issues)
