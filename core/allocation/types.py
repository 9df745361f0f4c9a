"""Result and input types of the online force allocators (safety paper section 5).

Every allocator maps a demanded generalised force F* = [F_x, F_y, M_z] (eq 2) and a
:class:`VehicleState` to an :class:`Allocation`: per-wheel body-frame tyre forces F_xy, the force
they achieve B F_xy (eq 2), the residual z = F* - B F_xy (eq 27b), the loads and friction use at
the solution, the solve time and a status; after tyre force inversion (section 5.7) also the
wheel torques, steer angles and slips (:class:`WheelCommands`).

Wheel order everywhere is (1l, 1r, 2l, 2r) = (fl, fr, rl, rr).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

#: Solution statuses, best first.
STATUSES = ("exact", "saturated", "inaccurate", "failed", "invalid_input")
"""``exact``: B F_xy = F* within tolerance, every limit respected;
``saturated``: the optimum of the allocation problem leaves a residual (the demand is infeasible
for the allocator's constraint set, the best compromise under the Q weights is returned);
``inaccurate``: the solver stopped early (iteration limit, AlmostSolved) but its point was
checked and is usable; ``failed``: the solver failed, the forces are a fallback (the
pseudo-inverse scaled into each friction circle and motor limit); ``invalid_input``: the demand
or the state was repaired before allocating (see :attr:`Allocation.input_issues`)."""


class AllocationError(ValueError):
    """A bad allocator name or option (never raised for bad run-time input: see ``status``)."""


def _ro(a) -> np.ndarray:
    """A read-only float copy of ``a``; an array that is already read-only float64 and owns its
    data (or views one that does, as the allocators' results do) is kept as it is."""
    if type(a) is np.ndarray and a.dtype == np.float64 and not a.flags.writeable:
        b = a.base
        if b is None or (type(b) is np.ndarray and b.base is None and not b.flags.writeable):
            return a
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class VehicleState:
    """What an allocator needs to know about the car at one instant.

    The loads are either estimated from the allocated forces with the quasi-static model
    (eq 40d, the default) or given as an external estimate ``fz_n`` (for instance from a load
    observer); with an estimate, the friction limits use it as it is.
    """

    vx_mps: float
    """Longitudinal speed of the CoG in the body frame [v_x] (eq 1)."""
    vy_mps: float = 0.0
    """Lateral speed of the CoG in the body frame [v_y]."""
    yaw_rate_radps: float = 0.0
    """Yaw rate [psi dot]."""
    mu: float = 1.0
    """The controller's estimate of the tyre-road friction peak [mu_max] (eq 7)."""
    fz_n: tuple[float, float, float, float] | None = None
    """An external vertical-load estimate per wheel in N; ``None`` uses the load-transfer model."""

    def mirrored(self) -> VehicleState:
        """The left/right mirror image (v_y, r and the loads of left and right swapped)."""
        fz = None if self.fz_n is None else (self.fz_n[1], self.fz_n[0], self.fz_n[3], self.fz_n[2])
        return VehicleState(self.vx_mps, -self.vy_mps, -self.yaw_rate_radps, self.mu, fz)


@dataclass(frozen=True, eq=False)
class WheelCommands:
    """Actuator commands from tyre force inversion (safety section 5.7), per wheel (4,)."""

    torque_nm: np.ndarray
    """Wheel torque T_i = r F_Li (steady-state wheel, eq 27g)."""
    steer_rad: np.ndarray
    """Steer angle delta_i that makes the slip angle consistent with the wheel velocity."""
    kappa: np.ndarray
    """Longitudinal slip (eq 5)."""
    alpha_rad: np.ndarray
    """Slip angle (eq 5); equals delta_i - atan2(v_y,i, v_x,i) of the wheel point."""
    f_l_n: np.ndarray
    """Longitudinal tyre force in the wheel frame, W^-1(delta) F_xy (eq 3)."""
    f_c_n: np.ndarray
    """Cornering tyre force in the wheel frame."""
    omega_radps: np.ndarray
    """Wheel speed v_L (1 + kappa) / r."""
    power_w: np.ndarray
    """Wheel power T_i omega_i."""
    saturated: np.ndarray
    """True where the force exceeded mu F_z and was scaled onto the friction circle."""
    steer_limited: np.ndarray
    """True where |delta_i| would exceed the steering range and was clipped (force not produced)."""
    consistency_rad: float
    """max |alpha_i - (delta_i - beta_i)| after inversion (0 up to round-off unless clipped)."""
    lateral_error_n: np.ndarray | None = None
    """With the rear steers fixed at zero (``rear_steer='zero'``): the tyre model's F_C at the
    solved rear slip minus the F_y the allocator assumed (the linearisation error of the
    combined-slip curve, :mod:`.rear`), N (4,; 0 at the front); zeros otherwise."""

    def __post_init__(self) -> None:
        if self.lateral_error_n is None:
            object.__setattr__(self, "lateral_error_n", np.zeros(4))
        for name in ("torque_nm", "steer_rad", "kappa", "alpha_rad", "f_l_n", "f_c_n", "omega_radps", "power_w",
                     "lateral_error_n"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        for name in ("saturated", "steer_limited"):
            a = np.array(getattr(self, name), dtype=bool)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


@dataclass(frozen=True, eq=False)
class Allocation:
    """The result of one allocation call.

    Forces are body-frame (x forward, y left) per wheel; ``f_xy`` interleaves them in the order of
    eq (2), [Fx1l Fy1l Fx1r Fy1r Fx2l Fy2l Fx2r Fy2r].
    """

    allocator: str
    """Name of the allocator that produced it (``qp12``, ``pinv-qp``, ...)."""
    demand: np.ndarray
    """F* = [F_x (N), F_y (N), M_z (N m)] as requested (may contain NaN if it did)."""
    fx_n: np.ndarray
    """Longitudinal tyre forces F_x,i in the body frame (4,)."""
    fy_n: np.ndarray
    """Lateral tyre forces F_y,i in the body frame (4,)."""
    achieved: np.ndarray
    """B F_xy (eq 2), the generalised force the tyre forces produce (3,)."""
    residual: np.ndarray
    """z = F* - B F_xy (eq 27b) with NaN demand components treated as 0 (3,)."""
    fz_n: np.ndarray
    """Vertical loads at the solution (eq 40d) or the (repaired) external estimate (4,)."""
    friction_use: np.ndarray
    """|F_xy,i| / (mu F_z,i) (eq 8): above 1 the tyre is asked for more than its circle (4,)."""
    status: str
    """One of :data:`STATUSES`."""
    message: str = ""
    """A one-line explanation (solver status, what was repaired)."""
    solve_time_s: float = math.nan
    """Wall time of the allocation proper (set-up, solver, checks), without the inversion."""
    solver_time_s: float = math.nan
    """Time the numerical solver reports for itself (NaN when it reports none)."""
    iterations: int = 0
    """Solver iterations."""
    input_issues: tuple[str, ...] = ()
    """What was wrong with the input and repaired: ``nan_demand``, ``nonpositive_mu``,
    ``negative_load``, ``nan_state``."""
    commands: WheelCommands | None = None
    """Torques and steers from tyre force inversion, or ``None`` if not requested."""
    inversion_time_s: float = math.nan
    """Wall time of the tyre force inversion."""
    extra: dict = field(default_factory=dict)
    """Allocator-specific diagnostics (KKT residuals, pseudo-inverse angles, ...)."""

    def __post_init__(self) -> None:
        for name in ("demand", "fx_n", "fy_n", "achieved", "residual", "fz_n", "friction_use"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        if self.status not in STATUSES:
            raise AllocationError(f"unknown allocation status {self.status!r}")

    @classmethod
    def trusted(cls, **fields) -> Allocation:
        """Construct without the checks and copies of ``__post_init__`` (the allocators' fast path).

        Only for callers that pass a known status and arrays that are already read-only float
        copies nothing else can write to (core.allocation.base does); omitted fields take their
        defaults."""
        obj = object.__new__(cls)
        values = dict(_ALLOCATION_DEFAULTS)
        values.update(fields)
        if "extra" not in fields:
            values["extra"] = {}
        obj.__dict__.update(values)
        return obj

    @property
    def f_xy(self) -> np.ndarray:
        """F_xy in the order of eq (2) (8,)."""
        out = np.empty(8)
        out[0::2] = self.fx_n
        out[1::2] = self.fy_n
        return out

    @property
    def ok(self) -> bool:
        """True when the allocation is a verified optimum (``exact`` or ``saturated``)."""
        return self.status in ("exact", "saturated")

    @property
    def torque_nm(self) -> np.ndarray | None:
        """Wheel torques after inversion (None without inversion)."""
        return None if self.commands is None else self.commands.torque_nm

    @property
    def steer_rad(self) -> np.ndarray | None:
        """Steer angles after inversion (None without inversion)."""
        return None if self.commands is None else self.commands.steer_rad


_ALLOCATION_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Allocation)
                        if f.default is not dataclasses.MISSING}
