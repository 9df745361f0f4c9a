"""The double lane change of the safety paper (section 6.1-6.2) with a smooth (C2) reference path.

Which layout: ISO 3888-1 ("severe lane-change manoeuvre", closed-loop, driven at a constant
speed), the one the paper's description fits: "the DLC at constant longitudinal speed" with two
side-slip policies, high and low friction (ISO 3888-2, the obstacle-avoidance test, is entered
with the throttle released and is shorter and harsher). The cone layout is
:func:`core.track.generators.dlc_layout` (sections 15 / 30 / 25 / 25 / 15 / 30 m, lanes
1.1 w + 0.25, 1.2 w + 0.25, 1.3 w + 0.25, offset 3.5 m).

Why a new path: the original centre line (``dlc-arcs``, :func:`core.track.generators.make_dlc`)
joins the lane centres with pairs of circular arcs inside the free sections, which needs
10.6 m/s^2 of lateral acceleration at 80 km/h, more than mu = 1 allows, with jumps of curvature.
Here each lane change is a quintic "smoothstep"

    y(x) = y_a + (y_b - y_a) (10 t^3 - 15 t^4 + 6 t^5),   t = (x - x_0) / (x_1 - x_0),

whose slope and second derivative vanish at both ends, so position, heading and curvature are
continuous (C2). The transitions start inside the gate before the change and end inside the gate
after it, placed so that a car following the path exactly, body yawed with the path (zero side
slip), keeps every corner at least 0.13 m inside the cone lines (car 4 m x 1.8 m, checked by
:func:`core.closedloop.dlc_check` in the tests). Peak centre-line curvature: 1 / 84 m (first
change, 3.59 m over 42 m) and 1 / 81 m (second, 3.41 m over 40 m): at 80 km/h 5.9 and 6.1 m/s^2,
0.60 and 0.62 g.
"""
from __future__ import annotations

import math

import numpy as np

from ..validation import check_positive
from .generators import _ray_polyline, dlc_layout
from .type import DEFAULT_DS_M, Track, TrackError

TRANSITION_1_M = (10.0, 52.0)
"""x range of the first lane change (from section 1 into section 3), m."""
TRANSITION_2_M = (62.0, 102.0)
"""x range of the second lane change (from section 3 into section 5), m."""


def _smoothstep(x, x0, x1, ya, yb):
    """y, y', y'' of the quintic transition from (x0, ya) to (x1, yb), constant outside."""
    L = x1 - x0
    t = np.clip((x - x0) / L, 0.0, 1.0)
    d = yb - ya
    y = ya + d * (10 * t ** 3 - 15 * t ** 4 + 6 * t ** 5)
    y1 = d * (30 * t ** 2 - 60 * t ** 3 + 30 * t ** 4) / L
    y2 = d * (60 * t - 180 * t ** 2 + 120 * t ** 3) / L ** 2
    inside = (x > x0) & (x < x1)
    return y, np.where(inside, y1, 0.0), np.where(inside, y2, 0.0)


def make_dlc_smooth(vehicle_width_m: float = 1.8, offset_m: float = 3.5, *, ds_m: float = DEFAULT_DS_M,
                    transition_1_m: tuple[float, float] = TRANSITION_1_M,
                    transition_2_m: tuple[float, float] = TRANSITION_2_M) -> Track:
    """ISO 3888-1 double lane change with a C2 centre line (see the module docstring).

    Parameters
    ----------
    vehicle_width_m, offset_m : float
        As :func:`core.track.generators.dlc_layout`.
    ds_m : float
        Largest sample spacing, m.
    transition_1_m, transition_2_m : (float, float)
        x ranges of the two lane changes, m (ordered, inside the layout, not overlapping).
    """
    check_positive(ds_m, "dlc: ds_m", TrackError)
    lay = dlc_layout(vehicle_width_m, offset_m)
    xb, yc = lay["x_m"], lay["lane_centre_y_m"]
    (a0, a1), (b0, b1) = (tuple(float(v) for v in t) for t in (transition_1_m, transition_2_m))
    if not (0.0 <= a0 < a1 <= b0 < b1 <= xb[-1]):
        raise TrackError(f"dlc: transitions {transition_1_m} and {transition_2_m} must be ordered ranges within "
                         f"[0, {xb[-1]:g}] m")
    # Fine grid in x for the arc length (the path is a graph y(x)); exact derivatives.
    xf = np.linspace(0.0, float(xb[-1]), int(math.ceil(xb[-1] / 0.005)) + 1)

    def geom(x):
        y1, d1, e1 = _smoothstep(x, a0, a1, yc[0], yc[2])
        y2, d2, e2 = _smoothstep(x, b0, b1, 0.0, yc[4] - yc[2])
        return y1 + y2, d1 + d2, e1 + e2

    _, dy, _ = geom(xf)
    g = np.sqrt(1.0 + dy ** 2)
    sf = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(xf))])
    n = max(int(math.ceil(sf[-1] / ds_m)), 2)
    s = np.linspace(0.0, sf[-1], n + 1)
    x = np.interp(s, sf, xf)
    y, dy, ddy = geom(x)
    heading = np.arctan(dy)
    kappa = ddy / (1.0 + dy ** 2) ** 1.5
    nx, ny = -np.sin(heading), np.cos(heading)
    wl = _ray_polyline(x, y, nx, ny, lay["left_edge"])
    wr = _ray_polyline(x, y, -nx, -ny, lay["right_edge"])
    r_min = 1.0 / float(np.max(np.abs(kappa)))
    src = (f"generated: ISO 3888-1 double lane change, car width {vehicle_width_m:g} m, offset {offset_m:g} m, "
           f"C2 quintic lane changes over x = {a0:g}-{a1:g} m and {b0:g}-{b1:g} m, smallest radius {r_min:.1f} m")
    return Track("dlc", False, s, x, y, heading, kappa, wl, wr, source=src)


__all__ = ["TRANSITION_1_M", "TRANSITION_2_M", "make_dlc_smooth"]
