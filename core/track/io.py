"""Track files: TUM racetrack-database CSVs and GeoJSON LineStrings (WGS84 lon/lat).

Errors are :class:`~core.track.TrackError` with a one-line message naming the file and the line.
"""
from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..paths import ASSETS_DIR
from ..validation import check_positive, is_number
from .building import build_from_points
from .type import DEFAULT_DS_M, TUM_SMOOTHING_M, Track, TrackError

TRACKS_DIR = ASSETS_DIR / "tracks"
TUM_DIR = TRACKS_DIR / "tumftm-racetrack-database"
MONACO_GEOJSON = TRACKS_DIR / "f1-circuits" / "mc-1929.geojson"

TUM_HEADER = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
"""Column names of a TUM racetrack-database ``tracks/*.csv`` file, in file order."""
MONACO_SMOOTHING_M = 4.0
"""Default smoothing length for the Monaco GeoJSON polygon, in m."""
MONACO_WIDTH_M = 8.0
"""Default total road width of Monaco, in m (no measured widths exist; ``assets/tracks/README.md``, Monaco)."""

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


MAX_TRACK_FILE_BYTES = 20_000_000
"""Largest track file read (the dashboard's upload limit; a real circuit is 10-500 kB)."""


def _read_text(path: Path) -> str:
    if path.is_dir():
        raise TrackError(f"{path}: is a directory, not a track file")
    if not path.exists():
        raise TrackError(f"{path}: file not found")
    if not path.is_file():
        raise TrackError(f"{path}: not a regular file")
    try:
        size = path.stat().st_size
        if size > MAX_TRACK_FILE_BYTES:
            raise TrackError(f"{path}: {size / 1e6:.1f} MB, more than a track file's {MAX_TRACK_FILE_BYTES / 1e6:.0f} MB")
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TrackError(f"{path}: not a text file (not UTF-8)") from None
    except OSError as exc:
        raise TrackError(f"{path}: cannot read ({exc.strerror})") from None


