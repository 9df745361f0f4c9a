"""The dashboard's first screen (app/dashboard/firstscreen.py): no environment map and no shadow maps,
viser's icons read at start-up, the plots sent once the browser reports its first frame drawn."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from app.dashboard import firstscreen
from app.dashboard.browser import SCRIPT, Bridge

ROOT = Path(__file__).resolve().parent.parent


def test_mode_from_the_environment(monkeypatch):
    monkeypatch.delenv(firstscreen.ENV, raising=False)
    assert firstscreen.mode() == "fast"
    monkeypatch.setenv(firstscreen.ENV, " Viser ")
    assert firstscreen.mode() == "viser"
    monkeypatch.setenv(firstscreen.ENV, "quick")
    with pytest.raises(firstscreen.FirstScreenError, match="TORQUELAB_FIRST_SCREEN='quick': use 'fast' or 'viser'"):
        firstscreen.mode()


def test_mesh_material_follows_the_mode(monkeypatch):
    monkeypatch.delenv(firstscreen.ENV, raising=False)
    assert firstscreen.mesh_material() == firstscreen.FAST_MESH_MATERIAL == "toon3"
    monkeypatch.setenv(firstscreen.ENV, "viser")
    assert firstscreen.mesh_material() == "standard"


def _lighting_messages(monkeypatch) -> list:
    """The messages ``configure_lighting`` queues on a real viser server's scene."""
    import viser

    from tests.helpers import free_port, spy_scene_messages

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        sent = spy_scene_messages(monkeypatch, server.scene)
        firstscreen.configure_lighting(server.scene)
        return sent
    finally:
        server.stop()


def test_fast_lighting_has_no_environment_map_and_no_shadow_maps(monkeypatch):
    monkeypatch.delenv(firstscreen.ENV, raising=False)
    by_type = {type(m).__name__: m for m in _lighting_messages(monkeypatch)}
    assert by_type["EnvironmentMapMessage"].hdri_data is None  # viser's client then mounts no map, no fade-in
    lights = by_type["EnableLightsMessage"]
    assert lights.enabled is True and lights.cast_shadow is False
    amb = next(m for m in by_type.values() if "Ambient" in type(m).__name__)
    assert firstscreen.AMBIENT_INTENSITY > 0 and amb.props.intensity == pytest.approx(firstscreen.AMBIENT_INTENSITY)
    # the former first screen: viser's defaults untouched
    monkeypatch.setenv(firstscreen.ENV, "viser")
    assert _lighting_messages(monkeypatch) == []


def test_every_icon_of_the_gui_is_read_at_start_up():
    from viser import _icons

    from app.dashboard.tabs import TABS

    warmed = set(firstscreen.GUI_ICONS) | {t.icon for t in TABS}
    used = set()
    for src in (ROOT / "app" / "dashboard").rglob("*.py"):
        text = src.read_text()
        used |= set(re.findall(r"""\bicon\s*=\s*["']([a-z0-9-]+)["']""", text))  # icon="x", a tab's icon = "x"
        for rhs in re.findall(r"\.icon\s*=\s*(.+)", text):  # handle.icon = "a" if ... else "b"
            used |= set(re.findall(r"""["']([a-z0-9-]+)["']""", rhs))
    assert used and used <= warmed, used - warmed
    _icons.svg_from_icon.cache_clear()
    firstscreen.warm_icons(sorted(warmed))
    before = _icons.svg_from_icon.cache_info()
    assert before.currsize == len(warmed)
    for name in sorted(used):
        assert _icons.svg_from_icon(name).lstrip().startswith("<svg")
    after = _icons.svg_from_icon.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + len(used)  # no zip opened on connect


def test_the_browser_reports_its_first_frame_through_the_hidden_field():
    got: list[str] = []
    b = object.__new__(Bridge)
    b.on_seek, b.on_pick, b.on_upload_refused = got.append, got.append, None
    b.on_painted = lambda: got.append("painted")

    class Field:
        value = ""

    b.w_seek = Field()
    ev = type("Ev", (), {"client": object()})()
    for v in (f"{firstscreen.PAINTED_NOTE}|1", "12.5|2"):
        b.w_seek.value = v
        b._on_update(ev)
    assert got == ["painted", 12.5]
    assert f'tl.note("{firstscreen.PAINTED_NOTE}", [])' in SCRIPT


