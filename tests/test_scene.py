"""Scene construction: road geometry, racing line, car mesh, playback frames, viser nodes."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import CircleTrack, circle_run, free_port, spy_scene_messages

from app import carmesh, scene


def _rot(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_quaternions_match_rotation_matrices():
    for yaw, pitch in ((0.3, 1.1), (-0.5, 4.0), (0.0, 0.0)):
        np.testing.assert_allclose(_rot(scene.quat_zy(yaw, pitch)), _rz(yaw) @ _ry(pitch), atol=1e-12)
        np.testing.assert_allclose(_rot(scene.quat_z(yaw)), _rz(yaw), atol=1e-12)


def test_road_edges_are_offset_by_the_widths():
    tr = CircleTrack(radius_m=30.0, width_m=10.0)
    rg = scene.road_geometry(tr)
    r_left = np.hypot(rg.left[:, 0], rg.left[:, 1] - 30.0)
    r_right = np.hypot(rg.right[:, 0], rg.right[:, 1] - 30.0)
    # a left turn about (0, 30): the left edge is the inner one
    np.testing.assert_allclose(r_left, 25.0, atol=1e-9)
    np.testing.assert_allclose(r_right, 35.0, atol=1e-9)
    assert rg.faces.shape == (2 * (tr.n - 1), 3)
    v = rg.vertices
    n = np.cross(v[rg.faces[:, 1]] - v[rg.faces[:, 0]], v[rg.faces[:, 2]] - v[rg.faces[:, 0]])
    assert np.all(n[:, 2] > 0), "ribbon faces must face up"
    area = 0.5 * np.sum(n[:, 2])
    assert area == pytest.approx(np.pi / 2 * (35.0 ** 2 - 25.0 ** 2), rel=1e-3)


def test_closed_road_ribbon_closes_the_loop():
    tr = CircleTrack(radius_m=30.0, width_m=10.0, arc_rad=2 * np.pi * (1 - 1 / 120), n=120)
    tr.closed = True  # closed tracks do not repeat the first sample
    rg = scene.road_geometry(tr)
    assert rg.faces.shape == (2 * tr.n, 3)
    v = rg.vertices
    n = np.cross(v[rg.faces[:, 1]] - v[rg.faces[:, 0]], v[rg.faces[:, 2]] - v[rg.faces[:, 0]])
    assert np.all(n[:, 2] > 0)
    # a full annulus of polygons: area of the inscribed 120-gons
    k = np.sin(2 * np.pi / 120) * 120 / 2
    assert 0.5 * np.sum(n[:, 2]) == pytest.approx(k * (35.0 ** 2 - 25.0 ** 2), rel=1e-6)  # float32 vertices
    assert scene.polyline_segments(rg.left, closed=True).shape == (tr.n, 2, 3)


def test_racing_line_colours_by_speed():
    a = circle_run(speed_mps=12.0)
    pts, cols = scene.racing_line(a, vmin_mps=0.0, vmax_mps=24.0)
    assert pts.shape == (a.n_samples - 1, 2, 3) and cols.shape == pts.shape
    np.testing.assert_allclose(pts[:, 0, 0], a["x_m"][:-1], rtol=1e-6, atol=1e-5)
    slow = scene.speed_colors(np.array([0.0]), 0.0, 1.0)[0]
    fast = scene.speed_colors(np.array([1.0]), 0.0, 1.0)[0]
    assert slow[2] > slow[0] and fast[0] > fast[2]  # blue -> red
    e = scene.utilisation_colors(np.array([0.0, 1.0, 1.2]))
    # dark blue (unused) -> yellow (at the limit); above 1 the distinct "over" colour
    assert e[0, 2] > e[0, 0] and e[1, 0] > e[1, 2] and tuple(e[2]) == scene.OVER_COLOR
    # lightness grows with friction use (readable without colour vision)
    lum = (scene.utilisation_colors(np.linspace(0, 1, 11)).astype(float) @ [0.299, 0.587, 0.114])
    assert np.all(np.diff(lum) > 0)
    # a constant-speed run does not map noise onto the whole colour bar
    assert scene.speed_range(27.7, 27.8, 10.0 / 3.6) == pytest.approx((27.75 - 5 / 3.6, 27.75 + 5 / 3.6))


def test_car_mesh_is_closed_and_outward():
    g = carmesh.CarGeometry(1.2, 1.3, 1.6, 0.3)
    parts = carmesh.body_parts(g) + list(carmesh.wheel_parts(g))
    for p in parts:
        v, f = p.vertices.astype(float), p.faces
        assert f.max() < len(v) and f.dtype == np.uint32
        # signed volume positive: faces point outwards
        vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
        assert vol > 0
    tyre, _ = carmesh.wheel_parts(g)
    assert np.max(np.hypot(tyre.vertices[:, 0], tyre.vertices[:, 2])) == pytest.approx(0.3, rel=1e-6)
    np.testing.assert_allclose(g.wheel_positions_m[:, :2], [[1.2, 0.8], [1.2, -0.8], [-1.3, 0.8], [-1.3, -0.8]])
    body = np.concatenate([p.vertices for p in carmesh.body_parts(g)])
    assert body[:, 0].max() > 1.2 + 0.3 and body[:, 0].min() < -1.3 - 0.3  # overhangs


def test_playback_frame_is_physically_consistent():
    a = circle_run(speed_mps=12.0, radius_m=30.0, mu=0.9)
    data = scene.PlaybackData(a)
    assert data.mu == pytest.approx(0.9)
    t = 0.37 * a.duration_s
    fs = data.frame(t)
    ref = a.sample_at_time(t)
    np.testing.assert_allclose(fs.position_m[:2], [ref["x_m"], ref["y_m"]], atol=1e-9)
    assert fs.yaw_rad == pytest.approx(ref["psi_rad"])
    # wheels: steered by delta_i and spun by omega * t about the axle
    omega = a["omega_radps"][0]
    for i in range(4):
        want = _rz(a["steer_rad"][0, i]) @ _ry(omega[i] * t)
        np.testing.assert_allclose(_rot(fs.wheel_wxyz[i]), want, atol=1e-9)
    # circle radius proportional to mu F_z, force length / radius = sqrt(eta^2)
    fz = a["fz_n"][0]
    np.testing.assert_allclose(fs.circle_radius_m / fs.circle_radius_m[0], fz / fz[0], rtol=1e-9)
    flen = np.hypot(fs.force_m[:, 0], fs.force_m[:, 1])
    np.testing.assert_allclose(flen / fs.circle_radius_m, np.sqrt(a["friction_use"][0]), rtol=1e-9)
    # the body-frame force is W(delta) F_LC: here lateral (y) dominant, pointing left in a left turn
    assert np.all(fs.force_m[:, 1] > 0)
    np.testing.assert_allclose(fs.gamma, [a["gamma0"][0], a["gamma1"][0], a["gamma2"][0]])
    # clamped outside the run
    assert data.frame(-5.0).t_s == a["t_s"][0] and data.frame(1e9).t_s == a["t_s"][-1]


@pytest.fixture(scope="module")
def server():
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv
    srv.stop()


def test_run_scene_builds_and_updates(server):
    a = circle_run(speed_mps=12.0)
    b = circle_run(speed_mps=14.0)
    rs = scene.RunScene(server.scene, prefix="/test")
    rs.show_track(CircleTrack(), key="circle")
    road = rs.handles["road"]
    rs.show_track(CircleTrack(), key="circle")  # same key: kept
    assert rs.handles["road"] is road
    data = scene.PlaybackData(a)
    rs.show_run(data, [scene.PlaybackData(b)])
    for name in ("road", "edges", "line", "compare_line0", "ghost0", "car", "tyres", "rims", "circles", "arrows", "bars"):
        assert name in rs.handles, name
    # the ghost car follows the compared run's pose
    pos, yaw = scene.PlaybackData(b).pose(1.0)
    rs.update_ghosts([(pos, yaw)])
    np.testing.assert_allclose(rs.handles["ghost0"].position[:2], pos[:2], atol=1e-6)
    assert rs.handles["line"].points.shape == (a.n_samples - 1, 2, 3)
    fs = data.frame(1.0)
    with server.atomic():
        rs.update(fs)
    np.testing.assert_allclose(rs.handles["car"].position, fs.position_m, atol=1e-6)
    np.testing.assert_allclose(rs.handles["tyres"].batched_wxyzs, fs.wheel_wxyz, atol=1e-6)
    # torque bars: height proportional to |T|, blue when driving
    sc = rs.handles["bars"].batched_scales
    np.testing.assert_allclose(sc[:, 2] / sc[0, 2], np.abs(fs.torque_nm) / abs(fs.torque_nm[0]), rtol=1e-5)
    assert fs.torque_nm.min() > 0 and np.all(rs.handles["bars"].batched_colors == scene.vertex_rgb(scene.DRIVE_COLOR))
    assert "front" in rs.handles["gamma_label"].text and "%" in rs.handles["gamma_label"].text
    # the label sits ahead of the car, not over it
    assert rs.handles["gamma_label"].position[0] > rs.geom.cog_to_front_m + 1.0
    # circles: 4 wheels x CIRCLE_SEGMENTS segments, at the HUD height
    pts = rs.handles["circles"].points
    assert pts.shape == (4 * scene.CIRCLE_SEGMENTS, 2, 3)
    np.testing.assert_allclose(pts[..., 2], scene.HUD_HEIGHT_M)
    rs.show_track(None, key=None)
    assert "road" not in rs.handles


def _with_faults(traj, faults):
    from core.trajectory import Trajectory

    return Trajectory(samples=dict(traj.samples), scenario={**traj.scenario, "faults": list(faults)}, stats=traj.stats,
                      label=traj.label)


def test_fault_marks_are_where_the_car_was_at_the_fault_time():
    from app.visual import fault_marks, faulted_at

    a = circle_run(speed_mps=12.0)
    t = a["t_s"]
    tf = float(t[40] + 0.3 * (t[41] - t[40]))
    m = fault_marks(_with_faults(a, [f"rl:lost@{tf}", "fr:derated:0.5@1e6", "zz:nonsense@1"]))
    assert [(x.wheel, x.wheel_name, x.text, x.timed) for x in m] == [(2, "rl", "rl:lost", True)]  # after the end: left out
    w = 0.3
    for key, got in (("x_m", m[0].x_m), ("y_m", m[0].y_m), ("s_m", m[0].s_m)):
        assert got == pytest.approx((1 - w) * a[key][40] + w * a[key][41], rel=1e-9)
    assert m[0].label == f"fault rl:lost @ {tf:.2f} s"
    np.testing.assert_array_equal(faulted_at(m, [tf - 1e-6, tf]), [[0, 0, 0, 0], [0, 0, 1, 0]])
    # a minimum-time fault holds for the whole run: from the first sample, not a place on the track
    whole = fault_marks(_with_faults(a, ["fl:lost"]))
    assert [(x.wheel, x.t_s, x.timed) for x in whole] == [(0, float(t[0]), False)]


def test_scene_marks_the_faulted_wheel_from_the_fault_time(server):
    a = circle_run(speed_mps=12.0)
    tf = float(a["t_s"][60])
    data = scene.PlaybackData(_with_faults(a, [f"rl:lost@{tf}"]))
    rs = scene.RunScene(server.scene, prefix="/fault")
    rs.show_track(CircleTrack(), key="circle")
    rs.show_run(data)
    post = rs.handles["fault_post0"].points
    np.testing.assert_allclose(post[0, :, :2], [[data.faults[0].x_m, data.faults[0].y_m]] * 2, atol=1e-5)
    assert rs.handles["fault_label0"].text == data.faults[0].label
    pos = rs.geom.wheel_positions_m

    def ring_radii():
        pts = rs.handles["fault_rings"].points.reshape(4, scene.CIRCLE_SEGMENTS, 2, 3)
        return np.array([np.hypot(*(pts[i, :, 0, :2] - pos[i, :2]).T).max() for i in range(4)])

    before, after = data.frame(tf - 0.05), data.frame(tf + 0.05)
    assert not before.faulted.any() and after.faulted.tolist() == [False, False, True, False]
    with server.atomic():
        rs.update(before)
    np.testing.assert_allclose(ring_radii(), 0.0, atol=1e-6)
    assert not np.any(np.all(rs.handles["bars"].batched_colors == scene.vertex_rgb(scene.FAULT_COLOR), axis=1))
    with server.atomic():
        rs.update(after)
    np.testing.assert_allclose(ring_radii(), [0, 0, scene.FAULT_RING_RADIUS_M, 0], atol=1e-5)
    colors = rs.handles["bars"].batched_colors
    fault = scene.vertex_rgb(scene.FAULT_COLOR)
    assert colors[2].tolist() == fault.tolist() and np.all(colors[[0, 1, 3]] != fault)
    with server.atomic():  # playing back before the fault takes the mark away again
        rs.update(before)
    np.testing.assert_allclose(ring_radii(), 0.0, atol=1e-6)
    # the next run without faults has no post
    rs.show_run(scene.PlaybackData(a))
    assert not [n for n in rs.handles if n.startswith("fault_post")]
    # a minimum-time run's fault (the Scenario tab's "rl:lost"): the ring from the first frame to the
    # last, and no post (it happened nowhere in particular)
    whole = scene.PlaybackData(_with_faults(a, ["rl:lost"]))
    rs.show_run(whole)
    assert not [n for n in rs.handles if n.startswith(("fault_post", "fault_label"))]
    for t in (float(a["t_s"][0]), float(a["t_s"][-1])):
        with server.atomic():
            rs.update(whole.frame(t))
        np.testing.assert_allclose(ring_radii(), [0, 0, scene.FAULT_RING_RADIUS_M, 0], atol=1e-5)
    assert "motor fault" in scene.scene_legend_html()


def test_overlays_built_hidden_are_shown_once_and_meshes_take_the_material(server, monkeypatch):
    """The first screen (app/dashboard/firstscreen.py): a RunScene built with overlays_visible=False
    has every per-wheel overlay hidden (the car itself shown) until show_overlays(); a car rebuilt
    afterwards has them shown; every mesh is sent with the material asked for."""
    sent = spy_scene_messages(monkeypatch, server.scene)
    rs = scene.RunScene(server.scene, prefix="/hidden", material="toon3", overlays_visible=False)
    rs.show_track(CircleTrack(), key="circle")
    rs.show_run(scene.PlaybackData(circle_run(speed_mps=12.0)), [scene.PlaybackData(circle_run(speed_mps=13.0))])
    for name in scene.RunScene.OVERLAYS:
        assert rs.handles[name].visible is False, name
    assert rs.handles["car"].visible and rs.handles["tyres"].visible and rs.handles["road"].visible
    materials = {getattr(m.props, "material", None) for m in sent if hasattr(getattr(m, "props", None), "material")}
    assert materials == {"toon3"}, materials  # body parts, tyres, rims, bars, road, ghost
    with server.atomic():
        rs.update(scene.PlaybackData(circle_run(speed_mps=12.0)).frame(0.5))  # the hidden overlays still follow
    rs.show_overlays()
    for name in scene.RunScene.OVERLAYS:
        assert rs.handles[name].visible is True, name
    rs.set_geometry(carmesh.CarGeometry(track_width_m=1.7))
    assert all(rs.handles[name].visible for name in scene.RunScene.OVERLAYS)
    # the default: shown from the start, viser's standard material
    sent.clear()
    rs2 = scene.RunScene(server.scene, prefix="/shown")
    assert all(rs2.handles[name].visible for name in scene.RunScene.OVERLAYS)
    assert {m.props.material for m in sent if hasattr(getattr(m, "props", None), "material")} == {"standard"}


def test_segment_ribbons_are_flat_quads_of_the_width_along_each_segment():
    rng = np.random.default_rng(3)
    segs = rng.normal(size=(7, 2, 3)) * 10.0
    segs[:, 1, 2] = segs[:, 0, 2]  # on a level
    segs[3, 1] = segs[3, 0]  # a zero-length segment: a degenerate quad, no nan
    v, f = scene.segment_ribbons(segs, 0.4)
    assert v.shape == (28, 3) and f.shape == (14, 3) and np.all(np.isfinite(v)) and f.max() == 27
    q = v.reshape(7, 4, 3)
    for k in range(7):
        a, b = segs[k]
        np.testing.assert_allclose(0.5 * (q[k, 0] + q[k, 3]), a, atol=1e-4)  # the quad's ends straddle the segment's
        np.testing.assert_allclose(0.5 * (q[k, 1] + q[k, 2]), b, atol=1e-4)
        if k == 3:
            np.testing.assert_allclose(q[k], np.repeat(a[None], 4, axis=0), atol=1e-4)
            continue
        across = q[k, 3] - q[k, 0]
        assert np.linalg.norm(across) == pytest.approx(0.4, rel=1e-5)
        assert abs(np.dot(across[:2], (b - a)[:2])) < 1e-3 * np.linalg.norm(b - a)  # square to the segment
        # both triangles face the same way (consistent winding)
        tri = q[k][f[2 * k] - 4 * k], q[k][f[2 * k + 1] - 4 * k]
        n0, n1 = (np.cross(t[1] - t[0], t[2] - t[0])[2] for t in tri)
        assert n0 * n1 > 0


def test_segment_instances_put_the_unit_strip_on_each_segment():
    rng = np.random.default_rng(4)
    segs = rng.normal(size=(6, 2, 3)) * 5.0
    segs[:, 1, 2] = segs[:, 0, 2]
    pos, wxyz, scales = scene.segment_instances(segs)
    v, _ = scene.unit_strip(0.35)
    assert np.ptp(v[:, 1]) == pytest.approx(0.35)
    for k in range(6):
        end = pos[k] + _rot(wxyz[k]) @ (scales[k] * np.array([1.0, 0.0, 0.0]))
        np.testing.assert_allclose(pos[k], segs[k, 0], atol=1e-4)
        np.testing.assert_allclose(end, segs[k, 1], atol=1e-4)


def test_mesh_lines_draw_no_line_shader_and_keep_the_colours(server, monkeypatch):
    """mesh_lines=True (the dashboard's first screen): the road's markings and every racing line are
    meshes in the scene's material, none of viser's line segments; the racing line's strips carry
    the speed colours (each step's mid colour); the ground grid is deferred with the overlays."""
    sent = spy_scene_messages(monkeypatch, server.scene)
    a, b = circle_run(speed_mps=12.0), circle_run(speed_mps=14.0)
    rs = scene.RunScene(server.scene, prefix="/meshlines", material="toon3", overlays_visible=False, mesh_lines=True)
    rs.show_track(CircleTrack(), key="circle")
    data = scene.PlaybackData(a)
    rs.show_run(data, [scene.PlaybackData(b)])
    kinds = {type(m).__name__ for m in sent}
    names = {getattr(m, "name", "") for m in sent}
    line_msgs = [m for m in sent if type(m).__name__ == "LineSegmentsMessage"]
    # only the hidden per-wheel overlays (circles, fault rings) are still viser lines
    assert {m.name for m in line_msgs} == {"/meshlines/car/circles", "/meshlines/car/fault_rings"}, kinds
    for n in ("edges", "centre", "start", "line", "compare_line0"):
        assert f"/meshlines/{n}" in names, n
    line = rs.handles["line"]
    pts, cols = scene.racing_line(a, vmin_mps=float(np.min(a["speed_mps"])), vmax_mps=float(np.max(a["speed_mps"])))
    assert line.batched_positions.shape == (len(pts), 3)
    mid = np.round(0.5 * (cols[:, 0].astype(float) + cols[:, 1])).astype(np.uint8)
    np.testing.assert_array_equal(line.batched_colors, scene.vertex_rgb(mid))
    assert rs.handles["ground"].visible is False
    rs.show_overlays()
    assert rs.handles["ground"].visible is True
    # the hidden preview toggle still covers the meshes
    rs.set_run_visible(False)
    assert not rs.handles["line"].visible and not rs.handles["compare_line0"].visible


def test_vertex_colours_are_sent_linear_as_viser_reads_them(server):
    """viser reads per-vertex and per-instance colours as linear RGB (a mesh's single colour as sRGB):
    vertex_rgb applies the sRGB transfer function, and every such colour the scene sends goes
    through it (tyres, rims, circles, arrows, bars, the racing line)."""
    np.testing.assert_array_equal(scene.vertex_rgb([[0, 10, 128], [188, 230, 255]]), [[0, 1, 55], [128, 202, 255]])
    c = np.arange(256)
    assert np.all(np.diff(scene.vertex_rgb(c).astype(int)) >= 0)  # monotone, ends fixed
    rs = scene.RunScene(server.scene, prefix="/lin")
    rs.show_track(CircleTrack(), key="circle")
    a = circle_run(speed_mps=12.0)
    data = scene.PlaybackData(a)
    rs.show_run(data)
    fs = data.frame(1.0)
    with server.atomic():
        rs.update(fs)
    g = carmesh.wheel_parts(rs.geom)
    np.testing.assert_array_equal(np.asarray(rs.handles["tyres"].batched_colors).reshape(-1, 3)[0], scene.vertex_rgb(g[0].color))
    np.testing.assert_array_equal(rs.handles["bars"].batched_colors, scene.vertex_rgb(rs._bar_colors(fs.torque_nm, fs.faulted)))
    np.testing.assert_array_equal(rs.handles["arrows"].colors if hasattr(rs.handles["arrows"], "colors") else
                                  rs.handles["arrows"].batched_colors, scene.vertex_rgb(scene.utilisation_colors(fs.friction_use)))
    pts, cols = scene.racing_line(a, vmin_mps=float(np.min(a["speed_mps"])), vmax_mps=float(np.max(a["speed_mps"])))
    np.testing.assert_array_equal(rs.handles["line"].colors, scene.vertex_rgb(cols))


def _screen(points, cam, look):
    """Perspective screen coordinates (x right, y up; tan of the angle off the view axis)."""
    fwd = np.asarray(look, float) - cam
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.atleast_2d(points) - cam
    depth = d @ fwd
    return np.stack([d @ right / depth, d @ up / depth], axis=1)


def _in_view(points, pos, look, fov_v, aspect) -> np.ndarray:
    """:func:`_screen` normalised to a view of vertical angle ``fov_v`` and ``aspect`` (inside: |x|, |y| < 1)."""
    d = np.atleast_2d(points) - pos
    assert np.all(d @ (np.asarray(look, float) - pos) > 0), "every point in front of the camera"
    sc = _screen(points, pos, look)
    t = np.tan(fov_v / 2)
    return np.stack([sc[:, 0] / (t * aspect), sc[:, 1] / t], axis=1)


@pytest.mark.parametrize("name", ["hairpin", "corner-90", "l90", "dlc", "norisring", "monaco-last900"])
def test_a_track_preview_shows_the_whole_track_on_any_canvas(name):
    """Every point of a previewed track's road lies inside the view, with a margin, for viser's
    75-degree camera on the dashboard's tall canvas between its panels, a wide one and a square
    one; the former framing (a distance from the larger of the track's extents) cut corner-90's
    end off on the tall canvas (a screenshot of 2026-12-25)."""
    from core.track import load_track, road_edges

    track = load_track(name)
    left, right = road_edges(track)
    pts = np.concatenate([left, right])
    pts = np.column_stack([pts, np.zeros(len(pts))])
    fov = np.radians(75.0)
    worst = 0.0
    for w, h in ((730, 1000), (1600, 900), (800, 800), (0, 0)):
        pos, look = scene.preview_camera(track.x_m, track.y_m, fov, w, h)
        uv = _in_view(pts, pos, look, fov, w / h if w and h else 1.0)
        worst = max(worst, float(np.max(np.abs(uv))))
        assert np.max(np.abs(uv)) < 1.0, (name, w, h)
    assert worst > 0.3  # and not a speck in the middle of the view
    if name == "corner-90":  # the former framing, on the tall canvas
        c = np.array([float(np.mean(track.x_m)), float(np.mean(track.y_m)), 0.0])
        span = float(max(np.ptp(track.x_m), np.ptp(track.y_m), 20.0))
        uv = _in_view(pts, c + np.array([-0.3 * span, -0.6 * span, 0.8 * span]), c, fov, 730 / 1000)
        assert np.max(np.abs(uv)) > 1.0


def test_torque_share_label_is_never_drawn_over_the_car():
    """From the follow camera the label 2.2 m ahead of the front axle lay behind the car's body on
    the screen (found by a user walkthrough); now it is seen above the car's roof and its friction
    circles, and from any other camera its text runs away from the car."""
    geom = carmesh.CarGeometry()
    body = np.concatenate([p.vertices for p in carmesh.body_parts(geom)])
    pos = geom.wheel_positions_m
    # the friction circles float at the HUD height around each wheel (front and back ends of each)
    hud = np.array([[x + dx, y, scene.HUD_HEIGHT_M] for x, y in pos[:, :2] for dx in (-0.7, 0.7)])
    label = np.array([float(np.max(pos[:, 0])) + scene.LABEL_AHEAD_M, 0.0, 0.1])
    fs = type("FS", (), {"position_m": np.zeros(3), "yaw_rad": 0.0})()
    cam, look = scene.follow_camera(fs, 0.0)
    car_xy = _screen(np.concatenate([body, hud]), cam, look)
    lab_xy = _screen(label, cam, look)[0]
    # the label's point is above the highest point of the car and its circles on the screen, by
    # more than half a line of text (0.8 x 16 px over a 720 px high view of 75 degrees: 0.012)
    assert lab_xy[1] - car_xy[:, 1].max() > 0.012
    assert abs(lab_xy[1]) < np.tan(np.radians(37.5))  # and in the view
    # seen from behind, the anchor is kept (no flicker while the car weaves)
    assert scene.label_anchor(fs.position_m, label, cam, look, "center-right") == "center-right"
    # from the default free camera, whatever the car's heading, the text runs away from the car
    cam = np.array([-40.0, -60.0, 45.0])
    for yaw in np.radians(np.arange(0, 360, 15)):
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        car_w = np.concatenate([body, hud]) @ rot.T
        lab_w = rot @ label
        anchor = scene.label_anchor(np.zeros(3), lab_w, cam, np.zeros(3))
        car_xy = _screen(car_w, cam, np.zeros(3))
        lx, ly = _screen(lab_w, cam, np.zeros(3))[0]
        # the text's box on the screen (a long label: 0.3 wide, half a line 0.012 high) misses the car's
        x0, x1 = (lx, lx + 0.3) if anchor == "center-left" else (lx - 0.3, lx)
        (cx0, cy0), (cx1, cy1) = car_xy.min(0), car_xy.max(0)  # the car's box on the screen
        assert x1 < cx0 or x0 > cx1 or ly - 0.012 > cy1 or ly + 0.012 < cy0, (np.degrees(yaw), anchor)


def test_run_scene_faces_its_label(server):
    from helpers import circle_trajectory

    rs = scene.RunScene(server.scene)
    rs.show_run(scene.PlaybackData(circle_trajectory()), [])
    fs = scene.PlaybackData(circle_trajectory()).frame(0.5)
    h = rs.handles["gamma_label"]
    assert h.position[0] == pytest.approx(float(np.max(rs.geom.wheel_positions_m[:, 0])) + scene.LABEL_AHEAD_M)
    c, s = np.cos(fs.yaw_rad), np.sin(fs.yaw_rad)
    left = np.array([-s, c, 0.0])
    # a camera to the car's left looking at it: the label (ahead) is on the screen's left
    rs.face_label(fs, np.asarray(fs.position_m) + 30.0 * left + np.array([0, 0, 10.0]), fs.position_m)
    assert h.anchor == "center-right"
    rs.face_label(fs, np.asarray(fs.position_m) - 30.0 * left + np.array([0, 0, 10.0]), fs.position_m)
    assert h.anchor == "center-left"
