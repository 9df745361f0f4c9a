"""Motor faults: a schedule of per-wheel faults acting in the plant, and what the allocator is told.

Both papers name fail-safe operation with actuator faults as future work; four in-wheel motors
and four steered wheels make it possible. A fault is written ``WHEEL:KIND@T_S``:

* ``lost``: the motor gives no torque (neither drive nor regeneration); the wheel's friction
  brake still works;
* ``derated:F``: the motor's torque and power limits times F, 0 <= F <= 1;
* ``stuck:NM``: the motor holds NM newton-metres whatever it is asked, within what it can give
  at its speed (its torque and power limits, either sign; the brake can still add braking torque).

In the closed loop (:mod:`core.closedloop`) the fault acts in the plant from ``T_S`` on; the
allocator is told ``detect_s`` later (``inf``: never) and from then on re-allocates with the
remaining actuators: per-wheel drive bounds F_L,i <= scale_i min(T/r, P/v_x) (eq 40f on the
wheel-frame longitudinal force F_L,i = T_i / r the motor gives, :mod:`core.allocation.model`; a stuck
motor: F_L,i <= NM / r within the motor's limits, the brake may take it lower). In the minimum-time OCP
(:mod:`core.mintime`) the same faults, without a time, are limits for the whole run: there the motor
bound acts on the wheel torque itself (T_i = r F_L,i, the plant's form).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .validation import check_number, is_number

WHEELS = ("fl", "fr", "rl", "rr")
"""Wheel names in the project's order (1l, 1r, 2l, 2r)."""
KINDS = ("lost", "derated", "stuck")
"""Fault kinds."""
STUCK_TORQUE_MAX_NM = 5000.0
"""Largest |torque| a stuck motor may be given, N m (a sanity bound on input)."""


class FaultError(ValueError):
    """A bad fault specification (one-line message naming the problem)."""


@dataclass(frozen=True)
class MotorFault:
    """One motor fault."""

    wheel: str
    """``fl``, ``fr``, ``rl`` or ``rr``."""
    kind: str
    """``lost``, ``derated`` or ``stuck``."""
    value: float | None = None
    """Derating factor F in [0, 1] (``derated``) or the held torque in N m (``stuck``); None for ``lost``."""
    time_s: float = 0.0
    """When the fault happens, s from the start of the manoeuvre."""

    def __post_init__(self) -> None:
        if self.wheel not in WHEELS:
            raise FaultError(f"unknown fault wheel {self.wheel!r}; choose one of {', '.join(WHEELS)}")
        if self.kind not in KINDS:
            raise FaultError(f"unknown fault kind {self.kind!r}; choose lost, derated:F or stuck:NM")
        v = self.value
        if self.kind == "lost":
            if v is not None:
                raise FaultError("a lost motor takes no value (write WHEEL:lost@T)")
        elif not is_number(v):
            raise FaultError(f"{self.kind} needs a number (derated:F, stuck:NM), got {v!r}")
        elif self.kind == "derated" and not 0.0 <= v <= 1.0:
            raise FaultError(f"derating factor must lie in [0, 1], got {v:g}")
        elif self.kind == "stuck" and abs(v) > STUCK_TORQUE_MAX_NM:
            raise FaultError(f"stuck torque must lie within +-{STUCK_TORQUE_MAX_NM:g} N m, got {v:g}")
        t = self.time_s
        check_number(t, "fault time", FaultError, lo=0.0, what="a non-negative number of seconds")

    @property
    def index(self) -> int:
        return WHEELS.index(self.wheel)

    @property
    def drive_scale(self) -> float:
        """Factor on the motor's torque and power limits (0 for lost and stuck)."""
        return {"lost": 0.0, "derated": float(self.value or 0.0), "stuck": 0.0}[self.kind]

    def spec(self, with_time: bool = True) -> str:
        """The fault written back as ``WHEEL:KIND[:V][@T]``."""
        k = self.kind if self.value is None else f"{self.kind}:{self.value:g}"
        return f"{self.wheel}:{k}" + (f"@{self.time_s:g}" if with_time else "")

    def to_dict(self) -> dict:
        return {"wheel": self.wheel, "kind": self.kind, "value": self.value, "time_s": self.time_s}