ORDER_JS = r"""
(() => {
  const m = window.__order = {};
  const check = () => {
    const t = document.body ? document.body.textContent : "";
    const c = [...document.querySelectorAll("canvas")];
    if (!("frame" in m) && t.includes("First: press Play") && t.includes("km/h ·") && c.length) {
      m.frame = performance.now();  // and how opaque the 3D canvas is then (viser's environment map: 5 %)
      m.opacity = Math.min(...c.map((e) => (e.style.opacity ? parseFloat(e.style.opacity) : 1)));
    }
    if (!("plot" in m) && document.querySelector(".js-plotly-plot")) m.plot = performance.now();
  };
  document.addEventListener("DOMContentLoaded", () => {
    new MutationObserver(check).observe(document.body, { childList: true, subtree: true, characterData: true,
                                                           attributes: true, attributeFilter: ["style"] });
  });
})();
"""


@pytest.mark.browser
@pytest.mark.slow
def test_the_plots_follow_the_first_frame_in_a_browser(monkeypatch, tmp_path):
    """In headless Chromium: the GUI with the hint, the readout and the 3D canvas are in the page
    before the first plot, the canvas opaque by then (no environment map fading in); the plots came because
    the browser reported its frame (the fallback pushed out of reach), with their cursors; the solver's
    worker started once that frame was drawn."""
    from playwright.sync_api import sync_playwright

    from app.dashboard import Dashboard
    from tests.helpers import CHROMIUM, CHROMIUM_ARGS, first_screen, free_port

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is absent (install Debian's chromium: apt-get install -y chromium)")
    monkeypatch.delenv(firstscreen.ENV, raising=False)
    monkeypatch.setattr(firstscreen, "PLOTS_FALLBACK_S", 900.0)
    monkeypatch.setattr(firstscreen, "DEFER_IDLE_S", 900.0)  # the worker waits for this browser's first frame
    dash = Dashboard(port=free_port(), example=None, cache_dir=tmp_path / "cache", verbose=False)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.add_init_script(ORDER_JS)
                first_screen(page, f"http://127.0.0.1:{dash.port}/", timeout_ms=240_000)
                order = page.evaluate("() => window.__order")
                assert order["frame"] < order["plot"], order
                assert order["opacity"] == 1, order
                (sess,) = dash.sessions.values()
                assert sess.plots_released_by == "painted"
                assert len(sess.w_plots) >= 8
                # the per-wheel overlays, built hidden, were shown with the plots; the meshes are toon
                assert sess.scene.material == firstscreen.FAST_MESH_MATERIAL
                assert all(sess.scene.handles[n].visible for n in sess.scene.OVERLAYS)
                # the solver's worker started after the first frame, not while it was drawn
                assert _wait_for(lambda: _worker_up(dash), 60)
                assert dash.deferred_reason == "first frame"
            finally:
                browser.close()
    finally:
        dash.stop()


def test_benchmarks_page_states_the_first_screen_it_measured():
    """docs/benchmarks.md's dashboard section (benchmarks/dashboard.py --write): the first useful frame
    against the same run's old first screen, its ratio and its verdict consistent with the figures,
    every plot on its own line, the bare-viser floor."""
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    sec = page.split("<!-- dashboard:begin -->", 1)[1].split("<!-- dashboard:end -->", 1)[0]
    assert "TORQUELAB_FIRST_SCREEN=viser" in sec
    m = re.search(r"\| → first useful frame: [^|]*\| ([\d.]+) s \(([\d.]+) s after the page was opened; old ([\d.]+) s, "
                  r"ratio ([\d.]+)\) \| < 3 s after the page was opened: (met|\*\*missed\*\*); "
                  r"from `torquelab serve`: (met|\*\*missed\*\*) \|", sec)
    assert m, "no first-useful-frame row"
    new, from_page, old, ratio = (float(x) for x in m.groups()[:4])
    assert from_page < new and ratio == pytest.approx(new / old, abs=0.006)
    # the goal after the page was opened (navigation start), and from the server's start as well
    assert (m.group(5) == "met") == (from_page < 3.0) and (m.group(6) == "met") == (new < 3.0)
    before = re.search(r"\| the same two against revision `[0-9a-f]+` [^|]*\| first useful frame ([\d.]+) s → ([\d.]+) s "
                       r"\(ratio ([\d.]+); after the page was opened ([\d.]+) s → ([\d.]+) s\)", sec)
    if before is not None:  # (benchmarks/dashboard.py --before REF)
        b0, b1, br, p0, p1 = (float(x) for x in before.groups())
        assert b1 == new and p1 == from_page and br == pytest.approx(b1 / b0, abs=0.006) and p0 < b0
    p = re.search(r"\| → every plot drawn with its playback cursor \| ([\d.]+) s \(([\d.]+) s after the page was opened; "
                  r"old ([\d.]+) s, ratio ([\d.]+)\)", sec)
    assert p and float(p.group(1)) >= new and float(p.group(4)) == pytest.approx(float(p.group(1)) / float(p.group(3)),
                                                                                  abs=0.006)
    floor = re.search(r"\| floor: a bare viser page [^|]*\| ([\d.]+) s \|", sec)
    assert floor and 0 < float(floor.group(1)) < from_page
    per = re.search(r"\| floor: the same line built per browser [^|]*\| ([\d.]+) s \|", sec)
    assert per and 0 < float(per.group(1)) < from_page
    own = re.search(r"first useful frame ([\d.]+) s, of which ([\d.]+) s is its own GUI and scene", sec)
    assert own and float(own.group(1)) == from_page
    assert float(own.group(2)) == pytest.approx(from_page - float(per.group(1)), abs=0.011)


def test_benchmarks_page_states_the_frame_cost_it_measured():
    """The dashboard section's frame rows: the scene update against viser's setters measured in the
    same run (ratio consistent), each Session.render row's verdict consistent with its figures, the
    thread's CPU and run-queue wait never above the frame's wall time at the median."""
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    sec = page.split("<!-- dashboard:begin -->", 1)[1].split("<!-- dashboard:end -->", 1)[0]
    new = re.search(r"\| one frame: scene update [^|]*\| ([\d.]+) ms median", sec)
    old = re.search(r"\| the same with viser's setters [^|]*\| ([\d.]+) ms median, [\d.]+ ms p95 \| ratio of medians "
                    r"([\d.]+) \|", sec)
    assert new and old, "no scene-update rows"
    assert float(old.group(2)) == pytest.approx(float(new.group(1)) / float(old.group(1)), abs=0.03)
    rows = re.findall(r"\| (one frame: whole `Session.render`|the same with the browser on the other core)[^|]*\| "
                      r"([\d.]+) ms median, ([\d.]+) ms p95, [\d.]+ ms max \((?:its thread's )?CPU ([\d.]+) / [\d.]+ ms, "
                      r"waiting(?: for a CPU)? ([\d.]+) / [\d.]+ ms[^|]*\| < 5 ms: median (met|\*\*missed\*\*), "
                      r"p95 (met|\*\*missed\*\*) \|", sec)
    assert len(rows) == 2, "the shared and the confined Session.render rows"
    for _, med, p95, cpu, runq, v_med, v_p95 in rows:
        assert (v_med == "met") == (float(med) < 5.0) and (v_p95 == "met") == (float(p95) < 5.0)
        assert float(cpu) <= float(med) * 1.05 and float(runq) <= float(med)


def test_a_browser_gone_before_its_first_frame_is_sent_nothing_more(monkeypatch, tmp_path):
    """A browser that disconnects while its plots are held (it never reported a frame): the
    fallback timer is cancelled and a late timer or report sends nothing, so viser never warns of
    messages queued on a closed connection (it did, from the timer's thread, during later tests)."""
    import time
    import warnings

    import viser
    from viser import _messages
    from websockets.sync.client import connect

    from app.dashboard import Dashboard
    from tests.helpers import free_port
    from tests.helpers import viser_send as _send

    monkeypatch.delenv(firstscreen.ENV, raising=False)
    monkeypatch.setattr(firstscreen, "PLOTS_FALLBACK_S", 0.5)
    dash = Dashboard(port=free_port(), example=None, cache_dir=tmp_path / "cache", verbose=False)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with connect(f"ws://127.0.0.1:{dash.port}", subprotocols=[f"viser-v{viser.__version__}"],
                         open_timeout=10, max_size=None) as ws:
                _send(ws, _messages.ViewerCameraMessage(
                    wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, -2.0, 10.0), fov=1.0, near=0.1, far=1000.0,
                    image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))
                end = time.monotonic() + 60
                def started() -> bool:  # the first screen sent, the plots held behind the fallback timer
                    return any(getattr(s, "_plots_timer", None) is not None for s in list(dash.sessions.values()))

                while time.monotonic() < end and not started():
                    try:
                        ws.recv(timeout=0.05)
                    except TimeoutError:
                        pass
                (sess,) = dash.sessions.values()
                assert sess._plots_held and sess._plots_timer is not None
            end = time.monotonic() + 10
            while time.monotonic() < end and dash.sessions:
                time.sleep(0.05)
            assert not dash.sessions and sess.closed
            time.sleep(1.5 * firstscreen.PLOTS_FALLBACK_S + 0.3)  # past the fallback
            sess.release_plots("painted")  # a report arriving late
        assert sess.plots_released_by == ""
        closed = [w for w in caught if "closed connection" in str(w.message)]
        assert not closed, [str(w.message) for w in closed]
    finally:
        dash.stop()


