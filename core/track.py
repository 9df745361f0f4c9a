"""Tracks: a smooth centre line parameterised by arc length, with left and right widths.

A :class:`Track` is what the minimum-time problem (mintime eqs 15-21) and the closed-loop
simulator drive along: samples of the centre line c(s) = (x(s), y(s)) against arc length s,
its heading and curvature, and the distance from the centre line to each road edge. The road
edges of mintime eq (18) are ``to_world(s, +width_left)`` and ``to_world(s, -width_right)``;
for the symmetric road of the paper, ``width_left = width_right = w/2``.

Sources of tracks (see ``assets/tracks/README.md`` for data provenance and licences):

* **Bundled circuits** from the TUM racetrack database (``norisring``, ``spa``, ``monza``, ...),
  loaded by :func:`load_tum_csv`, and Monaco from bacinger/f1-circuits (``monaco``, plus the
  segment ``monaco-last900`` of mintime Section 5.2), loaded by :func:`load_geojson`.
  Their polylines are smoothed by a penalised smoothing spline (:meth:`Track.from_points`).
* **Generators** (``hairpin``, ``corner-90``, ``corner-130``, ``corner-180``, ``l90``, ``dlc``):
  exact geometry made of straights and circular arcs (piecewise constant curvature), no
  smoothing, lengths known in closed form.

Conventions
-----------
* SI units; x east, y north (or the file's own planar frame); heading measured from +x,
  counter-clockwise positive, unwrapped; curvature positive for a left turn.
* ``n`` (lateral offset) is positive to the left of the direction of travel.
* Closed tracks do not repeat the first sample: ``s_m[-1] < length_m`` and the closing
  interval runs from the last sample back to the first.

Interpolation between samples
-----------------------------
Heading is interpolated linearly in s and positions follow the matching circular arc from both
ends of the interval (blended), so a track made of arcs and straights whose breakpoints are
samples (every generator) is reproduced *exactly* at any s. Curvature and widths are
interpolated linearly. :meth:`Track.mean_curvature` (heading change over a step divided by
its length) is the quantity the optimal-control problem should use per step (see
``shared/PITFALLS.md``: node curvature makes a discretised 180-degree arc turn short).

Errors are :class:`TrackError` (a ``ValueError``) with a one-line message naming the file or
track and the problem.
"""
from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .paths import ASSETS_DIR

TRACKS_DIR = ASSETS_DIR / "tracks"
TUM_DIR = TRACKS_DIR / "tumftm-racetrack-database"
MONACO_GEOJSON = TRACKS_DIR / "f1-circuits" / "mc-1929.geojson"

TUM_HEADER = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
"""Column names of a TUM racetrack-database ``tracks/*.csv`` file, in file order."""

DEFAULT_DS_M = 1.0
"""Default sample spacing of tracks built from points, in m."""
TUM_SMOOTHING_M = 3.0
"""Default smoothing length for TUM CSVs, in m (the upstream centre lines are already smooth)."""
MONACO_SMOOTHING_M = 4.0
"""Default smoothing length for the Monaco GeoJSON polygon, in m."""
MONACO_WIDTH_M = 8.0
"""Default total road width of Monaco, in m (no measured widths exist; ``shared/tracks/SOURCES.md`` s.4)."""
MONACO_START_FINISH_LONLAT = (7.42127, 43.73504)
"""Start/finish line of Monaco (lon, lat in degrees), from OSM relation 148194 (SOURCES.md s.4)."""
MONACO_LAST_M = 900.0
"""Length of the ``monaco-last900`` segment (mintime Section 5.2), in m."""

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


class TrackError(ValueError):
    """A track file, name, option or geometry that cannot be used."""


# ---------------------------------------------------------------------------------------------
# The Track type
# ---------------------------------------------------------------------------------------------

_ARRAY_FIELDS = ("s_m", "x_m", "y_m", "heading_rad", "curvature_1pm", "width_left_m", "width_right_m")


