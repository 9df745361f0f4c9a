"""The front-steer-only baseline of the safety paper's Fig. 10(a): a path-following driver (``driver-2ws``).

The paper compares its 4WIM + 4WS controller with "the same DLC using only front steering; the
set point for the front steer was generated through the default path following controller
available in CarSim" (section 6.2). CarSim's driver is a preview path follower; ours is the
classical **pure pursuit** with a speed-dependent preview (Coulter 1992; the geometric steering
law of a kinematic bicycle):

    L_d = max(L_min, T_p V),    delta_f = atan(2 l sin(alpha) / L_d),

where alpha is the angle, seen from the car's heading, to the point of the centre line L_d ahead
of the car's projection and l = l1 + l2 the wheelbase. Both front wheels take delta_f, the rear
wheels stay straight. There is no yaw-moment control: a speed controller (proportional-integral
on v_x, plus the resistance feedforward) asks for a total wheel torque, split by a fixed
front/rear ratio and equally left/right. Pure pursuit knows only geometry, not the tyres, so on
a low-friction road it asks for ever more steer as the car drifts wide, like a driver without
stability control.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import VehicleParams
from ..track import Track
from ..validation import check_positive, is_number
from ..vehicle import VehicleModel
from .reference import SpeedProfile, TrackTable
from .sliding import ControlError


@dataclass(frozen=True)
class DriverOptions:
    """Tuning of the pure-pursuit driver (our choice; CarSim's default driver is not specified)."""

    preview_time_s: float = 0.6
    """T_p: preview distance L_d = max(L_min, T_p V) (13 m at 80 km/h). With 0.9 s the driver
    cut the lane changes more and drifted wide without spinning at low friction; shorter
    previews track better but make the car twitchy."""
    preview_min_m: float = 6.0
    """L_min, m."""
    speed_gain_1ps: float = 1.5
    """Proportional gain of the speed loop: a_cmd = k_p (V - v_x) + k_i int(V - v_x), 1/s."""
    speed_integral_1ps2: float = 0.3
    """Integral gain of the speed loop, 1/s^2."""
    front_share: float = 0.5
    """Fraction of the total wheel torque on the front axle (0.5: equal split)."""

    def __post_init__(self) -> None:
        for name in ("preview_time_s", "preview_min_m", "speed_gain_1ps"):
            check_positive(getattr(self, name), f"driver option {name}", ControlError)
        if not (is_number(self.speed_integral_1ps2) and self.speed_integral_1ps2 >= 0):
            raise ControlError(f"driver option speed_integral_1ps2 must be >= 0, got {self.speed_integral_1ps2!r}")
        if not 0.0 <= self.front_share <= 1.0:
            raise ControlError(f"driver option front_share must lie in [0, 1], got {self.front_share!r}")


@dataclass(frozen=True)
class DriverOutput:
    """One update of the driver."""

    torque_nm: np.ndarray
    """Wheel torques (4): fl, fr, rl, rr."""
    steer_rad: np.ndarray
    """Steer angles (4): front delta_f, rear 0."""
    preview_m: float
    """Preview distance L_d, m."""
    alpha_rad: float
    """Angle to the preview point in the body frame, rad."""
    accel_cmd_mps2: float
    """Longitudinal acceleration the speed loop asks for, m/s^2."""


class PathFollowingDriver:
    """Pure pursuit + speed PI (see the module docstring).

    Parameters
    ----------
    track : Track
    speed : SpeedProfile
    params : VehicleParams
        The car the driver knows (wheelbase, mass, resistance, steering range).
    options : DriverOptions
    """

    def __init__(self, track: Track, speed: SpeedProfile, params: VehicleParams, options: DriverOptions | None = None):
        self.table = TrackTable(track)
        self.speed = speed
        self.params = params
        self.options = options or DriverOptions()
        self._res = VehicleModel(params).resistance
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def _point(self, s: float) -> tuple[float, float]:
        t = self.table
        if not t.closed and s > t.length:
            h = float(t.heading[-1])
            d = s - t.length
            return float(t.x[-1]) + d * math.cos(h), float(t.y[-1]) + d * math.sin(h)
        sw, _ = t._wrap_s(s)
        return float(np.interp(sw, t.s, t.x)), float(np.interp(sw, t.s, t.y))

    def update(self, x_m: float, y_m: float, psi_rad: float, vx_mps: float, s_m: float, dt_s: float) -> DriverOutput:
        """Steer and torques at the measured pose and speed; ``s_m`` is the car's projection on the centre line."""
        o, p = self.options, self.params
        V = float(self.speed(s_m))
        ld = max(o.preview_min_m, o.preview_time_s * max(vx_mps, 0.0))
        tx, ty = self._point(s_m + ld)
        dx, dy = tx - x_m, ty - y_m
        c, s = math.cos(psi_rad), math.sin(psi_rad)
        bx, by = c * dx + s * dy, -s * dx + c * dy
        alpha = math.atan2(by, bx)
        dist = max(math.hypot(bx, by), 1e-3)
        delta = math.atan(2.0 * p.wheelbase_m * math.sin(alpha) / dist)
        delta = min(max(delta, -p.max_steer_rad), p.max_steer_rad)
        e = V - vx_mps
        a_cmd = o.speed_gain_1ps * e + o.speed_integral_1ps2 * self.integral
        self.integral += e * dt_s
        fx = p.mass_kg * a_cmd + float(self._res(vx_mps, 0.0)[0])
        t_total = p.wheel_radius_m * fx
        tf, tr = o.front_share * t_total / 2, (1.0 - o.front_share) * t_total / 2
        return DriverOutput(torque_nm=np.array([tf, tf, tr, tr]), steer_rad=np.array([delta, delta, 0.0, 0.0]),
                            preview_m=ld, alpha_rad=alpha, accel_cmd_mps2=a_cmd)


__all__ = ["DriverOptions", "DriverOutput", "PathFollowingDriver"]