def test_benchmarks_page_states_the_frames_during_a_solve():
    """The dashboard section's frames while a solve runs in the worker: the shipped priority's row
    (its verdict consistent) and the same run's baseline at the server's priority (ratio consistent)."""
    from app.dashboard.worker import NICE_INCREMENT

    page = (ROOT / "docs" / "benchmarks.md").read_text()
    sec = page.split("<!-- dashboard:begin -->", 1)[1].split("<!-- dashboard:end -->", 1)[0]
    m = re.search(r"\| the same, the browser on the other core, while a solve runs in the worker [^|]*\(the worker (\d+) "
                  r"nice levels below the server, as shipped\) \| ([\d.]+) ms median, ([\d.]+) ms p95[^|]*\| < 5 ms: "
                  r"median (met|\*\*missed\*\*), p95 (met|\*\*missed\*\*) \|", sec)
    assert m, "no row for the frames during a solve"
    assert int(m.group(1)) == NICE_INCREMENT
    assert (m.group(4) == "met") == (float(m.group(2)) < 5.0) and (m.group(5) == "met") == (float(m.group(3)) < 5.0)
    b = re.search(r"\| the same with the worker at the server's priority [^|]*\| ([\d.]+) ms median, ([\d.]+) ms p95"
                  r"[^|]*\| ratio of p95s ([\d.]+) \|", sec)
    assert b, "no baseline row for the frames during a solve"
    assert float(b.group(3)) == pytest.approx(float(m.group(3)) / float(b.group(2)), abs=0.01)


