"""Dashboard performance figures (printed, not asserted; ``--write`` records them in docs/benchmarks.md).

1. First screen, timed in the page (a script installed before viser's: the moment a condition
   first holds plus two animation frames, i.e. drawn) from ``torquelab serve``'s start: HTTP
   answering, the GUI with the first-screen hint drawn, the **first useful frame** (the GUI with
   the hint, the playback readout and the 3D scene with the car: the canvas opaque, viser keeps
   it at 5 % until its environment map has faded in; goal: under 3 s on this machine with
   software WebGL after the page was opened, i.e. from navigation start as browsers time their
   first paints; also given, and judged, from the server's start) and every plot drawn with its
   playback cursor. The baseline in the same run:
   the same cold start with ``TORQUELAB_FIRST_SCREEN=viser`` (viser's environment map and
   shadowed lights, icons read on the first connect, standard materials, the overlays, plotly.js
   and the plots sent with the first frame, the server started after the solver side: the
   dashboard before ``app/dashboard/firstscreen.py``), interleaved; and the floor, a
   bare viser page with one line of text, shared and built per browser (as the dashboard's GUI).
2. Server-side cost of one playback frame (target < 5 ms): interpolation alone, the scene
   update alone (no client), building the cursor message, and the whole ``Session.render``
   while a browser is connected and playing with a compared run (ghost car, cursors in every
   plot); the same with the plot cursor switched off, interleaved in the same run, as the
   baseline its cost is measured against.
3. Switching to another run (target < 200 ms): the first switch to a pair (plots built) and
   a switch to a cached pair.

Usage: ``.venv/bin/python benchmarks/dashboard.py [--write] [--startup-reps N] [--before REF]`` (needs /usr/bin/chromium for 1-3).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _baseline import baseline_tree, resolve  # noqa: E402
from _docsection import cpu_model, machine_use  # noqa: E402
from _docsection import write_section as replace_doc_section  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
BEGIN, END = "<!-- dashboard:begin -->", "<!-- dashboard:end -->"
FRAME_TARGET_MS = 5.0
FIRST_SCREEN_GOAL_S = 3.0
SWITCH_TARGET_MS = 200.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ms(x: float) -> str:
    return f"{1e3 * x:8.2f} ms"


def summary(xs: list[float]) -> dict:
    xs = sorted(xs)
    return {"median": statistics.median(xs), "p95": xs[min(len(xs) - 1, int(0.95 * len(xs)))], "max": xs[-1], "n": len(xs)}


def fmt(s: dict) -> str:
    return f"median {ms(s['median'])}  p95 {ms(s['p95'])}  max {ms(s['max'])}  (n={s['n']})"


def machine() -> dict:
    import plotly
    import viser

    cpu = cpu_model()
    chromium = ""
    try:
        chromium = subprocess.run([CHROMIUM, "--version"], capture_output=True, text=True, timeout=20).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load": os.getloadavg(), "python": platform.python_version(),
            "viser": viser.__version__, "plotly": plotly.__version__, "chromium": chromium,
            "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"), "host": platform.node()}


def example_runs():
    """The bundled example runs (real solver results), as Trajectories."""
    from core.trajectory import Trajectory

    files = sorted((ROOT / "assets" / "examples").glob("*.npz"), key=lambda f: ("optimal" not in f.stem, f.stem))
    return [Trajectory.load(f) for f in files]


MARKS_JS = r"""
(() => {
  // installed before the page's own scripts: when each first-screen condition first holds, two
  // animation frames later (drawn), in ms since navigation start (performance.timeOrigin)
  const marks = window.__tlMarks = {};
  const at = (key) => {
    if (key in marks) return;
    marks[key] = -1;
    requestAnimationFrame(() => requestAnimationFrame(() => { marks[key] = performance.now(); }));
  };
  const has = (t) => (document.body ? document.body.textContent : "").includes(t);
  const opaque = () => {  // viser keeps the 3D canvas at 5 % opacity until its environment map faded in
    const c = [...document.querySelectorAll("canvas")];
    return c.length > 0 && c.every((e) => !e.style.opacity || parseFloat(e.style.opacity) >= 0.99);
  };
  const check = () => {
    const hint = has(window.__tlHint || "First: press Play");
    if (hint) at("gui");
    if (hint && has("km/h ·") && opaque()) at("frame");
    const g = [...document.querySelectorAll(".js-plotly-plot")];
    if (g.length >= (window.__tlPlots || 1e9) &&
        g.every((gd) => gd.querySelector(":scope > .tl-cursor, :scope > .tl-dot"))) at("plots");
  };
  let queued = false;
  const soon = () => { if (!queued) { queued = true; setTimeout(() => { queued = false; check(); }, 0); } };
  document.addEventListener("DOMContentLoaded", () => {
    new MutationObserver(soon).observe(document.body, { childList: true, subtree: true, characterData: true });
    setInterval(check, 50);  // the canvas' opacity is a style change, not a DOM mutation
  });
})();
"""
"""The first-screen milestones, timed in the page. Waiting for them from Playwright instead adds
its own polling latency, which on the loaded 2-core machine was seconds (the canvas found 12 s
after the page had created it)."""


def _marks(page, keys: tuple[str, ...], timeout_s: float) -> dict[str, float]:
    """Wait until the page has timed ``keys``; their epoch times in s."""
    page.wait_for_function("(ks) => ks.every((k) => (window.__tlMarks || {})[k] > 0)", arg=list(keys),
                           timeout=1e3 * timeout_s, polling=100)
    origin, marks = page.evaluate("() => [performance.timeOrigin, window.__tlMarks]")
    return {k: (origin + marks[k]) / 1e3 for k in keys}


FIRST_SCREEN_VARIANTS = ("viser", "fast")
"""``TORQUELAB_FIRST_SCREEN`` of the baseline (the former first screen) and of the new one."""


def _startup_once(variant: str, tree: Path = ROOT) -> dict:
    """One cold start: ``torquelab serve`` with ``TORQUELAB_FIRST_SCREEN=variant``, a new browser;
    the code under ``tree`` (this checkout, or a ``--before`` revision's ``app``/``core``/``assets``)."""
    from playwright.sync_api import sync_playwright

    from app import plots

    out: dict = {}
    port = free_port()
    # the bundled example has no energy model: its panels shown are those without a condition
    n_shown = sum(p.shown is None for p in plots.PANEL_LIST)
    with tempfile.TemporaryDirectory() as cache, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.add_init_script(MARKS_JS.replace("window.__tlPlots || 1e9", str(n_shown)))
        env = dict(os.environ, TORQUELAB_CACHE=cache, TORQUELAB_FIRST_SCREEN=variant, PYTHONPATH=str(tree))
        t0_wall, t0 = time.time(), time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)], cwd=tree,
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            url = f"http://127.0.0.1:{port}/"
            while True:
                try:
                    with urllib.request.urlopen(url, timeout=1) as r:
                        if r.status == 200:
                            break
                except OSError:
                    time.sleep(0.02)
            out["http_s"] = time.perf_counter() - t0
            page.goto(url)
            m = _marks(page, ("gui", "frame", "plots"), 240)
            t_open = page.evaluate("() => performance.timeOrigin") / 1e3
            out["open_s"] = t_open - t0_wall
            for k in ("gui", "frame", "plots"):
                out[f"{k}_s"] = m[k] - t0_wall
            out["frame_from_page_s"] = m["frame"] - t_open
            out["plots_from_page_s"] = m["plots"] - t_open
            out["n_shown"] = n_shown
        finally:
            proc.terminate()
            proc.wait(timeout=10)
            browser.close()
    return out


