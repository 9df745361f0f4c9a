"""Visual conventions shared by the dashboard scene and the Rerun recording.

One speed colour map (a coarse turbo: slow = blue, fast = red), one yaw quaternion and one way of
marking motor faults, so a run looks the same in the browser and in the Rerun viewer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TURBO = np.array([  # a coarse turbo colormap (Google, Apache-2.0), 11 stops
    [48, 18, 59], [70, 107, 227], [40, 170, 240], [25, 228, 189], [106, 253, 106],
    [183, 249, 52], [240, 204, 58], [254, 155, 45], [234, 79, 13], [188, 29, 2], [122, 4, 3],
], dtype=float)
"""RGB stops of the speed colour map, slow to fast."""


def speed_colors(values: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """RGB uint8 colours (..., 3) for speeds with the :data:`TURBO` map (slow = blue, fast = red).

    ``vmin``/``vmax`` default to the finite range of ``values``; a value that is not finite
    gets the slowest colour.
    """
    v = np.asarray(values, float)
    finite = v[np.isfinite(v)]
    lo = (float(finite.min()) if finite.size else 0.0) if vmin is None else float(vmin)
    hi = (float(finite.max()) if finite.size else 1.0) if vmax is None else float(vmax)
    span = hi - lo if hi > lo else 1.0
    u = np.clip(np.nan_to_num((v - lo) / span, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0) * (len(TURBO) - 1)
    i = np.minimum(u.astype(int), len(TURBO) - 2)
    w = (u - i)[..., None]
    return ((1 - w) * TURBO[i] + w * TURBO[i + 1]).round().astype(np.uint8)


def quat_z(angle, order: str = "wxyz") -> np.ndarray:
    """Quaternion(s) of a rotation by ``angle`` (rad) about +z, shape (..., 4).

    ``order`` is ``wxyz`` (viser) or ``xyzw`` (Rerun).
    """
    a = np.asarray(angle, float) / 2
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    if order == "wxyz":
        return np.stack([c, z, z, s], axis=-1)
    if order == "xyzw":
        return np.stack([z, z, s, c], axis=-1)
    raise ValueError(f"quaternion order must be 'wxyz' or 'xyzw', got {order!r}")


FAULT_COLOR = (255, 0, 255)
"""Motor faults: the faulted wheel's ring and torque bar and the mark on the track (magenta: none of
the speed, friction-use, torque or car colours)."""


@dataclass(frozen=True)
class FaultMark:
    """Where and when a run's motor fault acts, for drawing (the fault itself: :mod:`core.faults`)."""

    wheel: int
    """Wheel index in the project's order (fl, fr, rl, rr)."""
    wheel_name: str
    """``fl``, ``fr``, ``rl`` or ``rr``."""
    text: str
    """The fault as written, without its time (``rl:lost``, ``rr:derated:0.5``)."""
    t_s: float
    """When it starts acting, s: the fault time of a closed-loop run, the run's first sample for a
    minimum-time run (whose faults hold for the whole run)."""
    s_m: float
    """Distance along the run at ``t_s``, m."""
    x_m: float
    """World x of the car at ``t_s``, m."""
    y_m: float
    """World y of the car at ``t_s``, m."""
    timed: bool
    """True when the fault happened during the run (closed loop, ``WHEEL:KIND@T``), False when it held
    from the start (a minimum-time run with ``Scenario.faults``)."""

    @property
    def label(self) -> str:
        """``fault rl:lost @ 2.00 s`` (or ``... (whole run)``)."""
        return f"fault {self.text} @ {self.t_s:.2f} s" if self.timed else f"fault {self.text} (whole run)"


def fault_marks(traj) -> list[FaultMark]:
    """The motor faults of a run (its scenario's ``faults``) that act within it, in time order.

    A closed-loop fault ``WHEEL:KIND@T`` acts from T on (one after the run's end is left out); a
    minimum-time fault ``WHEEL:KIND`` holds from the first sample. Specifications that do not parse
    are skipped (a run file is validated when it is loaded, not here).
    """
    from core.faults import WHEELS, FaultError, parse_fault

    specs = (traj.scenario or {}).get("faults") or []
    t = np.asarray(traj["t_s"], float)
    if not t.size or isinstance(specs, str):
        return []
    s, x, y = (np.asarray(traj[k], float) for k in ("s_m", "x_m", "y_m"))
    out = []
    for spec in specs:
        text = str(spec)
        timed = "@" in text
        try:
            f = parse_fault(text, need_time=timed)
        except FaultError:
            continue
        tf = float(f.time_s) if timed else float(t[0])
        if not t[0] <= tf <= t[-1]:
            continue
        sf, xf, yf = (float(np.interp(tf, t, a)) for a in (s, x, y))
        out.append(FaultMark(WHEELS.index(f.wheel), f.wheel, f.spec(with_time=False), tf, sf, xf, yf, timed))
    return sorted(out, key=lambda m: (m.t_s, m.wheel))


def faulted_at(marks: list[FaultMark], t_s) -> np.ndarray:
    """Which wheels (4,) are faulted at ``t_s`` (or (n, 4) for an array of times)."""
    t = np.asarray(t_s, float)
    out = np.zeros(t.shape + (4,), bool)
    for m in marks:
        out[..., m.wheel] |= t >= m.t_s
    return out


__all__ = ["FAULT_COLOR", "TURBO", "FaultMark", "fault_marks", "faulted_at", "quat_z", "speed_colors"]