def test_the_tabs_are_built_with_the_plots(monkeypatch, tmp_path):
    """fast: the first screen carries no controls tab's widgets (viser mounts every tab's widgets,
    shown or not, and the Scenario tab's took 0.1-0.2 s of the first frame); the Scenario tab goes
    out at the browser's first report, in a burst of its own, the other tabs with the plots at its
    second, each brought up to date (the runs, the shown run and its comparison), and the style
    that stops viser's panel ease went out before any GUI element."""
    import time

    import viser
    from viser import _messages
    from websockets.sync.client import connect

    from app.dashboard import Dashboard
    from app.dashboard.tabs import TABS
    from app.dashboard.tabs.runs import RunsTab
    from tests.helpers import free_port, viser_received
    from tests.helpers import viser_send as _send

    monkeypatch.delenv(firstscreen.ENV, raising=False)
    monkeypatch.setattr(firstscreen, "PLOTS_FALLBACK_S", 900.0)
    dash = Dashboard(port=free_port(), example=None, cache_dir=tmp_path / "cache", verbose=False)
    try:
        with connect(f"ws://127.0.0.1:{dash.port}", subprotocols=[f"viser-v{viser.__version__}"],
                     open_timeout=10, max_size=None) as ws:
            _send(ws, _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, -2.0, 10.0), fov=1.0, near=0.1, far=1000.0,
                image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))
            first: list[dict] = []
            end = time.monotonic() + 60
            while time.monotonic() < end and not any(getattr(s, "_plots_timer", None) for s in list(dash.sessions.values())):
                first += viser_received(ws, 0.1)
            first += viser_received(ws, 0.5)
            (sess,) = dash.sessions.values()
            assert sess.tabs == []
            assert [type(t) for t, _ in sess._deferred_tabs] == TABS
            types = [m.get("type", "") for m in first]
            js = [i for i, m in enumerate(first) if m.get("type") == "RunJavascriptMessage"
                  and m.get("source") == firstscreen.NO_DOCK_EASE_JS]
            own = types.index("ReplayDoneMessage")  # the server's shared messages come before it
            gui = [i for i, t in enumerate(types) if t.startswith("Gui") and i > own]
            assert js and gui and js[0] < gui[0], (js[:1], gui[:1])
            labels = {m.get("props", {}).get("label") for m in first if isinstance(m.get("props"), dict)}
            assert "Show run" not in labels  # the Runs tab's first widget: not on the first screen
            assert "Track" not in labels  # nor the Scenario tab's

            # the browser's first report: the Scenario tab (and the overlays) in a burst of their
            # own, another report asked for; no figure yet
            sess._on_painted()
            controls = viser_received(ws, 1.0)
            assert [type(t) for t in sess.tabs] == TABS[:1] and sess._plots_held
            control_labels = [m.get("props", {}).get("label") for m in controls if isinstance(m.get("props"), dict)]
            assert "Track" in control_labels and "Show run" not in control_labels
            assert not any(m.get("type") == "GuiPlotlyMessage" for m in controls)
            assert any(m.get("type") == "RunJavascriptMessage" and "painted()" in m.get("source", "")
                       for m in controls)
            sess._on_painted()  # the second: the figures and the other tabs
            later = viser_received(ws, 1.0)
        assert sess.plots_released_by == "painted"
        assert [type(t) for t in sess.tabs] == TABS and not sess._deferred_tabs
        later_labels = [m.get("props", {}).get("label") for m in later if isinstance(m.get("props"), dict)]
        assert "Show run" in later_labels and "Track" not in later_labels
        # the Runs tab after the figures
        first_plot = next(i for i, m in enumerate(later) if m.get("type") == "GuiPlotlyMessage")
        assert later.index(next(m for m in later if isinstance(m.get("props"), dict)
                                and m["props"].get("label") == "Show run")) > first_plot
        runs_tab = sess.tab(RunsTab)
        titles = [r.title for r in dash.store.list()]
        assert len(titles) >= 2 and list(runs_tab.w_run.options) == titles  # on_runs_changed replayed
        # on_run_selected replayed: the shown pair's comparison is written out
        assert runs_tab.w_run.value == sess.run.title and sess.compares
        assert re.search(r"is [\d.]+ s (slower|faster) than", runs_tab.w_run_info.content), runs_tab.w_run_info.content
    finally:
        dash.stop()