def parse_fault(text: str, *, need_time: bool = True) -> MotorFault:
    """Parse ``WHEEL:KIND@T_S`` (``rl:lost@1.2``, ``fr:derated:0.5@0.8``, ``rr:stuck:300@1``).

    With ``need_time=False`` (minimum-time runs) the ``@T_S`` part is not allowed: the fault holds
    for the whole run.
    """
    if not isinstance(text, str) or len(text) > 100:
        raise FaultError(f"fault must be a short string WHEEL:KIND@T_S, got {text!r}")
    s = text.strip().lower()
    if "@" in s:
        if not need_time:
            raise FaultError(f"{text!r}: a minimum-time fault holds for the whole run; write WHEEL:KIND without @T")
        body, _, t = s.partition("@")
        try:
            t_s = float(t)
        except ValueError:
            raise FaultError(f"{text!r}: fault time {t!r} is not a number of seconds") from None
    else:
        if need_time:
            raise FaultError(f"{text!r}: missing fault time; write WHEEL:KIND@T_S (e.g. rl:lost@1.5)")
        body, t_s = s, 0.0
    parts = body.split(":")
    if len(parts) < 2 or len(parts) > 3:
        raise FaultError(f"{text!r}: write WHEEL:KIND (lost, derated:F or stuck:NM)")
    wheel, kind = parts[0], parts[1]
    value = None
    if kind in ("derated", "stuck"):
        if len(parts) != 3:
            raise FaultError(f"{text!r}: {kind} needs a value ({kind}:{'F' if kind == 'derated' else 'NM'})")
        try:
            value = float(parts[2])
        except ValueError:
            raise FaultError(f"{text!r}: {kind} value {parts[2]!r} is not a number") from None
    elif len(parts) == 3:
        raise FaultError(f"{text!r}: {kind} takes no value")
    return MotorFault(wheel=wheel, kind=kind, value=value, time_s=t_s)


@dataclass(frozen=True)
class FaultSchedule:
    """The faults of one run and the allocator's detection delay."""

    faults: tuple[MotorFault, ...] = ()
    """At most one fault per wheel."""
    detect_s: float = 0.05
    """Time from a fault to the allocator being told of it, s (``inf``: never told)."""

    def __post_init__(self) -> None:
        wheels = [f.wheel for f in self.faults]
        for w in dict.fromkeys(wheels):
            if wheels.count(w) > 1:
                both = ", ".join(f.spec() for f in self.faults if f.wheel == w)
                raise FaultError(f"at most one fault per wheel: {w} has {wheels.count(w)} ({both})")
        d = self.detect_s
        if isinstance(d, bool) or not isinstance(d, (int, float)) or math.isnan(d) or d < 0:
            raise FaultError(f"fault detection delay must be a non-negative number of seconds or inf, got {d!r}")

    @classmethod
    def parse(cls, specs, detect_s: float = 0.05) -> FaultSchedule:
        return cls(tuple(parse_fault(s) if isinstance(s, str) else s for s in (specs or ())), float(detect_s))

    def __bool__(self) -> bool:
        return bool(self.faults)

    def check_within(self, duration_s: float) -> None:
        """Refuse fault times at or after the end of the manoeuvre.

        Parameters
        ----------
        duration_s : float
            When the reference reaches the end of the track, s (a later fault would never act).
        """
        for f in self.faults:
            if f.time_s >= duration_s:
                raise FaultError(f"fault {f.spec()} happens at or after the end of the manoeuvre (reached at "
                                 f"{duration_s:.2f} s at the reference speed): it would never act")

    def active(self, t_s: float, *, told: bool = False) -> list[MotorFault]:
        """Faults acting at ``t_s`` (``told``: those the allocator knows of)."""
        lag = self.detect_s if told else 0.0
        return [f for f in self.faults if t_s >= f.time_s + lag - 1e-12]

    def plant_input(self, t_s: float) -> np.ndarray:
        """The plant's fault input at ``t_s``: [drive scale (4), stuck flag (4), stuck torque (4)]."""
        out = np.concatenate([np.ones(4), np.zeros(8)])
        for f in self.active(t_s):
            i = f.index
            out[i] = f.drive_scale
            if f.kind == "stuck":
                out[4 + i], out[8 + i] = 1.0, float(f.value)
        return out

    def allocator_limits(self, t_s: float, wheel_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) of the per-wheel drive bound the allocator uses at ``t_s``:
        F_L,i <= scale_i min(T/r, P/v_x) + offset_i (a stuck motor: scale 0, offset NM / r)."""
        scale, offset = np.ones(4), np.zeros(4)
        for f in self.active(t_s, told=True):
            i = f.index
            scale[i] = f.drive_scale
            if f.kind == "stuck":
                offset[i] = float(f.value) / wheel_radius_m
        return scale, offset

    def to_list(self) -> list[dict]:
        return [f.to_dict() | {"detect_s": self.detect_s if math.isfinite(self.detect_s) else "inf"} for f in self.faults]


__all__ = ["FaultError", "FaultSchedule", "KINDS", "MotorFault", "WHEELS", "parse_fault"]