@dataclass(frozen=True, eq=False)
class Track:
    """A centre line sampled against arc length, with the road width on each side.

    Arrays are read-only numpy arrays of shape (N,). Construct one with
    :meth:`from_points`, a loader (:func:`load_track`, :func:`load_tum_csv`,
    :func:`load_geojson`) or a generator (:func:`make_corner`, :func:`make_dlc`); the
    constructor itself only checks consistency.
    """

    name: str
    """Short name, e.g. ``norisring`` or ``hairpin``."""
    closed: bool
    """True for a loop (periodic in s), False for an open road with a start and an end."""
    s_m: np.ndarray
    """Arc length of each sample from the first one, m; starts at 0, strictly increasing."""
    x_m: np.ndarray
    """Centre-line x coordinate, m."""
    y_m: np.ndarray
    """Centre-line y coordinate, m."""
    heading_rad: np.ndarray
    """Direction of the centre line from +x, counter-clockwise, unwrapped (continuous), rad."""
    curvature_1pm: np.ndarray
    """Centre-line curvature d(heading)/ds, 1/m; positive in a left turn."""
    width_left_m: np.ndarray
    """Distance from the centre line to the left road edge, m (> 0)."""
    width_right_m: np.ndarray
    """Distance from the centre line to the right road edge, m (> 0)."""
    source: str = ""
    """Where the track comes from and how it was processed (provenance, one line)."""
    loop_length_m: float | None = None
    """Closed tracks only: the full loop length (arc length of the first sample after one lap).
    ``None`` means ``s_m[-1]`` plus the straight gap from the last sample back to the first.
    Must be ``None`` for open tracks."""
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    # -- construction and invariants ----------------------------------------------------------

    def __post_init__(self) -> None:
        where = self.name or "track"
        n = None
        for f in _ARRAY_FIELDS:
            try:
                a = np.array(getattr(self, f), dtype=float, copy=True)
            except (TypeError, ValueError):
                raise TrackError(f"{where}: {f} is not an array of numbers") from None
            if a.ndim != 1:
                raise TrackError(f"{where}: {f} must be one-dimensional, got shape {a.shape}")
            if n is None:
                n = a.size
            elif a.size != n:
                raise TrackError(f"{where}: {f} has {a.size} samples, s_m has {n}")
            if not np.all(np.isfinite(a)):
                i = int(np.flatnonzero(~np.isfinite(a))[0])
                raise TrackError(f"{where}: {f}[{i}] is not finite")
            a.setflags(write=False)
            object.__setattr__(self, f, a)
        assert n is not None
        object.__setattr__(self, "closed", bool(self.closed))
        if n < (3 if self.closed else 2):
            raise TrackError(f"{where}: {n} samples are too few for a {'closed' if self.closed else 'open'} track")
        if abs(self.s_m[0]) > 1e-9:
            raise TrackError(f"{where}: s_m must start at 0, starts at {self.s_m[0]:g}")
        ds = np.diff(self.s_m)
        if np.any(ds <= 0):
            i = int(np.flatnonzero(ds <= 0)[0])
            raise TrackError(f"{where}: s_m is not strictly increasing at sample {i + 1}")
        for f in ("width_left_m", "width_right_m"):
            a = getattr(self, f)
            if np.any(a <= 0):
                i = int(np.flatnonzero(a <= 0)[0])
                raise TrackError(f"{where}: {f} must be > 0, is {a[i]:g} at s = {self.s_m[i]:.1f} m")
        if self.closed:
            if self.loop_length_m is None:
                gap = math.hypot(self.x_m[0] - self.x_m[-1], self.y_m[0] - self.y_m[-1])
                object.__setattr__(self, "loop_length_m", float(self.s_m[-1] + gap))
            L = float(self.loop_length_m)  # type: ignore[arg-type]
            if not math.isfinite(L) or L <= self.s_m[-1]:
                raise TrackError(f"{where}: loop_length_m = {L:g} must exceed the last s ({self.s_m[-1]:g} m)")
            object.__setattr__(self, "loop_length_m", L)
        elif self.loop_length_m is not None:
            raise TrackError(f"{where}: loop_length_m is only for closed tracks")

    # -- basic properties ---------------------------------------------------------------------

    @property
    def length_m(self) -> float:
        """Length of the road: the full loop for a closed track, ``s_m[-1]`` for an open one."""
        return float(self.loop_length_m) if self.closed else float(self.s_m[-1])

    @property
    def n_points(self) -> int:
        """Number of samples."""
        return int(self.s_m.size)

    @property
    def total_turn_rad(self) -> float:
        """Heading change from the start to the end (a multiple of 2 pi for a closed track:
        +2 pi counter-clockwise, -2 pi clockwise, 0 for a figure-eight)."""
        return float(self._ext()[3][-1] - self._ext()[3][0])

    @property
    def min_radius_m(self) -> float:
        """Smallest centre-line radius 1/max|curvature| over the samples, m (inf if straight)."""
        k = float(np.max(np.abs(self.curvature_1pm)))
        return math.inf if k == 0 else 1.0 / k

    def __repr__(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"Track({self.name!r}, {kind}, {self.length_m:.1f} m, {self.n_points} points)"

    # -- interpolation ------------------------------------------------------------------------

    def _ext(self) -> tuple[np.ndarray, ...]:
        """Sample arrays with the closing sample appended for closed tracks (cached)."""
        ext = self._cache.get("ext")
        if ext is None:
            s, x, y, h = self.s_m, self.x_m, self.y_m, self.heading_rad
            k, wl, wr = self.curvature_1pm, self.width_left_m, self.width_right_m
            if self.closed:
                dh = math.remainder(h[0] - h[-1], 2 * math.pi)
                turn = 2 * math.pi * round((h[-1] + dh - h[0]) / (2 * math.pi))
                s = np.append(s, self.length_m)
                x, y = np.append(x, x[0]), np.append(y, y[0])
                h = np.append(h, h[0] + turn)
                k, wl, wr = np.append(k, k[0]), np.append(wl, wl[0]), np.append(wr, wr[0])
            ext = (s, x, y, h, k, wl, wr)
            self._cache["ext"] = ext
        return ext

    def _unwrap_s(self, s_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Map query s to [0, L] (closed: periodic, returning the lap index; open: range check)."""
        s = np.asarray(s_m, dtype=float)
        if not np.all(np.isfinite(s)):
            raise TrackError(f"{self.name}: s_m must be finite")
        L = self.length_m
        if self.closed:
            lap = np.floor(s / L)
            return s - lap * L, lap
        tol = 1e-9 * max(L, 1.0)
        if np.any(s < -tol) or np.any(s > L + tol):
            bad = s[(s < -tol) | (s > L + tol)].flat[0]
            raise TrackError(f"{self.name}: s = {bad:g} m is outside the open track [0, {L:g}] m")
        return np.clip(s, 0.0, L), np.zeros_like(s)

    def at(self, s_m: Any) -> dict[str, np.ndarray]:
        """Interpolate the track at arc length(s) ``s_m`` (vectorised).

        Parameters
        ----------
        s_m : float or array_like
            Arc length(s), m. Periodic for closed tracks (any real s; the heading keeps
            counting turns over laps); within ``[0, length_m]`` for open tracks.

        Returns
        -------
        dict of numpy.ndarray
            ``x_m``, ``y_m``, ``heading_rad``, ``curvature_1pm``, ``width_left_m``,
            ``width_right_m``, each with the shape of ``s_m``.

        Raises
        ------
        TrackError
            If s is not finite, or outside an open track.
        """
        s_mod, lap = self._unwrap_s(s_m)
        S, X, Y, H, K, WL, WR = self._ext()
        i = np.clip(np.searchsorted(S, s_mod, side="right") - 1, 0, S.size - 2)
        h = S[i + 1] - S[i]
        t = s_mod - S[i]
        w = t / h
        h0, h1 = H[i], H[i + 1]
        kap = (h1 - h0) / h
        heading = h0 + kap * t
        # forward arc from sample i and backward arc from sample i+1, blended
        a_f = t * np.sinc(kap * t / (2 * np.pi))
        th_f = h0 + kap * t / 2
        r = h - t
        a_b = r * np.sinc(kap * r / (2 * np.pi))
        th_b = h0 + kap * (t + h) / 2
        x = (1 - w) * (X[i] + a_f * np.cos(th_f)) + w * (X[i + 1] - a_b * np.cos(th_b))
        y = (1 - w) * (Y[i] + a_f * np.sin(th_f)) + w * (Y[i + 1] - a_b * np.sin(th_b))
        out = {
            "x_m": x,
            "y_m": y,
            "heading_rad": heading + lap * (H[-1] - H[0]) if self.closed else heading,
            "curvature_1pm": K[i] + w * (K[i + 1] - K[i]),
            "width_left_m": WL[i] + w * (WL[i + 1] - WL[i]),
            "width_right_m": WR[i] + w * (WR[i + 1] - WR[i]),
        }
        return out

    def mean_curvature(self, s0_m: Any, s1_m: Any) -> np.ndarray:
        """Mean curvature over [s0, s1]: (heading(s1) - heading(s0)) / (s1 - s0), 1/m.

        Use this per discretisation step of the optimal-control problem rather than the node
        curvature: summed over the steps it reproduces the exact heading change of the track
        (a 180-degree hairpin turns exactly pi), see ``shared/PITFALLS.md``.

        Parameters
        ----------
        s0_m, s1_m : float or array_like
            Step ends, m (broadcast together; ``s1 != s0``).
        """
        s0, s1 = np.broadcast_arrays(np.asarray(s0_m, float), np.asarray(s1_m, float))
        if np.any(s1 == s0):
            raise TrackError(f"{self.name}: mean_curvature needs s1 != s0")
        return (self.at(s1)["heading_rad"] - self.at(s0)["heading_rad"]) / (s1 - s0)

    def to_world(self, s_m: Any, n_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of the point at arc length s and lateral offset n.

        Parameters
        ----------
        s_m : float or array_like
            Arc length along the centre line, m.
        n_m : float or array_like
            Lateral offset from the centre line along the left normal, m (positive left).
            Broadcast against ``s_m``.

        Returns
        -------
        (X, Y) : tuple of numpy.ndarray
            c(s) + n (-sin psi(s), cos psi(s)), m.
        """
        s, n = np.broadcast_arrays(np.asarray(s_m, float), np.asarray(n_m, float))
        p = self.at(s)
        th = p["heading_rad"]
        return p["x_m"] - n * np.sin(th), p["y_m"] + n * np.cos(th)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Road edges at the samples (mintime eq 18).

        Returns
        -------
        (left_xy, right_xy) : tuple of numpy.ndarray
            Arrays of shape (N, 2). Closed tracks do not repeat the first point.
        """
        s = self.s_m
        xl, yl = self.to_world(s, self.width_left_m)
        xr, yr = self.to_world(s, -self.width_right_m)
        return np.column_stack([xl, yl]), np.column_stack([xr, yr])

    def project(self, x_m: Any, y_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Curvilinear coordinates (s, n) of world points: the inverse of :meth:`to_world`.

        Takes the nearest sample, then refines s on the interpolated centre line
        (a few Newton steps on the tangential error). Valid for points closer to the centre
        line than the local radius; on a self-crossing track (Suzuka) the nearest branch wins.

        Parameters
        ----------
        x_m, y_m : float or array_like
            World coordinates, m (broadcast together).

        Returns
        -------
        (s, n) : tuple of numpy.ndarray
            Arc length in [0, length_m) (closed) or [0, length_m] (open), and the lateral
            offset (positive left), m.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        tree = self._cache.get("kdtree")
        if tree is None:
            from scipy.spatial import cKDTree

            tree = cKDTree(np.column_stack([self.x_m, self.y_m]))
            self._cache["kdtree"] = tree
        _, idx = tree.query(np.column_stack([x.ravel(), y.ravel()]))
        s = self.s_m[idx].astype(float)
        L = self.length_m
        for _ in range(6):
            p = self.at(s)
            th = p["heading_rad"]
            dx, dy = x.ravel() - p["x_m"], y.ravel() - p["y_m"]
            tang = dx * np.cos(th) + dy * np.sin(th)
            nrm = -dx * np.sin(th) + dy * np.cos(th)
            denom = np.maximum(1.0 - nrm * p["curvature_1pm"], 0.1)
            s = s + tang / denom
            s = np.mod(s, L) if self.closed else np.clip(s, 0.0, L)
        p = self.at(s)
        th = p["heading_rad"]
        n = -(x.ravel() - p["x_m"]) * np.sin(th) + (y.ravel() - p["y_m"]) * np.cos(th)
        return s.reshape(x.shape), n.reshape(x.shape)

    # -- derived tracks -----------------------------------------------------------------------

    def resample(self, ds_m: float) -> Track:
        """The same track sampled uniformly.

        Parameters
        ----------
        ds_m : float
            Requested spacing, m. It is adjusted to ``length_m / round(length_m / ds_m)`` so
            that it divides the length (closed: the loop; open: both ends are kept).

        Returns
        -------
        Track
            Same name, closure, widths and source (with a note of the resampling).
        """
        if not (isinstance(ds_m, (int, float)) and math.isfinite(ds_m) and ds_m > 0):
            raise TrackError(f"{self.name}: ds_m must be a positive number, got {ds_m!r}")
        L = self.length_m
        n = max(int(round(L / ds_m)), 3 if self.closed else 1)
        s = np.arange(n) * (L / n) if self.closed else np.linspace(0.0, L, n + 1)
        p = self.at(s)
        return Track(
            name=self.name, closed=self.closed, s_m=s, x_m=p["x_m"], y_m=p["y_m"],
            heading_rad=p["heading_rad"], curvature_1pm=p["curvature_1pm"],
            width_left_m=p["width_left_m"], width_right_m=p["width_right_m"],
            source=_join(self.source, f"resampled at {L / n:.4g} m"),
            loop_length_m=L if self.closed else None,
        )

    def segment(self, s_start_m: float, s_end_m: float, name: str | None = None) -> Track:
        """An open track cut from this one between two arc lengths.

        Parameters
        ----------
        s_start_m, s_end_m : float
            Ends of the segment in this track's arc length, m. For a closed track the segment
            runs forward from ``s_start_m`` and may wrap round the start/finish (for example
            ``segment(3000, 200)`` on a 3327 m loop is 527 m long); its length must not exceed
            the loop. For an open track, ``0 <= s_start_m < s_end_m <= length_m``.
        name : str, optional
            Name of the segment (default ``"<name>[s0:s1]"``).

        Returns
        -------
        Track
            Open track with s from 0 at ``s_start_m``: the two interpolated ends plus every sample
            of this track inside the segment (except those closer to an end than a quarter of the
            median spacing, so no sliver intervals). Call :meth:`resample` for uniform spacing.
        """
        s0, s1 = float(s_start_m), float(s_end_m)
        if not (math.isfinite(s0) and math.isfinite(s1)):
            raise TrackError(f"{self.name}: segment ends must be finite")
        L = self.length_m
        if self.closed:
            length = s1 - s0 if s1 > s0 else s1 - s0 + L
            if not 0 < length <= L * (1 + 1e-12):
                raise TrackError(f"{self.name}: segment [{s0:g}, {s1:g}] m is longer than the {L:.1f} m loop")
            a = s0 % L
            nodes = np.concatenate([self.s_m, self.s_m + L])
        else:
            if not (0 <= s0 < s1 <= L * (1 + 1e-12)):
                raise TrackError(f"{self.name}: segment [{s0:g}, {s1:g}] m is not inside the open track [0, {L:.1f}] m")
            length, a, nodes = s1 - s0, s0, self.s_m
        eps = min(0.25 * float(np.median(np.diff(self.s_m))), 0.1 * length)  # no sliver intervals at the ends
        inner = nodes[(nodes > a + eps) & (nodes < a + length - eps)]
        s_abs = np.concatenate([[a], inner, [a + length]])
        if not self.closed:
            s_abs[-1] = min(s_abs[-1], L)
        p = self.at(s_abs)
        return Track(
            name=name or f"{self.name}[{s0:g}:{s1:g}]", closed=False, s_m=s_abs - a,
            x_m=p["x_m"], y_m=p["y_m"], heading_rad=p["heading_rad"], curvature_1pm=p["curvature_1pm"],
            width_left_m=p["width_left_m"], width_right_m=p["width_right_m"],
            source=_join(self.source, f"segment s = [{s0:g}, {s1:g}] m of {self.name}"),
        )

    # -- checks -------------------------------------------------------------------------------

    def bounds_check(self, raise_on_error: bool = True) -> dict[str, float]:
        """Check that the road edges do not fold over (normals do not cross within the road).

        The left normal lines of two nearby samples meet at the centre of curvature, at a
        distance R = 1/|kappa| on the inside of the bend; the road edge on the inside folds
        over when the inner width exceeds R, i.e. ``width_inside * |kappa| > 1``. Equality
        (an inner edge exactly at the centre of curvature, nearly the case on Norisring's
        hairpins) is allowed: there 1 - n kappa in the spatial dynamics reaches 0 at the edge,
        so the optimal-control problem must keep n kappa below 1 by a margin of its own.

        Parameters
        ----------
        raise_on_error : bool
            Raise :class:`TrackError` if the check fails (default), else only report.

        Returns
        -------
        dict
            ``ok`` (1.0 or 0.0), ``min_radius_m`` and ``s_min_radius_m``, ``max_inner_ratio``
            (max of width_inside * |kappa|) and ``s_max_inner_ratio``, ``min_total_width_m``.
        """
        k = self.curvature_1pm
        ratio = np.where(k > 0, self.width_left_m * k, self.width_right_m * -k)
        i_r = int(np.argmax(ratio))
        i_k = int(np.argmax(np.abs(k)))
        kmax = abs(float(k[i_k]))
        rep = {
            "ok": 1.0,
            "min_radius_m": math.inf if kmax == 0 else 1.0 / kmax,
            "s_min_radius_m": float(self.s_m[i_k]),
            "max_inner_ratio": float(ratio[i_r]),
            "s_max_inner_ratio": float(self.s_m[i_r]),
            "min_total_width_m": float(np.min(self.width_left_m + self.width_right_m)),
        }
        if ratio[i_r] > 1.0:
            rep["ok"] = 0.0
            if raise_on_error:
                side = "left" if k[i_r] > 0 else "right"
                w = self.width_left_m[i_r] if side == "left" else self.width_right_m[i_r]
                raise TrackError(
                    f"{self.name}: road edge folds over at s = {self.s_m[i_r]:.1f} m: {side} (inner) width "
                    f"{w:.2f} m exceeds the radius {1 / abs(k[i_r]):.2f} m (use clip_widths=True or more smoothing)"
                )
        return rep

    # -- construction from raw points -----------------------------------------------------------

    @classmethod
    def from_points(
        cls,
        x: Any,
        y: Any,
        width_left: Any,
        width_right: Any,
        closed: bool,
        name: str,
        smoothing: float = TUM_SMOOTHING_M,
        *,
        ds_m: float = DEFAULT_DS_M,
        source: str = "",
        clip_widths: bool | float = False,
        length_tol: float = 0.005,
        keep_edges: bool = False,
    ) -> Track:
        """Fit a smooth centre line through raw points and sample it against arc length.

        The polyline through the points (closed: with the closing segment) is resampled
        uniformly at 0.5 m, and a cubic B-spline with 1 m knots (periodic for a closed track)
        is fitted by penalised least squares, a discretised smoothing spline::

            minimise  int |c(u) - P(u)|^2 du  +  l^4 int |c''(u)|^2 du

        with P(u) the polyline and u its arc length. This is a low-pass filter with gain
        1 / (1 + (omega l)^4): features of wavelength 2 pi l keep half their amplitude.
        Unlike a spline fitted to a tolerance (FITPACK's ``s``), it never drops knots, so it
        neither shortens a coarse polygon by cutting whole corners nor makes cusps
        (``shared/PITFALLS.md``). Arc length (Gauss-Legendre on |c'|), heading atan2(y', x')
        and curvature (x'y'' - y'x'')/|c'|^3 come from the spline's derivatives; the result is
        sampled uniformly at ``ds_m`` (closed: adjusted to divide the loop). Widths are
        interpolated linearly in polyline arc length and kept as given (they are not shifted
        by the small lateral moves of the smoothed centre line unless ``keep_edges``).

        Parameters
        ----------
        x, y : array_like
            Raw centre-line points, m, in driving order. At least 4, finite, no two
            consecutive points equal. For a closed track an exact copy of the first point at
            the end is dropped.
        width_left, width_right : float or array_like
            Distance from each point to the left/right road edge, m (> 0; scalars broadcast).
        closed : bool
            Whether the points form a loop (the last point connects back to the first).
        name : str
            Track name (used in error messages).
        smoothing : float
            Smoothing length l, m (> 0). 3 m suits the already smooth TUM centre lines,
            4 m the coarse Monaco polygon.
        ds_m : float
            Output sample spacing, m.
        source : str
            Provenance note stored in :attr:`Track.source`.
        clip_widths : bool or float
            What to do where the inner width exceeds the local radius (edges fold over):
            ``False`` raises :class:`TrackError`; ``True`` clips the inner width to 0.95 R;
            a float in (0, 1] clips it to that fraction of R.
        length_tol : float
            Largest relative change of length allowed between polyline and spline
            (default 0.5 %): more means the smoothing cuts corners, and raises TrackError.
        keep_edges : bool
            If true, the road edges stay where the raw points and widths put them: each width is
            corrected by the lateral distance the smoothing moved the centre line (measured at
            the raw points, interpolated between them). If false (default) the widths are kept
            as given, relative to the smoothed line (right for an assumed constant width).

        Returns
        -------
        Track
        """
        return _build_from_points(
            x, y, width_left, width_right, closed, name, smoothing, ds_m=ds_m, source=source,
            clip_widths=clip_widths, length_tol=length_tol, where=name, keep_edges=keep_edges,
        )


def _join(a: str, b: str) -> str:
    return f"{a}; {b}" if a else b


# ---------------------------------------------------------------------------------------------
# Penalised smoothing spline (uniform cubic B-splines)
# ---------------------------------------------------------------------------------------------


def _bspline_basis(t: np.ndarray, deriv: int) -> np.ndarray:
    """The four uniform cubic B-spline pieces (or their derivatives in t) at local t in [0, 1]."""
    if deriv == 0:
        return np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3]) / 6
    if deriv == 1:
        return np.stack([-((1 - t) ** 2), 3 * t**2 - 4 * t, -3 * t**2 + 2 * t + 1, t**2]) / 2
    return np.stack([1 - t, 3 * t - 2, 1 - 3 * t, t])


class _SmoothingSpline:
    """Planar cubic B-spline c(u) with uniform knots, fitted by penalised least squares."""

    def __init__(self, u: np.ndarray, pts: np.ndarray, period: float | None, length: float, lam: float, h0: float):
        self.period = period
        self.length = length
        self.nk = max(int(round(length / h0)), 4)
        self.h = length / self.nk
        self.nc = self.nk if period is not None else self.nk + 3
        B = self._design(u, 0)
        w = np.full(u.size, length / u.size)
        # integral of c''^2: c'' is linear between knot values D2 c / h^2 (hat functions)
        nd = self.nk if period is not None else self.nk + 1
        rows = np.repeat(np.arange(nd), 3)
        cols = (rows + np.tile([0, 1, 2], nd)) % self.nc
        D2 = sp.csr_matrix((np.tile([1.0, -2.0, 1.0], nd), (rows, cols)), shape=(nd, self.nc))
        diag = np.full(nd, 2.0 / 3.0)
        if period is None:
            diag[[0, -1]] = 1.0 / 3.0
            G = sp.diags([diag, np.full(nd - 1, 1 / 6), np.full(nd - 1, 1 / 6)], [0, 1, -1])
        else:
            G = sp.diags([diag, np.full(nd - 1, 1 / 6), np.full(nd - 1, 1 / 6), [1 / 6], [1 / 6]],
                         [0, 1, -1, nd - 1, -(nd - 1)])
        Pen = (D2.T @ G @ D2) / self.h**3
        A = (B.T @ sp.diags(w) @ B + lam * Pen).tocsc()
        rhs = B.T @ (w[:, None] * pts)
        self.coef = spla.splu(A).solve(np.asarray(rhs))

    def _locate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.period is not None:
            u = np.mod(u, self.period)
        v = u / self.h
        i = np.clip(np.floor(v).astype(int), 0, self.nk - 1)
        return i, v - i

    def _design(self, u: np.ndarray, deriv: int) -> sp.csr_matrix:
        i, t = self._locate(u)
        vals = _bspline_basis(t, deriv).T / self.h**deriv
        cols = (i[:, None] + np.arange(4)[None, :]) % self.nc
        rows = np.repeat(np.arange(u.size), 4)
        return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(u.size, self.nc))

    def __call__(self, u: np.ndarray, deriv: int = 0) -> np.ndarray:
        i, t = self._locate(u)
        vals = _bspline_basis(t, deriv) / self.h**deriv  # (4, n)
        cols = (i[None, :] + np.arange(4)[:, None]) % self.nc
        return np.einsum("kn,knd->nd", vals, self.coef[cols])

    def arc_length_table(self, per_knot: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
        """(u, s) at knots refined ``per_knot`` times, by 3-point Gauss-Legendre per sub-interval.

        Also returns min |c'| over the Gauss points (a cusp makes it drop towards 0).
        """
        n = self.nk * per_knot
        ub = np.linspace(0.0, self.length, n + 1)
        du = ub[1] - ub[0]
        g = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
        gw = np.array([5.0, 8.0, 5.0]) / 9.0
        uq = (ub[:-1, None] + du * (g[None, :] + 1) / 2).ravel()
        sp_ = np.linalg.norm(self(uq, 1), axis=1).reshape(n, 3)
        seg = du / 2 * sp_ @ gw
        return ub, np.concatenate([[0.0], np.cumsum(seg)]), float(sp_.min())


def _validate_points(x: Any, y: Any, wl: Any, wr: Any, closed: bool, where: str):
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
    for nm, a in (("width_left", wl), ("width_right", wr)):
        if np.any(a <= 0):
            i = int(np.flatnonzero(a <= 0)[0])
            raise TrackError(f"{where}: {nm} must be > 0, is {a[i]:g} at point {i}")
    return x, y, wl, wr


def _build_from_points(x, y, wl, wr, closed, name, smoothing, *, ds_m, source, clip_widths, length_tol, where,
                       keep_edges=False):
    x, y, wl, wr = _validate_points(x, y, wl, wr, bool(closed), where)
    for nm, v in (("smoothing", smoothing), ("ds_m", ds_m)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise TrackError(f"{where}: {nm} must be a positive number of metres, got {v!r}")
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
    spl = _SmoothingSpline(u, pts, L_poly if closed else None, L_poly, float(smoothing) ** 4, h0)
    ub, sb, min_speed = spl.arc_length_table()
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
    wl_s, wr_s, n_clip = _clip_widths(wl_s, wr_s, kappa, clip_widths, where, s)
    if n_clip:
        note += f", inner width clipped at {n_clip} samples"
    tr = Track(
        name=name, closed=bool(closed), s_m=s, x_m=p[:, 0], y_m=p[:, 1], heading_rad=heading,
        curvature_1pm=kappa, width_left_m=wl_s, width_right_m=wr_s,
        source=_join(source, note), loop_length_m=L if closed else None,
    )
    return tr


def _clip_widths(wl, wr, kappa, clip, where, s):
    ratio_l = wl * np.maximum(kappa, 0.0)
    ratio_r = wr * np.maximum(-kappa, 0.0)
    bad = (ratio_l > 1.0) | (ratio_r > 1.0)
    if not np.any(bad):
        return wl, wr, 0
    if clip is False or clip is None:
        i = int(np.flatnonzero(bad)[0])
        side, w = ("left", wl[i]) if ratio_l[i] > 1 else ("right", wr[i])
        raise TrackError(
            f"{where}: road edge folds over at s = {s[i]:.1f} m: {side} (inner) width {w:.2f} m exceeds "
            f"the radius {1 / abs(kappa[i]):.2f} m (use clip_widths=True or more smoothing)"
        )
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


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise TrackError(f"{path}: file not found")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TrackError(f"{path}: not a text file (not UTF-8)") from None
    except OSError as exc:
        raise TrackError(f"{path}: cannot read ({exc.strerror})") from None


def read_tum_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and check the raw columns of a TUM ``tracks/*.csv`` file (no smoothing).

    The file has one header line ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` and then four
    comma-separated numbers per line, in metres; the loop is closed implicitly (the last point
    is not a copy of the first).

    Returns
    -------
    dict
        ``x_m``, ``y_m``, ``w_tr_right_m``, ``w_tr_left_m`` as float arrays.

    Raises
    ------
    TrackError
        Missing or empty file, bad header, wrong column count, non-numeric or non-finite
        value, zero or negative width, fewer than four points (the message names the file
        and the line).
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    numbered = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise TrackError(f"{path}: empty file")
    lineno, header = numbered[0]
    cols = tuple(c.strip() for c in header.lstrip("#").split(","))
    if not header.startswith("#") or cols != TUM_HEADER:
        raise TrackError(f"{path}: line {lineno}: bad header {header[:60]!r}, expected '# {','.join(TUM_HEADER)}'")
    rows = []
    for lineno, ln in numbered[1:]:
        if ln.startswith("#"):
            continue
        parts = ln.split(",")
        if len(parts) != 4:
            raise TrackError(f"{path}: line {lineno}: expected 4 columns, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise TrackError(f"{path}: line {lineno}: non-numeric value {bad.strip()[:30]!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrackError(f"{path}: line {lineno}: non-finite value (NaN or inf)")
        if vals[2] <= 0 or vals[3] <= 0:
            raise TrackError(f"{path}: line {lineno}: track widths must be > 0, got {vals[2]:g}, {vals[3]:g}")
        rows.append(vals)
    if len(rows) < 4:
        raise TrackError(f"{path}: only {len(rows)} points, need at least 4")
    a = np.array(rows)
    return {k: a[:, j].copy() for j, k in enumerate(TUM_HEADER)}


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def load_tum_csv(
    path: str | os.PathLike,
    *,
    name: str | None = None,
    smoothing: float = TUM_SMOOTHING_M,
    ds_m: float = DEFAULT_DS_M,
    clip_widths: bool | float = False,
) -> Track:
    """Load a TUM racetrack-database centre line with widths as a closed :class:`Track`.

    Parameters
    ----------
    path : path-like
        A ``tracks/*.csv`` file (columns ``x_m, y_m, w_tr_right_m, w_tr_left_m``; the point
        order is the driving direction; the loop is closed implicitly).
    name : str, optional
        Track name (default: the file stem in lower case).
    smoothing, ds_m, clip_widths
        See :meth:`Track.from_points`.

    Returns
    -------
    Track
        Closed track, s = 0 at the first point of the file.
    """
    path = Path(path)
    cols = read_tum_csv(path)
    where = str(path)
    try:
        rel = path.resolve().relative_to(TRACKS_DIR)
        src = f"TUM racetrack-database {rel.name} (LGPL-3.0, (c) OpenStreetMap contributors), modified"
    except ValueError:
        src = f"TUM-format CSV {path.name}"
    return _build_from_points(
        cols["x_m"], cols["y_m"], cols["w_tr_left_m"], cols["w_tr_right_m"], True,
        name or path.stem.lower(), smoothing, ds_m=ds_m, source=src, clip_widths=clip_widths,
        length_tol=0.005, where=where, keep_edges=True,
    )


def lonlat_to_local(lon_deg: Any, lat_deg: Any, lon0_deg: float, lat0_deg: float,
                    lat_ref_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project WGS84 lon/lat to a local tangent plane (x east, y north), metres.

    Uses the meridional radius M and the prime-vertical radius N of the WGS84 ellipsoid at
    ``lat_ref_deg`` (default ``lat0_deg``): x = N cos(lat_ref) dlon, y = M dlat. The error is
    negligible over a circuit (about 1e-5 relative over 1 km).
    """
    phi = math.radians(lat0_deg if lat_ref_deg is None else lat_ref_deg)
    q = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
    M = _WGS84_A * (1.0 - _WGS84_E2) / q**1.5
    N = _WGS84_A / math.sqrt(q)
    x = np.radians(np.asarray(lon_deg, float) - lon0_deg) * N * math.cos(phi)
    y = np.radians(np.asarray(lat_deg, float) - lat0_deg) * M
    return x, y


def read_geojson_lonlat(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, dict]:
    """The first LineString of a GeoJSON file as (lon, lat, properties), degrees.

    Accepts a FeatureCollection, a Feature or a bare geometry. Raises :class:`TrackError`
    for invalid JSON, no LineString, or malformed or non-finite coordinates.
    """
    path = Path(path)
    text = _read_text(path)
    if not text.strip():
        raise TrackError(f"{path}: empty file")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrackError(f"{path}: invalid JSON (line {exc.lineno}: {exc.msg})") from None

    def find(obj: Any) -> tuple[Any, dict] | None:
        if not isinstance(obj, dict):
            return None
        t = obj.get("type")
        if t == "FeatureCollection":
            for f in obj.get("features") or []:
                r = find(f)
                if r:
                    return r
        elif t == "Feature":
            r = find(obj.get("geometry"))
            if r:
                return r[0], obj.get("properties") or {}
        elif t == "LineString":
            return obj.get("coordinates"), {}
        return None

    found = find(doc)
    if found is None:
        raise TrackError(f"{path}: no GeoJSON LineString found")
    coords, props = found
    try:
        a = np.array(coords, dtype=float)
    except (TypeError, ValueError):
        raise TrackError(f"{path}: LineString coordinates are not lists of numbers") from None
    if a.ndim != 2 or a.shape[1] < 2:
        raise TrackError(f"{path}: LineString coordinates must be [lon, lat] pairs")
    if not np.all(np.isfinite(a[:, :2])):
        i = int(np.flatnonzero(~np.all(np.isfinite(a[:, :2]), axis=1))[0])
        raise TrackError(f"{path}: coordinate {i} is not finite")
    if np.any(np.abs(a[:, 1]) > 90) or np.any(np.abs(a[:, 0]) > 180):
        raise TrackError(f"{path}: coordinates out of range (expected [lon, lat] in degrees)")
    return a[:, 0], a[:, 1], props


def load_geojson(
    path: str | os.PathLike,
    width_m: float,
    *,
    name: str | None = None,
    closed: bool | None = None,
    smoothing: float = MONACO_SMOOTHING_M,
    ds_m: float = DEFAULT_DS_M,
    clip_widths: bool | float = False,
) -> Track:
    """Load a GeoJSON LineString centre line (WGS84 lon/lat) with a constant road width.

    The vertices are projected to a local tangent plane at the mean latitude
    (:func:`lonlat_to_local`) with the origin at the first vertex, then smoothed
    (:meth:`Track.from_points`).

    Parameters
    ----------
    path : path-like
        ``.geojson`` or ``.json`` file; the first LineString is used, in vertex order.
    width_m : float
        Total road width, m, split equally (``width_left = width_right = width_m / 2``).
    name : str, optional
        Default: the file stem in lower case.
    closed : bool, optional
        Default: closed if the first vertex equals the last (the duplicate is dropped).
    smoothing, ds_m, clip_widths
        See :meth:`Track.from_points`.
    """
    path = Path(path)
    if not (isinstance(width_m, (int, float)) and math.isfinite(width_m) and width_m > 0):
        raise TrackError(f"{path}: width_m must be a positive number of metres, got {width_m!r}")
    lon, lat, props = read_geojson_lonlat(path)
    explicit = lon.size >= 2 and lon[0] == lon[-1] and lat[0] == lat[-1]
    is_closed = explicit if closed is None else bool(closed)
    if explicit:
        lon, lat = lon[:-1], lat[:-1]
    x, y = lonlat_to_local(lon, lat, lon[0], lat[0], float(np.mean(lat)))
    label = props.get("Name") or path.name
    src = f"GeoJSON {path.name} ({label}), width {width_m:g} m assumed"
    if path.resolve() == MONACO_GEOJSON.resolve():
        src = f"bacinger/f1-circuits {path.name} (MIT, (c) 2019-2025 Tomislav Bacinger), width {width_m:g} m assumed"
    return _build_from_points(
        x, y, width_m / 2, width_m / 2, is_closed, name or path.stem.lower(), smoothing, ds_m=ds_m,
        source=src, clip_widths=clip_widths, length_tol=0.005, where=str(path),
    )


# ---------------------------------------------------------------------------------------------
# Generators: exact straights and arcs
# ---------------------------------------------------------------------------------------------


def _pieces_geometry(pieces: list[tuple[float, float]], ds_m: float):
    """Sample straights/arcs (length, curvature) exactly, breakpoints as samples.

    Returns s, x, y, heading, curvature; at a breakpoint the curvature sample is the mean of
    the two sides.
    """
    if not (isinstance(ds_m, (int, float)) and math.isfinite(ds_m) and ds_m > 0):
        raise TrackError(f"ds_m must be a positive number of metres, got {ds_m!r}")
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


def _check_positive(where: str, **kw: float) -> None:
    for k, v in kw.items():
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise TrackError(f"{where}: {k} must be a positive number, got {v!r}")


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
    _check_positive(nm, angle_deg=angle_deg, radius_m=radius_m, width_m=width_m)
    if angle_deg >= 360:
        raise TrackError(f"{nm}: angle_deg must be below 360, got {angle_deg!r}")
    if not (isinstance(straight_m, (int, float)) and math.isfinite(straight_m) and straight_m >= 0):
        raise TrackError(f"{nm}: straight_m must be a number >= 0, got {straight_m!r}")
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
    _check_positive("dlc", vehicle_width_m=vehicle_width_m, offset_m=offset_m)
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


def make_dlc(vehicle_width_m: float = 1.8, offset_m: float = 3.5, *, ds_m: float = DEFAULT_DS_M) -> Track:
    """ISO 3888-1 double lane change as an open track (see :func:`dlc_layout`).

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
    return Track("dlc", False, s, x, y, h, k, wl, wr, source=src)


# ---------------------------------------------------------------------------------------------
# Registry and dispatch
# ---------------------------------------------------------------------------------------------


def _monaco(width_m: float = MONACO_WIDTH_M, smoothing: float = MONACO_SMOOTHING_M,
            ds_m: float = DEFAULT_DS_M, clip_widths: bool | float = False) -> Track:
    """The full Monaco loop from bacinger/f1-circuits, s = 0 at its first vertex (Casino Square)."""
    return load_geojson(MONACO_GEOJSON, width_m, name="monaco", smoothing=smoothing, ds_m=ds_m,
                        clip_widths=clip_widths)


def monaco_start_finish_s(track: Track) -> float:
    """Arc length of the Monaco start/finish line on a ``monaco`` loop, m.

    The line (:data:`MONACO_START_FINISH_LONLAT`) is projected into the loop's local frame
    (origin at the first GeoJSON vertex, reference latitude the mean of the vertices) and
    matched to the nearest centre-line point (about 2430 m from Casino Square).
    """
    lon, lat, _ = read_geojson_lonlat(MONACO_GEOJSON)
    lon, lat = lon[:-1], lat[:-1]
    px, py = lonlat_to_local(*MONACO_START_FINISH_LONLAT, lon[0], lat[0], float(np.mean(lat)))
    s, _ = track.project(px, py)
    return float(s)


def make_monaco_last900(width_m: float = MONACO_WIDTH_M, smoothing: float = MONACO_SMOOTHING_M,
                        ds_m: float = DEFAULT_DS_M, length_m: float = MONACO_LAST_M) -> Track:
    """The last 900 m of Monaco before the start/finish line (mintime Section 5.2).

    Cut from the smoothed ``monaco`` loop between s_sf - 900 m and s_sf, with s_sf the
    start/finish line (:func:`monaco_start_finish_s`, about 2430 m on the loop, whose s = 0 is
    the first GeoJSON vertex in Casino Square). The segment's own s = 0 is at the Tabac exit;
    it runs through Piscine 1 and 2, Rascasse and Anthony Noghes to the line. The road width is
    an assumption (8 m total by default; no measured widths exist, SOURCES.md s.4).
    """
    _check_positive("monaco-last900", length_m=length_m)
    loop = _monaco(width_m=width_m, smoothing=smoothing, ds_m=ds_m)
    s_sf = monaco_start_finish_s(loop)
    return loop.segment(s_sf - length_m, s_sf, name="monaco-last900")


GENERATORS: dict[str, Callable[..., Track]] = {
    "hairpin": make_hairpin,
    "corner-90": functools.partial(make_corner, 90.0, name="corner-90"),
    "corner-130": functools.partial(make_corner, 130.0, name="corner-130"),
    "corner-180": functools.partial(make_corner, 180.0, name="corner-180"),
    "l90": make_l90,
    "dlc": make_dlc,
}
"""Generated tracks by name; each callable takes the generator's keyword options."""


def _bundled_csvs() -> dict[str, Path]:
    return {p.stem.lower(): p for p in sorted(TUM_DIR.glob("*.csv"))}


def track_names() -> list[str]:
    """Names accepted by :func:`load_track`: bundled circuits, then generated tracks."""
    return sorted(_bundled_csvs()) + ["monaco", "monaco-last900"] + list(GENERATORS)


def _call(fn: Callable[..., Track], label: str, options: dict[str, Any]) -> Track:
    try:
        return fn(**options)
    except TypeError as exc:
        if "argument" in str(exc):
            raise TrackError(f"{label}: bad option ({exc})") from None
        raise


@functools.lru_cache(maxsize=64)
def _load_named(name: str, frozen_options: tuple) -> Track:
    options = dict(frozen_options)
    csvs = _bundled_csvs()
    if name in csvs:
        return _call(functools.partial(load_tum_csv, csvs[name]), name, options)
    if name == "monaco":
        return _call(_monaco, name, options)
    if name == "monaco-last900":
        return _call(make_monaco_last900, name, options)
    return _call(GENERATORS[name], name, options)


def load_track(name_or_path: str | os.PathLike, **options: Any) -> Track:
    """Load a bundled or generated track by name, or a track file by path.

    Parameters
    ----------
    name_or_path : str or path-like
        A name from :func:`track_names` (case-insensitive), or a file: ``.csv`` (TUM format,
        :func:`load_tum_csv`), ``.geojson`` or ``.json`` (:func:`load_geojson`).
    **options
        Passed to the loader or generator, e.g. ``smoothing``, ``ds_m``, ``clip_widths``,
        ``width_m`` (GeoJSON and Monaco; default 8 m), ``radius_m``/``straight_m`` (corners),
        ``vehicle_width_m`` (dlc).

    Returns
    -------
    Track
        Named tracks are cached (tracks are immutable).

    Raises
    ------
    TrackError
        Unknown name (the message lists the valid ones), missing or malformed file, bad option.
    """
    key = str(name_or_path)
    p = Path(key)
    suffix = p.suffix.lower()
    if isinstance(name_or_path, os.PathLike) or suffix in (".csv", ".geojson", ".json") or os.sep in key:
        if suffix == ".csv":
            return _call(functools.partial(load_tum_csv, p), key, options)
        if suffix in (".geojson", ".json"):
            opts = dict(options)
            width = opts.pop("width_m", MONACO_WIDTH_M)
            return _call(functools.partial(load_geojson, p, width), key, opts)
        raise TrackError(f"{key}: unknown track file type {suffix or '(none)'!r}; use .csv, .geojson or .json")
    name = key.strip().lower()
    if name not in track_names():
        raise TrackError(f"unknown track {key!r}; valid names: {', '.join(track_names())} "
                         f"(or a path to a .csv/.geojson/.json file)")
    try:
        frozen = tuple(sorted(options.items()))
        hash(frozen)
    except TypeError:
        return _load_named.__wrapped__(name, tuple(sorted(options.items(), key=lambda kv: kv[0])))
    return _load_named(name, frozen)


__all__ = [
    "TrackError", "Track", "load_track", "load_tum_csv", "load_geojson", "read_tum_csv",
    "read_geojson_lonlat", "lonlat_to_local", "track_names", "make_corner", "make_hairpin",
    "make_l90", "make_dlc", "dlc_layout", "make_monaco_last900", "monaco_start_finish_s",
    "GENERATORS", "TUM_HEADER",
]
