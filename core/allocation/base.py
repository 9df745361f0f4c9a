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
        Load transfer from (F - R(v)) / m (default) or F / m (the paper's eq 40d).
    fz_weight_bounds : (float, float)
        Saturation of the loads in the weights R(F*) (eq 31), fractions of m g / 4.
    """

    name = "?"

    def __init__(self, params: VehicleParams, *, limits: str = "motors", q_weights=None,
                 include_resistance: bool = True, fz_weight_bounds=(0.05, 3.0)):
        self.params = params
        self.model = AllocationModel(params, limits=limits, q_weights=q_weights,
                                     include_resistance=include_resistance, fz_weight_bounds=fz_weight_bounds)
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
        self._data = self.model.compile(f"{self.name.replace('-', '_')}_data", outs)
        sym = self.model.sym
        xs = ca.SX.sym("xs", 8)
        fxy = self.s * xs
        fx, fy = fxy[0::2], fxy[1::2]
        achieved = ca.mtimes(sym["b"], fxy)
        fz = sym["fz_bar"] + ca.mtimes(sym["g"], fxy)
        mag = ca.sqrt(fx ** 2 + fy ** 2)
        cap = sym["mu"] * fz
        fu = ca.if_else(cap > 0, mag / ca.fmax(cap, 1e-300), ca.if_else(mag > 0, ca.inf, 0))
        self._post = self.model.compile(f"{self.name.replace('-', '_')}_post",
                                        {"fx": fx, "fy": fy, "achieved": achieved, "residual": sym["fstar"] - achieved,
                                         "fz": fz, "fu": fu}, [xs], [self._post_x])

    def data(self, demand, state: VehicleState) -> dict:
        """The evaluated per-call problem data (copies), for checks and diagnostics."""
        if self._data is None:
            self._compile()
        self.model.load_inputs(demand, state)
        return {k: np.array(v) for k, v in self._data().items()}

    def set_wheel_limits(self, scale=None, offset_n=None) -> None:
        """Per-wheel drive bounds for motor faults (:meth:`.model.AllocationModel.set_wheel_limits`)."""
        self.model.set_wheel_limits(scale, offset_n)

    def reset(self) -> None:
        """Drop warm-start information (a new manoeuvre)."""

    def describe(self) -> dict:
        """A JSON-able description of the allocator's choices."""
        m = self.model
        return {"allocator": self.name, "limits": m.limits.name, "q_weights": [float(v) for v in m.q],
                "include_resistance": m.include_resistance}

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
            if out.status == "failed" or not np.all(np.isfinite(out.x)):
                out = SolveOutput(self.fallback(d, ci), "failed", out.message or "non-finite solution",
                                  out.iterations, out.solver_time_s, out.extra)
        self._post_x[:] = out.x
        p = self._post()
        kw = self._assemble(ci, out, p, demand)
        t1 = time.perf_counter()
        commands, t_inv = None, math.nan
        if invert:
            if self._inverter is None:
                from .inversion import TyreInverter

                self._inverter = TyreInverter(self.params)
            commands = self._inverter.invert(kw["fx_n"], kw["fy_n"], kw["fz_n"], ci.mu, ci.vx, ci.vy, ci.yaw_rate)
            t_inv = time.perf_counter() - t1
        return Allocation(allocator=self.name, solve_time_s=t1 - t0, commands=commands, inversion_time_s=t_inv, **kw)

    def _assemble(self, ci: CallInput, out: SolveOutput, p: dict, demand) -> dict:
        residual = p["residual"]
        fs = ci.fstar
        tol = EXACT_RTOL * (max(abs(fs[0]), abs(fs[1]), abs(fs[2])) + 4 * self.s)
        if ci.issues:
            status = "invalid_input"
        elif out.status == "ok":
            status = "exact" if max(abs(residual[0]), abs(residual[1]), abs(residual[2])) <= tol else "saturated"
        else:
            status = out.status
        msg = out.message
        if ci.issues:
            msg = f"repaired input ({', '.join(ci.issues)}); {msg}"
        extra = out.extra
        extra["solver_status"] = out.status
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
