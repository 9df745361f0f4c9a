"""What the dashboard does inside each browser beyond viser's widgets: a small script.

viser 1.1 has no plotly events and re-sends a whole figure on every change, so a moving
playback cursor as a figure update would cost a full redraw per frame. Instead the server
sends, once per client, a script (:data:`SCRIPT`, through viser's ``RunJavascriptMessage``)
that

* draws the playback cursor over every plotly figure as a DOM overlay: a vertical line at
  the current x in figures whose ``layout.meta.cursor`` is ``"x"``, a dot at the current
  point in those marked ``"xy"`` (gg diagram, track map); per frame the server sends one
  short call ``__tl.cursor({...})`` (:func:`cursor_js`), and the browser moves a few divs;
* turns a click or a drag inside a plot's axes into a seek: the x value under the pointer is
  written into a hidden text field of the session (:class:`Bridge`), whose ``on_update`` the
  session turns into a playback time; in a figure whose ``layout.meta.cursor`` is ``"pick"``
  (the time-energy front) a click on a point sends ``pick:KEY`` instead, the point's
  ``customdata`` (a run key), which the session turns into showing that run;
* titles the tab "TorqueLab" and hides viser's own "File uploaded successfully" toast (the
  dashboard reports an upload's outcome itself, so the two cannot contradict each other);
* reports the first frame drawn (``__tl.painted()``, queued by the server behind the first
  frame's messages: two animation frames after it ran, ``painted|n`` in the hidden field), so
  the session sends the plots only then (:mod:`app.dashboard.firstscreen`);
* reports what a number box holds when it loses the focus (``number-left|ID|TEXT|n``): viser
  sends nothing for an emptied box, so :func:`app.dashboard.fields.number_left` refuses it;
* refuses a file chosen for upload that is larger than the server's limit before a byte is sent
  (``__tl.maxUpload``): the choice never reaches viser's upload code, and the refusal goes back
  through the same hidden field (``upload-refused|SIZE|NAME|n``), so the Scenario tab says so. A
  client that sends an oversized file anyway is disconnected by the server
  (:func:`app.dashboard.guard.limit_uploads`).
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable
from urllib.parse import unquote

from app.dashboard.firstscreen import PAINTED_NOTE

SEEK_LABEL = "tl-seek"

SCRIPT = r"""
(function () {
  if (window.__tl) { return; }
  const tl = window.__tl = { seekId: null, last: null, n: 0 };
  const fix = () => {
    if (document.title !== "TorqueLab") document.title = "TorqueLab";
    document.querySelectorAll(".mantine-Notification-root").forEach((el) => {
      if (el.style.display !== "none" && el.textContent.includes("File uploaded successfully")) el.style.display = "none";
    });
    const f = findSeek();
    if (f && f.box.style.display !== "none") f.box.style.display = "none";
    if (!tl.pending) { tl.pending = true; requestAnimationFrame(() => { tl.pending = false; tl.draw(); }); }
  };
  const findSeek = () => {
    if (!tl.seekId) return null;
    const lab = document.querySelector('label[for="' + tl.seekId + '"]');
    let b = lab;
    for (let i = 0; i < 8 && b; i++) {
      const inp = b.querySelector && b.querySelector("input");
      if (inp) return { inp: inp, box: b.parentElement || b };
      b = b.parentElement;
    }
    return null;
  };
  tl.findSeek = findSeek;
  new MutationObserver(fix).observe(document.body, { childList: true, subtree: true });
  fix();
  const overlay = (gd, cls, css) => {
    let el = gd.querySelector(":scope > ." + cls);
    if (!el) {
      el = document.createElement("div");
      el.className = cls;
      el.style.cssText = "position:absolute;pointer-events:none;z-index:10;display:none;" + css;
      if (getComputedStyle(gd).position === "static") gd.style.position = "relative";
      gd.appendChild(el);
    }
    return el;
  };
  tl.draw = function () {
    const c = tl.last;
    if (!c || !tl.draw) return;
    document.querySelectorAll(".js-plotly-plot").forEach((gd) => {
      const fl = gd._fullLayout;
      if (!fl || !fl.xaxis || !fl.yaxis) return;
      const meta = fl.meta || {};
      const xa = fl.xaxis, ya = fl.yaxis;
      if (meta.cursor === "x") {
        const el = overlay(gd, "tl-cursor", "width:0;border-left:1.5px solid #222;");
        const px = xa._offset + xa.l2p(c.x);
        const ok = isFinite(px) && px >= xa._offset - 0.5 && px <= xa._offset + xa._length + 0.5;
        el.style.display = ok ? "block" : "none";
        el.style.left = px + "px";
        el.style.top = ya._offset + "px";
        el.style.height = ya._length + "px";
        el.dataset.x = String(c.x);
      } else if (meta.cursor === "xy" && meta.keys) {
        const el = overlay(gd, "tl-dot", "width:10px;height:10px;margin:-5px 0 0 -5px;border-radius:50%;" +
                                          "background:#222;border:2px solid white;");
        const px = xa._offset + xa.l2p(c[meta.keys[0]]), py = ya._offset + ya.l2p(c[meta.keys[1]]);
        const ok = isFinite(px) && isFinite(py);
        el.style.display = ok ? "block" : "none";
        el.style.left = px + "px";
        el.style.top = py + "px";
      }
    });
  };
  tl.cursor = function (c) { tl.last = c; tl.draw(); };
  const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  tl.seek = function (x) {
    const f = findSeek();
    if (!f || !isFinite(x)) return;
    const inp = f.inp;
    setter.call(inp, x.toFixed(4) + "|" + (++tl.n));
    inp.dispatchEvent(new Event("input", { bubbles: true }));
  };
  tl.note = function (kind, parts) {
    const f = findSeek();
    if (!f) return;
    setter.call(f.inp, kind + "|" + parts.join("|") + "|" + (++tl.n));
    f.inp.dispatchEvent(new Event("input", { bubbles: true }));
  };
  // the first frame is drawn two animation frames after this runs (it is queued behind the
  // first frame's messages): say so, once the hidden field is in the page
  tl.painted = function () {
    let k = 0;
    const go = () => { if (findSeek()) tl.note("painted", []); else if (++k < 600) requestAnimationFrame(go); };
    requestAnimationFrame(() => requestAnimationFrame(go));
  };
  // viser's number boxes send nothing for an emptied box or text that is not a number: say what a
  // number box holds when it loses the focus, so the server can refuse it (app/dashboard/fields.py)
  window.addEventListener("focusout", (ev) => {
    const t = ev.target;
    if (!t || t.tagName !== "INPUT" || !t.id || !t.closest(".mantine-NumberInput-root")) return;
    tl.note("number-left", [encodeURIComponent(t.id), encodeURIComponent(String(t.value).slice(0, 64))]);
  }, true);
  // capture phase on window: runs before React's listeners on its root, so an oversized file never
  // reaches viser's upload code (which would queue every part on the websocket at once)
  window.addEventListener("change", (ev) => {
    const t = ev.target;
    if (!tl.maxUpload || !t || t.tagName !== "INPUT" || t.type !== "file" || !t.files) return;
    for (const f of Array.from(t.files)) {
      if (f.size > tl.maxUpload) {
        ev.stopImmediatePropagation();
        ev.preventDefault();
        t.value = "";
        tl.note("upload-refused", [String(f.size), encodeURIComponent(f.name)]);
        return;
      }
    }
  }, true);
  const xAt = (gd, ev) => {
    const fl = gd._fullLayout;
    if (!fl || !fl.xaxis || (fl.meta || {}).cursor !== "x") return null;
    const r = gd.getBoundingClientRect(), xa = fl.xaxis, ya = fl.yaxis;
    const px = ev.clientX - r.left - xa._offset, py = ev.clientY - r.top - ya._offset;
    if (px < 0 || px > xa._length || py < 0 || py > ya._length) return null;
    return xa.p2l(px);
  };
  tl.pick = function (key) {
    const f = findSeek();
    if (!f) return;
    setter.call(f.inp, "pick:" + key + "|" + (++tl.n));
    f.inp.dispatchEvent(new Event("input", { bubbles: true }));
  };
  const pickAt = (gd, ev) => {
    const fl = gd._fullLayout;
    if (!fl || !fl.xaxis || (fl.meta || {}).cursor !== "pick") return null;
    const r = gd.getBoundingClientRect(), xa = fl.xaxis, ya = fl.yaxis;
    let best = null, bd = 15 * 15;
    (gd._fullData || []).forEach((t) => {
      if (!t.customdata || t.visible !== true) return;
      for (let i = 0; i < t.x.length; i++) {
        const dx = r.left + xa._offset + xa.l2p(t.x[i]) - ev.clientX, dy = r.top + ya._offset + ya.l2p(t.y[i]) - ev.clientY;
        if (dx * dx + dy * dy < bd) { bd = dx * dx + dy * dy; best = t.customdata[i]; }
      }
    });
    return best;
  };
  let dragging = null, lastSent = 0;
  document.addEventListener("mousedown", (ev) => {
    const gd = ev.target.closest && ev.target.closest(".js-plotly-plot");
    if (!gd || ev.button !== 0) return;
    const key = pickAt(gd, ev);
    if (key !== null) { tl.pick(key); return; }
    const x = xAt(gd, ev);
    if (x === null) return;
    dragging = gd;
    tl.seek(x);
  }, true);
  document.addEventListener("mousemove", (ev) => {
    if (!dragging) return;
    const now = performance.now();
    if (now - lastSent < 60) return;
    const x = xAt(dragging, ev);
    if (x !== null) { lastSent = now; tl.seek(x); }
  }, true);
  document.addEventListener("mouseup", (ev) => {
    if (dragging) { const x = xAt(dragging, ev); if (x !== null) tl.seek(x); }
    dragging = null;
  }, true);
})();
"""


def _num(v: float) -> float | None:
    return round(float(v), 4) if math.isfinite(float(v)) else None


def cursor_js(x: float, gx: float, gy: float, mx: float, my: float) -> str:
    """The per-frame call: cursor at ``x`` (s or t), gg dot at (gx, gy) in g, map dot at (mx, my) in m."""
    return "window.__tl&&__tl.cursor(" + json.dumps(
        {"x": _num(x), "gx": _num(gx), "gy": _num(gy), "mx": _num(mx), "my": _num(my)}) + ")"


def _look_at_wxyz(pos, look, up):
    """The camera orientation viser's ``CameraHandle._update_wxyz`` computes (view axis z towards
    the look-at point, y opposite the up direction's part across it, x = y cross z), as a
    quaternion (w, x, y, z) with viser's choice among the four branches of its matrix conversion;
    scalar arithmetic instead of viser's array transforms (about 10 us instead of 0.5 ms). None
    where viser's degenerate cases apply (it then handles them itself)."""
    dx, dy, dz = look[0] - pos[0], look[1] - pos[1], look[2] - pos[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = float(up[0]), float(up[1]), float(up[2])
    if not n > 0.0 or not all(map(math.isfinite, (n, ux, uy, uz))):
        return None
    zx, zy, zz = dx / n, dy / n, dz / n
    c = zx * ux + zy * uy + zz * uz
    yx, yy, yz = c * zx - ux, c * zy - uy, c * zz - uz  # viser: R_z(pi) up, minus its part along z
    m = math.sqrt(yx * yx + yy * yy + yz * yz)
    if not m > 1e-9:
        return None
    yx, yy, yz = yx / m, yy / m, yz / m
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    # rotation matrix with columns x, y, z: r[i][j]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = xx, yx, zx, xy, yy, zy, xz, yz, zz
    if r22 < 0:
        if r00 > r11:
            t = 1 + r00 - r11 - r22
            q = (r21 - r12, t, r10 + r01, r02 + r20)
        else:
            t = 1 - r00 + r11 - r22
            q = (r02 - r20, r10 + r01, t, r21 + r12)
    elif r00 < -r11:
        t = 1 - r00 - r11 + r22
        q = (r10 - r01, r02 + r20, r21 + r12, t)
    else:
        t = 1 + r00 + r11 + r22
        q = (t, r21 - r12, r02 - r20, r10 - r01)
    k = 0.5 / math.sqrt(t)
    import numpy as np

    return np.array([q[0] * k, q[1] * k, q[2] * k, q[3] * k], dtype=np.float64)


def move_camera(camera, position, look_at) -> None:
    """Put a browser's camera at ``position`` looking at ``look_at`` (the follow camera, each frame).

    The same end state as viser's ``camera.position = position; camera.look_at = look_at``, on the
    server (position, look-at point, orientation, timestamp) and in the browser, for less: the
    position setter moves the look-at point along, so the pair solves the camera orientation
    twice (with viser's array transforms) and queues three messages; this solves it once, in scalar
    arithmetic (:func:`_look_at_wxyz`), and queues two (position, then look-at point). In the dashboard's playback that pair was a third of ``Session.render``'s time (1.7
    of 5.4 ms median, a browser playing at 30 Hz; ``benchmarks/dashboard.py``). A non-finite
    point or a look-at point on the camera is refused (ValueError) before anything changes.
    ``tests/test_dashboard_camera.py`` checks the equivalence against viser's setters.
    """
    import time

    import numpy as np
    from viser import _messages

    st = camera._state
    if st.update_timestamp == 0.0:
        raise ValueError("the browser has not reported its camera yet")
    pos, look = np.asarray(position, dtype=np.float64), np.asarray(look_at, dtype=np.float64)
    if pos.shape != (3,) or look.shape != (3,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(look))):
        raise ValueError(f"camera position and look-at point must be finite 3-vectors, got {pos} and {look}")
    if np.array_equal(pos, st.position) and np.array_equal(look, st.look_at):
        return
    old = (st.position, st.look_at, st.wxyz, st.update_timestamp)
    st.position, st.look_at, st.update_timestamp = pos, look, time.time()
    wxyz = _look_at_wxyz(pos, look, np.asarray(st.up_direction, dtype=np.float64))
    if wxyz is not None:
        st.wxyz = wxyz
    else:  # look-at point on the camera, up along the view, ...: viser's own checks and fallbacks
        try:
            camera._update_wxyz()
        except Exception:
            st.position, st.look_at, st.wxyz, st.update_timestamp = old
            raise
    conn = st.client._websock_connection
    conn.queue_message(_messages.SetCameraPositionMessage((float(pos[0]), float(pos[1]), float(pos[2]))))
    conn.queue_message(_messages.SetCameraLookAtMessage((float(look[0]), float(look[1]), float(look[2]))))


