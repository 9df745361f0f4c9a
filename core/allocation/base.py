"""The common allocator machinery: input repair, compiled problem data, timing, result assembly
and the fallback.

A concrete allocator declares its problem data symbolically (:meth:`Allocator._outputs`, CasADi
expressions of the model's inputs, compiled once) and solves it (:meth:`Allocator._solve`),
returning scaled tyre forces x = F_xy / s (s = m g / 4). Everything else (status, residual, loads,
friction use, tyre force inversion, and the wheel-frame drive bound's loop: each solve's forces
inverted, cut off where a motor is asked beyond its bound and solved again, :mod:`.model`) is
shared, so all allocators report the same quantities.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..params import VehicleParams
from .model import DRIVE_ROUNDS, DRIVE_TOL_N, AllocationModel, CallInput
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
        # every model input but mu and the switch (demand, speeds, yaw rate, load estimate, wheel limits, drive cuts, ...)
        varying = ca.vertcat(*[v for v in model._in_syms if not (v is sym["mu"] or v is sym["use_est"])])
        static = {k: e for k, e in outputs.items() if not ca.depends_on(ca.SX(e), varying)}
        per_call = {k: e for k, e in outputs.items() if k not in static}
        self.static_keys = frozenset(static)
        self._static = model.compile(name + "_static", static) if static else None
        self._call = model.compile(name, per_call) if per_call else None
        self.out = {k: (self._static.out[k] if k in static else self._call.out[k]) for k in outputs}
        self._mu, self._use_est = model.input_buffers["mu"], model.input_buffers["use_est"]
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
    drive_bound : {"wheel", "body"}
        The drive limit (eq 40f) on the wheel-frame longitudinal force F_L,i, whose torque the
        motor gives (the default: tangent rows and cuts, :mod:`.model`; every solve is checked by the
        tyre force inversion and cut again where it asks too much), or on the body-frame F_x,i as the
        paper's eq (A4) (W(delta) ~ I), which a steered wheel's torque exceeds by about r F_y sin(delta).
    """

    name = "?"

    def __init__(self, params: VehicleParams, *, limits: str = "motors", q_weights=None,
                 include_resistance: bool = False, fz_weight_bounds=(0.05, 3.0), rear_steer: str = "free",
                 drive_bound: str = "wheel"):
        self.params = params
        self.model = AllocationModel(params, limits=limits, q_weights=q_weights,
                                     include_resistance=include_resistance, fz_weight_bounds=fz_weight_bounds,
                                     rear_steer=rear_steer, drive_bound=drive_bound)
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
                "drive_a": s["drive_a"], "drive_b": s["drive_b"], "fz_weight": s["fz_weight"]}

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
        """The evaluated per-call problem data (copies), for checks and diagnostics: those of the last solve
        of ``allocate(demand, state)``, with the drive cuts it found (it allocates first, so the solver's
        warm start moves on as after that call)."""
        if self._data is None:
            self._compile()
        if self.model.drive_cuts_used:
            self.allocate(demand, state, invert=False)
        self.model.load_inputs(demand, state, keep_cuts=True)
        out = {k: np.array(v) for k, v in self._data().items()}
        self._data.invalidate()          # the next allocate() hands the solver everything again
        return out

    def set_wheel_limits(self, scale=None, offset_n=None) -> None:
        """Per-wheel drive bounds for motor faults (:meth:`.model.AllocationModel.set_wheel_limits`)."""
        self.model.set_wheel_limits(scale, offset_n)

    def reset(self) -> None:
        """Drop warm-start information (a new manoeuvre); the rear curve is linearised at zero slip again
        and the drive cuts are dropped."""
        if self.model.rear_fixed:
            self.model.reset_rear_slip()
        self.model.reset_drive_cuts()
        self._reset_solver()

    def _reset_solver(self) -> None:
        """Drop the solver's warm-start information (subclasses)."""

    def describe(self) -> dict:
        """A JSON-able description of the allocator's choices."""
        m = self.model
        return {"allocator": self.name, "limits": m.limits.name, "q_weights": [float(v) for v in m.q],
                "include_resistance": m.include_resistance, "rear_steer": m.rear_steer, "drive_bound": m.drive_bound}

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
            Also return the tyre force inversion (section 5.7): wheel torques and steers. With the
            wheel-frame drive bound (``drive_bound='wheel'``) the inversion runs either way: it checks
            each solve, and ``extra["drive_rounds"]`` counts the solves.
        """
        model = self.model
        rear_fixed = model.rear_fixed
        if (invert or rear_fixed or model.drive_cuts_used) and self._inverter is None:   # built once, not timed
            from .inversion import TyreInverter

            self._inverter = TyreInverter(self.params, self.rear_steer)
        t0 = time.perf_counter()
        if self._data is None:
            self._compile()
        ci = model.load_inputs(demand, state)
        check = model.drive_cuts_used and ci.mu > 0.0        # the wheel-frame drive bound, checked by the inversion
        rounds, t_inv, inv, x_prev, excess_prev = 0, 0.0, None, None, math.inf
        while True:
            rounds += 1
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
            if not (invert or rear_fixed or check):
                break
            t_i = time.perf_counter()
            inv = self._inverter.evaluate(p["fx"], p["fy"], p["fz"], ci.mu, ci.vx, ci.vy, ci.yaw_rate)
            t_inv += time.perf_counter() - t_i
            if not check or out.status == "failed":   # a cut at any force is valid (F_L is convex), but not at a fallback
                break
            excess = inv["f_l"] - d["fx_max"]                      # eq (40f) on F_L, as the inversion asks it
            over = excess > DRIVE_TOL_N
            if not over.any():
                break
            # out of rounds, the last cuts did not move the answer (a tyre at its friction peak, see
            # .model.DRIVE_CUT_USE_MAX), or an inexact solve (OSQP unpolished) that no longer halves the
            # excess: keep it and say by how much a motor is asked too much
            worst = float(np.max(excess))
            inexact = out.status != "ok" and not out.extra.get("drive_pending")   # (the SOCP waits to polish)
            if (rounds >= DRIVE_ROUNDS or (x_prev is not None and np.max(np.abs(out.x - x_prev)) < 1e-9)
                    or (inexact and worst > 0.5 * excess_prev)):
                out.extra["drive_excess_n"] = worst
                break
            excess_prev = worst
            x_prev = out.x.copy()
            velocity_dir = np.array([d["drive_a"][model.wheel_drive_rows(i).start, 2 * i:2 * i + 2] for i in range(4)])
            model.add_drive_cuts(over, p["fx"], p["fy"], p["fz"], d["fx_max"], velocity_dir)   # Kelley: cut it off
        if check:
            out.extra["drive_rounds"] = rounds
        kw = self._assemble(ci, out, p, demand)
        commands = None
        if inv is not None:
            t_i = time.perf_counter()
            if rear_fixed:              # the next call linearises the rear curve at this step's slip
                model.set_rear_slip(self._inverter.rear_t)
            if invert:
                commands = self._inverter.commands()
            t_inv += time.perf_counter() - t_i
        t1 = time.perf_counter()
        return Allocation.trusted(allocator=self.name, solve_time_s=t1 - t0 - (t_inv if invert else 0.0),
                                  commands=commands, inversion_time_s=t_inv if invert else math.nan, **kw)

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
        """Best effort without a solver: eq (33), each wheel scaled into its circle and drive limit (scaled).

        The drive limit is the one of every allocator, on the wheel-frame F_L,i (eq 40f,
        :meth:`.model.AllocationModel.drive_rows`)."""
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
        drive_a, drive_b = d["drive_a"], d["drive_b"]
        for i in range(4):          # the drive rows of eq (40f), as every allocator has them (.model.drive_rows)
            rows = self.model.wheel_drive_rows(i)
            fxy = np.empty(8)
            fxy[0::2], fxy[1::2] = fx, fy
            own = drive_a[rows, 2 * i] * fx[i] + drive_a[rows, 2 * i + 1] * fy[i]
            room = drive_b[rows] - (drive_a[rows] @ fxy - own)      # the other wheels' forces held
            over = own > room
            if over.any():
                k = float(np.min(np.maximum(room[over], 0.0) / own[over]))
                fx[i] *= k
                fy[i] *= k
        out = np.empty(8)
        out[0::2], out[1::2] = fx, fy
        return out / self.s