def _bare_viser_gui_s(per_client: bool = False) -> float:
    """The floor: a viser server with one markdown line and nothing else, page opened to text drawn
    (timed in the page as the dashboard's milestones are). ``per_client``: the line is built for each
    browser in viser's ``on_client_connect``, as the dashboard's GUI is (viser calls it once the
    browser has sent its first camera message, i.e. after its 3D canvas is up)."""
    import viser
    from playwright.sync_api import sync_playwright

    port = free_port()
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    if per_client:
        srv.on_client_connect(lambda client: client.gui.add_markdown("bare viser page"))
    else:
        srv.gui.add_markdown("bare viser page")
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.add_init_script("window.__tlHint = 'bare viser page';" + MARKS_JS)
            page.goto(f"http://127.0.0.1:{port}/")
            m = _marks(page, ("gui",), 120)
            t = m["gui"] - page.evaluate("() => performance.timeOrigin") / 1e3
            browser.close()
    finally:
        srv.stop()
    return t


def bench_startup(res: dict, reps: int = 2, before: str | None = None) -> None:
    """First screen of the new dashboard (``TORQUELAB_FIRST_SCREEN=fast``) and of the former one
    (``viser``: viser's environment map and shadows, icons read on the first connect, plotly.js
    and the plots with the first frame; the baseline), ``reps`` cold starts each, interleaved; medians. Also the bare-viser floor.
    ``before``: also the new first screen of git revision REF (its ``app``, ``core`` and ``assets``), interleaved,
    so that a change's effect on the first screen is measured in the same run."""
    print("1. torquelab serve -> first screen (headless Chromium, software WebGL; timed in the page); "
          f"TORQUELAB_FIRST_SCREEN=fast (new) and viser (old), {reps} cold starts each, interleaved")
    runs: dict[str, list[dict]] = {v: [] for v in FIRST_SCREEN_VARIANTS}
    tree = None
    if before is not None:
        tree = baseline_tree(before, app=True)
        runs["before"] = []
    for i in range(reps):
        order = list(FIRST_SCREEN_VARIANTS) + (["before"] if tree is not None else [])
        for v in (order if i % 2 == 0 else order[::-1]):
            runs[v].append(_startup_once("fast", tree) if v == "before" else _startup_once(v))
    med = {v: {k: float(statistics.median([r[k] for r in rs])) for k in rs[0]} for v, rs in runs.items()}
    if tree is not None:
        res["startup_before"] = {**med["before"], "ref": before, "sha": resolve(before)[:12]}
    res.update(med["fast"])
    res["startup_old"] = med["viser"]
    res["startup_runs"] = runs
    res["startup_reps"] = reps
    res["bare_gui_s"] = statistics.median(_bare_viser_gui_s() for _ in range(reps))
    res["bare_client_gui_s"] = statistics.median(_bare_viser_gui_s(per_client=True) for _ in range(reps))
    n_shown = int(med["fast"]["n_shown"])
    for label, key in (("HTTP answering", "http_s"), ("page opened", "open_s"), ("GUI with the hint drawn", "gui_s"),
                       ("first useful frame (GUI, readout, 3D scene)", "frame_s"),
                       (f"every plot drawn ({n_shown}, with cursor)", "plots_s")):
        o, n = med["viser"][key], med["fast"][key]
        print(f"   {label:48s} old {o:6.2f} s  new {n:6.2f} s  ratio {n / o:.2f}   "
              f"(new: {' '.join(f'{r[key]:.2f}' for r in runs['fast'])}; old: {' '.join(f'{r[key]:.2f}' for r in runs['viser'])})")
    if tree is not None:
        b = med["before"]
        for label, key in (("first useful frame", "frame_s"), ("the same after the page was opened", "frame_from_page_s"),
                           ("every plot drawn", "plots_s")):
            print(f"   {label} against {before} ({resolve(before)[:12]}, its new first screen, interleaved): "
                  f"before {b[key]:.2f} s  this {med['fast'][key]:.2f} s  ratio {med['fast'][key] / b[key]:.2f}   "
                  f"(before: {' '.join(f'{r[key]:.2f}' for r in runs['before'])})")
    print(f"   new: first useful frame {med['fast']['frame_from_page_s']:.2f} s after the page was opened, every plot "
          f"{med['fast']['plots_from_page_s']:.2f} s (goal < {FIRST_SCREEN_GOAL_S:g} s after the page was opened); "
          f"floor: a bare viser page shows its text {res['bare_gui_s']:.2f} s after it was opened, "
          f"{res['bare_client_gui_s']:.2f} s when the text is built per browser")


