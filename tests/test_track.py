"""Tests of core.track: exact generators, loaders against analytic shapes, bundled data, bad input."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from core import track as T
from core.track import Track, TrackError, load_track

# Closed-loop polyline lengths of the TUM files (assets/tracks/README.md, checks of the raw files).
TUM_LENGTHS_M = {
    "norisring": 2295.8, "spa": 7000.1, "monza": 5790.2, "silverstone": 5886.8, "hockenheim": 4569.2,
    "zandvoort": 4316.5, "budapest": 4376.9, "spielberg": 4315.4, "suzuka": 5802.9, "catalunya": 4649.8,
}


def write_tum(path: Path, x, y, wr, wl, header="# x_m,y_m,w_tr_right_m,w_tr_left_m") -> Path:
    rows = [header] + [f"{a:.6f},{b:.6f},{c:.3f},{d:.3f}" for a, b, c, d in
                       zip(x, y, np.broadcast_to(wr, np.shape(x)), np.broadcast_to(wl, np.shape(x)))]
    path.write_text("\n".join(rows) + "\n")
    return path


def ellipse(a: float, b: float, n: int, clockwise: bool = False):
    t = np.arange(n) * 2 * np.pi / n
    if clockwise:
        t = -t
    return a * np.cos(t), b * np.sin(t)


def ramanujan(a: float, b: float) -> float:
    h = ((a - b) / (a + b)) ** 2
    return math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))


# ----------------------------------------------------------------------------------------------
# Generators: exact geometry
# ----------------------------------------------------------------------------------------------


def test_hairpin_length_heading_curvature_and_end_point():
    tr = load_track("hairpin")
    assert not tr.closed
    assert tr.length_m == pytest.approx(140 + 20 * math.pi, abs=1e-9)
    assert tr.heading_rad[-1] - tr.heading_rad[0] == pytest.approx(math.pi, abs=1e-12)
    # start at the origin heading +x; a left 180 deg arc of R = 20 ends 40 m to the left, heading -x
    assert (tr.x_m[0], tr.y_m[0], tr.heading_rad[0]) == (0.0, 0.0, 0.0)
    assert tr.x_m[-1] == pytest.approx(0.0, abs=1e-9)
    assert tr.y_m[-1] == pytest.approx(40.0, abs=1e-9)
    arc = (tr.s_m > 70 + 1e-9) & (tr.s_m < 70 + 20 * math.pi - 1e-9)
    straight = (tr.s_m < 70 - 1e-9) | (tr.s_m > 70 + 20 * math.pi + 1e-9)
    assert np.all(tr.curvature_1pm[arc] == pytest.approx(1 / 20))
    assert np.all(tr.curvature_1pm[straight] == 0)
    assert np.all(tr.width_left_m == 5.0) and np.all(tr.width_right_m == 5.0)
    # every point of the arc lies on the circle of radius 20 about (70, 20), also between samples
    s = np.linspace(70, 70 + 20 * math.pi, 777)
    p = tr.at(s)
    assert np.hypot(p["x_m"] - 70, p["y_m"] - 20) == pytest.approx(np.full(s.size, 20.0), abs=1e-9)


@pytest.mark.parametrize("name, angle_deg", [("corner-90", 90), ("corner-130", 130), ("corner-180", 180)])
def test_corner_lengths_and_total_turn(name, angle_deg):
    tr = load_track(name)
    a = math.radians(angle_deg)
    assert tr.length_m == pytest.approx(140 + 20 * a, abs=1e-9)
    assert tr.total_turn_rad == pytest.approx(a, abs=1e-12)
    assert tr.min_radius_m == pytest.approx(20.0)
    assert np.all(tr.width_left_m + tr.width_right_m == 10.0)
    # exit straight points along the final heading
    assert tr.heading_rad[-1] == pytest.approx(a)


def test_corner_180_equals_hairpin():
    h, c = load_track("hairpin"), load_track("corner-180")
    for f in ("s_m", "x_m", "y_m", "heading_rad", "curvature_1pm", "width_left_m", "width_right_m"):
        np.testing.assert_array_equal(getattr(h, f), getattr(c, f))


def test_l90_geometry():
    tr = load_track("l90")
    assert tr.length_m == pytest.approx(140 + 40 * math.pi / 2, abs=1e-9)
    assert tr.total_turn_rad == pytest.approx(math.pi / 2, abs=1e-12)
    assert tr.min_radius_m == pytest.approx(40.0)
    # 70 m straight, quarter circle of 40 m: ends at (110, 110) heading +y
    assert (tr.x_m[-1], tr.y_m[-1]) == pytest.approx((110.0, 110.0), abs=1e-9)
    assert np.all(tr.width_left_m + tr.width_right_m == 7.0)


def test_generator_options_change_geometry():
    tr = load_track("corner-90", radius_m=30.0, straight_m=10.0, width_m=6.0)
    assert tr.length_m == pytest.approx(20 + 30 * math.pi / 2)
    assert tr.min_radius_m == pytest.approx(30.0)


def test_mean_curvature_closes_the_heading_on_any_grid():
    """Sum of mean curvature * step = exact heading change (docs/pitfalls.md "Curvature per step")."""
    tr = load_track("hairpin")
    for ds in (5.0, 2.5, 3.7):
        s = np.append(np.arange(0.0, tr.length_m, ds), tr.length_m)
        kbar = tr.mean_curvature(s[:-1], s[1:])
        assert np.sum(kbar * np.diff(s)) == pytest.approx(math.pi, abs=1e-12)
        inside = (s[:-1] >= 70) & (s[1:] <= 70 + 20 * math.pi)
        assert kbar[inside] == pytest.approx(np.full(inside.sum(), 1 / 20), abs=1e-12)
    # node curvature on a 5 m grid does not close it (that is why mean_curvature exists)
    s = np.arange(0.0, tr.length_m, 5.0)
    assert abs(np.sum(tr.at(s)["curvature_1pm"]) * 5.0 - math.pi) > 0.01


def test_dlc_follows_iso_3888_1_layout():
    """The arcs variant (``dlc-arcs``); the default ``dlc`` path is tested in tests/test_dlc_path.py."""
    w = 1.8
    tr = load_track("dlc-arcs")
    lay = T.dlc_layout(w)
    wa, wb, wc = 1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25
    np.testing.assert_allclose(lay["x_m"], [0, 15, 45, 70, 95, 110, 140])
    yb = -wa / 2 + 3.5 + wb / 2
    yc = -wa / 2 + wc / 2
    # centre line on the lane centres inside each gated section, and lane widths from the standard
    for x_mid, y_c, width in ((7.5, 0.0, wa), (57.5, yb, wb), (102.5, yc, wc), (125.0, yc, wc)):
        i = int(np.argmin(np.abs(tr.x_m - x_mid)))
        assert tr.y_m[i] == pytest.approx(y_c, abs=1e-9)
        assert tr.width_left_m[i] + tr.width_right_m[i] == pytest.approx(width, abs=1e-9)
        assert tr.width_left_m[i] == pytest.approx(width / 2, abs=1e-9)
    # right cone lines of sections 1 and 3 are 3.5 m apart; sections 1 and 5 share the right line
    i1, i3, i5 = (int(np.argmin(np.abs(tr.x_m - x))) for x in (7.5, 57.5, 102.5))
    r = lambda i: tr.y_m[i] - tr.width_right_m[i]  # noqa: E731 (heading is 0 there)
    assert r(i3) - r(i1) == pytest.approx(3.5, abs=1e-9)
    assert r(i5) == pytest.approx(r(i1), abs=1e-9)
    # S-curves of two arcs: exact lateral moves, straight exit, x extents exact
    assert tr.heading_rad[-1] == pytest.approx(0.0, abs=1e-12)
    assert tr.total_turn_rad == pytest.approx(0.0, abs=1e-12)
    assert tr.x_m[-1] == pytest.approx(140.0, abs=1e-9)
    phi1 = 2 * math.atan(yb / 30.0)
    phi2 = 2 * math.atan((yb - yc) / 25.0)
    expected = 15 + 2 * phi1 * 30 / (2 * math.sin(phi1)) + 25 + 2 * phi2 * 25 / (2 * math.sin(phi2)) + 45
    assert tr.length_m == pytest.approx(expected, abs=1e-9)
    assert set(np.round(np.unique(np.abs(tr.curvature_1pm[tr.curvature_1pm != 0])), 12)) >= {
        round(2 * math.sin(phi1) / 30.0, 12), round(2 * math.sin(phi2) / 25.0, 12)}
    # the corridor edges pass through the gate corners (cone positions)
    left, right = tr.edges()
    for (cx, cy) in lay["left_edge"]:
        j = int(np.argmin(np.abs(left[:, 0] - cx)))
        if abs(left[j, 0] - cx) < 1e-6:
            assert left[j, 1] == pytest.approx(cy, abs=1e-6)
    assert np.all(tr.width_left_m > 0) and np.all(tr.width_right_m > 0)


def test_generator_bad_options():
    with pytest.raises(TrackError, match="radius"):
        T.make_corner(90, radius_m=4.0, width_m=10.0)
    with pytest.raises(TrackError, match="angle_deg"):
        T.make_corner(-10)
    with pytest.raises(TrackError, match="bad option"):
        load_track("hairpin", no_such_option=1)


# ----------------------------------------------------------------------------------------------
# Interpolation, world coordinates, resampling, segments
# ----------------------------------------------------------------------------------------------


def test_at_reproduces_samples_and_to_world_edges():
    tr = load_track("norisring")
    p = tr.at(tr.s_m)
    for k in ("x_m", "y_m", "heading_rad", "curvature_1pm", "width_left_m", "width_right_m"):
        np.testing.assert_allclose(p[k], getattr(tr, k), atol=1e-9)
    left, right = tr.edges()
    xl, yl = tr.to_world(tr.s_m, tr.width_left_m)
    np.testing.assert_allclose(left, np.column_stack([xl, yl]))
    # the edge is at the stated distance from the centre line, on the left of the tangent
    d = left - np.column_stack([tr.x_m, tr.y_m])
    np.testing.assert_allclose(np.hypot(*d.T), tr.width_left_m, rtol=1e-12)
    cross = np.cos(tr.heading_rad) * d[:, 1] - np.sin(tr.heading_rad) * d[:, 0]
    assert np.all(cross > 0)
    dr = right - np.column_stack([tr.x_m, tr.y_m])
    assert np.all(np.cos(tr.heading_rad) * dr[:, 1] - np.sin(tr.heading_rad) * dr[:, 0] < 0)


def test_to_world_on_hairpin_arc_is_concentric():
    tr = load_track("hairpin")
    s = np.linspace(71, 130, 50)
    for n in (-5.0, 0.0, 3.0):
        X, Y = tr.to_world(s, n)
        # left (n > 0) is the inside of a left turn
        np.testing.assert_allclose(np.hypot(X - 70, Y - 20), 20 - n, atol=1e-9)


def test_project_inverts_to_world():
    rng = np.random.default_rng(1)
    for name in ("norisring", "hairpin", "monaco-last900"):
        tr = load_track(name)
        s = rng.uniform(0, tr.length_m, 300)
        p = tr.at(s)
        n = rng.uniform(-0.9, 0.9, 300) * np.where(rng.random(300) < 0.5, p["width_left_m"], p["width_right_m"])
        n = np.clip(n, -p["width_right_m"] * 0.9, p["width_left_m"] * 0.9)
        X, Y = tr.to_world(s, n)
        s2, n2 = tr.project(X, Y)
        ds = np.abs(s2 - s)
        if tr.closed:
            ds = np.minimum(ds, tr.length_m - ds)
        assert np.median(ds) < 1e-6
        assert np.mean(ds < 1e-3) > 0.97  # a few points near a hairpin apex may snap to the other side
        assert np.median(np.abs(n2 - n)) < 1e-6


def test_closed_track_is_periodic_and_closes():
    tr = load_track("norisring")
    L = tr.length_m
    a, b = tr.at(0.0), tr.at(L)
    assert (float(a["x_m"]), float(a["y_m"])) == pytest.approx((float(b["x_m"]), float(b["y_m"])), abs=1e-9)
    assert float(b["heading_rad"] - a["heading_rad"]) == pytest.approx(2 * math.pi, abs=1e-12)
    s = np.array([10.0, 500.0, 1700.0])
    p, q = tr.at(s), tr.at(s + 3 * L)
    np.testing.assert_allclose(q["x_m"], p["x_m"], atol=1e-7)
    np.testing.assert_allclose(q["heading_rad"] - p["heading_rad"], 6 * math.pi, atol=1e-9)
    # the closing interval is as smooth as any other: no jump in the mean curvature there
    k_close = tr.mean_curvature(L - 1.0, L + 1.0)
    k_near = tr.mean_curvature(L - 3.0, L - 1.0)
    assert abs(k_close - k_near) < 0.01


def test_open_track_rejects_s_outside():
    tr = load_track("hairpin")
    with pytest.raises(TrackError, match="outside"):
        tr.at(tr.length_m + 1.0)
    with pytest.raises(TrackError, match="s1 != s0"):
        tr.mean_curvature(5.0, 5.0)


def test_resample_closed_and_open():
    tr = load_track("norisring")
    r = tr.resample(5.0)
    ds = np.diff(np.append(r.s_m, r.length_m))
    assert r.closed and r.length_m == tr.length_m
    np.testing.assert_allclose(ds, tr.length_m / r.n_points, rtol=1e-12)  # ds divides the loop
    assert abs(ds[0] - 5.0) < 5.0 / r.n_points
    p = tr.at(r.s_m)
    np.testing.assert_allclose(r.x_m, p["x_m"])
    assert r.total_turn_rad == pytest.approx(2 * math.pi)
    h = load_track("hairpin").resample(5.0)
    assert h.length_m == pytest.approx(140 + 20 * math.pi, abs=1e-9)
    assert h.n_points == 42
    # headings at the resampled nodes stay exact, so the mean curvature still closes pi
    assert np.sum(h.mean_curvature(h.s_m[:-1], h.s_m[1:]) * np.diff(h.s_m)) == pytest.approx(math.pi, abs=1e-12)
    with pytest.raises(TrackError, match="ds_m"):
        tr.resample(0.0)


def test_segment_wraps_round_a_closed_loop():
    tr = load_track("norisring")
    L = tr.length_m
    seg = tr.segment(L - 100.0, 150.0, name="wrap")
    assert not seg.closed and seg.name == "wrap"
    assert seg.length_m == pytest.approx(250.0, abs=1e-9)
    for s_seg, s_loop in ((0.0, L - 100.0), (60.0, L - 40.0), (100.0, 0.0), (240.0, 140.0)):
        a, b = seg.at(s_seg), tr.at(s_loop)
        assert float(a["x_m"]) == pytest.approx(float(b["x_m"]), abs=1e-6)
        assert float(a["y_m"]) == pytest.approx(float(b["y_m"]), abs=1e-6)
        assert math.remainder(float(a["heading_rad"] - b["heading_rad"]), 2 * math.pi) == pytest.approx(0, abs=1e-9)
    assert np.all(np.abs(np.diff(seg.heading_rad)) < 0.2)  # unwrapped, continuous across s = 0
    with pytest.raises(TrackError, match="longer than"):
        tr.segment(0.0, L + 10.0)
    h = load_track("hairpin")
    part = h.segment(60.0, 80.0)
    assert part.length_m == pytest.approx(20.0)
    with pytest.raises(TrackError, match="not inside"):
        h.segment(100.0, 300.0)


def test_track_arrays_are_read_only_and_validated():
    tr = load_track("hairpin")
    with pytest.raises(ValueError):
        tr.x_m[0] = 1.0
    s = np.arange(5.0)
    z = np.zeros(5)
    with pytest.raises(TrackError, match="strictly increasing"):
        Track("t", False, [0, 1, 1, 2, 3], z, z, z, z, z + 1, z + 1)
    with pytest.raises(TrackError, match="width_left_m must be > 0"):
        Track("t", False, s, s, z, z, z, z, z + 1)
    with pytest.raises(TrackError, match="samples"):
        Track("t", False, s, s[:4], z, z, z, z + 1, z + 1)
    with pytest.raises(TrackError, match="not finite"):
        Track("t", False, s, s, z + np.nan, z, z, z + 1, z + 1)


# ----------------------------------------------------------------------------------------------
# Loaders against analytic shapes (round trips through files)
# ----------------------------------------------------------------------------------------------


def test_tum_csv_round_trip_ellipse(tmp_path):
    a, b = 120.0, 80.0
    x, y = ellipse(a, b, 400)
    f = write_tum(tmp_path / "Ellipse.csv", x, y, wr=6.0, wl=5.0)
    tr = T.load_tum_csv(f)
    assert tr.closed and tr.name == "ellipse"
    assert tr.length_m == pytest.approx(ramanujan(a, b), rel=2e-4)
    assert tr.total_turn_rad == pytest.approx(2 * math.pi)
    # curvature of an ellipse at the point of parameter t: ab / (a^2 sin^2 t + b^2 cos^2 t)^(3/2)
    t = np.arctan2(tr.y_m / b, tr.x_m / a)
    k_exact = a * b / (a**2 * np.sin(t) ** 2 + b**2 * np.cos(t) ** 2) ** 1.5
    np.testing.assert_allclose(tr.curvature_1pm, k_exact, rtol=2e-3)
    np.testing.assert_allclose(tr.width_left_m, 5.0, atol=0.02)
    np.testing.assert_allclose(tr.width_right_m, 6.0, atol=0.02)
    assert tr.x_m[0] == pytest.approx(a, abs=0.01) and tr.y_m[0] == pytest.approx(0.0, abs=0.01)


def test_tum_csv_round_trip_clockwise_circle(tmp_path):
    R = 50.0
    x, y = ellipse(R, R, 200, clockwise=True)
    tr = load_track(write_tum(tmp_path / "circle.csv", x, y, 4.0, 4.0), ds_m=2.0)
    assert tr.length_m == pytest.approx(2 * math.pi * R, rel=1e-4)
    np.testing.assert_allclose(tr.curvature_1pm, -1 / R, rtol=1e-3)
    assert tr.total_turn_rad == pytest.approx(-2 * math.pi)
    np.testing.assert_allclose(np.diff(np.append(tr.s_m, tr.length_m)), tr.length_m / tr.n_points)
    assert abs(tr.length_m / tr.n_points - 2.0) < 0.01


def _geojson(path: Path, lon, lat, props=None) -> Path:
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [{
        "type": "Feature", "properties": props or {},
        "geometry": {"type": "LineString", "coordinates": [[a, b] for a, b in zip(lon, lat)]}}]}))
    return path


def test_local_tangent_plane_matches_published_degree_lengths():
    # lengths of one degree on WGS84 from the standard series (m per degree of latitude / longitude):
    # 111132.954 - 559.822 cos 2phi + 1.175 cos 4phi and 111412.84 cos phi - 93.5 cos 3phi + 0.118 cos 5phi
    for lat in (45.0, 43.737):
        p = math.radians(lat)
        m_lat = 111132.954 - 559.822 * math.cos(2 * p) + 1.175 * math.cos(4 * p)
        m_lon = 111412.84 * math.cos(p) - 93.5 * math.cos(3 * p) + 0.118 * math.cos(5 * p)
        x, y = T.lonlat_to_local(1e-3, lat + 1e-3, 0.0, lat, lat_ref_deg=lat)
        assert float(y) * 1e3 == pytest.approx(m_lat, rel=1e-5)
        assert float(x) * 1e3 == pytest.approx(m_lon, rel=1e-5)


def test_geojson_round_trip_closed_circle(tmp_path):
    R, lon0, lat0 = 300.0, 7.42, 43.73
    t = np.linspace(0, 2 * np.pi, 721)  # first == last: explicitly closed; 2.6 m spacing
    phi = math.radians(lat0)
    q = 1 - T.io._WGS84_E2 * math.sin(phi) ** 2
    M, N = T.io._WGS84_A * (1 - T.io._WGS84_E2) / q**1.5, T.io._WGS84_A / math.sqrt(q)
    lon = lon0 + np.degrees(R * np.cos(t) / (N * math.cos(phi)))
    lat = lat0 + np.degrees(R * np.sin(t) / M)
    lon[-1], lat[-1] = lon[0], lat[0]
    tr = load_track(_geojson(tmp_path / "ring.geojson", lon, lat), width_m=6.0)
    assert tr.closed
    assert tr.length_m == pytest.approx(2 * math.pi * R, rel=5e-4)
    np.testing.assert_allclose(tr.curvature_1pm, 1 / R, rtol=5e-3)
    np.testing.assert_allclose(tr.width_left_m, 3.0)
    np.testing.assert_allclose(tr.width_right_m, 3.0)
    assert (tr.x_m[0], tr.y_m[0]) == pytest.approx((0.0, 0.0), abs=0.05)  # origin at the first vertex
    # not explicitly closed: an open road
    op = T.load_geojson(_geojson(tmp_path / "arc.json", lon[:300], lat[:300]), 6.0)
    assert not op.closed
    assert op.length_m == pytest.approx(R * t[299], rel=1e-3)


# ----------------------------------------------------------------------------------------------
# Bundled data
# ----------------------------------------------------------------------------------------------


def test_track_names():
    names = T.track_names()
    for n in ("norisring", "spa", "monza", "silverstone", "hockenheim", "zandvoort", "budapest", "monaco",
              "monaco-last900", "hairpin", "corner-90", "corner-130", "corner-180", "l90", "dlc", "dlc-arcs"):
        assert n in names
    assert len([n for n in names if n in TUM_LENGTHS_M]) >= 7
    assert load_track("NoRiSrInG") is load_track("norisring")  # case-insensitive and cached


@pytest.mark.parametrize("name", sorted(TUM_LENGTHS_M))
def test_bundled_tum_tracks_load_with_their_lengths(name):
    tr = load_track(name)
    assert tr.closed
    assert tr.length_m == pytest.approx(TUM_LENGTHS_M[name], rel=5e-4)
    rep = tr.bounds_check()
    assert rep["ok"] == 1.0 and rep["max_inner_ratio"] <= 1.0
    assert 5.0 < rep["min_radius_m"] < 25.0
    # direction of travel: Norisring counter-clockwise, Suzuka a figure-eight, the rest clockwise
    turns = {"norisring": 1, "suzuka": 0}
    assert tr.total_turn_rad == pytest.approx(2 * math.pi * turns.get(name, -1), abs=1e-9)
    assert "LGPL-3.0" in tr.source and "OpenStreetMap" in tr.source


def test_norisring_hairpins_load_and_are_tight():
    tr = load_track("norisring")
    assert tr.length_m == pytest.approx(2295.8, rel=0.005)
    rep = tr.bounds_check()
    # inner width nearly equals the radius at the hairpin near s = 1650 m (docs/pitfalls.md "Norisring"), but no fold-over
    assert 0.85 < rep["max_inner_ratio"] <= 1.0
    assert rep["s_max_inner_ratio"] == pytest.approx(1650, abs=20)
    # too little smoothing makes the hairpin's inner edge fold over: reported, or clipped on request
    with pytest.raises(TrackError, match="Norisring.csv: road edge folds over at s = 16"):
        load_track("norisring", smoothing=1.0)
    clipped = load_track("norisring", smoothing=1.0, clip_widths=True)
    assert clipped.bounds_check()["max_inner_ratio"] <= 0.95 + 1e-12
    assert "clipped" in clipped.source


def test_monaco_loop_length_and_no_cusps():
    tr = load_track("monaco")
    assert tr.closed
    assert tr.length_m == pytest.approx(3327.0, rel=0.005)
    assert tr.total_turn_rad == pytest.approx(-2 * math.pi)  # clockwise = race direction
    assert tr.min_radius_m > 7.0
    assert np.max(np.abs(np.diff(tr.curvature_1pm))) < 0.02  # no spikes between 1 m samples
    np.testing.assert_array_equal(tr.width_left_m + tr.width_right_m, 8.0)
    assert "Bacinger" in tr.source
    # a FITPACK-like over-smoothing that shortens the loop is refused, not returned
    with pytest.raises(TrackError, match="smoothing changes the length"):
        load_track("monaco", smoothing=10.0)


def test_monaco_last900_segment():
    seg = load_track("monaco-last900")
    loop = load_track("monaco")
    assert not seg.closed
    assert seg.length_m == pytest.approx(900.0, abs=1e-9)
    s_sf = T.monaco_start_finish_s(loop)
    assert s_sf == pytest.approx(2430.0, abs=15.0)  # assets/tracks/README.md: the line at s ~ 2430 m on the raw polyline
    end = seg.at(900.0)
    b = loop.at(s_sf)
    assert (float(end["x_m"]), float(end["y_m"])) == pytest.approx((float(b["x_m"]), float(b["y_m"])), abs=1e-6)
    # Tabac exit -> Piscine -> Rascasse -> Noghes: tightest corner about 9-10 m
    assert 8.0 < seg.min_radius_m < 11.0
    np.testing.assert_array_equal(seg.width_left_m, 4.0)
    wide = load_track("monaco-last900", width_m=10.0)
    np.testing.assert_array_equal(wide.width_right_m, 5.0)
    np.testing.assert_allclose(wide.x_m, seg.x_m)


# ----------------------------------------------------------------------------------------------
# Bad input: one-line TrackError naming the file and the problem
# ----------------------------------------------------------------------------------------------

GOOD = ["# x_m,y_m,w_tr_right_m,w_tr_left_m", "0,0,5,5", "100,0,5,5", "100,100,5,5", "0,100,5,5"]


@pytest.mark.parametrize(
    "lines, match",
    [
        ([], "empty file"),
        (["   ", ""], "empty file"),
        (["x,y,a,b"] + GOOD[1:], "bad header"),
        (["# x_m,y_m,w_tr_left_m,w_tr_right_m"] + GOOD[1:], "bad header"),
        (GOOD + ["5,5,5"], "line 6: expected 4 columns, got 3"),
        (GOOD + ["5,5,5,5,5"], "expected 4 columns"),
        (GOOD + ["5,abc,5,5"], "line 6: non-numeric value 'abc' in column y_m"),
        # float() takes these, and they were read as numbers without a word
        (GOOD + ["5,5,1_0,5"], "line 6: non-numeric value '1_0' in column w_tr_right_m"),
        (GOOD + ["5,5,5,١٢"], "line 6: non-numeric value '١٢' in column w_tr_left_m"),
        (GOOD + ["5,5,5,true"], "line 6: non-numeric value 'true' in column w_tr_left_m"),
        (GOOD + ["1e400,5,5,5"], r"line 6: non-finite value \(beyond the float range\) in column x_m"),
        (GOOD + ["nan,5,5,5"], "line 6: non-finite"),
        (GOOD + ["5,inf,5,5"], "non-finite"),
        (GOOD[:4], "only 3 points, need at least 4"),
        (GOOD + ["0,100,5,5"], "repeated"),
        (GOOD[:3] + ["100,100,0,5"] + GOOD[4:], "line 4: track widths must be > 0"),
        (GOOD[:3] + ["100,100,5,-1"] + GOOD[4:], "widths must be > 0"),
    ],
)
def test_bad_csv(tmp_path, lines, match):
    f = tmp_path / "bad.csv"
    f.write_text("\n".join(lines))
    with pytest.raises(TrackError, match=match) as exc:
        load_track(f)
    msg = str(exc.value)
    assert "bad.csv" in msg and "\n" not in msg


def test_tum_header_with_or_without_the_hash(tmp_path):
    """The TUM header is accepted as '# x_m,...' and as plain 'x_m,...' (as pandas writes it)."""
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("\n".join(GOOD))
    b.write_text("\n".join(["x_m,y_m,w_tr_right_m,w_tr_left_m"] + GOOD[1:]))
    from core.track.io import read_tum_csv

    ra, rb = read_tum_csv(a), read_tum_csv(b)
    assert ra.keys() == rb.keys()
    for k in ra:
        np.testing.assert_array_equal(ra[k], rb[k])


def test_missing_file_unknown_name_and_suffix(tmp_path):
    with pytest.raises(TrackError, match="file not found"):
        load_track(tmp_path / "nope.csv")
    with pytest.raises(TrackError, match=r"unknown track 'nurburgring'; valid names: .*norisring.*hairpin"):
        load_track("nurburgring")
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(TrackError, match="unknown track file type"):
        load_track(tmp_path / "t.txt")


def test_crossing_normals_detected_and_clipped(tmp_path):
    x, y = ellipse(10.0, 10.0, 60)  # counter-clockwise circle of radius 10: the left side is inside
    f = write_tum(tmp_path / "tight.csv", x, y, wr=3.0, wl=12.0)
    msg = r"tight.csv: road edge folds over .* left \(inner\) width 1[12]\.\d\d m exceeds the radius 9\.\d\d m"
    with pytest.raises(TrackError, match=msg):
        load_track(f, smoothing=1.0)
    tr = load_track(f, smoothing=1.0, clip_widths=True)
    assert tr.bounds_check()["max_inner_ratio"] == pytest.approx(0.95, abs=1e-9)
    low = load_track(f, smoothing=1.0, clip_widths=0.5)
    assert low.bounds_check()["max_inner_ratio"] == pytest.approx(0.5, abs=1e-9)
    # an inner width just below the radius is not a crossing
    x, y = ellipse(20.0, 20.0, 200)
    ok = load_track(write_tum(tmp_path / "edge.csv", x, y, wr=3.0, wl=19.9), smoothing=1.0)
    assert ok.bounds_check()["ok"] == 1.0


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty file"),
        ("{not json", "invalid JSON"),
        (json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry":
                     {"type": "Point", "coordinates": [7, 43]}}]}), "no GeoJSON LineString"),
        (json.dumps({"type": "LineString", "coordinates": [[7, 43], [7.1, "x"]]}),
         r'coordinate 1: lat must be a number, got "x" \(a string\)'),
        (json.dumps({"type": "LineString", "coordinates": [[7, 43], 7.1]}), r"coordinate 1 must be a \[lon, lat\] position"),
        (json.dumps({"type": "LineString", "coordinates": [[7, 43]]}), "needs at least two positions, got 1"),
        (json.dumps({"type": "LineString", "coordinates": {"7": 43}}), "coordinates must be a list"),
        (json.dumps({"type": "LineString", "coordinates": [[7, 43], [7.001, 43], [7.001, 43.001]]}),
         "only 3 points"),
        (json.dumps({"type": "LineString", "coordinates": [[43, 7], [43, 700], [44, 7], [44, 8]]}), "out of range"),
    ],
)
def test_bad_geojson(tmp_path, text, match):
    f = tmp_path / "bad.geojson"
    f.write_text(text)
    with pytest.raises(TrackError, match=match) as exc:
        load_track(f)
    assert "bad.geojson" in str(exc.value)


_SQUARE = [[7.0, 43.0], [7.001, 43.0], [7.001, 43.001], [7.0, 43.001], [7.0, 43.0]]


@pytest.mark.parametrize("value, words", [
    ("7.001", '"7.001" (a string)'), ("43", '"43" (a string)'), (True, "true (a boolean)"), (False, "false (a boolean)"),
    (None, "null"), ([7.0], "[7.0] (a list)"),
])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_geojson_coordinates_must_be_json_numbers(tmp_path, value, words, axis):
    """np.array(coordinates, dtype=float) turned ["7.001", "43"] and true into numbers: a string or a
    bool was taken as a coordinate. Each value of a position must be a JSON number (RFC 7946 3.1.1),
    the altitude too; the message names the coordinate, the axis, the value and its kind."""
    coords = [list(p) for p in _SQUARE]
    coords[2] = coords[2] + [0.0] if axis == 2 else coords[2]
    coords[2][axis] = value
    f = tmp_path / "bad.geojson"
    f.write_text(json.dumps({"type": "LineString", "coordinates": coords}))
    name = ("lon", "lat", "altitude")[axis]
    with pytest.raises(TrackError) as exc:
        load_track(f)
    assert str(exc.value) == f"{f}: coordinate 2: {name} must be a number, got {words}"


def test_geojson_bad_coordinate_names_its_feature_and_numbers_of_any_range_are_checked(tmp_path):
    good = {"type": "Feature", "properties": {"Name": "Square"}, "geometry": {"type": "LineString", "coordinates": _SQUARE}}
    bad = json.loads(json.dumps(good))
    bad["properties"]["Name"] = "Oval"
    bad["geometry"]["coordinates"][3][1] = "43.001"
    point = {"type": "Feature", "geometry": {"type": "Point", "coordinates": [7, 43]}}
    f = tmp_path / "fc.geojson"
    f.write_text(json.dumps({"type": "FeatureCollection", "features": [point, bad, good]}))
    with pytest.raises(TrackError) as exc:
        load_track(f)
    assert str(exc.value) == f'{f}: feature 1 ("Oval"): coordinate 3: lat must be a number, got "43.001" (a string)'
    # NaN (Python's JSON reader takes it) and an integer beyond the float range (OverflowError traceback before)
    for text, axis in (("NaN", "lon"), ("9" * 400, "lon"), ("-Infinity", "lon")):
        f.write_text('{"type": "LineString", "coordinates": [[7, 43], [' + text + ', 43], [7.001, 43.001], [7, 43.001]]}')
        with pytest.raises(TrackError, match=rf"^{re.escape(str(f))}: coordinate 1: {axis} is not a finite number, got .{{1,30}}$"):
            load_track(f)
    # the same square as numbers loads; ints are numbers; a properties list no longer breaks the label
    ok = tmp_path / "ok.geojson"
    ok.write_text(json.dumps({"type": "Feature", "properties": [1], "geometry": {"type": "LineString", "coordinates":
                                                                             [[7, 43]] + _SQUARE[1:4] + [[7, 43]]}}))
    lon, lat, props = T.read_geojson_lonlat(ok)
    assert lon.dtype == float and lon.tolist() == [7.0, 7.001, 7.001, 7.0, 7.0] and props == {}


def test_geojson_width_must_be_positive():
    with pytest.raises(TrackError, match="width_m must be a positive"):
        T.load_geojson(T.MONACO_GEOJSON, 0.0)
    with pytest.raises(TrackError, match="width_m must be a positive"):
        load_track("monaco", width_m=-8.0)


def test_from_points_validation():
    x = np.array([0.0, 10, 20, 30, 40])
    with pytest.raises(TrackError, match="myroad: x of point 2 is not finite"):
        Track.from_points(np.where(x == 20, np.nan, x), x * 0, 3, 3, False, "myroad")
    with pytest.raises(TrackError, match="points 1 and 2 are repeated"):
        Track.from_points([0, 10, 10, 30, 40], x * 0, 3, 3, False, "myroad")
    with pytest.raises(TrackError, match="width_right must be > 0"):
        Track.from_points(x, x * 0, 3, [3, 3, 0, 3, 3], False, "myroad")
    with pytest.raises(TrackError, match="smoothing must be a positive"):
        Track.from_points(x, x * 0, 3, 3, False, "myroad", smoothing=0)
    road = Track.from_points(x, x * 0, 3, 3, False, "myroad")
    assert road.length_m == pytest.approx(40.0, abs=1e-6)
    np.testing.assert_allclose(road.curvature_1pm, 0.0, atol=1e-9)
    # a closed track given with its first point repeated at the end: the copy is dropped
    cx, cy = ellipse(30.0, 30.0, 50)
    a = Track.from_points(np.append(cx, cx[0]), np.append(cy, cy[0]), 3, 3, True, "loop")
    b = Track.from_points(cx, cy, 3, 3, True, "loop")
    assert a.length_m == pytest.approx(b.length_m, abs=1e-9)