def test_the_former_first_screen_builds_every_tab_at_once(monkeypatch, tmp_path):
    """TORQUELAB_FIRST_SCREEN=viser (the benchmark's baseline): every tab built with the first screen,
    viser's world-unit lines, no ease style."""
    from app.dashboard import firstscreen as fs

    monkeypatch.setenv(fs.ENV, "viser")
    assert fs.defer_tabs() is False and fs.mesh_lines() is False
    monkeypatch.setenv(fs.ENV, "fast")
    assert fs.defer_tabs() is True and fs.mesh_lines() is True


# ---- the start-up work held back while a browser draws its first screen -------------------------
_IDLE_WORKER = ("import sys\n"
                "for line in sys.stdin:\n"
                "    if 'quit' in line:\n"
                "        break\n")
"""A stand-in for the solver's worker: it starts at once and leaves on "quit" or end of input."""


def _dashboard_with_idle_worker(monkeypatch, idle_s: float = 900.0, max_s: float = 900.0, mode: str = "fast"):
    """A dashboard with the stand-in worker, its first screen ``mode`` and the deferral's
    :data:`~app.dashboard.firstscreen.DEFER_IDLE_S` / ``DEFER_MAX_S`` set."""
    import sys

    from app.dashboard import Dashboard
    from tests.helpers import free_port

    monkeypatch.setenv(firstscreen.ENV, mode)
    monkeypatch.setattr(firstscreen, "DEFER_IDLE_S", idle_s)
    monkeypatch.setattr(firstscreen, "DEFER_MAX_S", max_s)
    return Dashboard(port=free_port(), example="none", cache_dir=None, verbose=False,
                     worker_cmd=[sys.executable, "-c", _IDLE_WORKER])


