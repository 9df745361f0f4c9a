"""The :class:`Track` type: a centre line sampled against arc length, with widths (mintime §3.2).

Interpolation, projection, resampling, segments and the fold-over check of the road edges live
here; building a Track from raw points is :mod:`core.track.building`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..validation import check_positive

DEFAULT_DS_M = 1.0
"""Default sample spacing of tracks built from points, in m."""
TUM_SMOOTHING_M = 3.0
"""Default smoothing length for TUM CSVs, in m (the upstream centre lines are already smooth)."""


class TrackError(ValueError):
    """A track file, name, option or geometry that cannot be used."""


def inner_width_ratio(width_left_m: np.ndarray, width_right_m: np.ndarray,
                      curvature_1pm: np.ndarray) -> np.ndarray:
    """width_inside * |kappa| per sample: above 1 the inner road edge folds over (see
    :meth:`Track.bounds_check`); 0 on a straight."""
    k = np.asarray(curvature_1pm, dtype=float)
    return np.where(k > 0, width_left_m * k, np.where(k < 0, width_right_m * -k, 0.0))


def road_edges(track: Any) -> tuple[np.ndarray, np.ndarray]:
    """Left and right road edges at the samples, arrays (N, 2) (mintime eq 18).

    The centre line offset along its left normal (-sin psi, cos psi) by ``width_left_m`` and
    ``-width_right_m``. ``track`` is a :class:`Track` or anything with the arrays ``x_m``,
    ``y_m``, ``heading_rad``, ``width_left_m`` and ``width_right_m`` (widths may be scalars).
    Closed tracks do not repeat the first point.
    """
    x = np.asarray(track.x_m, float)
    y = np.asarray(track.y_m, float)
    h = np.asarray(track.heading_rad, float)
    wl = np.broadcast_to(np.asarray(track.width_left_m, float), x.shape)
    wr = np.broadcast_to(np.asarray(track.width_right_m, float), x.shape)
    nx, ny = -np.sin(h), np.cos(h)
    return np.column_stack([x + wl * nx, y + wl * ny]), np.column_stack([x - wr * nx, y - wr * ny])


def fold_over_error(where: str, s_m: np.ndarray, width_left_m: np.ndarray, width_right_m: np.ndarray,
                    curvature_1pm: np.ndarray, i: int) -> TrackError:
    """The one-line error for an inner road edge that folds over at sample ``i``."""
    k = float(curvature_1pm[i])
    side, w = ("left", width_left_m[i]) if k > 0 else ("right", width_right_m[i])
    return TrackError(
        f"{where}: road edge folds over at s = {s_m[i]:.1f} m: {side} (inner) width {w:.2f} m exceeds "
        f"the radius {1 / abs(k):.2f} m (use clip_widths=True or more smoothing)"
    )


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
        (a 180-degree hairpin turns exactly pi), see ``docs/pitfalls.md`` "Curvature per step".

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
            The same as :func:`road_edges` of this track.
        """
        return road_edges(self)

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
        check_positive(ds_m, f"{self.name}: ds_m", TrackError)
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
        ratio = inner_width_ratio(self.width_left_m, self.width_right_m, k)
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
                raise fold_over_error(self.name, self.s_m, self.width_left_m, self.width_right_m, k, i_r)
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
        (``docs/pitfalls.md`` "Monaco polygon"). Arc length (Gauss-Legendre on |c'|), heading atan2(y', x')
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
        from .building import build_from_points

        return build_from_points(
            x, y, width_left, width_right, closed, name, smoothing, ds_m=ds_m, source=source,
            clip_widths=clip_widths, length_tol=length_tol, where=name, keep_edges=keep_edges,
        )


def _join(a: str, b: str) -> str:
    return f"{a}; {b}" if a else b
