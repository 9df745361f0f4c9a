"""A :class:`~core.track.Track` from raw centre-line points: validation, smoothing, sampling.

The fit itself (a penalised smoothing spline) is described in :meth:`Track.from_points`.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..validation import check_positive
from .spline import SmoothingSpline
from .type import Track, TrackError, _join, fold_over_error, inner_width_ratio

MAX_COORDINATE_M = 1e7
"""Largest |x|, |y| of a raw point, m (10 000 km: beyond any planar frame of a road)."""
MAX_LENGTH_M = 30_000.0
"""Longest centre line (raw polyline) a track may have, m (the Nordschleife is 20.8 km); the fit
resamples it every 0.5 m, so this bounds its work and memory."""
MAX_POINTS = 200_000
"""Most raw points a track may have."""
MIN_SPACING_M = 0.01
"""Smallest distance between consecutive raw points, m (closer points carry no shape, and make
the smoothing spline's system singular)."""
MIN_LENGTH_M = 10.0
"""Shortest centre line a track may have, m."""


def validate_points(x: Any, y: Any, wl: Any, wr: Any, closed: bool, where: str):
    """Raw points and widths as float arrays, checked (finite, >= 4 points, no repeats, widths > 0).

    Also the cheap bounds checked before any fitting, so that a tiny file cannot ask for
    unbounded work: at most :data:`MAX_POINTS` points, coordinates within
    :data:`MAX_COORDINATE_M`, consecutive points at least :data:`MIN_SPACING_M` apart, a
    polyline between :data:`MIN_LENGTH_M` and :data:`MAX_LENGTH_M` long.
    """
    try:
        x = np.asarray(x, dtype=float).ravel()
        y = np.asarray(y, dtype=float).ravel()
        wl = np.broadcast_to(np.asarray(wl, dtype=float), x.shape).copy()
        wr = np.broadcast_to(np.asarray(wr, dtype=float), x.shape).copy()
    except (TypeError, ValueError):
        raise TrackError(f"{where}: points and widths must be numbers of matching lengths") from None
    if y.shape != x.shape:
        raise TrackError(f"{where}: x has {x.size} points, y has {y.size}")
    for nm, a in (("x", x), ("y", y), ("width_left", wl), ("width_right", wr)):
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise TrackError(f"{where}: {nm} of point {i} is not finite ({a[i]})")
    if x.size > MAX_POINTS:
        raise TrackError(f"{where}: {x.size} points, more than {MAX_POINTS}")
    big = max(float(np.max(np.abs(x), initial=0.0)), float(np.max(np.abs(y), initial=0.0)))
    if big > MAX_COORDINATE_M:
        raise TrackError(f"{where}: coordinates up to {big:.3g} m, beyond {MAX_COORDINATE_M:.0g} m "
                         "(not a planar road frame in metres)")
    if closed and x.size >= 2 and x[0] == x[-1] and y[0] == y[-1]:
        x, y, wl, wr = x[:-1], y[:-1], wl[:-1], wr[:-1]
    if x.size < 4:
        raise TrackError(f"{where}: only {x.size} points, need at least 4")
    d = np.hypot(np.diff(x), np.diff(y))
    if np.any(d < 1e-6):
        i = int(np.flatnonzero(d < 1e-6)[0])
        raise TrackError(f"{where}: points {i} and {i + 1} are repeated ({x[i]:g}, {y[i]:g})")
    if closed and math.hypot(x[0] - x[-1], y[0] - y[-1]) < 1e-6:
        raise TrackError(f"{where}: the last point repeats the first (within 1e-6 m) but not exactly")
    if np.any(d < MIN_SPACING_M):
        i = int(np.flatnonzero(d < MIN_SPACING_M)[0])
        raise TrackError(f"{where}: points {i} and {i + 1} are only {d[i]:.2g} m apart (at least "
                         f"{MIN_SPACING_M:g} m needed)")
    length = float(np.sum(d)) + (math.hypot(x[0] - x[-1], y[0] - y[-1]) if closed else 0.0)
    if length > MAX_LENGTH_M:
        raise TrackError(f"{where}: centre line {length / 1000:.3g} km long, more than {MAX_LENGTH_M / 1000:g} km")
    if length < MIN_LENGTH_M:
        raise TrackError(f"{where}: centre line only {length:.3g} m long, less than {MIN_LENGTH_M:g} m")
    for nm, a in (("width_left", wl), ("width_right", wr)):
        if np.any(a <= 0):
            i = int(np.flatnonzero(a <= 0)[0])
            raise TrackError(f"{where}: {nm} must be > 0, is {a[i]:g} at point {i}")
    return x, y, wl, wr


def build_from_points(x, y, wl, wr, closed, name, smoothing, *, ds_m, source, clip_widths, length_tol, where,
                       keep_edges=False):
    """A Track from raw points: the fit described in :meth:`core.track.Track.from_points`."""
    x, y, wl, wr = validate_points(x, y, wl, wr, bool(closed), where)
    for nm, v in (("smoothing", smoothing), ("ds_m", ds_m)):
        check_positive(v, f"{where}: {nm}", TrackError, unit="metres")
    # polyline, closed with the first point appended
    P = np.column_stack([x, y])
    if closed:
        P = np.vstack([P, P[:1]])
        wl_p, wr_p = np.append(wl, wl[0]), np.append(wr, wr[0])
    else:
        wl_p, wr_p = wl, wr
    c = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P, axis=0).T))])
    L_poly = float(c[-1])
    # uniform resampling of the polyline at <= 0.5 m
    m = max(int(math.ceil(L_poly / 0.5)), 8)
    u = np.arange(m) * (L_poly / m) if closed else np.linspace(0.0, L_poly, m + 1)
    pts = np.column_stack([np.interp(u, c, P[:, 0]), np.interp(u, c, P[:, 1])])
    h0 = min(1.0, max(smoothing / 2.0, 0.25))
    try:
        spl = SmoothingSpline(u, pts, L_poly if closed else None, L_poly, float(smoothing) ** 4, h0)
        ub, sb, min_speed = spl.arc_length_table()
    except (ArithmeticError, RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        if isinstance(exc, TrackError):
            raise
        raise TrackError(f"{where}: the smoothing spline cannot be fitted to these points "
                         f"({' '.join(str(exc).split())[:80]})") from None
    if min_speed < 0.2:
        raise TrackError(f"{where}: the smoothed centre line has a cusp (|dc/du| = {min_speed:.2g}); change smoothing")
    L = float(sb[-1])
    rel = (L - L_poly) / L_poly
    if abs(rel) > length_tol:
        raise TrackError(
            f"{where}: smoothing changes the length by {100 * rel:+.2f} % ({L_poly:.1f} -> {L:.1f} m), "
            f"more than {100 * length_tol:g} %; use less smoothing"
        )
    n = max(int(round(L / ds_m)), 4)
    s = np.arange(n) * (L / n) if closed else np.linspace(0.0, L, n + 1)
    uk = np.interp(s, sb, ub)
    d1 = spl(uk, 1)
    d2 = spl(uk, 2)
    p = spl(uk, 0)
    speed = np.hypot(d1[:, 0], d1[:, 1])
    heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    wl_s = np.interp(uk, c, wl_p)
    wr_s = np.interp(uk, c, wr_p)
    note = (f"smoothing spline l = {smoothing:g} m on {len(x)} points, polyline {L_poly:.1f} m -> "
            f"{L:.1f} m ({100 * rel:+.2f} %), sampled at {L / n:.4g} m")
    if keep_edges:
        # lateral offset of each raw point from the smoothed line, interpolated in u
        uv = c[:-1] if closed else c
        d1v = spl(uv, 1)
        nv = np.column_stack([-d1v[:, 1], d1v[:, 0]]) / np.hypot(d1v[:, 0], d1v[:, 1])[:, None]
        off = np.einsum("ij,ij->i", P[: uv.size] - spl(uv, 0), nv)
        off_p = np.append(off, off[0]) if closed else off
        delta = np.interp(uk, c, off_p)
        wl_s, wr_s = wl_s + delta, wr_s - delta
        if np.any(wl_s <= 0) or np.any(wr_s <= 0):
            raise TrackError(f"{where}: the smoothed centre line leaves the road (moved by up to "
                             f"{np.abs(off).max():.2f} m); use less smoothing")
        note += f", edges kept (centre line moved by at most {np.abs(off).max():.2f} m)"
    wl_s, wr_s, n_clip = clip_inner_widths(wl_s, wr_s, kappa, clip_widths, where, s)
    if n_clip:
        note += f", inner width clipped at {n_clip} samples"
    tr = Track(
        name=name, closed=bool(closed), s_m=s, x_m=p[:, 0], y_m=p[:, 1], heading_rad=heading,
        curvature_1pm=kappa, width_left_m=wl_s, width_right_m=wr_s,
        source=_join(source, note), loop_length_m=L if closed else None,
    )
    return tr


def clip_inner_widths(wl, wr, kappa, clip, where, s):
    """Clip the inner widths where the road edge folds over (``clip``: fraction of R, True = 0.95),
    or raise the fold-over error (``clip`` False). Returns (wl, wr, number of samples clipped)."""
    bad = inner_width_ratio(wl, wr, kappa) > 1.0
    if not np.any(bad):
        return wl, wr, 0
    if clip is False or clip is None:
        raise fold_over_error(where, s, wl, wr, kappa, int(np.flatnonzero(bad)[0]))
    frac = 0.95 if clip is True else float(clip)
    if not 0 < frac <= 1:
        raise TrackError(f"{where}: clip_widths must be True, False or a fraction in (0, 1], got {clip!r}")
    radius = 1.0 / np.maximum(np.abs(kappa), 1e-12)
    wl = np.where(kappa > 0, np.minimum(wl, frac * radius), wl)
    wr = np.where(kappa < 0, np.minimum(wr, frac * radius), wr)
    return wl, wr, int(np.count_nonzero(bad))


# ---------------------------------------------------------------------------------------------
# Loaders
# ---------------------------------------------------------------------------------------------
