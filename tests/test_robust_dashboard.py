"""The dashboard answers only its own page (issue #15, Deliver 3): Origin and Host checks on
HTTP and websocket requests, security headers, the upload limit while receiving, Rerun viewers
on loopback only, upload names, no raw exception texts."""
from __future__ import annotations

import time
import urllib.error
import urllib.request

import pytest
from helpers import free_port

from app.dashboard.guard import (
    SECURITY_HEADERS,
    GuardError,
    OriginPolicy,
    check_rerun_url,
    limit_uploads,
    upload_file_name,
    user_message,
)


# -- the policy -------------------------------------------------------------------------------
@pytest.mark.parametrize("host, origin, ok", [
    ("127.0.0.1:8080", None, True),                       # no Origin: not a page of another origin
    ("127.0.0.1:8080", "http://127.0.0.1:8080", True),    # our own page
    ("localhost:8080", "http://localhost:8080", True),
    ("[::1]:8080", "http://[::1]:8080", True),
    ("192.168.1.20:8080", "http://192.168.1.20:8080", True),  # served on 0.0.0.0, opened by IP
    ("127.0.0.1:8080", "http://evil.example", False),     # another page in the same browser
    ("127.0.0.1:8080", "http://127.0.0.1:9999", False),   # another port is another origin
    ("127.0.0.1:8080", "https://127.0.0.1:8080", True),   # same host and port (a TLS proxy in front)
    ("127.0.0.1:8080", "null", False),                    # sandboxed iframe / file: page
    ("evil.example:8080", "http://evil.example:8080", False),  # DNS rebinding: a foreign name
    ("", None, False),
    ("127.0.0.1:80x", None, False),
])
def test_origin_and_host_policy(host, origin, ok):
    assert (OriginPolicy(host_names=("lab-box",)).refusal(host, origin) is None) == ok


def test_allow_list_for_a_reverse_proxy():
    pol = OriginPolicy(allowed_origins=("https://lab.example.com",), host_names=("lab-box",))
    assert pol.refusal("lab.example.com", "https://lab.example.com") is None
    assert pol.refusal("127.0.0.1:8080", "https://lab.example.com:443") is None
    assert pol.refusal("lab.example.com", "https://other.example.com") is not None
    with pytest.raises(GuardError):
        OriginPolicy(allowed_origins=("lab.example.com/path",))


def test_rerun_viewers_only_on_loopback():
    check_rerun_url("rerun+http://127.0.0.1:9876/proxy", allow_remote=False)
    check_rerun_url("rerun+http://localhost:9876/proxy", allow_remote=False)
    check_rerun_url("rerun+http://[::1]:9876/proxy", allow_remote=False)
    for url in ("rerun+http://10.0.0.5:9876/proxy", "rerun+http://169.254.169.254/proxy",
                "rerun+http://example.com:9876/proxy"):
        with pytest.raises(GuardError, match="only loopback"):
            check_rerun_url(url, allow_remote=False)
        check_rerun_url(url, allow_remote=True)


def test_upload_names_keep_their_suffix():
    long = "x" * 300 + ".csv"
    name = upload_file_name(long)
    assert name.endswith(".csv") and len(name) <= 80
    assert upload_file_name("../../etc/passwd") == "etc_passwd"
    assert upload_file_name("Monza circuit (v2).GEOJSON") == "Monza_circuit_v2_.geojson"
    assert upload_file_name("") == "track"


def test_gui_shows_project_errors_but_not_raw_exception_texts():
    from core.track import TrackError

    assert user_message(TrackError("x.csv: line 3: not a number")) == "x.csv: line 3: not a number"
    msg = user_message(KeyError("/home/user/secret/path"))
    assert "secret" not in msg and "server log" in msg


def test_upload_limit_drops_a_transfer_while_it_arrives():
    """Against viser's own upload state: the start of an oversized file and the part that
    crosses the limit both discard the buffer at once."""
    from types import SimpleNamespace

    from viser import _messages

    handlers: dict = {}
    states: dict = {}
    iface = SimpleNamespace(register_handler=lambda cls, cb: handlers.setdefault(cls, []).append(cb))
    server = SimpleNamespace(gui=SimpleNamespace(_current_file_upload_states=states, _websock_interface=iface))
    refused = []
    limit_uploads(server, 1000, lambda cid, name, size: refused.append((cid, name, size)))
    states["big"] = {"filename": "big.csv", "transferred_bytes": 0}
    start = _messages.FileTransferStartUpload(source_component_uuid="u", transfer_uuid="big", filename="big.csv",
                                              mime_type="text/csv", part_count=100, size_bytes=25_000_000)
    for cb in handlers[_messages.FileTransferStartUpload]:
        cb(7, start)
    assert "big" not in states and refused == [(7, "big.csv", 25_000_000)]
    # a client that declares a small file and sends more
    states["liar"] = {"filename": "liar.csv", "transferred_bytes": 1500}
    part = _messages.FileTransferPart(source_component_uuid="u", transfer_uuid="liar", part=0, part_index=3,
                                      content=b"x") if "part" in _messages.FileTransferPart.__annotations__ else \
        _messages.FileTransferPart(source_component_uuid="u", transfer_uuid="liar", part_index=3, content=b"x")
    for cb in handlers[_messages.FileTransferPart]:
        cb(8, part)
    assert "liar" not in states and refused[-1] == (8, "liar.csv", 1500)