def read_tum_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and check the raw columns of a TUM ``tracks/*.csv`` file (no smoothing).

    The file has one header line ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (the leading ``#`` is
    optional: spreadsheets and pandas write the header without it) and then four
    comma-separated numbers per line, in metres; the loop is closed implicitly (the last point
    is not a copy of the first).

    Returns
    -------
    dict
        ``x_m``, ``y_m``, ``w_tr_right_m``, ``w_tr_left_m`` as float arrays.

    Raises
    ------
    TrackError
        Missing or empty file, bad header, wrong column count, non-numeric value (anything
        but a plain ASCII decimal number, :data:`_DECIMAL`) or non-finite one, zero or negative
        width, fewer than four points (the message names the file, the line and the column).
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    numbered = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise TrackError(f"{path}: empty file")
    lineno, header = numbered[0]
    cols = tuple(c.strip() for c in header.lstrip("#").split(","))
    if cols != TUM_HEADER:
        raise TrackError(f"{path}: line {lineno}: bad header {header[:60]!r}, expected '# {','.join(TUM_HEADER)}'")
    rows = []
    for lineno, ln in numbered[1:]:
        if ln.startswith("#"):
            continue
        parts = ln.split(",")
        if len(parts) != 4:
            raise TrackError(f"{path}: line {lineno}: expected 4 columns, got {len(parts)}")
        vals = []
        for col, p in zip(TUM_HEADER, parts):
            p = p.strip()
            if _DECIMAL.fullmatch(p) is None:
                if _is_float(p) and not math.isfinite(float(p)):
                    raise TrackError(f"{path}: line {lineno}: non-finite value (NaN or inf) in column {col}")
                raise TrackError(f"{path}: line {lineno}: non-numeric value {p[:30]!r} in column {col}")
            v = float(p)
            if not math.isfinite(v):  # a decimal beyond the float range: 1e400
                raise TrackError(f"{path}: line {lineno}: non-finite value (beyond the float range) in column {col}")
            vals.append(v)
        if vals[2] <= 0 or vals[3] <= 0:
            raise TrackError(f"{path}: line {lineno}: track widths must be > 0, got {vals[2]:g}, {vals[3]:g}")
        rows.append(vals)
    if len(rows) < 4:
        raise TrackError(f"{path}: only {len(rows)} points, need at least 4")
    a = np.array(rows)
    return {k: a[:, j].copy() for j, k in enumerate(TUM_HEADER)}


_DECIMAL = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
"""A number as a CSV holds it: ASCII digits, an optional sign, point and exponent. ``float()`` also
takes ``1_000`` (as 1000) and digits of other scripts (``'١٢'`` as 12), which were read as
coordinates or widths without a word."""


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
    return build_from_points(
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
    for invalid JSON, no LineString, or malformed coordinates: fewer than two positions, a
    position that is not a list of at least two numbers, a value that is not a JSON number
    (``"7.42"``, ``true``, ``null``) or not finite (:func:`_positions`; the message names the
    coordinate and, in a FeatureCollection, the feature).
    """
    path = Path(path)
    text = _read_text(path)
    if not text.strip():
        raise TrackError(f"{path}: empty file")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrackError(f"{path}: invalid JSON (line {exc.lineno}: {exc.msg})") from None
    except ValueError as exc:  # an integer of more than 4300 digits (sys.get_int_max_str_digits)
        raise TrackError(f"{path}: invalid JSON ({str(exc).split(';')[0]})") from None
    except RecursionError:
        raise TrackError(f"{path}: JSON nested too deeply") from None

    def find(obj: Any, where: str) -> tuple[Any, dict, str] | None:
        if not isinstance(obj, dict):
            return None
        t = obj.get("type")
        if t == "FeatureCollection":
            feats = obj.get("features") or []
            for k, f in enumerate(feats if isinstance(feats, list) else []):
                r = find(f, f"{where} > feature {k}" if where else f"feature {k}")
                if r:
                    return r
        elif t == "Feature":
            r = find(obj.get("geometry"), where)
            if r:
                props = obj.get("properties") if isinstance(obj.get("properties"), dict) else {}
                label = props.get("Name") or props.get("name")
                return r[0], props, f"{r[2]} ({_json_text(label)})" if r[2] and isinstance(label, str) and label else r[2]
        elif t == "LineString":
            return obj.get("coordinates"), {}, where
        return None

    try:
        found = find(doc, "")
    except RecursionError:
        raise TrackError(f"{path}: GeoJSON features nested too deeply") from None
    if found is None:
        raise TrackError(f"{path}: no GeoJSON LineString found")
    coords, props, where = found
    a = _positions(coords, f"{path}: {where}" if where else str(path))
    if np.any(np.abs(a[:, 1]) > 90) or np.any(np.abs(a[:, 0]) > 180):
        raise TrackError(f"{path}: coordinates out of range (expected [lon, lat] in degrees)")
    return a[:, 0], a[:, 1], props


_POSITION_AXES = ("lon", "lat", "altitude")


def _json_text(v: Any) -> str:
    """A JSON value as the file spells it, cut short (``"1"``, ``true``, ``null``)."""
    try:
        t = json.dumps(v, ensure_ascii=False)
    except (ValueError, RecursionError):  # (nested as deep as the reader allows)
        return f"a JSON {type(v).__name__}"
    return t if len(t) <= 30 else t[:27] + "..."


def _positions(coords: Any, where: str) -> np.ndarray:
    """A LineString's ``coordinates`` as an (N, 2) float array of [lon, lat] (any altitude dropped).

    Every value of a position must be a JSON number (RFC 7946 section 3.1.1): a string such as
    ``"7.42"`` or a ``true`` was converted to a number by ``np.array(..., dtype=float)`` and taken
    as a coordinate; NaN and infinities (Python's JSON reader accepts them) are refused too. The
    message names the coordinate, the value and, in a FeatureCollection, the feature.
    """
    if not isinstance(coords, list):
        raise TrackError(f"{where}: LineString coordinates must be a list of [lon, lat] positions, got {_json_text(coords)}")
    if len(coords) < 2:  # (RFC 7946 3.1.4: two or more positions)
        raise TrackError(f"{where}: a LineString needs at least two positions, got {len(coords)}")
    out = np.empty((len(coords), 2))
    for i, pos in enumerate(coords):
        if not isinstance(pos, list) or len(pos) < 2:
            raise TrackError(f"{where}: coordinate {i} must be a [lon, lat] position, got {_json_text(pos)}")
        for j, v in enumerate(pos):
            if type(v) is float and math.isfinite(v) or type(v) is int and is_number(v):
                continue
            axis = _POSITION_AXES[j] if j < len(_POSITION_AXES) else f"value {j}"
            if type(v) in (int, float):  # NaN, an infinity, or an integer beyond the float range
                raise TrackError(f"{where}: coordinate {i}: {axis} is not a finite number, got {_json_text(v)}")
            kind = {str: " (a string)", bool: " (a boolean)", list: " (a list)", dict: " (an object)"}.get(type(v), "")
            raise TrackError(f"{where}: coordinate {i}: {axis} must be a number, got {_json_text(v)}{kind}")
        out[i] = pos[0], pos[1]
    return out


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
    check_positive(width_m, f"{path}: width_m", TrackError, unit="metres")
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
    return build_from_points(
        x, y, width_m / 2, width_m / 2, is_closed, name or path.stem.lower(), smoothing, ds_m=ds_m,
        source=src, clip_widths=clip_widths, length_tol=0.005, where=str(path),
    )