def run_js(client, source: str) -> None:
    """Run ``source`` in ``client``'s page (viser's ``RunJavascriptMessage``, queued in order with
    the client's other messages)."""
    from viser._messages import RunJavascriptMessage

    client._websock_connection.queue_message(RunJavascriptMessage(source=source))


class Bridge:
    """The script in one client and its way back (a hidden text field).

    ``on_seek(x)`` receives the plot x value (distance or time, whichever the plots show)
    clicked or dragged to; ``on_pick(key)`` the ``customdata`` of a point clicked in a
    ``"pick"`` figure; ``on_upload_refused(filename, size_bytes)`` a file the browser refused to
    upload because it is larger than ``max_upload_bytes``; ``on_painted()`` the browser's report
    that it drew the frame before :meth:`report_painted` was called.
    """

    def __init__(self, client, on_seek: Callable[[float], None], on_pick: Callable[[str], None] | None = None, *,
                 max_upload_bytes: int | None = None,
                 on_upload_refused: Callable[[str, int], None] | None = None,
                 on_painted: Callable[[], None] | None = None) -> None:
        self.client = client
        self.on_painted = on_painted
        self.on_seek = on_seek
        self.on_pick = on_pick
        self.on_upload_refused = on_upload_refused
        self.w_seek = client.gui.add_text(SEEK_LABEL, "")
        self.w_seek.on_update(self._on_update)
        self._last_cursor = ""
        self.run_js(SCRIPT)
        self.run_js(f"window.__tl&&(__tl.seekId={json.dumps(self.w_seek._impl.uuid)});")
        if max_upload_bytes is not None:
            self.run_js(f"window.__tl&&(__tl.maxUpload={int(max_upload_bytes)});")

    def run_js(self, source: str) -> None:
        run_js(self.client, source)

    def report_painted(self) -> None:
        """Ask the browser to report (``on_painted``) once it has drawn what was sent before this."""
        self.run_js("window.__tl&&__tl.painted();")

    def cursor(self, x: float, gx: float, gy: float, mx: float, my: float, force: bool = False) -> None:
        """Move the plots' cursor (a few dozen bytes to the browser; nothing if it did not move)."""
        js = cursor_js(x, gx, gy, mx, my)
        if js != self._last_cursor or force:
            self._last_cursor = js
            self.run_js(js)

    def _on_update(self, event) -> None:
        if event.client is None:
            return
        value = str(self.w_seek.value)
        if value.startswith(PAINTED_NOTE + "|"):
            if self.on_painted is not None:
                self.on_painted()
            return
        if value.startswith("number-left|"):
            parts = value.split("|")
            if len(parts) >= 3:
                from app.dashboard.fields import number_left

                number_left(unquote(parts[1])[:100], unquote(parts[2])[:64])
            return
        if value.startswith("upload-refused|"):
            parts = value.split("|")
            if len(parts) >= 3 and self.on_upload_refused is not None:
                try:
                    size = int(parts[1])
                except ValueError:
                    return
                self.on_upload_refused(unquote(parts[2])[:300], size)
            return
        raw = value.rsplit("|", 1)[0].strip()
        if raw.startswith("pick:"):
            if self.on_pick is not None and raw[5:]:
                self.on_pick(raw[5:])
            return
        try:
            x = float(raw)
        except ValueError:
            return
        if math.isfinite(x):
            self.on_seek(x)
