"""What keeps the dashboard's server to our own page: origin and host checks, security headers,
upload limits, the Rerun address rule and the GUI's error texts.

viser 1.x serves its page and its websocket with ``websockets.asyncio.server.serve`` and a
``process_request`` hook (``viser/infra/_infra.py``); it checks neither the ``Origin`` nor the
``Host`` of a request, so any page open in the same browser could connect to
``ws://127.0.0.1:8080`` and drive the dashboard, and a DNS-rebinding page could read it.
:func:`guarded_serve` wraps that ``serve`` call while :class:`viser.ViserServer` starts (no
fork of viser): every HTTP and websocket request goes through :meth:`OriginPolicy.refusal`
first (403 on refusal) and every response gets :data:`SECURITY_HEADERS`.

The policy (:class:`OriginPolicy`):

* ``Host`` must name this server: an IP address literal (a DNS-rebinding page cannot use one),
  ``localhost``, this machine's host name, or a host of an allowed origin (``--allow-origin``,
  for a reverse proxy). Any port: Docker and proxies map ports.
* ``Origin``, when the browser sends one (it always does for a websocket and for cross-origin
  requests), must be this same origin (its host and port equal the ``Host`` header) or an
  allowed origin. A request without ``Origin`` is not from a page of another origin (a browser
  adds it), so it is let through: command-line clients are not the threat here.
"""
from __future__ import annotations

import contextlib
import http
import ipaddress
import logging
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

SECURITY_HEADERS = {
    # viser's page is one inline script that unpacks its code with WebAssembly and injects inline
    # <script>/<style> elements, hence 'unsafe-inline' and 'wasm-unsafe-eval'; plotly needs
    # 'unsafe-eval'. What CSP still buys: no framing (frame-ancestors), no connection or resource
    # load outside this origin (connect-src / default-src 'self'), no plugins, no <base> tricks.
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
        "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
        "connect-src 'self' data: blob:; worker-src 'self' blob:; object-src 'none'; base-uri 'self'; "
        "form-action 'self'; frame-ancestors 'none'"
    ),
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
}
"""Headers added to every HTTP response of the dashboard (the page, its files, 403s, the
websocket upgrade)."""


class GuardError(ValueError):
    """A refused dashboard option (a bad ``--allow-origin``, a Rerun address not allowed)."""


def _split_host(value: str) -> tuple[str, int | None]:
    """``host[:port]`` (``[v6]:port`` too) -> (lower-case host without brackets, port or None)."""
    v = value.strip().lower()
    if v.startswith("["):
        host, _, rest = v[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif v.count(":") == 1:
        host, _, port = v.partition(":")
    else:
        host, port = v, ""
    try:
        return host.rstrip("."), (int(port) if port else None)
    except ValueError:
        return host.rstrip("."), -1


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return False


def normalise_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case with the default port made explicit; raises GuardError."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/") \
            or parts.query or parts.fragment or parts.username:
        raise GuardError(f"not an origin (scheme://host[:port]): {origin!r}")
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        raise GuardError(f"not an origin (bad port): {origin!r}") from None
    host = parts.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    return f"{parts.scheme}://{host}:{port}"