def _wait_for(cond, timeout_s: float) -> bool:
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _worker_up(dash) -> bool:
    proc = dash.jobs._proc
    return proc is not None and proc.poll() is None


def test_with_no_browser_the_worker_starts_once_the_server_is_idle(monkeypatch, tmp_path):
    dash = _dashboard_with_idle_worker(monkeypatch, idle_s=0.3)
    try:
        assert _wait_for(lambda: _worker_up(dash), 30)
        assert dash.deferred_reason == "idle"
    finally:
        dash.stop()
    assert dash.jobs._proc is None


def test_a_page_asked_for_holds_the_worker_until_its_first_frame(monkeypatch, tmp_path):
    """A page requested before the server went idle: no worker while that browser draws its first
    screen (here it never says it did), then the worker starts at its first frame."""
    import time
    import urllib.request

    dash = _dashboard_with_idle_worker(monkeypatch, idle_s=1.0)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{dash.port}/", timeout=10) as r:
            assert r.status == 200
        time.sleep(2.0)  # past DEFER_IDLE_S
        assert dash.jobs._proc is None and dash.deferred_reason == ""
        dash.first_screen_done()
        assert _wait_for(lambda: _worker_up(dash), 30)
        assert dash.deferred_reason == "first frame"
    finally:
        dash.stop()


def test_a_browser_that_never_draws_holds_the_worker_at_most_defer_max(monkeypatch, tmp_path):
    import urllib.request

    dash = _dashboard_with_idle_worker(monkeypatch, max_s=0.5)
    try:
        urllib.request.urlopen(f"http://127.0.0.1:{dash.port}/", timeout=10).close()
        assert _wait_for(lambda: _worker_up(dash), 30)
        assert dash.deferred_reason == "timeout"
    finally:
        dash.stop()


def test_a_solve_asked_for_before_the_worker_started_starts_it(monkeypatch, tmp_path):
    """The worker held back for a browser's first screen is started by the first job that needs it."""
    from app.dashboard.solvejob import SolveRequest

    dash = _dashboard_with_idle_worker(monkeypatch)
    try:
        assert dash.jobs._proc is None
        dash.submit(SolveRequest(track="hairpin"), owner=None)
        assert _wait_for(lambda: _worker_up(dash), 30)
        assert dash.deferred_reason == ""
    finally:
        dash.stop()


def test_the_former_first_screen_starts_the_worker_at_once(monkeypatch, tmp_path):
    dash = _dashboard_with_idle_worker(monkeypatch, mode="viser")
    try:
        assert _wait_for(lambda: _worker_up(dash), 30)
    finally:
        dash.stop()


def test_icons_read_at_start_up_are_viser_s_own(monkeypatch):
    """warm_icons hands viser's reader one opened zip: the texts it caches are those viser reads
    itself, and its zipfile module is its own again afterwards."""
    import zipfile

    from viser import _icons

    names = ("route", "player-play", "chart-line", "route")
    firstscreen.warm_icons(names)
    assert _icons.zipfile is zipfile
    with zipfile.ZipFile(_icons.ICONS_DIR / "tabler-icons.zip") as z:
        for n in names:
            assert _icons.svg_from_icon(n) == z.read(f"{n}.svg").decode("utf-8")


def test_the_dashboard_server_starts_without_scipy():
    """The dashboard's process imports no SciPy to start (core.track fits no spline for the first
    screen): the import took a third of a second beside the browser drawing its first screen."""
    import subprocess
    import sys

    code = ("import sys, tempfile\n"
            "from app.dashboard import Dashboard\n"
            "with tempfile.TemporaryDirectory() as c:\n"
            "    d = Dashboard(port=0, example=None, cache_dir=c, verbose=False)\n"
            "    import time\n"
            "    end = time.monotonic() + 60\n"
            "    while not d.deferred_reason and time.monotonic() < end:\n"
            "        time.sleep(0.05)\n"
            "    runs = d.store.list()\n"
            "    runs[0].figures_json(runs[1])  # the example's figures, as the first browser gets them\n"
            "    d.stop()\n"
            "    print(d.deferred_reason)\n"
            "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.'))[:3])\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-2:] == ["idle", "[]"]
