"""Track names and dispatch: bundled circuits, Monaco and its last 900 m, generators, files.

:func:`load_track` is the one entry point used by the solvers, the CLI and the dashboard.
"""
from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..validation import check_positive
from .generators import GENERATORS
from .io import (
    MONACO_GEOJSON,
    MONACO_SMOOTHING_M,
    MONACO_WIDTH_M,
    TUM_DIR,
    load_geojson,
    load_tum_csv,
    lonlat_to_local,
    read_geojson_lonlat,
)
from .type import DEFAULT_DS_M, Track, TrackError

MONACO_START_FINISH_LONLAT = (7.42127, 43.73504)
"""Start/finish line of Monaco (lon, lat in degrees), from OSM relation 148194 (``assets/tracks/README.md``, Monaco)."""
MONACO_LAST_M = 900.0
"""Length of the ``monaco-last900`` segment (mintime Section 5.2), in m."""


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
    an assumption (8 m total by default; no measured widths exist, ``assets/tracks/README.md``).
    """
    check_positive(length_m, "monaco-last900: length_m", TrackError)
    loop = _monaco(width_m=width_m, smoothing=smoothing, ds_m=ds_m)
    s_sf = monaco_start_finish_s(loop)
    return loop.segment(s_sf - length_m, s_sf, name="monaco-last900")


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
        if p.is_dir():
            raise TrackError(f"{key}: is a directory, not a track file")
        raise TrackError(f"{key}: unknown track file type {suffix or '(none)'!r}; use .csv, .geojson or .json")
    name = key.strip().lower()
    if name not in track_names() and p.is_dir():
        raise TrackError(f"{key}: is a directory, not a track file (a track name or a .csv/.geojson/.json file)")
    if name not in track_names():
        raise TrackError(f"unknown track {key!r}; valid names: {', '.join(track_names())} "
                         f"(or a path to a .csv/.geojson/.json file)")
    try:
        frozen = tuple(sorted(options.items()))
        hash(frozen)
    except TypeError:
        return _load_named.__wrapped__(name, tuple(sorted(options.items(), key=lambda kv: kv[0])))
    return _load_named(name, frozen)
