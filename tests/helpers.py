"""Helpers shared by the tests (one module): synthetic runs, stand-in tracks, free ports, a Rerun viewer.

Synthetic runs are physically consistent but not solver results: steady cornering at constant
speed v on a path of curvature kappa(s). Per point: a_y = v^2 kappa, a_x = 0; vertical loads
from mintime eq (4); lateral tyre forces proportional to the vertical loads (F_y,i = F_z,i a_y / g,
so sum F_y = m a_y and their yaw moment vanishes); longitudinal forces that share the rolling
and aerodynamic resistance equally (mintime Appendix 2); kinematic front steer atan(l kappa);
F_LC = W(delta)^-1 F_xy (eq 5), torques T = r F_L (eq 11), wheel speed omega = v / r and the
ratios of eqs (22, 25b).

* :func:`circle_run`: an arc starting at the origin heading +x (centre (0, R)), with
  :class:`CircleTrack` its duck-typed stand-in for ``core.track.Track``; :func:`track_run` the
  same along any track's centre line.
* :func:`circle_trajectory`: whole lap(s) counter-clockwise about the origin (the speed series
  varies by 1 cm/s so that it is a real check), with :func:`circle_track` its closed track;
  its scenario carries the vehicle.
* :func:`dashboard_server` (``torquelab serve`` in a subprocess with its own cache) and the
  Playwright helpers of the browser tests (:func:`first_screen`, :func:`pick`, :func:`status_recorder`, ...).
* :func:`free_port`; :func:`scene_canvas_box` (the dashboard's 3D canvas in a browser page); for Rerun: :func:`listening_viewer` (a headless viewer that saves what
  it receives), :func:`read_received`, :func:`temporal` and :func:`scalars` (read entities back).
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from core.params import VehicleParams
from core.trajectory import SCALAR_FIELDS, WHEEL_FIELDS, SolverStats, Trajectory


# -- synthetic runs ---------------------------------------------------------------------------
def steady_samples(s, x, y, psi, kappa, speed_mps: float, p: VehicleParams) -> dict[str, np.ndarray]:
    """Every Trajectory sample field of steady cornering at ``speed_mps`` along (s, x, y, psi, kappa)."""
    s, x, y, psi, kappa = (np.asarray(a, float) for a in (s, x, y, psi, kappa))
    m, g, a, b, c, h, r = (p.mass_kg, p.gravity_mps2, p.cog_to_front_m, p.cog_to_rear_m, p.track_width_m,
                           p.cog_height_m, p.wheel_radius_m)
    L = a + b
    v = float(speed_mps)
    n = s.size
    ay = v * v * kappa
    fz0 = m * g / (2 * L) * np.array([b, b, a, a])
    Ay = m * h / (c * L) * np.array([-b, b, -a, a])
    fz = fz0[None, :] + Ay[None, :] * ay[:, None]  # eq (4), a_x = 0
    fy = fz * (ay / g)[:, None]
    resist = p.rolling_resistance * m * g + p.aero_x * v * v
    fx = np.full((n, 4), resist / 4)
    delta = np.arctan(L * kappa)
    steer = np.stack([delta, delta, 0 * delta, 0 * delta], axis=1)
    cs, sn = np.cos(steer), np.sin(steer)
    fl = cs * fx + sn * fy  # F_LC = W(delta)^-1 F_xy
    fc = -sn * fx + cs * fy
    torque = r * fl
    omega = np.full((n, 4), v / r)
    ones = np.ones(n)
    samples = {k: np.zeros(n) for k in SCALAR_FIELDS}
    samples.update({k: np.zeros((n, 4)) for k in WHEEL_FIELDS})
    samples.update(
        t_s=s / v, s_m=s, x_m=x, y_m=y, psi_rad=psi, vx_mps=v * ones, yaw_rate_radps=v * kappa,
        ay_mps2=ay, speed_mps=v * ones, fx_n=fx.sum(1), fy_n=fy.sum(1), u_t_nm=torque.sum(1),
        delta_mz_nm=(c / 2) * (cs[:, 1] * fl[:, 1] - cs[:, 0] * fl[:, 0] + fl[:, 3] - fl[:, 2]),
        gamma0=(torque[:, 0] + torque[:, 1]) / torque.sum(1), gamma1=fz[:, 1] / (fz[:, 0] + fz[:, 1]),
        gamma2=fz[:, 3] / (fz[:, 2] + fz[:, 3]), steer_rad=steer, torque_nm=torque, fz_n=fz, fl_n=fl,
        fc_n=fc, fx_n_wheel=fx, fy_n_wheel=fy, friction_use=(fl**2 + fc**2) / (p.mu_max * fz) ** 2,
        omega_radps=omega, power_w=torque * omega,
    )
    return samples


@dataclass
class CircleTrack:
    """An open arc of a circle (centre (0, R), start at the origin heading +x) with Track's array names."""

    radius_m: float = 30.0
    width_m: float = 10.0
    arc_rad: float = np.pi
    n: int = 120

    def __post_init__(self):
        th = np.linspace(0.0, self.arc_rad, self.n)
        self.s_m = self.radius_m * th
        self.x_m = self.radius_m * np.sin(th)
        self.y_m = self.radius_m * (1 - np.cos(th))
        self.heading_rad = th
        self.curvature_1pm = np.full(self.n, 1.0 / self.radius_m)
        self.width_left_m = np.full(self.n, self.width_m / 2)
        self.width_right_m = np.full(self.n, self.width_m / 2)
        self.closed = False


