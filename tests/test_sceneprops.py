"""``app.sceneprops`` against viser's setters, on the server and on the wire.

Pairs of identical scene nodes on a real viser server on 127.0.0.1 with a websocket client: one of
each pair is changed with viser's property and pose setters, the other with ``set_props`` /
``set_pose``. The server-side values and dtypes must agree after every change, the last value of
each property the client receives must agree, unchanged values must send nothing, and the helpers
must queue one message per node where the setters queue one per property.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from tests.helpers import free_port
from tests.helpers import viser_received as _received
from tests.helpers import viser_send as _send

viser = pytest.importorskip("viser")


@pytest.fixture()
def scene_and_ws():
    from viser import _messages
    from websockets.sync.client import connect

    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10,
                     max_size=None) as ws:
            _send(ws, _messages.ViewerCameraMessage(  # a browser reports its camera first
                wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, -2.0, 10.0), fov=1.0, near=0.1, far=1000.0,
                image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))
            end = time.monotonic() + 20
            while time.monotonic() < end and not server.get_clients():
                _received(ws, 0.05)
            assert server.get_clients(), "the client connected"
            _received(ws)
            yield server, ws
    finally:
        server.stop()


def _nodes(scene, prefix: str) -> dict:
    rng = np.random.default_rng(0)
    seg = rng.normal(size=(6, 2, 3)).astype(np.float32)
    cube = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 1, 2], [0, 1, 3]], np.uint32)
    return {
        "lines": scene.add_line_segments(f"{prefix}/lines", seg, (255, 0, 0), thickness=2.0),
        "arrows": scene.add_arrows(f"{prefix}/arrows", seg[:4], (0, 255, 0)),
        "bars": scene.add_batched_meshes_simple(
            f"{prefix}/bars", cube, faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (4, 1)),
            batched_positions=np.zeros((4, 3)), batched_scales=np.ones((4, 3)), batched_colors=np.zeros((4, 3), np.uint8)),
        "box": scene.add_box(f"{prefix}/box", color=(10, 20, 30), dimensions=(1.0, 2.0, 3.0)),
    }


def _changes(k: int) -> dict:
    rng = np.random.default_rng(k)
    seg = rng.normal(size=(6, 2, 3))  # float64 in, float32 stored
    return {
        "lines": {"points": seg, "colors": rng.uniform(0, 1, size=(6, 2, 3)) if k % 2 else
                  rng.integers(0, 400, size=(6, 2, 3))},  # floats in [0, 1] and integers clipped to 255
        "arrows": {"points": seg[:4], "colors": rng.integers(0, 255, size=(4, 3)).astype(np.uint8)},
        "bars": {"batched_positions": rng.normal(size=(4, 3)), "batched_scales": rng.uniform(0.1, 2, size=(4, 3)),
                 "batched_colors": rng.integers(0, 255, size=(4, 3)).astype(np.uint8)},
    }


def _pose(k: int) -> tuple[tuple, np.ndarray]:
    q = np.array([np.cos(0.3 * k), 0.0, 0.0, np.sin(0.3 * k)])
    return (float(k), -2.0 * k, 0.45), q


def _last_update(msgs: list[dict], node: str, prop: str):
    vals = [m["updates"][prop] for m in msgs if m.get("type") == "SceneNodeUpdateMessage" and m["name"] == node
            and prop in m["updates"]]
    return vals[-1] if vals else None


def _last_pose(msgs: list[dict], node: str, kind: str, field: str):
    vals = [tuple(m[field]) for m in msgs if m.get("type") == kind and m["name"] == node]
    return vals[-1] if vals else None


def test_set_props_and_set_pose_end_where_visers_setters_end(scene_and_ws, monkeypatch):
    from app.sceneprops import set_pose, set_props

    server, ws = scene_and_ws
    a, b = _nodes(server.scene, "/a"), _nodes(server.scene, "/b")
    _received(ws)
    queued: list = []
    real = server.scene._websock_interface.queue_message
    monkeypatch.setattr(server.scene._websock_interface, "queue_message", lambda m: (queued.append(m), real(m))[1])
    counts = {"a": 0, "b": 0}
    for k in range(1, 5):
        for node, props in _changes(k).items():
            for name, value in props.items():
                setattr(a[node], name, value)
            assert set_props(b[node], **props)
        pos, q = _pose(k)
        a["box"].position, a["box"].wxyz = pos, q
        set_pose(b["box"], pos, q)
        counts["a"] += sum(m.name.startswith("/a/") for m in queued)
        counts["b"] += sum(m.name.startswith("/b/") for m in queued)
        queued.clear()
        for node in ("lines", "arrows", "bars"):
            for name in _changes(k)[node]:
                va, vb = getattr(a[node], name), getattr(b[node], name)
                assert va.dtype == vb.dtype, (node, name)
                np.testing.assert_array_equal(va, vb, err_msg=f"{node}.{name}")
        np.testing.assert_array_equal(a["box"].position, b["box"].position)
        np.testing.assert_array_equal(a["box"].wxyz, b["box"].wxyz)
        got = _received(ws)
        for node in ("lines", "arrows", "bars"):
            for name in _changes(k)[node]:
                wa, wb = _last_update(got, f"/a/{node}", name), _last_update(got, f"/b/{node}", name)
                assert wa is not None and wb is not None, (node, name)
                np.testing.assert_array_equal(wa, wb, err_msg=f"{node}.{name} on the wire")
                np.testing.assert_array_equal(wb, getattr(b[node], name).ravel())
        for kind, field in (("SetPositionMessage", "position"), ("SetOrientationMessage", "wxyz")):
            pa, pb = _last_pose(got, "/a/box", kind, field), _last_pose(got, "/b/box", kind, field)
            assert pa is not None and pa == pb, kind
    # per frame: 7 property messages + 2 pose messages from the setters, 3 + 2 from the helpers
    assert counts == {"a": 4 * 9, "b": 4 * 5}


def test_unchanged_values_send_nothing(scene_and_ws):
    from app.sceneprops import set_pose, set_props

    server, ws = scene_and_ws
    b = _nodes(server.scene, "/b")
    props = _changes(1)["lines"]
    pos, q = _pose(1)
    assert set_props(b["lines"], **props)
    set_pose(b["box"], pos, q)
    _received(ws)
    assert not set_props(b["lines"], **props)
    assert not set_props(b["lines"], points=b["lines"].points + 0.0)  # equal values, a new array
    set_pose(b["box"], np.array(pos) + 1e-9, q)  # within np.allclose's tolerance, as viser
    got = [m for m in _received(ws) if m.get("name", "").startswith("/b/")]
    assert got == []
    # only the changed property of a node is sent
    new = props["points"] + 1.0
    assert set_props(b["lines"], points=new, colors=props["colors"])
    got = [m for m in _received(ws) if m.get("type") == "SceneNodeUpdateMessage" and m["name"] == "/b/lines"]
    assert len(got) == 1 and set(got[0]["updates"]) == {"points"}


def test_shape_change_and_removed_node_and_bad_arguments(scene_and_ws):
    from app.sceneprops import set_pose, set_props

    server, _ = scene_and_ws
    a, b = _nodes(server.scene, "/a"), _nodes(server.scene, "/b")
    longer = np.random.default_rng(3).normal(size=(9, 2, 3))
    a["lines"].points = longer
    set_props(b["lines"], points=longer)
    assert b["lines"].points.shape == (9, 2, 3) and b["lines"].points.dtype == np.float32
    np.testing.assert_array_equal(a["lines"].points, b["lines"].points)
    longer[0, 0, 0] = 99.0  # the caller's array is not kept by reference
    assert b["lines"].points[0, 0, 0] != 99.0
    with pytest.raises(AttributeError, match="no property 'nonsense'"):
        set_props(b["lines"], nonsense=np.zeros(3))
    with pytest.raises(TypeError, match="not an array property"):
        set_props(b["lines"], thickness=np.array(3.0))
    with pytest.raises(TypeError, match="must be a numpy array"):
        set_props(b["bars"], batched_scales=[[1.0, 1.0, 1.0]] * 4)
    before = b["box"].position.copy()
    for bad in ((np.nan, 0.0, 0.0), (1.0, 2.0), (1.0, 2.0, np.inf)):
        with pytest.raises(ValueError, match="finite values"):
            set_pose(b["box"], bad, None)
    with pytest.raises(ValueError):  # a bad orientation leaves the good position unapplied too
        set_pose(b["box"], (5.0, 5.0, 5.0), (1.0, 0.0, 0.0))
    np.testing.assert_array_equal(b["box"].position, before)
    b["lines"].remove()
    b["box"].remove()
    with pytest.raises(RuntimeError, match="removed"):
        set_props(b["lines"], points=longer)
    with pytest.raises(RuntimeError, match="removed"):
        set_pose(b["box"], (0.0, 0.0, 0.0))
