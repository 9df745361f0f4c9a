"""Generated tracks: exact straights and circular arcs (piecewise constant curvature, no smoothing).

The corners of mintime Section 3.3 and Remark 5.1, the L90 of the safety paper (Section 6.3) and
the ISO 3888-1 double lane change; :data:`GENERATORS` maps their names to the callables.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..validation import check_nonnegative, check_positive
from .type import DEFAULT_DS_M, Track, TrackError


def _pieces_geometry(pieces: list[tuple[float, float]], ds_m: float):
    """Sample straights/arcs (length, curvature) exactly, breakpoints as samples.

    Returns s, x, y, heading, curvature; at a breakpoint the curvature sample is the mean of
    the two sides.
    """
    check_positive(ds_m, "ds_m", TrackError, unit="metres")
    s_l, x_l, y_l, h_l, k_l = [np.zeros(1)], [np.zeros(1)], [np.zeros(1)], [np.zeros(1)], [np.array([pieces[0][1]])]
    s0 = x0 = y0 = h0 = 0.0
    for j, (length, kap) in enumerate(pieces):
        n = max(int(math.ceil(length / ds_m - 1e-9)), 1)
        t = np.linspace(0.0, length, n + 1)[1:]
        a = t * np.sinc(kap * t / (2 * np.pi))
        s_l.append(s0 + t)
        x_l.append(x0 + a * np.cos(h0 + kap * t / 2))
        y_l.append(y0 + a * np.sin(h0 + kap * t / 2))
        h_l.append(h0 + kap * t)
        k = np.full(n, kap)
        k_l[-1][-1] = 0.5 * (k_l[-1][-1] + kap) if j > 0 else kap
        k_l.append(k)
        s0, x0, y0, h0 = s_l[-1][-1], x_l[-1][-1], y_l[-1][-1], h_l[-1][-1]
    return tuple(np.concatenate(v) for v in (s_l, x_l, y_l, h_l, k_l))


def make_corner(
    angle_deg: float,
    radius_m: float = 20.0,
    width_m: float = 10.0,
    straight_m: float = 70.0,
    *,
    ds_m: float = DEFAULT_DS_M,
    name: str | None = None,
) -> Track:
    """A left corner: straight, circular arc, straight (open, exact).

    Starts at the origin heading +x. Defaults: the 20 m radius of mintime Section 3.3 ("a
    hairpin corner, with a radius of 20 m", also used for the 90/130/180-degree corners of
    Remark 5.1, Fig. 13), 70 m straights and a 10 m road. The paper states neither the
    straights nor the width; 70 m straights make the hairpin 140 + 20 pi = 202.8 m long,
    consistent with the s axis of its Fig. 5 (about 200 m). Length = 2 straight_m +
    radius_m * angle.

    Parameters
    ----------
    angle_deg : float
        Turn angle, degrees, in (0, 360); positive = left.
    radius_m : float
        Centre-line radius of the arc, m.
    width_m : float
        Total road width, m, split equally about the centre line (must be < 2 radius_m).
    straight_m : float
        Length of the straight before and after the arc, m (0 allowed).
    ds_m : float
        Largest sample spacing, m (each piece is divided evenly, breakpoints are samples).
    name : str, optional
        Default ``corner-<angle>``.
    """
    nm = name or f"corner-{angle_deg:g}"
    for k, v in (("angle_deg", angle_deg), ("radius_m", radius_m), ("width_m", width_m)):
        check_positive(v, f"{nm}: {k}", TrackError)
    if angle_deg >= 360:
        raise TrackError(f"{nm}: angle_deg must be below 360, got {angle_deg!r}")
    check_nonnegative(straight_m, f"{nm}: straight_m", TrackError)
    if width_m / 2 >= radius_m:
        raise TrackError(f"{nm}: half width {width_m / 2:g} m must be below the radius {radius_m:g} m")
    arc = radius_m * math.radians(angle_deg)
    pieces = [(p, k) for p, k in ((straight_m, 0.0), (arc, 1.0 / radius_m), (straight_m, 0.0)) if p > 0]
    s, x, y, h, k = _pieces_geometry(pieces, ds_m)
    w = np.full(s.size, width_m / 2)
    src = (f"generated: {straight_m:g} m straight, {angle_deg:g} deg left arc of radius {radius_m:g} m, "
           f"{straight_m:g} m straight, width {width_m:g} m")
    return Track(nm, False, s, x, y, h, k, w, w.copy(), source=src)


def make_hairpin(radius_m: float = 20.0, width_m: float = 10.0, straight_m: float = 70.0,
                 *, ds_m: float = DEFAULT_DS_M) -> Track:
    """The hairpin of mintime Section 3.3 and 5.1: 70 m, 180-degree left arc of 20 m, 70 m.

    Same as ``make_corner(180)``; length 140 + 20 pi = 202.83 m, total width 10 m.
    """
    return make_corner(180.0, radius_m, width_m, straight_m, ds_m=ds_m, name="hairpin")


def make_l90(radius_m: float = 40.0, width_m: float = 7.0, straight_m: float = 70.0,
             *, ds_m: float = DEFAULT_DS_M) -> Track:
    """The left 90-degree corner of 40 m radius of the safety paper (Section 6.3).

    The paper gives only the radius and the s range of its Fig. 13 (braking s in [45, 85] m,
    accelerating up to s = 200 m). Our choice: 70 m straights, so the road is
    140 + 20 pi = 202.83 m long and covers that range, and a 7 m road (two 3.5 m lanes).
    """
    return make_corner(90.0, radius_m, width_m, straight_m, ds_m=ds_m, name="l90")


def dlc_layout(vehicle_width_m: float = 1.8, offset_m: float = 3.5) -> dict[str, Any]:
    """Cone layout of the ISO 3888-1 double lane change (severe lane change) for a car width.

    Sections (length, lane width): 1 entry lane 15 m, 1.1 w + 0.25; 2 lane change 30 m;
    3 side lane 25 m, 1.2 w + 0.25; 4 lane change 25 m; 5 exit lane 15 m, 1.3 w + 0.25;
    6 exit 30 m, 1.3 w + 0.25. The lateral offset (3.5 m) is measured, as in the standard's
    figure, between the right-hand cone lines of sections 1 and 3; sections 1, 5 and 6 share
    their right-hand cone line. x runs along the test, y to the left (the first change is to
    the left).

    Returns
    -------
    dict
        ``x_m`` section boundaries (7 values), ``lane_width_m``/``lane_centre_y_m`` for the
        gated sections 1, 3, 5, 6 (``None`` for the free sections 2 and 4), and the
        ``left_edge``/``right_edge`` polylines (x, y) of the corridor used by :func:`make_dlc`.
    """
    check_positive(vehicle_width_m, "dlc: vehicle_width_m", TrackError)
    check_positive(offset_m, "dlc: offset_m", TrackError)
    w = float(vehicle_width_m)
    lengths = [15.0, 30.0, 25.0, 25.0, 15.0, 30.0]
    xb = np.concatenate([[0.0], np.cumsum(lengths)])
    wa, wb, wc = 1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25
    right1 = -wa / 2
    yb = right1 + offset_m + wb / 2
    yc = right1 + wc / 2
    widths = [wa, None, wb, None, wc, wc]
    centres = [0.0, None, yb, None, yc, yc]
    left = [(xb[0], wa / 2), (xb[1], wa / 2), (xb[2], yb + wb / 2), (xb[3], yb + wb / 2),
            (xb[4], yc + wc / 2), (xb[6], yc + wc / 2)]
    right = [(xb[0], -wa / 2), (xb[1], -wa / 2), (xb[2], yb - wb / 2), (xb[3], yb - wb / 2),
             (xb[4], yc - wc / 2), (xb[6], yc - wc / 2)]
    return {"x_m": xb, "lane_width_m": widths, "lane_centre_y_m": centres,
            "left_edge": np.array(left), "right_edge": np.array(right)}


def _s_curve(dx: float, dy: float) -> tuple[float, float]:
    """Two equal, opposite circular arcs moving dy sideways over dx: (radius, angle per arc)."""
    phi = 2.0 * math.atan2(abs(dy), dx)
    return dx / (2.0 * math.sin(phi)), phi


def _ray_polyline(px, py, nx, ny, poly: np.ndarray) -> np.ndarray:
    """Distance along the ray p + t n (t > 0) to the polyline, vectorised over points."""
    best = np.full(px.shape, np.inf)
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:]):
        ex, ey = bx - ax, by - ay
        den = nx * ey - ny * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((ax - px) * ey - (ay - py) * ex) / den
            v = ((ax - px) * ny - (ay - py) * nx) / den
        ok = (np.abs(den) > 1e-12) & (t > 0) & (v >= -1e-9) & (v <= 1 + 1e-9)
        best = np.where(ok & (t < best), t, best)
    return best


def make_dlc(vehicle_width_m: float = 1.8, offset_m: float = 3.5, *, ds_m: float = DEFAULT_DS_M,
             name: str = "dlc-arcs") -> Track:
    """ISO 3888-1 double lane change with circular-arc lane changes (the ``dlc-arcs`` variant).

    The default ``dlc`` is the C2 path of :func:`core.track.dlc.make_dlc_smooth` (this one needs
    10.6 m/s^2 at 80 km/h, more than mu = 1 gives, and its curvature jumps).

    The centre line runs through the lane centres: straight in the gated sections, and in each
    free section (2 and 4) an S-curve of two equal, opposite circular arcs tangent to both
    lanes (piecewise constant curvature, exact). For w = 1.8 m: lanes 2.23, 2.41, 2.59 m wide,
    section-3 centre 3.59 m to the left, exit centre 0.18 m to the left; arcs of 63.6 m
    (13.6 deg each) and 46.7 m (15.5 deg); length 140.6 m.

    Widths are the distances along the normal from the centre line to the corridor edges:
    the cone lines in the gated sections, and in sections 2 and 4 (where the standard has
    no cones) the straight lines joining the last cone of one gate to the first of the next
    on each side. They bound the *car*, not its centre of gravity: a CoG-only road constraint
    (mintime eq 19) should subtract half the car width (0.9 m), leaving +-0.215 m in section 1.

    Parameters
    ----------
    vehicle_width_m : float
        Car width w used by the standard's lane widths, m.
    offset_m : float
        Lateral offset between the right cone lines of sections 1 and 3, m.
    ds_m : float
        Largest sample spacing, m.
    """
    lay = dlc_layout(vehicle_width_m, offset_m)
    xb, yc = lay["x_m"], lay["lane_centre_y_m"]
    r1, p1 = _s_curve(xb[2] - xb[1], yc[2] - yc[0])
    r2, p2 = _s_curve(xb[4] - xb[3], yc[2] - yc[4])
    pieces = [(xb[1] - xb[0], 0.0), (r1 * p1, 1 / r1), (r1 * p1, -1 / r1), (xb[3] - xb[2], 0.0),
              (r2 * p2, -1 / r2), (r2 * p2, 1 / r2), (xb[6] - xb[4], 0.0)]
    s, x, y, h, k = _pieces_geometry(pieces, ds_m)
    nx, ny = -np.sin(h), np.cos(h)
    wl = _ray_polyline(x, y, nx, ny, lay["left_edge"])
    wr = _ray_polyline(x, y, -nx, -ny, lay["right_edge"])
    src = (f"generated: ISO 3888-1 double lane change, car width {vehicle_width_m:g} m, offset {offset_m:g} m, "
           f"S-curves R = {r1:.1f} m and {r2:.1f} m")
    return Track(name, False, s, x, y, h, k, wl, wr, source=src)



def _dlc_smooth(**kw) -> Track:
    from .dlc import make_dlc_smooth  # core/track/dlc.py builds on this module

    return make_dlc_smooth(**kw)


GENERATORS: dict[str, Callable[..., Track]] = {
    "hairpin": make_hairpin,
    "corner-90": functools.partial(make_corner, 90.0, name="corner-90"),
    "corner-130": functools.partial(make_corner, 130.0, name="corner-130"),
    "corner-180": functools.partial(make_corner, 180.0, name="corner-180"),
    "l90": make_l90,
    "dlc": _dlc_smooth,
    "dlc-arcs": make_dlc,
}
"""Generated tracks by name; each callable takes the generator's keyword options."""
