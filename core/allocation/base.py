"""The common allocator machinery: input repair, compiled problem data, timing, result assembly
and the fallback.

A concrete allocator declares its problem data symbolically (:meth:`Allocator._outputs`, CasADi
expressions of the model's inputs, compiled once) and solves it (:meth:`Allocator._solve`),
returning scaled tyre forces x = F_xy / s (s = m g / 4). Everything else (status, residual, loads,
friction use, tyre force inversion) is shared, so all allocators report the same quantities.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..params import VehicleParams
from .model import AllocationModel, CallInput
from .types import Allocation, VehicleState

EXACT_RTOL = 1e-5
"""A demand counts as met (status ``exact``) when every |z_k| <= EXACT_RTOL (max|F*| + m g)
(N, or N m for M_z). The weighted optimum of eq (40a) leaves z ~ 1e-7 F* even for feasible
demands (the friction-use term is not zero), so exact zero is never the test."""


POST_SLICES = (("fx", slice(0, 4)), ("fy", slice(4, 8)), ("achieved", slice(8, 11)), ("residual", slice(11, 14)),
               ("fz", slice(14, 18)), ("fu", slice(18, 22)))
"""Layout of the compiled result function's one output: per-wheel F_x, F_y (4 each), B F_xy (3),
the residual z (3), the loads F_z (4), the friction use (4)."""


class ProblemData:
    """An allocator's compiled per-call problem data, split by what it depends on.

    Outputs that depend on no model input but mu and the load-estimate switch (found
    symbolically; for QP(N) the constraint matrix) are evaluated by one function when mu or the switch changes; the
    rest by another on every call. Calling returns one dict of fixed arrays (updated in place);
    :attr:`unchanged` names the outputs that are the same as at the previous call, so a solver
    workspace can skip them.
    """

    def __init__(self, model: AllocationModel, name: str, outputs: dict):
        sym = model.sym
        # every model input but mu and the switch (demand, speeds, yaw rate, load estimate, wheel limits, ...)
        varying = ca.vertcat(*[v for v in model._in_syms if not (v is sym["mu"] or v is sym["use_est"])])
        static = {k: e for k, e in outputs.items() if not ca.depends_on(ca.SX(e), varying)}
        per_call = {k: e for k, e in outputs.items() if k not in static}
        self.static_keys = frozenset(static)
        self._static = model.compile(name + "_static", static) if static else None
        self._call = model.compile(name, per_call) if per_call else None
        self.out = {k: (self._static.out[k] if k in static else self._call.out[k]) for k in outputs}
        self._mu, self._use_est = model.inputs[4], model.inputs[6]
        self._key = None
        self.unchanged: frozenset = frozenset()

    def invalidate(self) -> None:
        """Re-evaluate everything on the next call."""
        self._key = None

    def __call__(self) -> dict[str, np.ndarray]:
        key = (float(self._mu[0]), float(self._use_est[0]))
        if key != self._key:             # NaN never equals itself: evaluated again
            if self._static is not None:
                self._static()
            self._key = key
            self.unchanged = frozenset()
        else:
            self.unchanged = self.static_keys
        if self._call is not None:
            self._call()
        return self.out


@dataclass
class SolveOutput:
    """What :meth:`Allocator._solve` returns."""

    x: np.ndarray
    """Scaled tyre forces F_xy / s in the order of eq (2) (8,)."""
    status: str
    """``ok``, ``inaccurate`` or ``failed``."""
    message: str = ""
    iterations: int = 0
    solver_time_s: float = math.nan
    extra: dict = field(default_factory=dict)


class Allocator(ABC):
    """Base of every online allocator: ``allocate(demand, state) -> Allocation``.

    An allocator keeps solver workspaces and evaluation buffers between calls (warm starts), so
    use one instance per control loop (thread); construct another for a parallel one.

    Parameters
    ----------
    params : VehicleParams
    limits : str
        ``motors`` (777 N m and 36 kW per wheel: eq 40f with Appendix 3) or ``friction``.
    q_weights : (3,) floats, optional
        Diagonal of Q (default Table A1's diag(1, 1, 5) from ``params.controller``).
    include_resistance : bool
        Load transfer from F / m (the paper's eqs 27e, 29d, 40d; default) or (F - R(v)) / m (eq 12e).
    fz_weight_bounds : (float, float)
        Saturation of the loads in the weights R(F*) (eq 31), fractions of m g / 4.
    rear_steer : {"free", "zero"}
        ``free`` (four steered wheels, the paper's 4WIM+4WS) or ``zero`` (4WIM+2WS: the rear
        forces on their combined-slip curve at the body's slip angle, linearised at the previous
        step, and inverted with delta = 0; :mod:`.rear`). Every named allocator serves ``zero``;
        the OSQP backend of QP(N) and PINV+QP and the cutting-plane SOCP refuse it with an
        :class:`~.types.AllocationError`.
    """

    name = "?"

    def __init__(self, params: VehicleParams, *, limits: str = "motors", q_weights=None,
                 include_resistance: bool = False, fz_weight_bounds=(0.05, 3.0), rear_steer: str = "free"):
        self.params = params
        self.model = AllocationModel(params, limits=limits, q_weights=q_weights,
                                     include_resistance=include_resistance, fz_weight_bounds=fz_weight_bounds,
                                     rear_steer=rear_steer)
        self.rear_steer = rear_steer
        self.s = self.model.scale_n
        self._inverter = None
        self._data = None
        self._post = None
        self._post_x = np.zeros(8)

    # ------------------------------------------------------------------------------
    def _common_outputs(self) -> dict:
        """Outputs every data function carries (for the fallback and diagnostics)."""
        s = self.model.sym
        return {"f0": self.model.pseudo_inverse_expr(), "fz_bar": s["fz_bar"], "g": s["g"], "fx_max": s["fx_max"],
                "fz_weight": s["fz_weight"]}

    @abstractmethod
    def _outputs(self) -> dict:
        """Symbolic per-call problem data (CasADi expressions of ``self.model.sym``)."""

    @abstractmethod
    def _solve(self, d: dict) -> SolveOutput:
        """Scaled tyre forces from the evaluated data ``d`` (mu > 0 guaranteed)."""

    def _compile(self) -> None:
        outs = dict(self._common_outputs())
        outs.update(self._outputs())
        self._data = ProblemData(self.model, f"{self.name.replace('-', '_')}_data", outs)
        sym = self.model.sym
        xs = ca.SX.sym("xs", 8)
        fxy = self.s * xs
        fx, fy = fxy[0::2], fxy[1::2]
        achieved = ca.mtimes(sym["b"], fxy)
        fz = sym["fz_bar"] + ca.mtimes(sym["g"], fxy)
        mag = ca.sqrt(fx ** 2 + fy ** 2)
        cap = sym["mu"] * fz
        fu = ca.if_else(cap > 0, mag / ca.fmax(cap, 1e-300), ca.if_else(mag > 0, ca.inf, 0))
        # One flat output (the layout in POST_SLICES): a call's results are one copy of it, and the
        # Allocation's arrays read-only views of that copy (no per-field copies).
        self._post = self.model.compile(f"{self.name.replace('-', '_')}_post",
                                        {"all": ca.vertcat(fx, fy, achieved, sym["fstar"] - achieved, fz, fu)},
                                        [xs], [self._post_x])

    def data(self, demand, state: VehicleState) -> dict:
        """The evaluated per-call problem data (copies), for checks and diagnostics."""
        if self._data is None:
            self._compile()
        self.model.load_inputs(demand, state)
        out = {k: np.array(v) for k, v in self._data().items()}
        self._data.invalidate()          # the next allocate() hands the solver everything again
        return out

    def set_wheel_limits(self, scale=None, offset_n=None) -> None:
        """Per-wheel drive bounds for motor faults (:meth:`.model.AllocationModel.set_wheel_limits`)."""
        self.model.set_wheel_limits(scale, offset_n)

    def reset(self) -> None:
        """Drop warm-start information (a new manoeuvre); the rear curve is linearised at zero slip again."""
        if self.model.rear_fixed:
            self.model.set_rear_slip(np.zeros(2))
        self._reset_solver()

    def _reset_solver(self) -> None:
        """Drop the solver's warm-start information (subclasses)."""

    def describe(self) -> dict:
        """A JSON-able description of the allocator's choices."""
        m = self.model
        return {"allocator": self.name, "limits": m.limits.name, "q_weights": [float(v) for v in m.q],
                "include_resistance": m.include_resistance, "rear_steer": m.rear_steer}

    # ------------------------------------------------------------------------------
    def allocate(self, demand, state: VehicleState, *, invert: bool = True) -> Allocation:
        """Allocate F* = [F_x, F_y, M_z] to the four tyres.

        Never raises on bad values: NaN demands, a friction estimate <= 0, negative or NaN load
        estimates and infeasible demands give a status and a best-effort allocation. Only a
        malformed call (wrong shapes) raises :class:`~.types.AllocationError`.

        Parameters
        ----------
        demand : array_like (3,)
            F* in N, N, N m (body frame, CoG).
        state : VehicleState
        invert : bool
            Also run tyre force inversion (section 5.7) to wheel torques and steers.
        """
        t0 = time.perf_counter()
        if self._data is None:
            self._compile()
        ci = self.model.load_inputs(demand, state)
        if ci.mu <= 0.0:
            out = SolveOutput(np.zeros(8), "ok", "no friction: zero forces", 0, 0.0)
        else:
            d = self._data()
            try:
                out = self._solve(d)
            except Exception as exc:  # the contract: never an exception out of the solver
                out = SolveOutput(np.zeros(8), "failed", f"{type(exc).__name__}: {exc}")
            if out.status == "failed" or not math.isfinite(float(out.x @ out.x)):   # NaN/inf anywhere
                out = SolveOutput(self.fallback(d, ci), "failed", out.message or "non-finite solution",
                                  out.iterations, out.solver_time_s, out.extra)
        self._post_x[:] = out.x
        flat = self._post()["all"].copy()
        flat.setflags(write=False)
        p = {k: flat[sl] for k, sl in POST_SLICES}
        kw = self._assemble(ci, out, p, demand)
        t1 = time.perf_counter()
        commands, t_inv = None, math.nan
        rear_fixed = self.model.rear_fixed
        if invert or rear_fixed:
            if self._inverter is None:
                from .inversion import TyreInverter

                self._inverter = TyreInverter(self.params, self.rear_steer)
            wc = self._inverter.invert(kw["fx_n"], kw["fy_n"], kw["fz_n"], ci.mu, ci.vx, ci.vy, ci.yaw_rate)
            if rear_fixed:              # the next call linearises the rear curve at this step's slip
                self.model.set_rear_slip(self._inverter.rear_t)
            if invert:
                commands = wc
                t_inv = time.perf_counter() - t1
        return Allocation.trusted(allocator=self.name, solve_time_s=t1 - t0, commands=commands, inversion_time_s=t_inv, **kw)

    def _assemble(self, ci: CallInput, out: SolveOutput, p: dict, demand) -> dict:
        residual = p["residual"]
        f0, f1, f2 = ci.fstar.tolist()
        tol = EXACT_RTOL * (max(abs(f0), abs(f1), abs(f2)) + 4 * self.s)
        if ci.issues:
            status = "invalid_input"
        elif out.status == "ok":
            r0, r1, r2 = residual.tolist()
            status = "exact" if max(abs(r0), abs(r1), abs(r2)) <= tol else "saturated"
        else:
            status = out.status
        msg = out.message
        if ci.issues:
            msg = f"repaired input ({', '.join(ci.issues)}); {msg}"
        extra = out.extra
        extra["solver_status"] = out.status
        demand = np.array(demand, dtype=float)
        demand.setflags(write=False)
        return dict(demand=demand, fx_n=p["fx"], fy_n=p["fy"], achieved=p["achieved"], residual=residual, fz_n=p["fz"],
                    friction_use=p["fu"], status=status, message=msg, solver_time_s=out.solver_time_s,
                    iterations=out.iterations, input_issues=tuple(ci.issues), extra=extra)

    # ------------------------------------------------------------------------------
    def fallback(self, d: dict, ci: CallInput) -> np.ndarray:
        """Best effort without a solver: eq (33), each wheel scaled into its circle and drive limit (scaled)."""
        f0 = np.array(d["f0"], dtype=float)
        if not np.all(np.isfinite(f0)):
            return np.zeros(8)
        fx, fy = f0[0::2].copy(), f0[1::2].copy()
        fz = np.maximum(d["fz_bar"] + d["g"] @ f0, 0.0)
        cap = ci.mu * fz
        mag = np.hypot(fx, fy)
        k = np.where(mag > cap, cap / np.where(mag > 0, mag, 1.0), 1.0)
        fx *= k
        fy *= k
        fmax = np.asarray(d["fx_max"], float).reshape(-1)
        kk = np.where(fx > fmax, np.maximum(fmax, 0.0) / np.where(fx > fmax, fx, 1.0), 1.0)
        fx *= kk
        fy *= kk
        out = np.empty(8)
        out[0::2], out[1::2] = fx, fy
        return out / self.s