def circle_run(speed_mps: float = 12.0, radius_m: float = 30.0, mu: float = 1.0, n: int = 150,
               arc_rad: float = np.pi, params: VehicleParams | None = None, label: str = "") -> Trajectory:
    """Steady cornering along :class:`CircleTrack` (an arc of ``arc_rad``) at ``speed_mps``."""
    p = params or VehicleParams(mu_max=mu)
    v = speed_mps
    th = np.linspace(0.0, arc_rad, n)
    samples = steady_samples(radius_m * th, radius_m * np.sin(th), radius_m * (1 - np.cos(th)), th,
                             np.full(n, 1.0 / radius_m), v, p)
    scenario = {"track": f"circle-{radius_m:g}", "powertrain": "4wim-2ws", "allocation": "optimal",
                "v0_kmh": v * 3.6, "mu": p.mu_max, "synthetic": True}
    return Trajectory(samples=samples, scenario=scenario,
                      stats=SolverStats(status="simulated", message="synthetic steady cornering",
                                        objective=float(samples["t_s"][-1])),
                      label=label or f"circle R{radius_m:g} {v * 3.6:.0f} km/h")


def track_run(track, speed_mps: float = 12.0, mu: float = 1.0, ds_m: float = 1.0,
              params: VehicleParams | None = None, label: str = "") -> Trajectory:
    """Constant speed along a track's centre line, quasi-steady at each point (a_y = v^2 kappa)."""
    p = params or VehicleParams(mu_max=mu)
    v = speed_mps
    s = np.arange(0.0, float(track.s_m[-1]) + 1e-9, ds_m)
    interp = {k: np.interp(s, track.s_m, getattr(track, k)) for k in ("x_m", "y_m", "heading_rad", "curvature_1pm")}
    samples = steady_samples(s, interp["x_m"], interp["y_m"], interp["heading_rad"], interp["curvature_1pm"], v, p)
    scenario = {"track": getattr(track, "name", "track"), "powertrain": "4wim-2ws", "allocation": "optimal",
                "v0_kmh": v * 3.6, "mu": p.mu_max, "synthetic": True}
    return Trajectory(samples=samples, scenario=scenario,
                      stats=SolverStats(status="simulated", message="synthetic constant speed", objective=float(s[-1] / v)),
                      label=label or f"{scenario['track']} {v * 3.6:.0f} km/h (synthetic)")