def _update_with_setters(self, fs) -> None:
    """``RunScene.update`` as it was before ``app.sceneprops``: viser's setters, one message per
    property (the baseline of the scene-update figure; same values, same end state)."""
    from app.scene import utilisation_colors
    from app.visual import quat_z

    h = self.handles
    h["car"].position = fs.position_m
    h["car"].wxyz = quat_z(fs.yaw_rad)
    h["tyres"].batched_wxyzs = fs.wheel_wxyz
    h["rims"].batched_wxyzs = fs.wheel_wxyz
    pts, cols = self._circle_geometry(fs.circle_radius_m, fs.friction_use)
    h["circles"].points = pts
    h["circles"].colors = cols
    h["arrows"].points = self._arrow_points(fs.force_m)
    h["arrows"].colors = utilisation_colors(fs.friction_use)
    h["bars"].batched_positions = self._bar_positions(fs.torque_nm)
    h["bars"].batched_scales = self._bar_scales(fs.torque_nm)
    h["bars"].batched_colors = self._bar_colors(fs.torque_nm, fs.faulted)
    self._update_fault_rings_and_label(fs)


def bench_frame_micro(runs, res: dict) -> None:
    import viser

    from app.dashboard.browser import cursor_js
    from app.scene import PlaybackData, RunScene

    print("2a. one playback frame, no client connected")
    traj = runs[0]
    data = PlaybackData(traj)
    ts = [data.t0 + (data.t1 - data.t0) * k / 997 for k in range(1000)]
    t = time.perf_counter()
    for x in ts:
        data.frame(x)
    res["interp_ms"] = 1e3 * (time.perf_counter() - t) / len(ts)
    t = time.perf_counter()
    for x in ts:
        fs = data.frame(x)
        cursor_js(fs.s_m, fs.ay_mps2, fs.ax_mps2, fs.position_m[0], fs.position_m[1])
    res["cursor_js_ms"] = 1e3 * (time.perf_counter() - t) / len(ts) - res["interp_ms"]
    print(f"   interpolation (PlaybackData.frame)   {res['interp_ms']:8.3f} ms")
    print(f"   cursor message (cursor_js)           {res['cursor_js_ms']:8.3f} ms")
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        rs = RunScene(srv.scene)
        rs.show_run(data, [PlaybackData(runs[1])] if len(runs) > 1 else None)
        times, setters = [], []
        counted = [0, 0]
        iface = srv.scene._websock_interface
        real_queue = iface.queue_message
        which = [0]

        def queue(message):
            counted[which[0]] += 1
            return real_queue(message)

        iface.queue_message = queue
        for k, x in enumerate(ts[:600]):  # interleaved: RunScene.update, then the same with viser's setters
            fs = data.frame(x)
            which[0] = k % 2
            t = time.perf_counter()
            with srv.atomic():
                (rs.update if k % 2 == 0 else _update_with_setters.__get__(rs))(fs)
            (times if k % 2 == 0 else setters).append(time.perf_counter() - t)
        del iface.queue_message
        res["scene"] = summary(times)
        res["scene_setters"] = summary(setters)
        res["scene_messages"] = counted[0] / len(times)
        res["scene_setters_messages"] = counted[1] / len(setters)
        print(f"   scene update (RunScene.update)       {fmt(res['scene'])}  {res['scene_messages']:.1f} messages")
        print(f"   the same with viser's setters        {fmt(res['scene_setters'])}  {res['scene_setters_messages']:.1f} "
              "messages (baseline: one message per property)")
    finally:
        srv.stop()


