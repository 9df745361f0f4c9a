"""The follow camera's one-step move (``app.dashboard.browser.move_camera``) against viser's setters.

Two websocket clients of a real viser server on 127.0.0.1 report the same camera; one camera is
moved with viser's ``position`` and ``look_at`` setters, the other with ``move_camera``. The
server-side state and the last position and look-at point each browser receives must agree; a
non-finite point or a look-at point on the camera is refused and leaves the camera as it was.
With a fake browser on a dashboard's websocket: the follow camera after viser's client reset its
view, and the time box and readout after a pause.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from tests.helpers import free_port
from tests.helpers import viser_received as _received
from tests.helpers import viser_send as _send

viser = pytest.importorskip("viser")


def _last(msgs: list[dict], kind: str, field: str):
    vals = [m[field] for m in msgs if m.get("type") == kind]
    return None if not vals else tuple(vals[-1])


@pytest.fixture()
def two_cameras():
    from viser import _messages
    from websockets.sync.client import connect

    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    report = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, -2.0, 10.0), fov=1.0, near=0.1,
                                           far=1000.0, image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0),
                                           up_direction=(0.0, 0.0, 1.0))
    url, proto = f"ws://127.0.0.1:{port}", [f"viser-v{viser.__version__}"]
    try:
        with connect(url, subprotocols=proto, open_timeout=10, max_size=None) as a, \
                connect(url, subprotocols=proto, open_timeout=10, max_size=None) as b:
            for ws in (a, b):
                _send(ws, report)
            end = time.monotonic() + 20
            clients = {}
            while time.monotonic() < end and len(clients) < 2:
                _received(a, 0.05), _received(b, 0.05)
                clients = {k: c for k, c in server.get_clients().items() if c.camera._state.update_timestamp != 0.0}
            assert len(clients) == 2, "both clients reported their camera"
            ca, cb = (clients[k] for k in sorted(clients))
            _received(a), _received(b)  # drain the initial messages
            yield (ca.camera, a), (cb.camera, b)
    finally:
        server.stop()


def test_move_camera_ends_where_viasers_setters_end(two_cameras, monkeypatch):
    from app.dashboard.browser import move_camera

    (cam_v, ws_v), (cam_m, ws_m) = two_cameras
    queued: list[list] = [[], []]
    for cam, q in zip((cam_v, cam_m), queued):
        conn = cam._state.client._websock_connection
        real = conn.queue_message
        monkeypatch.setattr(conn, "queue_message", lambda msg, real=real, q=q: (q.append(msg), real(msg))[1])
    for pos, look in [((5.0, 3.0, 4.0), (20.0, -1.0, 0.5)), ((-12.5, 40.0, 2.2), (-10.0, 36.0, 0.3))]:
        cam_v.position = pos
        cam_v.look_at = look
        move_camera(cam_m, pos, look)
        for name in ("position", "look_at", "wxyz"):
            np.testing.assert_allclose(getattr(cam_m._state, name), getattr(cam_v._state, name), atol=1e-12,
                                       err_msg=name)
        got_v, got_m = _received(ws_v), _received(ws_m)
        for kind, field in (("SetCameraPositionMessage", "position"), ("SetCameraLookAtMessage", "look_at")):
            assert _last(got_m, kind, field) == pytest.approx(pos if field == "position" else look)
            assert _last(got_m, kind, field) == pytest.approx(_last(got_v, kind, field))
    # fewer messages queued than viser's pair (whose position setter moves the look-at point along)
    assert [len(q) for q in queued] == [6, 4]


def test_move_camera_refuses_bad_points_and_changes_nothing(two_cameras):
    from app.dashboard.browser import move_camera

    _, (cam, ws) = two_cameras
    move_camera(cam, (5.0, 3.0, 4.0), (20.0, -1.0, 0.5))
    _received(ws)
    before = {n: np.array(getattr(cam._state, n)) for n in ("position", "look_at", "wxyz")}
    for pos, look in [((np.nan, 0.0, 1.0), (0.0, 0.0, 0.0)), ((1.0, 2.0, 3.0), (1.0, 2.0, np.inf)),
                      ((1.0, 2.0, 3.0), (1.0, 2.0, 3.0)), ((1.0, 2.0), (0.0, 0.0, 0.0))]:
        with pytest.raises(ValueError):
            move_camera(cam, pos, look)
        for n, v in before.items():
            np.testing.assert_array_equal(getattr(cam._state, n), v)
    assert not [m for m in _received(ws) if m.get("type", "").startswith("SetCamera")]


def test_move_camera_before_the_browser_reported_is_refused():
    from app.dashboard.browser import move_camera

    class _State:
        update_timestamp = 0.0

    class _Cam:
        _state = _State()

    with pytest.raises(ValueError, match="not reported"):
        move_camera(_Cam(), (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))


def test_a_track_preview_looks_at_the_tracks_centre():
    """The preview of a newly picked track frames it from above, looking at the centre of its
    bounding box (viser's position setter after the look-at point had moved that point along,
    off the track)."""
    from viser import _messages
    from websockets.sync.client import connect

    from app.dashboard import Dashboard
    from core.track import load_track

    dash = Dashboard(port=free_port(), example="none", cache_dir=None, verbose=False)
    try:
        report = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(300.0, -200.0, 90.0), fov=1.0,
                                               near=0.1, far=1000.0, image_height=600, image_width=800,
                                               look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
        url = f"ws://127.0.0.1:{dash.port}"
        with connect(url, origin=f"http://127.0.0.1:{dash.port}", subprotocols=[f"viser-v{viser.__version__}"],
                     open_timeout=10, max_size=None) as ws:
            _send(ws, report)
            end = time.monotonic() + 60
            while time.monotonic() < end and not dash.sessions:
                _received(ws, 0.05)
            assert dash.sessions, "a session was built for the browser"
            sess = next(iter(dash.sessions.values()))
            track = load_track("hairpin")
            sess.preview_track(track)
            cam = sess.client.camera._state
            centre = np.array([0.5 * (np.min(track.x_m) + np.max(track.x_m)), 0.5 * (np.min(track.y_m) + np.max(track.y_m)), 0.0])
            np.testing.assert_allclose(cam.look_at, centre, atol=1e-9)
            assert cam.position[2] > 0 and sess.camera_mode == "free"
            look = _last(_received(ws, 0.5), "SetCameraLookAtMessage", "look_at")
            assert look == pytest.approx(tuple(centre))
    finally:
        dash.stop()


def test_a_follow_camera_reset_to_viasers_initial_camera_goes_back_behind_the_car():
    """viser's client can reset its camera to the server's initial pose after the session's first
    follow-camera move (its initial-camera setter running late in a cold start: the camera then
    overlooked the track while the Camera box said "follow"). A browser that reports the initial
    pose in a follow camera gets the follow pose again; one that reports any other pose (an orbit
    while paused) keeps it."""
    from viser import _messages
    from websockets.sync.client import connect

    from app.dashboard import Dashboard

    dash = Dashboard(port=free_port(), cache_dir=None, verbose=False)  # the bundled hairpin runs

    def report(position, look_at):
        return _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=tuple(position), fov=1.0, near=0.1,
                                             far=1000.0, image_height=600, image_width=800, look_at=tuple(look_at),
                                             up_direction=(0.0, 0.0, 1.0))

    def follow_pose_sent(ws, within_s):
        end = time.monotonic() + within_s
        while time.monotonic() < end:
            pos = _last(_received(ws, 0.1), "SetCameraPositionMessage", "position")
            if pos is not None:
                return pos
        return None

    try:
        init = dash.server.initial_camera
        url = f"ws://127.0.0.1:{dash.port}"
        with connect(url, origin=f"http://127.0.0.1:{dash.port}", subprotocols=[f"viser-v{viser.__version__}"],
                     open_timeout=10, max_size=None) as ws:
            _send(ws, report((300.0, -200.0, 90.0), (0.0, 0.0, 0.0)))
            first = follow_pose_sent(ws, 60)
            assert first is not None, "the session put the follow camera behind the car"
            sess = next(iter(dash.sessions.values()))
            assert sess.camera_mode == "follow"
            _send(ws, report(first, (0.0, 0.0, 0.0)))  # the browser followed
            assert follow_pose_sent(ws, 1.0) is None
            # the browser resets to the initial camera: the follow pose is sent again
            _send(ws, report(init.position, init.look_at))
            again = follow_pose_sent(ws, 5.0)
            assert again == pytest.approx(first)
            # an orbit while paused (any other pose) is left alone
            _send(ws, report((again[0] + 5.0, again[1] - 3.0, again[2] + 2.0), (0.0, 0.0, 0.0)))
            assert follow_pose_sent(ws, 1.0) is None
    finally:
        dash.stop()


def test_pause_leaves_the_time_box_and_the_readout_at_the_time_shown():
    """While playing, the time box and the readout follow the car every 0.1 and 0.12 s; paused, both
    say the time the car and the plots' cursor stopped at (they had stayed up to 0.1 s behind:
    3.97 s in the box, t 4.03 s in the readout, in a screenshot of 2026-12-25)."""
    from viser import _messages
    from websockets.sync.client import connect

    from app.dashboard import Dashboard

    dash = Dashboard(port=free_port(), cache_dir=None, verbose=False)  # the bundled hairpin runs
    report = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(300.0, -200.0, 90.0), fov=1.0,
                                           near=0.1, far=1000.0, image_height=600, image_width=800,
                                           look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
    try:
        url = f"ws://127.0.0.1:{dash.port}"
        with connect(url, origin=f"http://127.0.0.1:{dash.port}", subprotocols=[f"viser-v{viser.__version__}"],
                     open_timeout=10, max_size=None) as ws:
            _send(ws, report)
            end = time.monotonic() + 60
            while time.monotonic() < end and not (dash.sessions and next(iter(dash.sessions.values())).run):
                _received(ws, 0.05)
            sess = next(iter(dash.sessions.values()))
            for play_s in (0.37, 0.61, 0.93):
                sess.toggle_play()
                _received(ws, play_s)
                sess.toggle_play()
                assert not sess.playing and 0 < sess.t < sess.run.data.t1
                assert sess.w_time.value == pytest.approx(round(sess.t, 2), abs=1e-9)
                assert f"t {sess.t:.2f} s" in sess.w_readout.content
                _received(ws, 0.2)
                assert sess.w_time.value == pytest.approx(round(sess.t, 2), abs=1e-9)  # and stay there
    finally:
        dash.stop()


def test_the_orientation_is_viasers_on_every_branch():
    """``_look_at_wxyz`` against viser's ``CameraHandle._update_wxyz`` over random poses (all four
    branches of the matrix conversion); viser's degenerate cases are left to viser (None)."""
    from types import SimpleNamespace

    from viser._viser import CameraHandle

    from app.dashboard.browser import _look_at_wxyz

    rng = np.random.default_rng(3)
    branches = set()
    for _ in range(4000):
        pos, look = rng.normal(size=3) * 20, rng.normal(size=3) * 20
        up = rng.normal(size=3) if rng.random() < 0.5 else np.array([0.0, 0.0, 1.0])
        cam = SimpleNamespace(_state=SimpleNamespace(position=pos, look_at=look, up_direction=up,
                                                     wxyz=np.array([1.0, 0.0, 0.0, 0.0])))
        CameraHandle._update_wxyz(cam)
        got = _look_at_wxyz(pos, look, up)
        np.testing.assert_allclose(got, cam._state.wxyz, atol=1e-12)
        branches.add(int(np.argmax(np.abs(got))))  # the branch taken has the largest component
    assert branches == {0, 1, 2, 3}
    assert _look_at_wxyz(np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.0])) is None  # look-at on the camera
    assert _look_at_wxyz(np.zeros(3), np.array([0.0, 0.0, -5.0]), np.array([0.0, 0.0, 1.0])) is None  # up along the view
    assert _look_at_wxyz(np.zeros(3), np.ones(3), np.array([np.nan, 0.0, 1.0])) is None