def circle_track(radius_m: float = 30.0, width_m: float = 8.0, n: int = 120):
    """A closed circle about the origin (counter-clockwise) as a plain object with Track's attributes."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return SimpleNamespace(
        s_m=radius_m * th, x_m=radius_m * np.cos(th), y_m=radius_m * np.sin(th), heading_rad=th + np.pi / 2,
        curvature_1pm=np.full(n, 1.0 / radius_m), width_left_m=np.full(n, width_m / 2),
        width_right_m=np.full(n, width_m / 2), closed=True,
    )


def circle_trajectory(speed_mps: float = 12.0, radius_m: float = 30.0, n: int = 201,
                      laps: float = 1.0, p: VehicleParams | None = None) -> Trajectory:
    """Constant-speed counter-clockwise lap(s) of :func:`circle_track`; the scenario carries the vehicle."""
    p = p or VehicleParams()
    s = np.linspace(0.0, 2 * np.pi * radius_m * laps, n)
    th = s / radius_m
    samples = steady_samples(s, radius_m * np.cos(th), radius_m * np.sin(th), th + np.pi / 2,
                             np.full(n, 1.0 / radius_m), speed_mps, p)
    # the speed varies a little so that the speed series is a real check (not a constant)
    samples["speed_mps"] = samples["speed_mps"] + 0.01 * np.sin(th)
    return Trajectory(
        samples=samples,
        scenario={"track": "circle", "radius_m": radius_m, "vehicle": p.to_dict()},
        stats=SolverStats(status="simulated", message="constant-speed circle (test fixture)"),
        label=f"circle R={radius_m:g} m at {speed_mps:g} m/s",
    )


# -- processes and ports ----------------------------------------------------------------------
def load_script(path: Path | str, name: str | None = None):
    """A script of the repository (``docs/*.py``, ``benchmarks/*.py``, ``assets/examples/*.py``),
    which is no package module, imported from its file."""
    import importlib.util

    path = Path(path)
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def spy_scene_messages(monkeypatch, scene) -> list:
    """The messages a viser ``server.scene`` queues from now on (they are still sent)."""
    sent: list = []
    real = scene._websock_interface.queue_message

    def spy(msg):
        sent.append(msg)
        real(msg)

    monkeypatch.setattr(scene._websock_interface, "queue_message", spy)
    return sent


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- browsers (headless Chromium through Playwright) -----------------------------------------------
_SCENE_CANVAS_JS = """() => {
  const boxes = [...document.querySelectorAll("canvas")]
    .filter((c) => !c.closest(".js-plotly-plot"))
    .map((c) => c.getBoundingClientRect())
    .filter((r) => r.width > 0 && r.height > 0)
    .sort((a, b) => b.width * b.height - a.width * a.height);
  return boxes.length ? { x: boxes[0].x, y: boxes[0].y, width: boxes[0].width, height: boxes[0].height } : null;
}"""


def scene_canvas_box(page, timeout_ms: float = 60_000) -> dict:
    """The bounding box of the dashboard's 3D scene: the largest visible canvas outside the plotly
    figures (the first canvas in the page may be a zero-size one, e.g. of a plot in a hidden tab)."""
    page.wait_for_function(f"() => {{ const b = ({_SCENE_CANVAS_JS})(); return b && b.width > 300; }}",
                           timeout=timeout_ms)
    return page.evaluate(_SCENE_CANVAS_JS)


# -- Rerun ------------------------------------------------------------------------------------
def rerun_cli() -> str:
    """The rerun executable itself (not the Python wrapper, so that a signal reaches the server)."""
    try:
        import rerun_cli as _rc

        binary = Path(_rc.__file__).with_name("rerun")
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    sibling = Path(sys.executable).with_name("rerun")
    if sibling.exists():
        return str(sibling)
    found = shutil.which("rerun")
    if not found:
        pytest.skip("the rerun command-line tool is not installed next to this Python")
    return found


def temporal(store, entity: str):
    """(time_s, distance_mm, batch) of the one temporal chunk of ``entity`` in a Rerun store."""
    import pyarrow as pa

    chunks = store.stream().filter(content=entity, is_static=False).to_chunks()
    assert len(chunks) == 1, f"{entity}: expected one temporal chunk, got {len(chunks)}"
    rb = chunks[0].to_record_batch()
    t = np.asarray(rb.column("time").cast(pa.int64()), dtype=float) * 1e-9
    d = np.asarray(rb.column("distance"))
    return t, d, rb


def scalars(store, entity: str):
    """(time_s, distance_mm, values) of a Scalars entity."""
    t, d, rb = temporal(store, entity)
    col = rb.column("Scalars:scalars")
    assert all(len(x) == 1 for x in col.to_pylist())
    return t, d, np.asarray(col.flatten(), dtype=float)


@contextlib.contextmanager
def listening_viewer(out: Path):
    """A headless Rerun process that listens on gRPC and saves what it receives to ``out``; yields its URL."""
    port = free_port()
    proc = subprocess.Popen([rerun_cli(), "--port", str(port), "--save", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        else:
            pytest.fail("rerun --save did not start listening")
        yield f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def read_received(out: Path):
    """A file saved by a listening viewer has no footer: read it eagerly into a ChunkStore."""
    import rerun.chunk as rc

    assert out.exists()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return rc.RrdReader(out).stream().collect()


# -- the dashboard in a browser ---------------------------------------------------------------
CHROMIUM = "/usr/bin/chromium"
"""Debian's Chromium (``.ci/run`` installs it); Playwright drives it, nothing is downloaded."""
CHROMIUM_ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
ROOT = Path(__file__).resolve().parents[1]
READOUT = re.compile(r"^t (\d+\.\d\d) s · s (\d+) m")
"""The playback readout's first line (``t 1.23 s · s 45 m · ...``)."""


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    import urllib.request

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


@contextlib.contextmanager
def dashboard_server(tmp: Path, *args: str, timeout_s: float = 120.0):
    """``python -m app.cli serve`` on a free loopback port with ``$TORQUELAB_CACHE`` = ``tmp/cache``
    (runs put in ``tmp/cache/dashboard`` beforehand are listed at start-up); yields (url, proc, log path).
    Skips the test when ``/usr/bin/chromium`` is absent."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is absent (install Debian's chromium: apt-get install -y chromium)")
    port = free_port()
    (tmp / "cache").mkdir(parents=True, exist_ok=True)
    log = tmp / "server.log"
    env = dict(os.environ, TORQUELAB_CACHE=str(tmp / "cache"), PYTHONUNBUFFERED="1")
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
                                 *args], cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT)
        try:
            _wait_http(f"http://127.0.0.1:{port}/", proc, timeout_s)
            yield f"http://127.0.0.1:{port}/", proc, log
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def dashboard_page(tmp: Path, *args: str, timeout_ms: float = 240_000, viewport=(1680, 1000)):
    """:func:`dashboard_server` with one headless Chromium page on it, past its :func:`first_screen`;
    yields the page. Its default timeout is ``timeout_ms``; on the way out the browser is closed, and
    the server must still run and the page have raised no JavaScript error (the server's log tail in
    the message otherwise)."""
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with dashboard_server(tmp, *args) as (url, proc, log), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.set_default_timeout(timeout_ms)
            page.on("pageerror", lambda e: errors.append(str(e)))
            first_screen(page, url)
            yield page
        finally:
            browser.close()
        assert proc.poll() is None, "the server died"
    assert not errors, "\n".join(errors) + "\n--- server log ---\n" + log.read_text()[-3000:]


def first_screen(page, url: str, timeout_ms: float = 180_000) -> None:
    """Open the dashboard and wait until a run is shown (readout) and every plot has its cursor."""
    page.goto(url)
    page.wait_for_selector("canvas", timeout=timeout_ms)
    page.get_by_text(READOUT).first.wait_for(timeout=timeout_ms)
    page.wait_for_function("() => document.querySelectorAll('.js-plotly-plot').length >= 8 && "
                           "document.querySelectorAll('.tl-cursor').length >= 6", timeout=timeout_ms)
    dismiss_notifications(page)


def dismiss_notifications(page) -> None:
    """Close viser's toasts (headless Chromium renders WebGL in software and viser says so)."""
    for btn in page.locator(".mantine-Notification-root button").all():
        try:
            btn.click(timeout=2000)
        except Exception:  # already gone
            pass


def readout(page) -> tuple[float, float]:
    """(t_s, s_m) of the playback readout."""
    m = READOUT.match(page.get_by_text(READOUT).first.inner_text())
    return float(m.group(1)), float(m.group(2))


def pick(page, label: str, option, timeout_ms: float = 240_000) -> str:
    """Choose ``option`` (text or compiled regex; write ``/`` as ``\\/`` in a regex, Playwright
    sends it as a ``/.../`` literal) in the dropdown ``label``; returns the value shown."""
    box = page.get_by_label(label, exact=True)
    box.click(timeout=timeout_ms)
    exact = isinstance(option, str)
    page.get_by_role("option", name=option, exact=exact).first.click(timeout=timeout_ms)
    value = box.input_value()
    assert (value == option) if exact else option.search(value), (label, option, value)
    return value


def set_number(page, label: str, value: str) -> None:
    """Type ``value`` into the number field ``label`` and commit it (Enter)."""
    box = page.get_by_label(label, exact=True)
    box.fill(value)
    box.press("Enter")


def slider_box(page, label: str):
    """The number box beside viser's slider ``label``."""
    for_id = page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).first.get_attribute("for")
    return page.locator(f"[id='{for_id}']").locator("xpath=..").locator("input:not([type=hidden])").first


def open_tab(page, name: str) -> None:
    page.get_by_role("tab", name=name).click()


STATUS_RECORDER = r"""
(pattern) => {
  const re = new RegExp(pattern);
  window.__statusLog = window.__statusLog || [];
  const seen = (t) => {
    t = (t || "").trim();
    if (t && re.test(t) && window.__statusLog[window.__statusLog.length - 1] !== t) window.__statusLog.push(t);
  };
  new MutationObserver((ms) => {
    for (const m of ms) {
      const el = m.target.nodeType === 1 ? m.target : m.target.parentElement;
      if (el) seen(el.textContent.slice(0, 400));
    }
  }).observe(document.body, { childList: true, subtree: true, characterData: true });
}
"""


def status_recorder(page, pattern: str) -> None:
    """Record, in the page, every text that appears and matches ``pattern`` (read with
    :func:`recorded`): a short state (a queue position) is seen even if no poll lands on it."""
    page.evaluate(STATUS_RECORDER, pattern)


def recorded(page) -> list[str]:
    return list(page.evaluate("() => window.__statusLog || []"))


PLOT_JS = r"""
(panel) => {
  const gd = [...document.querySelectorAll('.js-plotly-plot')].find(
    (g) => g._fullLayout && g._fullLayout.meta && g._fullLayout.meta.panel === panel);
  if (!gd) return null;
  const fl = gd._fullLayout, xa = fl.xaxis, ya = fl.yaxis, r = gd.getBoundingClientRect();
  const cur = gd.querySelector(':scope > .tl-cursor');
  return {
    left: r.left, top: r.top, x0: xa._offset, xlen: xa._length, y0: ya._offset, ylen: ya._length,
    range: xa.range, cursor_x: cur ? parseFloat(cur.dataset.x) : null,
    cursor_left: cur ? parseFloat(cur.style.left) : null, cursor_shown: cur ? cur.style.display !== 'none' : false,
    traces: (gd._fullData || []).map((t) => ({ name: t.name, meta: t.meta || {}, color: (t.line || {}).color || null,
                                  n: t.y ? t.y.length : 0, y_last: t.y && t.y.length ? t.y[t.y.length - 1] : null })),
    legend: [...gd.querySelectorAll('.legendtext')].map((e) => e.textContent),
    shapes: (fl.shapes || []).map((s) => ((s.label || {}).text || '')),
    annotations: (fl.annotations || []).map((a) => a.text || ''),
  };
}
"""


def plot(page, panel: str) -> dict | None:
    """What the browser draws for the plot of ``panel`` (``layout.meta.panel``): its axes in
    pixels, the cursor overlay's x and position, its traces, legend texts, shape labels."""
    return page.evaluate(PLOT_JS, panel)


BLOCK_JS = r"""
([prefix, needle]) => {
  const all = [...document.querySelectorAll('body *')].filter(
    (e) => e.textContent.trim().startsWith(prefix) && e.textContent.includes(needle));
  return all.length ? all[0].textContent.trim() : null;
}
"""


def block_text(page, prefix: str, needle: str = "") -> str | None:
    """The whole text of the outermost element that starts with ``prefix`` and contains ``needle``
    (a markdown block whose first line is ``prefix``: a heading and its list, say)."""
    return page.evaluate(BLOCK_JS, [prefix, needle or prefix])


def text_box(page, label: str):
    """viser's text input ``label`` (its label is not tied to the input: the nearest input beside it)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[.//input][1]//input").first


def viser_send(ws, message) -> None:
    """Send a viser message from a raw websocket client (msgpack, as viser's browser client)."""
    import msgspec

    ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))


def viser_received(ws, seconds: float = 0.3) -> list[dict]:
    """Every message a viser server sent a raw websocket client within ``seconds``: bundles opened,
    binary arrays resolved to numpy (viser's wire format: the msgpack's size and its zstd-compressed
    size, 8 bytes each, the compressed msgpack, then the raw arrays, each 8-byte aligned)."""
    import msgspec
    import zstandard

    def resolve(obj, bufs):
        if isinstance(obj, dict):
            if "__binary_index" in obj and "dtype" in obj:
                return np.frombuffer(bufs[obj["__binary_index"]], dtype=obj["dtype"])
            return {k: resolve(v, bufs) for k, v in obj.items()}
        if isinstance(obj, list):
            return [resolve(v, bufs) for v in obj]
        return obj

    out: list[dict] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            raw = ws.recv(timeout=0.05)
        except TimeoutError:
            continue
        if isinstance(raw, str):
            continue
        size, csize = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(raw[16:16 + csize], max_output_size=size))
        off, bufs = 16 + csize, []
        for n in inner.get("binaryBufferLengths", ()):
            off += (8 - off % 8) % 8
            bufs.append(raw[off:off + n])
            off += n
        out += [resolve(m, bufs) for m in inner["messages"] if isinstance(m, dict)]
    return out