class _FrameProbe:
    """Per ``Session.render`` call: wall time, the calling thread's CPU time and its time waiting
    for a CPU (``/proc/self/task/TID/schedstat``: runnable, another task running)."""

    def __init__(self, sess) -> None:
        self.samples: list[tuple[float, float, float]] = []
        self.messages = 0  # queued for the browser by the frames
        self.sess, real = sess, sess.render
        conn = sess.client._websock_connection
        real_queue = conn.queue_message
        frame_thread: list[int] = []

        def queue(message):
            if frame_thread and threading.get_ident() == frame_thread[0]:
                self.messages += 1
            return real_queue(message)

        conn.queue_message = queue
        self._conn = conn

        def runq() -> float:
            try:
                with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as f:
                    return int(f.read().split()[1]) * 1e-9
            except (OSError, IndexError, ValueError):
                return float("nan")

        def render(*a, **kw):
            frame_thread[:] = [threading.get_ident()]
            w, c, q = time.perf_counter(), time.thread_time(), runq()
            try:
                return real(*a, **kw)
            finally:
                self.samples.append((time.perf_counter() - w, time.thread_time() - c, runq() - q))

        sess.render = render

    def clear(self) -> None:
        self.samples.clear()
        self.messages = 0

    def close(self) -> None:
        del self.sess.render  # the class's method again
        del self._conn.queue_message