@dataclass(frozen=True)
class OriginPolicy:
    """Which ``Host`` and ``Origin`` headers the dashboard answers (see the module docstring)."""

    allowed_origins: tuple[str, ...] = ()
    """Extra origins allowed (``https://lab.example.com``: a reverse proxy in front of the dashboard)."""
    host_names: tuple[str, ...] = ()
    """Names of this machine accepted in ``Host`` besides IP literals and ``localhost``
    (default: :func:`socket.gethostname` and its fully qualified form)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "allowed_origins", tuple(normalise_origin(o) for o in self.allowed_origins))
        if not self.host_names:
            names = {socket.gethostname().lower()}
            with contextlib.suppress(OSError):
                names.add(socket.getfqdn().lower())
            object.__setattr__(self, "host_names", tuple(sorted(n for n in names if n)))

    def _allowed_hosts(self) -> set[str]:
        hosts = {"localhost", *self.host_names}
        for o in self.allowed_origins:
            hosts.add(_split_host(urlsplit(o).netloc)[0])
        return hosts

    def host_allowed(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        host, port = _split_host(host_header)
        if port == -1:
            return False
        return _is_ip(host) or host in self._allowed_hosts()

    def refusal(self, host_header: str | None, origin_header: str | None) -> str | None:
        """Why a request with these headers is refused, or None to let it through."""
        if not self.host_allowed(host_header):
            return f"Host {host_header!r} is not this dashboard's"
        if origin_header is None:
            return None
        if origin_header == "null":
            return "Origin 'null' (a sandboxed or file: page) is not allowed"
        try:
            origin = normalise_origin(origin_header)
        except GuardError:
            return f"malformed Origin {origin_header!r}"
        if origin in self.allowed_origins:
            return None
        parts = urlsplit(origin)
        host, port = _split_host(host_header or "")
        o_host = (parts.hostname or "").lower()
        default = 443 if parts.scheme == "https" else 80
        if o_host == host and parts.port == (port or default):
            return None
        return f"Origin {origin_header!r} is not this dashboard's"


_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def guarded_serve(policy: OriginPolicy, on_request: Callable[[str], None] | None = None) -> Iterator[None]:
    """While the block runs, ``websockets.asyncio.server.serve`` (viser's server) checks every
    request with ``policy`` (a 403 with a one-line reason when refused; logged) and adds
    :data:`SECURITY_HEADERS` to every response. Create the :class:`viser.ViserServer` inside it:
    its constructor returns once the server is listening, so the wrapper is in place for good.
    ``on_request(path)`` is called for every request let through (on the server's event loop:
    it must return at once)."""
    import websockets.asyncio.server as ws_server
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    original = ws_server.serve

    def serve(handler, *args, process_request=None, process_response=None, **kwargs):
        def check(connection, request):
            reason = policy.refusal(request.headers.get("Host"), request.headers.get("Origin"))
            if reason is not None:
                log.warning("refused %s %s: %s", "websocket" if request.headers.get("Upgrade") else "request",
                            request.path.partition("?")[0][:100], reason)
                body = f"403 Forbidden: {reason}\n".encode()
                return Response(http.HTTPStatus.FORBIDDEN, "Forbidden",
                                Headers({"Content-Type": "text/plain; charset=utf-8",
                                         "Content-Length": str(len(body))}), body)
            if on_request is not None:
                on_request(request.path)
            return process_request(connection, request) if process_request is not None else None

        def add_headers(connection, request, response):
            if process_response is not None:
                response = process_response(connection, request, response) or response
            for k, v in SECURITY_HEADERS.items():
                if k not in response.headers:
                    response.headers[k] = v
            return response

        return original(handler, *args, process_request=check, process_response=add_headers, **kwargs)

    with _PATCH_LOCK:
        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original


# ---------------------------------------------------------------------------------------------
# Uploads: the size limit enforced while the parts arrive
# ---------------------------------------------------------------------------------------------
CLOSE_MESSAGE_TOO_BIG = 1009
"""Websocket close code of a client disconnected for an oversized upload (RFC 6455: message too big)."""
CLOSE_TIMEOUT_S = 1.0
"""How long the closing handshake of such a client may take before its TCP connection is cut."""


def limit_uploads(owner, max_bytes: int, on_refused: Callable[[int, str, int], None], *,
                  disconnect: bool = True) -> None:
    """Drop an upload to ``owner``'s GUI as soon as it is known to exceed ``max_bytes``, and end its transfer.

    ``owner`` is a ``viser.ClientHandle`` (call this in the connect callback, for the upload buttons
    of that browser's ``client.gui``) or the ``viser.ViserServer`` (for server-level buttons): each
    GUI keeps its own upload buffers and dispatches its own messages. viser (1.1) has no upload
    limit of its own: it buffers every part of a file in memory until the last arrives. A GUI's
    websocket handlers run in registration order, so handlers added here after viser's (which the
    GUI registers when it is made) run right after them: on the start message (declared size above
    the limit) and on each part (bytes received above it) the transfer's buffer is discarded, so the
    parts still in flight are ignored by viser and never assembled. ``on_refused(client_id,
    filename, bytes)`` is called once per dropped transfer.

    viser's client puts every part of a file on the websocket at once and cannot be told to stop,
    so with ``disconnect`` the client's connection is closed too (code
    :data:`CLOSE_MESSAGE_TOO_BIG`, cut after :data:`CLOSE_TIMEOUT_S`): the rest of the transfer
    is never read. The browser reconnects as a new session. The dashboard's page refuses an
    oversized file before sending it (:mod:`app.dashboard.browser`), so only a client that
    bypasses the page meets this.
    """
    from viser import _messages

    gui = owner.gui
    states = gui._current_file_upload_states
    iface = gui._websock_interface
    server = getattr(owner, "_viser_server", owner)  # a ClientHandle's server, or the server itself

    def drop(client_id, transfer_uuid: str, size: int) -> None:
        st = states.pop(transfer_uuid, None)
        if st is not None:
            log.warning("upload %r dropped: %d bytes > limit %d%s", st.get("filename"), size, max_bytes,
                        "; client disconnected" if disconnect else "")
            on_refused(client_id, str(st.get("filename", "")), size)
            if disconnect:
                disconnect_client(server, client_id, f"upload over the {max_bytes / 1e6:.0f} MB limit")

    def on_start(client_id, message) -> None:
        if int(message.size_bytes) > max_bytes:
            drop(client_id, message.transfer_uuid, int(message.size_bytes))

    def on_part(client_id, message) -> None:
        st = states.get(message.transfer_uuid)
        if st is not None and int(st.get("transferred_bytes", 0)) > max_bytes:
            drop(client_id, message.transfer_uuid, int(st["transferred_bytes"]))

    iface.register_handler(_messages.FileTransferStartUpload, on_start)
    iface.register_handler(_messages.FileTransferPart, on_part)


def disconnect_client(server, client_id, reason: str) -> bool:
    """Close one client's websocket (code :data:`CLOSE_MESSAGE_TOO_BIG`, ``reason``), from any thread;
    the TCP connection is cut if the closing handshake takes longer than :data:`CLOSE_TIMEOUT_S`.
    False if that client has no live connection (or ``server`` is not a running viser server)."""
    import asyncio

    ws = getattr(server, "_websock_server", None)
    conn = (getattr(ws, "_live_connections", None) or {}).get(client_id)
    if conn is None:
        return False

    async def close() -> None:
        conn.close_timeout = CLOSE_TIMEOUT_S
        await conn.close(CLOSE_MESSAGE_TOO_BIG, reason[:120])

    try:
        running = asyncio.get_running_loop()
    except RuntimeError:
        running = None
    loop = getattr(ws, "_background_event_loop", None)
    if running is not None and (loop is None or running is loop):
        running.create_task(close())
    elif loop is not None:
        asyncio.run_coroutine_threadsafe(close(), loop)
    else:
        return False
    return True


def upload_file_name(name: str | None, max_len: int = 80) -> str:
    """A safe local file name for an upload: unusual characters replaced, the stem shortened,
    the suffix kept (``a_very_long_name….csv`` stays a ``.csv``)."""
    import re

    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name or "track").strip("._") or "track"
    stem, dot, suffix = safe.rpartition(".")
    if not dot or not stem or len(suffix) > 10:
        stem, suffix = safe, ""
    keep = max(1, max_len - len(suffix) - 1)
    return stem[:keep] + ("." + suffix.lower() if suffix else "")


# ---------------------------------------------------------------------------------------------
# Rerun viewers and error texts
# ---------------------------------------------------------------------------------------------
def check_rerun_url(url: str, *, allow_remote: bool) -> None:
    """Raise :class:`GuardError` unless the dashboard may connect to this Rerun viewer URL.

    A browser user types the address; the server makes the connection. Without
    ``allow_remote`` (``torquelab serve --allow-remote-rerun``) only loopback addresses are
    allowed (``127.0.0.0/8``, ``::1``, ``localhost``), so the dashboard cannot be used to probe
    or reach other machines.
    """
    parts = urlsplit(url)
    host = (parts.hostname or "").lower()
    if not host:
        raise GuardError(f"not a Rerun URL with a host: {url!r}")
    if allow_remote:
        return
    if host == "localhost":
        return
    try:
        if ipaddress.ip_address(host).is_loopback:
            return
    except ValueError:
        pass
    raise GuardError(f"Rerun viewer {host!r} is not on this machine; only loopback addresses are allowed "
                     "(start the dashboard with --allow-remote-rerun to allow others)")


def user_message(exc: BaseException) -> str:
    """The one line the GUI shows for an error: the message of the project's own error types
    (an exception class defined in ``core`` or ``app``: TrackError, RecordingError, ...), else a
    generic line (the details go to the server log, never to the browser)."""
    mod = (type(exc).__module__ or "").split(".")[0]
    if mod in ("core", "app"):
        text = " ".join(str(exc).split())
        return text[:300] or type(exc).__name__
    log.error("error shown to the GUI as a generic message", exc_info=(type(exc), exc, exc.__traceback__))
    return "internal error (details in the server log)"