# -- a real server ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dash():
    from app.dashboard import Dashboard

    d = Dashboard(port=free_port(), example="none", cache_dir=None, verbose=False)
    yield d
    d.stop()


def _get(url: str, headers: dict | None = None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def test_page_has_security_headers_and_foreign_hosts_are_refused(dash):
    base = f"http://127.0.0.1:{dash.port}/"
    status, headers, body = _get(base)
    assert status == 200 and b"<html" in body.lower()
    for k, v in SECURITY_HEADERS.items():
        assert headers.get(k) == v
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    status, headers, body = _get(base, {"Host": f"evil.example:{dash.port}"})
    assert status == 403 and b"Host" in body and headers.get("X-Frame-Options") == "DENY"
    status, _, _ = _get(base, {"Origin": "http://evil.example"})
    assert status == 403


def test_websocket_refuses_a_foreign_origin_and_accepts_our_page(dash):
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{dash.port}"
    proto = [f"viser-v{viser.__version__}"]
    with pytest.raises(InvalidStatus) as ei:
        connect(url, origin="http://evil.example", subprotocols=proto, open_timeout=10)
    assert ei.value.response.status_code == 403
    with connect(url, origin=f"http://127.0.0.1:{dash.port}", subprotocols=proto, open_timeout=10) as ws:
        first = ws.recv(timeout=20)  # the server talks to our page
        assert first


def test_upload_handlers_run_after_viasers(dash):
    from viser import _messages

    hs = dash.server.gui._websock_interface._incoming_handlers
    for cls in (_messages.FileTransferStartUpload, _messages.FileTransferPart):
        assert len(hs[cls]) >= 2 and hs[cls][-1].__qualname__.startswith("limit_uploads")


def _send(ws, message) -> None:
    import msgspec

    ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))


@pytest.mark.parametrize("how", ["declared", "sent"])
def test_an_oversized_upload_ends_the_connection_at_once(dash, how):
    """A client that bypasses the page's size check: the server drops the transfer and closes the
    websocket (1009) on the start message (declared size over the limit) or on the first part past
    the limit, so the rest of the file is never read; other browsers keep their connection."""
    import viser
    from viser import _messages
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from app.dashboard.guard import CLOSE_MESSAGE_TOO_BIG
    from app.dashboard.tabs.scenario import MAX_UPLOAD_BYTES, ScenarioTab

    url, origin = f"ws://127.0.0.1:{dash.port}", f"http://127.0.0.1:{dash.port}"
    proto = [f"viser-v{viser.__version__}"]
    camera = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 10.0), fov=1.0, near=0.1,
                                           far=1000.0, image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0),
                                           up_direction=(0.0, 0.0, 1.0))
    before = set(dash.sessions)
    with connect(url, origin=origin, subprotocols=proto, open_timeout=10, max_size=None) as other, \
            connect(url, origin=origin, subprotocols=proto, open_timeout=10, max_size=None) as ws:
        for c in (other, ws):
            _send(c, camera)  # viser starts a session at the browser's first camera report
        end = time.monotonic() + 60
        tab = None
        while time.monotonic() < end:  # both sessions built (their upload buttons exist)
            for c in (other, ws):
                try:
                    while True:
                        c.recv(timeout=0.01)
                except TimeoutError:
                    pass
            new = sorted(set(dash.sessions) - before)
            tabs = [dash.sessions[k].tab(ScenarioTab) for k in new]
            if len(new) == 2 and all(t is not None and hasattr(t, "w_upload") for t in tabs):
                tab = tabs[-1]
                break
        assert tab is not None, "the two sessions were built"
        button = tab.w_upload._impl.uuid
        client = dash.server.get_clients()[max(set(dash.sessions) - before)]
        hs = client.gui._websock_interface._incoming_handlers  # this browser's GUI: the limit after viser's own
        for cls in (_messages.FileTransferStartUpload, _messages.FileTransferPart):
            assert hs[cls][-1].__qualname__.startswith("limit_uploads")
        part = 512 * 1024
        size = MAX_UPLOAD_BYTES + 5 * part if how == "declared" else 2 * part  # "sent": a lie of two parts
        _send(ws, _messages.FileTransferStartUpload(source_component_uuid=button, transfer_uuid="t1",
                                                    filename="big.csv", mime_type="text/csv",
                                                    part_count=-(-size // part), size_bytes=size))
        t0 = time.monotonic()
        if how == "sent":  # one part larger than the whole limit
            _send(ws, _messages.FileTransferPart(source_component_uuid=button, transfer_uuid="t1", part_index=0,
                                                 content=b"x" * (MAX_UPLOAD_BYTES + 1)))
        with pytest.raises(ConnectionClosed) as ei:
            while time.monotonic() - t0 < 30:
                ws.recv(timeout=30)
        print(f"upload over the limit ({how}): connection closed {time.monotonic() - t0:.2f} s after the "
              f"{'start message' if how == 'declared' else 'oversized part'}")
        assert ei.value.rcvd is not None and ei.value.rcvd.code == CLOSE_MESSAGE_TOO_BIG
        assert "t1" not in dash.server.gui._current_file_upload_states
        other.ping().wait(10)  # the other browser is still served