class _Confinement:
    """Put the browser (every process but this one: Chromium and Playwright's driver) on CPU 1 and
    this process's threads on CPU 0, or give everything both CPUs again: the server's core then
    is not shared with the browser, as when the browser runs on another machine."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def _tasks(self, pid: int) -> list[int]:
        try:
            return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            return []

    def _others(self) -> set[int]:
        out: set[int] = set()
        for d in os.listdir("/proc"):
            if d.isdigit() and int(d) != self.pid:
                try:
                    cmd = Path(f"/proc/{d}/cmdline").read_bytes()
                except OSError:
                    continue
                if b"chrom" in cmd or b"playwright" in cmd:
                    out.add(int(d))
        return out

    def apply(self, confined: bool) -> None:
        every = set(range(os.cpu_count() or 1))
        for pid, cpus in [(self.pid, {0} if confined else every)] + [(p, {1} if confined else every) for p in self._others()]:
            for t in self._tasks(pid):
                try:
                    os.sched_setaffinity(t, cpus)
                except OSError:
                    pass


def _bench_with_a_solve(dash, sess, page, pin: _Confinement, res: dict) -> None:
    """2c. Frames while a solve runs in the dashboard's worker on the server's core (the browser on
    the other): the worker at its shipped priority (``app.dashboard.worker.NICE_INCREMENT`` below
    the dashboard) and, interleaved, at the dashboard's own (the baseline; renicing back up needs
    the privilege to raise a priority, else the baseline is skipped)."""
    from app.dashboard.solvejob import SolveRequest
    from app.dashboard.worker import NICE_INCREMENT

    print("2c. Session.render while a solve runs in the worker (server and worker on one core, the browser on the other)")
    job = dash.jobs.submit(SolveRequest(track="norisring", ds_m=2.0, limits="motors"), owner=None)
    end = time.time() + 120
    while job.iteration < 2 and not job.final and time.time() < end:
        time.sleep(0.05)
    proc = dash.jobs._proc
    if job.final or proc is None:
        print(f"   skipped: the solve did not start ({job.state}: {job.message})")
        return
    own = os.getpriority(os.PRIO_PROCESS, 0)
    shipped = os.getpriority(os.PRIO_PROCESS, proc.pid)
    frames = _FrameProbe(sess)
    got: dict[str, list] = {"shipped": [], "same": []}
    sess.toggle_play()
    try:
        for k in range(16):
            v = ("shipped", "same")[k % 2]
            pin.apply(True)
            for t in pin._tasks(proc.pid):
                os.sched_setaffinity(t, {0})
            try:
                for t in pin._tasks(proc.pid):
                    os.setpriority(os.PRIO_PROCESS, t, shipped if v == "shipped" else own)
            except PermissionError:
                if v == "same":
                    print("   (no privilege to raise the worker's priority: the baseline is skipped)")
                    got.pop("same")
                    break
            frames.clear()
            page.wait_for_timeout(750)
            if job.final:
                break
            got[v].extend(frames.samples[2:])
    finally:
        sess.toggle_play()
        frames.close()
        pin.apply(False)
        for t in pin._tasks(proc.pid):
            try:
                os.sched_setaffinity(t, set(range(os.cpu_count() or 1)))
                os.setpriority(os.PRIO_PROCESS, t, shipped)
            except OSError:
                pass
        dash.jobs.cancel(job.id)
    res["solve_nice"] = shipped - own
    assert shipped - own == min(NICE_INCREMENT, 19 - own), (shipped, own)
    for v, key, label in (("shipped", "render_solving", f"worker at +{shipped - own} (as shipped)"),
                          ("same", "render_solving_same", "worker at the server's priority")):
        if got.get(v):
            res[key] = summary([x[0] for x in got[v]])
            res[key + "_runq"] = summary([x[2] for x in got[v]])
            print(f"   Session.render, {label:32s} {fmt(res[key])}")
            print(f"       waiting for a CPU (run queue)                {fmt(res[key + '_runq'])}")


def bench_live(runs, res: dict) -> None:
    from playwright.sync_api import sync_playwright

    from app import plots
    from app.dashboard import Dashboard

    print("2b/3. with a browser connected (in-process server), playing with a compared run")
    port = free_port()
    with tempfile.TemporaryDirectory() as cache:
        # the worker's solves too get a cache of their own (TORQUELAB_CACHE, inherited): a 2c solve that
        # finished before its cancel was cached in the user's cache, and the next run's 2c was skipped
        saved_cache = os.environ.get("TORQUELAB_CACHE")
        os.environ["TORQUELAB_CACHE"] = cache
        dash = Dashboard(port=port, example="none", cache_dir=cache, verbose=False)
        try:
            stored = [dash.store.add(r, origin="example", persist=False) for r in runs]
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.goto(f"http://127.0.0.1:{port}/")
                page.get_by_text("km/h ·").first.wait_for(timeout=120_000)
                # the first screen complete (the plots follow the first frame), then a moment of quiet
                page.wait_for_function("(n) => { const g = [...document.querySelectorAll('.js-plotly-plot')]; "
                                       "return g.length >= n && g.every((gd) => gd.querySelector("
                                       "':scope > .tl-cursor, :scope > .tl-dot')); }",
                                       arg=sum(p.shown is None for p in plots.PANEL_LIST), timeout=180_000, polling=100)
                sess = next(iter(dash.sessions.values()))
                page.wait_for_timeout(1500)
                real_cursor = sess.bridge.cursor
                frames = _FrameProbe(sess)
                pin = _Confinement(os.getpid()) if (os.cpu_count() or 1) >= 2 else None
                variants = [("shared", True), ("shared", False)] + ([("confined", True)] if pin else [])
                got: dict = {v: [] for v in variants}
                per_frame: list[float] = []
                sess.toggle_play()
                try:
                    for k in range(8 * len(variants)):  # interleaved blocks of 0.75 s
                        v = variants[k % len(variants)]
                        if pin:
                            pin.apply(v[0] == "confined")
                        sess.bridge.cursor = real_cursor if v[1] else (lambda *a, **kw: None)
                        frames.clear()
                        page.wait_for_timeout(750)
                        got[v].extend(frames.samples[2:])
                        if v == ("shared", True) and frames.samples:
                            per_frame.append(frames.messages / len(frames.samples))
                finally:
                    if pin:
                        pin.apply(False)
                    sess.toggle_play()
                    sess.bridge.cursor = real_cursor
                    frames.close()
                for key, v in (("render", ("shared", True)), ("render_nocursor", ("shared", False)),
                               ("render_confined", ("confined", True))):
                    if v in got:
                        res[key] = summary([x[0] for x in got[v]])
                        res[key + "_cpu"] = summary([x[1] for x in got[v]])
                        res[key + "_runq"] = summary([x[2] for x in got[v]])
                for key, label in (("render", "cursor on, browser sharing the 2 cores"),
                                   ("render_nocursor", "cursor off (baseline), sharing     "),
                                   ("render_confined", "cursor on, browser on the other core")):
                    if key in res:
                        print(f"   Session.render, {label} {fmt(res[key])}")
                        print(f"       the frame thread's CPU time          {fmt(res[key + '_cpu'])}")
                        print(f"       waiting for a CPU (run queue)        {fmt(res[key + '_runq'])}")
                print(f"   ratio of medians cursor on/off                {res['render']['median'] / res['render_nocursor']['median']:8.2f}")
                res["messages_per_frame"] = statistics.mean(per_frame) if per_frame else float("nan")
                print(f"   messages queued per frame (cursor on)         {res['messages_per_frame']:8.1f}")
                if pin:
                    _bench_with_a_solve(dash, sess, page, pin, res)
                if len(stored) >= 2:
                    a, b = stored[0], stored[1]
                    page.wait_for_timeout(500)  # let the background pre-build finish, then drop it
                    for r in stored:
                        r._figures.clear()
                    sess.select_run(b, [a])  # builds the figures of the pair (b, a)
                    res["switch_new_ms"] = 1e3 * sess.last_switch_s
                    page.wait_for_timeout(500)
                    cached = []
                    for _ in range(10):
                        sess.select_run(a, [b])
                        cached.append(sess.last_switch_s)
                        sess.select_run(b, [a])
                        cached.append(sess.last_switch_s)
                    res["switch_cached"] = summary(cached)
                    print(f"   switch to a new run pair (plots built) {res['switch_new_ms']:8.1f} ms")
                    print(f"   switch to a cached run              {fmt(res['switch_cached'])}")
                    t = time.perf_counter()
                    sess.select_run(a, None)
                    page.get_by_text("km/h ·").first.wait_for()
                    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
                    res["switch_browser_s"] = time.perf_counter() - t
                    print(f"   switch incl. browser repaint (approx) {ms(res['switch_browser_s'])}")
                browser.close()
        finally:
            dash.stop()
            if saved_cache is None:
                os.environ.pop("TORQUELAB_CACHE", None)
            else:
                os.environ["TORQUELAB_CACHE"] = saved_cache


def write(res: dict, m0: dict, m1: dict, runs) -> None:
    from app import plots

    path = ROOT / "docs" / "benchmarks.md"

    def ok(v: float, tgt: float) -> str:
        return "met" if v < tgt else "**missed**"

    r, r0 = res["render"], res["render_nocursor"]
    old = res["startup_old"]

    def vs(key: str) -> str:
        return f"(old {old[key]:.2f} s, ratio {res[key] / old[key]:.2f})"

    def spread(x: dict) -> str:  # one frame measure: median, p95 and max
        return f"{1e3 * x['median']:.2f} ms median, {1e3 * x['p95']:.2f} ms p95, {1e3 * x['max']:.1f} ms max"

    def mp(key: str) -> str:  # median / p95 of a per-frame figure
        return f"{1e3 * res[key]['median']:.2f} / {1e3 * res[key]['p95']:.2f} ms"

    def verdict(x: dict) -> str:
        return (f"< {FRAME_TARGET_MS:g} ms: median {ok(1e3 * x['median'], FRAME_TARGET_MS)}, "
                f"p95 {ok(1e3 * x['p95'], FRAME_TARGET_MS)}")

    lines = [BEGIN, "## Dashboard (`benchmarks/dashboard.py`)", "",
             f"Measured {m0['date']} on `{m0['host']}`: {m0['cpu']}, {m0['cores']} cores, "
             f"{machine_use(m0['load'][0], m1['load'][0])}; python {m0['python']}, "
             f"viser {m0['viser']}, plotly {m0['plotly']}, {m0['chromium'] or 'headless Chromium'} rendering WebGL in "
             f"software, so the browser-side figures are pessimistic. One run of the script; runs: the bundled hairpin "
             f"optimal/causal pair ({runs[0].n_samples} samples), {len(plots.PANEL_LIST)} plot panels. First screen: "
             f"median of {res['startup_reps']} cold starts (server and browser) each of the new first screen "
             f"(`app/dashboard/firstscreen.py`) and the old one (`TORQUELAB_FIRST_SCREEN=viser`: viser's environment map "
             f"and shadowed lights, viser's icons read on the first connect, standard materials, the overlays and plotly.js and the plots with the first frame, "
             f"the server started after the solver side), interleaved; each milestone timed in "
             f"the page when it is first drawn (two animation frames after it holds), from `torquelab serve`'s start "
             f"(the page opened as soon as the server answers HTTP, the server still starting its solver side) and from "
             f"the page opened (navigation start, the origin of browsers' own first-paint timings: the first screen's "
             f"goal).", "",
             "| measure | figure | target |", "|---|---|---|",
             f"| `torquelab serve` → HTTP answering | {res['http_s']:.2f} s {vs('http_s')} | |",
             f"| → GUI with the first-screen hint drawn | {res['gui_s']:.2f} s {vs('gui_s')} | |",
             f"| → first useful frame: GUI with the hint, playback readout, 3D scene with the car (canvas opaque) "
             f"| {res['frame_s']:.2f} s ({res['frame_from_page_s']:.2f} s after the page was opened; old "
             f"{old['frame_s']:.2f} s, ratio {res['frame_s'] / old['frame_s']:.2f}) "
             f"| < {FIRST_SCREEN_GOAL_S:g} s after the page was opened: {ok(res['frame_from_page_s'], FIRST_SCREEN_GOAL_S)}; "
             f"from `torquelab serve`: {ok(res['frame_s'], FIRST_SCREEN_GOAL_S)} |",
             f"| → every plot drawn with its playback cursor | {res['plots_s']:.2f} s "
             f"({res['plots_from_page_s']:.2f} s after the page was opened; old {old['plots_s']:.2f} s, ratio "
             f"{res['plots_s'] / old['plots_s']:.2f}) | |",
             *([f"| the same two against revision `{res['startup_before']['sha']}` ({res['startup_before']['ref']}; its "
                f"fast first screen, interleaved in the same run) | first useful frame {res['startup_before']['frame_s']:.2f}"
                f" s → {res['frame_s']:.2f} s (ratio {res['frame_s'] / res['startup_before']['frame_s']:.2f}; after the "
                f"page was opened {res['startup_before']['frame_from_page_s']:.2f} s → {res['frame_from_page_s']:.2f} s), every "
                f"plot {res['startup_before']['plots_s']:.2f} s → {res['plots_s']:.2f} s (ratio "
                f"{res['plots_s'] / res['startup_before']['plots_s']:.2f}) | |"] if "startup_before" in res else []),
             f"| floor: a bare viser page (one line of text) from opening to the text shown | {res['bare_gui_s']:.2f} s | |",
             f"| floor: the same line built per browser (in viser's `on_client_connect`, as the dashboard's GUI; viser "
             f"calls it after the browser's first camera message) | {res['bare_client_gui_s']:.2f} s | |",
             f"| one frame: interpolation (`PlaybackData.frame`) | {res['interp_ms']:.3f} ms | |",
             f"| one frame: building the plot-cursor message | {res['cursor_js_ms']:.3f} ms | |",
             f"| one frame: scene update with a ghost car, no client (`RunScene.update`, one message per node: "
             f"`app/sceneprops.py`) | {1e3 * res['scene']['median']:.2f} ms median, {1e3 * res['scene']['p95']:.2f} ms p95 | |",
             f"| the same with viser's setters (one message per property; same run, interleaved: the baseline) "
             f"| {1e3 * res['scene_setters']['median']:.2f} ms median, {1e3 * res['scene_setters']['p95']:.2f} ms p95 "
             f"| ratio of medians {res['scene']['median'] / res['scene_setters']['median']:.2f} |",
             f"| one frame: whole `Session.render` (scene, ghost, cursor in every plot, readout), browser playing at 30 Hz "
             f"on the same 2 cores | {spread(r)} (its thread's CPU {mp('render_cpu')}, waiting for a CPU "
             f"{mp('render_runq')}; median / p95) | {verdict(r)} |"]
    if "render_confined" in res:
        rc = res["render_confined"]
        lines += [f"| the same with the browser on the other core (the server's core not shared with it, as with a "
                  f"browser on another machine; same run, interleaved) | {spread(rc)} (CPU {mp('render_confined_cpu')}, "
                  f"waiting {mp('render_confined_runq')}) | {verdict(rc)} |"]
    if "render_solving" in res:
        rs_ = res["render_solving"]
        lines += [f"| the same, the browser on the other core, while a solve runs in the worker on the server's core "
                  f"(the worker {res['solve_nice']} nice levels below the server, as shipped) | {spread(rs_)} (waiting "
                  f"for a CPU {mp('render_solving_runq')}) | {verdict(rs_)} |"]
        if "render_solving_same" in res:
            b_ = res["render_solving_same"]
            lines += [f"| the same with the worker at the server's priority (same run, interleaved: the baseline) "
                      f"| {spread(b_)} (waiting {mp('render_solving_same_runq')}) | ratio of p95s "
                      f"{rs_['p95'] / b_['p95']:.2f} |"]
    lines += [f"| the same as the first with the plot cursor off (same run, interleaved: the cursor's baseline) "
              f"| {1e3 * r0['median']:.2f} ms median, {1e3 * r0['p95']:.2f} ms p95 | ratio of medians {r['median'] / r0['median']:.2f} |"]
    if "switch_new_ms" in res:
        sc = res["switch_cached"]
        lines += [f"| switch to a new run pair ({len(plots.PANEL_LIST)} figures built and sent) | {res['switch_new_ms']:.0f} ms | |",
                  f"| switch to a cached run (server side) | {1e3 * sc['median']:.2f} ms median, {1e3 * sc['p95']:.1f} ms p95 "
                  f"| < {SWITCH_TARGET_MS:g} ms: {ok(1e3 * sc['p95'], SWITCH_TARGET_MS)} |",
                  f"| switch incl. the browser redrawing the plots (software WebGL) | {res['switch_browser_s']:.2f} s | |"]
    lines += ["", "First screen: viser's default environment map kept the 3D canvas at 5 % opacity until its HDR "
              "image was decoded, prefiltered and faded in over five rendered frames (the old first useful frame; in the "
              "CDP trace one GPU flush of 12 s); `app/dashboard/firstscreen.py` lights the scene without it and without "
              "shadow maps, reads viser's icons at start-up (its icon zip opened once) and imports no SciPy to start, draws the meshes with the toon material (a smaller shader "
              "for SwiftShader to compile), builds the per-wheel overlays hidden and shows them, with the Scenario tab, "
              "once the browser reports its first frame drawn, and sends plotly.js and the plots at its next report; `torquelab serve` starts viser's server before "
              "the solver side, which starts while the browser loads the page; it draws the road's markings and the "
              "racing lines as meshes in the car's material instead of viser's world-unit line shader, builds the "
              "ground grid and the other tabs with the plots, starts the solver's "
              "worker and builds the example's figures once no browser is drawing its first screen, and stops viser's "
              "160 ms panel ease (which redrew the scene at every step). The floor says what is left to viser: its bare page takes "
              f"{res['bare_gui_s']:.2f} s from opening to text drawn, {res['bare_client_gui_s']:.2f} s when the text "
              "is built per browser as the dashboard's GUI must be (each browser its own run, playback and jobs); the "
              f"dashboard's first useful frame {res['frame_from_page_s']:.2f} s, of which "
              f"{res['frame_from_page_s'] - res['bare_client_gui_s']:.2f} s is its own GUI and scene drawn in software "
              "WebGL.",
              "", "The plot cursor is a DOM overlay moved by a ~100-byte message per frame (`app/dashboard/browser.py`); "
              "the figures are never resent during playback. A frame queues one message per scene node "
              f"(`app/sceneprops.py`): {res['messages_per_frame']:.1f} messages per frame while playing in this run; the "
              f"scene update alone queues {res['scene_messages']:.1f} per frame, {res['scene_setters_messages']:.1f} with "
              "viser's setters, each also cast without viser's per-call type-hint checks. What is left of the p95 when the browser shares the server's two cores is time the frame's "
              "thread spends runnable but waiting for a CPU (the run-queue column, from `/proc/self/task/*/schedstat`): "
              "headless Chromium draws WebGL in software at 30 Hz and takes most of both cores. With the browser's "
              "processes confined to the other core (`os.sched_setaffinity`, interleaved in the same run) that wait "
              "goes away; what remains is the frame's own work and viser's event-loop thread, which serialises the "
              "frame's messages under the same GIL once the frame's atomic block ends.", END]
    replace_doc_section(path, "\n".join(lines) + "\n", BEGIN, END)
    print(f"wrote the dashboard section of {path}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help="record the figures in docs/benchmarks.md")
    ap.add_argument("--startup-reps", type=int, default=3, help="cold starts per plotly.js bundle (default 3)")
    ap.add_argument("--before", metavar="REF", help="also time the first screen of git revision REF, interleaved")
    args = ap.parse_args()
    runs = example_runs()
    if not runs:
        print("no bundled example runs in assets/examples/; run assets/examples/make_examples.py first")
        return 1
    m0 = machine()
    print(f"# {m0['date']} {m0['cpu']} x{m0['cores']}, load {m0['load'][0]:.1f}; viser {m0['viser']}, {m0['chromium']}")
    print(f"runs: {', '.join(r.label or '?' for r in runs)} ({runs[0].n_samples} samples)")
    res: dict = {}
    if not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} absent: only the server-side micro benchmark runs")
        bench_frame_micro(runs, res)
        return 0
    if args.before is not None:
        resolve(args.before)  # a revision this checkout lacks: one line, before anything runs
    bench_startup(res, reps=args.startup_reps, before=args.before)
    bench_frame_micro(runs, res)
    bench_live(runs, res)
    if args.write:
        write(res, m0, machine(), runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
