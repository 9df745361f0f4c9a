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
``docs/pitfalls.md`` "Curvature per step": node curvature makes a discretised 180-degree arc turn short).

Errors are :class:`TrackError` (a ``ValueError``) with a one-line message naming the file or
track and the problem.

The package is split by role: :mod:`.type` (the :class:`Track` type), :mod:`.spline` (the
penalised smoothing spline), :mod:`.building` (a Track from raw points), :mod:`.io` (TUM CSV and
GeoJSON loaders), :mod:`.generators` (exact straights and arcs: corners, hairpin, L90, DLC) and
:mod:`.registry` (names, Monaco and :func:`load_track`). Everything public is importable from
``core.track``.
"""
from __future__ import annotations

from .generators import GENERATORS, dlc_layout, make_corner, make_dlc, make_hairpin, make_l90
from .io import (
    MONACO_GEOJSON,
    MONACO_SMOOTHING_M,
    MONACO_WIDTH_M,
    TRACKS_DIR,
    TUM_DIR,
    TUM_HEADER,
    load_geojson,
    load_tum_csv,
    lonlat_to_local,
    read_geojson_lonlat,
    read_tum_csv,
)
from .registry import (
    MONACO_LAST_M,
    MONACO_START_FINISH_LONLAT,
    load_track,
    make_monaco_last900,
    monaco_start_finish_s,
    track_names,
)
from .type import DEFAULT_DS_M, TUM_SMOOTHING_M, Track, TrackError, road_edges

__all__ = [
    "TrackError", "Track", "load_track", "load_tum_csv", "load_geojson", "read_tum_csv",
    "read_geojson_lonlat", "lonlat_to_local", "track_names", "make_corner", "make_hairpin",
    "make_l90", "make_dlc", "dlc_layout", "make_monaco_last900", "monaco_start_finish_s",
    "GENERATORS", "TUM_HEADER", "DEFAULT_DS_M", "TUM_SMOOTHING_M", "MONACO_SMOOTHING_M",
    "MONACO_WIDTH_M", "MONACO_LAST_M", "MONACO_START_FINISH_LONLAT", "MONACO_GEOJSON",
    "TRACKS_DIR", "TUM_DIR", "road_edges",
]
