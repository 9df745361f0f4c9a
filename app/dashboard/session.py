"""One browser tab of the dashboard: its GUI, its 3D scene, its plots and its playback state.

Everything here goes through ``client.gui`` and ``client.scene``, so each browser has its own
selected run, compared runs, playback clock, speed factor, camera and jobs. Layout:

* a first-screen hint and the **Playback** folder (always visible): play, time, speed, x axis
  of the plots, camera, live readout, legends;
* one tab group with the tabs of :data:`app.dashboard.tabs.TABS` (one module per tab);
* this browser's plots (:data:`app.plots.PANEL_LIST`) in the dashboard's docked "Plots" tab,
  with a playback cursor drawn in the browser (:mod:`app.dashboard.browser`) and moved once
  per frame by a tiny message; a click or drag in a plot seeks there.
"""
from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from app import plots
from app.dashboard import firstscreen
from app.dashboard.browser import Bridge, move_camera, run_js
from app.dashboard.fields import error_md, esc
from app.dashboard.front import FrontPanel
from app.dashboard.jobs import Job
from app.dashboard.plotlyjs import send_plotly_js
from app.dashboard.runs import Run
from app.dashboard.tabs import TABS, Tab
from app.scene import RunScene, follow_camera, gradient_html, preview_camera, scene_legend_html

if TYPE_CHECKING:
    from app.dashboard import Dashboard

log = logging.getLogger(__name__)

CAMERAS = ("follow", "overhead", "free")
X_AXIS_CHOICES = {"distance": "s", "time": "t"}
HINT = ("First: press **Play** to watch the bundled hairpin run; then pick a track and **Solve** "
        "(Scenario tab), compare runs in the Runs tab. Click a plot to jump there.")
#: Kept for callers of the former single-module session.
NO_RUN = "(no runs yet)"
NO_COMPARE = "(none)"


class Session:
    """GUI + scene + plots + playback of one client."""

    def __init__(self, dash: Dashboard, client) -> None:
        self.dash = dash
        self.client = client
        self.client_id: int = client.client_id
        self.lock = threading.RLock()
        self.run: Run | None = None
        self.compares: list[Run] = []
        self.t = 0.0
        self.playing = False
        self.speed = 1.0
        self.x_axis = "s"
        self.camera_mode = "follow"
        self.dirty = False
        self._last_tick = time.perf_counter()
        self._last_slider = 0.0
        self._last_readout = 0.0
        self._cam_heading: float | None = None
        self._cam_applied = False
        self.frame_times: list[float] = []
        self.first_frame_sent = threading.Event()
        self.last_switch_s = 0.0
        self.tabs: list[Tab] = []
        self._camera_before_preview: str | None = None
        self.w_plots: dict[str, Any] = {}
        self._plots_held = False
        """The plots wait for the browser's first frame (see :meth:`start`)."""
        self.plots_released_by = ""
        """Why the held plots were sent: ``"painted"``, ``"fallback"`` ("": not held, or not yet)."""
        self.closed = False
        """The browser has gone (:meth:`close`): nothing more is sent to it."""
        self._plots_timer: threading.Timer | None = None
        self._controls_held = False  # fast first screen: the Scenario tab and the overlays, sent at the first report
        self._deferred_tabs: list[tuple[Tab, Any]] = []
        """Tabs (with their viser tab handles) whose widgets wait for the first frame, like the
        plots: only built tabs are in :attr:`tabs` and get the ``on_*`` hooks."""
        self.front = FrontPanel(self)

    @property
    def compare(self) -> Run | None:
        """The first compared run (None without comparison)."""
        return self.compares[0] if self.compares else None

    # construction --------------------------------------------------------------------
    def start(self) -> None:
        with self.lock:
            # fast (app/dashboard/firstscreen.py): the GUI, the scene and the first frame go out first,
            # plotly.js and the plots once the browser has drawn that frame. viser (the former way):
            # plotly.js first (the browser evaluates it while this thread builds the GUI), the plots
            # right behind the first frame.
            self._plots_held = self._controls_held = firstscreen.mode() == "fast"
            if not self._plots_held:
                send_plotly_js(self.client)
            from app.dashboard.tabs.scenario import MAX_UPLOAD_BYTES

            if self._plots_held:  # before any GUI element: the controls panel appearing would start the ease
                run_js(self.client, firstscreen.NO_DOCK_EASE_JS)
            self.bridge = Bridge(self.client, self.seek_x, self.front.pick, max_upload_bytes=MAX_UPLOAD_BYTES,
                                 on_upload_refused=self._upload_refused_in_browser,
                                 on_painted=self._on_painted)
            # fast: the per-wheel overlays are built hidden and shown with the plots (release_plots)
            self.scene = RunScene(self.client.scene, material=firstscreen.mesh_material(),
                                  overlays_visible=not self._plots_held, mesh_lines=firstscreen.mesh_lines())
            self._build_gui()
            self.on_runs_changed(select_latest=True)
            if self._plots_held:
                self.bridge.report_painted()  # queued behind the first frame
                self._plots_timer = threading.Timer(firstscreen.PLOTS_FALLBACK_S, self.release_plots, args=("fallback",))
                self._plots_timer.daemon = True
                self._plots_timer.start()

    def close(self) -> None:
        """The browser has disconnected: stop the plots' fallback timer; a late first-frame report
        or timer sends nothing (viser would warn of messages queued on a closed connection)."""
        with self.lock:
            self.closed = True
            if self._plots_timer is not None:
                self._plots_timer.cancel()

    def _on_painted(self) -> None:
        """The browser drew what was sent before its last report: after the first frame, the
        controls (:meth:`release_controls`, then another report asked for); after those, the plots
        (:meth:`release_plots`)."""
        with self.lock:
            controls = self._controls_held
        if controls:
            self.release_controls()
        else:
            self.release_plots("painted")

    def release_controls(self) -> None:
        """Build the first controls tab (Scenario) and show the scene's per-wheel overlays, once,
        in a message burst of their own: sent with plotly.js and the figures, they appeared only
        once the browser had evaluated and drawn those (1.1-1.3 s after the first frame, in
        software WebGL). The browser is asked to report again once it has drawn them."""
        with self.lock:
            if not self._controls_held or self.closed:
                return
            self._controls_held = False
            try:
                self._build_deferred_tabs(limit=1)
            except Exception:
                log.exception("tabs not built")
            try:
                if getattr(self, "scene", None) is not None:
                    self.scene.show_overlays()
                if self._plots_held:
                    self.bridge.report_painted()
            except Exception:  # the browser went away meanwhile
                log.debug("overlays not shown", exc_info=True)

    def release_plots(self, reason: str) -> None:
        """Send plotly.js, the plots and the other controls tabs, once (the Scenario tab and the
        overlays first if :meth:`release_controls` has not run): ``reason`` ``"painted"`` (the
        browser drew the controls sent after its first frame) or ``"fallback"`` (it has not said
        so within :data:`~app.dashboard.firstscreen.PLOTS_FALLBACK_S` of its connect)."""
        self.release_controls()
        with self.lock:
            if not self._plots_held or self.closed:
                return
            self._plots_held = False
            self.plots_released_by = reason
            try:
                send_plotly_js(self.client)
                if self.run is not None:
                    self._send_plots()
            except Exception:  # the browser went away meanwhile
                log.debug("plots not sent", exc_info=True)
            try:
                self._build_deferred_tabs()
            except Exception:
                log.exception("tabs not built")
        self.dash.first_screen_done()  # the start-up work held back for it may go on (Dashboard._warm_up)

    def _build_deferred_tabs(self, limit: int | None = None) -> None:
        """Build the tabs held back by :meth:`_build_gui` (the first ``limit`` of them, default
        all) and bring them up to date: the runs, the shown run and its comparison, the jobs queued
        or running."""
        with self.lock:
            n = len(self._deferred_tabs) if limit is None else limit
            pending, self._deferred_tabs = self._deferred_tabs[:n], self._deferred_tabs[n:]
            jobs = self.dash.jobs.active() if pending else []
            for t, handle in pending:
                with handle:
                    t.build()
                self.tabs.append(t)
                t.on_runs_changed()
                if self.run is not None:
                    t.on_run_selected(self.run, self.compares)
                for j in jobs:
                    t.on_job(j, None)

    def _upload_refused_in_browser(self, filename: str, size: int) -> None:
        from app.dashboard.tabs.scenario import ScenarioTab

        tab = self.tab(ScenarioTab)
        if tab is not None:
            tab.upload_refused(filename, size)

    def tab(self, cls: type) -> Any:
        """This session's instance of tab class ``cls`` (None if it is not in TABS)."""
        return next((t for t in self.tabs if isinstance(t, cls)), None)

    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.add_markdown(HINT)
        with gui.add_folder("Playback"):
            self.w_play = gui.add_button("Play", icon="player-play", hint="play / pause (this browser only)")
            self.w_time = gui.add_slider("Time [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.w_time_msg = gui.add_markdown("", visible=False)
            self.w_speed = gui.add_slider("Speed factor", min=0.1, max=4.0, step=0.1, initial_value=1.0)
            self.w_xaxis = gui.add_dropdown("Plots against", tuple(X_AXIS_CHOICES), initial_value="distance",
                                            hint="x axis of every plot: distance s or time t")
            self.w_camera = gui.add_dropdown("Camera", CAMERAS, initial_value="follow")
            self.w_readout = gui.add_markdown("")
            self.w_legend = gui.add_html("")
            self.w_scene_legend = gui.add_html(scene_legend_html())
        tabs = gui.add_tab_group()
        defer = self._plots_held and firstscreen.defer_tabs()
        for cls in TABS:
            t = cls(self)
            handle = tabs.add_tab(t.title, icon=t.icon)
            if defer:  # built with the plots (release_plots): viser mounts every tab's widgets
                self._deferred_tabs.append((t, handle))
                continue
            with handle:
                t.build()
            self.tabs.append(t)
        self.w_play.on_click(lambda e: self.toggle_play())
        self.w_time.on_update(self._on_time)
        self.w_speed.on_update(self._on_speed)
        self.w_camera.on_update(self._on_camera)
        self.w_xaxis.on_update(self._on_xaxis)
        self.client.camera.on_update(self._on_browser_camera)

    # widgets -> state ----------------------------------------------------------------
    def _on_time(self, event) -> None:
        if event.client is None:  # our own slider updates during playback
            return
        with self.lock:
            v = float(self.w_time.value)
            if self.run is not None:
                d = self.run.data
                if not d.t0 - 1e-9 <= v <= d.t1 + 0.01:
                    # the span as the slider shows it (its ends rounded outwards to 0.01 s)
                    self.w_time_msg.content = error_md(f"time {v:g} s refused: this run lasts {self.w_time.min:.2f} "
                                                       f"to {self.w_time.max:.2f} s")
                    self.w_time_msg.visible = True
                    self.w_time.value = round(self.t, 2)
                    return
            self.w_time_msg.visible = False
            self.seek(v)

    def seek(self, t_s: float) -> None:
        """Move playback to ``t_s`` (clamped to the run) and draw that frame."""
        with self.lock:
            if self.run is None:
                return
            d = self.run.data
            self.t = min(max(float(t_s), d.t0), d.t1)
            if self.w_time_msg.visible:  # a refused time no longer applies once playback moved
                self.w_time_msg.visible = False
            self._cam_heading = None  # snap the follow camera behind the car after a jump
            self.dirty = True
            if not self.playing:
                self.w_time.value = round(self.t, 2)

    def seek_x(self, x: float) -> None:
        """A click or drag in a plot at x (distance or time, whichever the plots show)."""
        with self.lock:
            if self.run is None:
                return
            t = x if self.x_axis == "t" else self.run.data.time_at_distance(x)
            self.seek(t)

    def _on_speed(self, event) -> None:
        self.speed = float(self.w_speed.value)

    def _on_camera(self, event) -> None:
        self.camera_mode = self.w_camera.value
        self._cam_heading = None
        self._cam_applied = False
        self.dirty = True

    def _on_browser_camera(self, camera) -> None:
        """The browser moved its camera: in the free camera (an orbit), keep the torque-share
        label's text running away from the car (RunScene.face_label); in a follow camera, put it
        back behind the car if the browser reset it to viser's initial camera (:meth:`_at_initial_camera`)."""
        if self.camera_mode != "free":
            # the follow cameras are ours: render() faces the label with each frame
            if self._at_initial_camera(camera):
                with self.lock:
                    self._cam_applied = False  # tick() (or the next frame) moves it behind the car again
            return
        with self.lock:
            if self.run is not None:
                self.scene.face_label(self.run.data.frame(self.t), camera.position, camera.look_at)

    def _at_initial_camera(self, camera) -> bool:
        """Whether the browser reports the server's initial camera pose (``Dashboard._layout``).

        viser's client resets its camera to that pose when its initial-camera setter runs, which
        in a cold start can be after the session's first follow-camera move: in about one cold
        start in three the browser reported the follow pose and, 0.4-0.5 s later, the initial one,
        and the camera stayed there, overlooking the track with the Camera box saying "follow"
        (2026-12-25, six cold starts, headless Chromium). Its "reset view" lands there too."""
        init = self.dash.server.initial_camera
        return bool(np.allclose(camera.position, init.position, atol=1e-3)
                    and np.allclose(camera.look_at, init.look_at, atol=1e-3))

    def _on_xaxis(self, event) -> None:
        x = X_AXIS_CHOICES.get(self.w_xaxis.value, "s")
        if x == self.x_axis:
            return
        self.x_axis = x
        if self.run is not None:
            self._send_plots()
            self.dirty = True

    def toggle_play(self) -> None:
        with self.lock:
            if self.run is None:
                return
            self.playing = not self.playing
            if self.w_time_msg.visible:
                self.w_time_msg.visible = False
            if self.playing and self.t >= self.run.data.t1 - 1e-6:
                self.t = self.run.data.t0
            self._last_tick = time.perf_counter()
            self.w_play.label = "Pause" if self.playing else "Play"
            self.w_play.icon = "player-pause" if self.playing else "player-play"
            if not self.playing:
                # paused: the time box and the readout (updated every 0.1 and 0.12 s while playing)
                # show the time the car and the plots' cursor stopped at
                self.w_time.value = round(self.t, 2)
                self.render(force_readout=True)

    # track preview -------------------------------------------------------------------
    def preview_track(self, track) -> None:
        """Show a newly picked track in the scene before it is solved (the run stays in the plots)."""
        with self.lock:
            from app.dashboard.runs import track_key

            self.scene.show_track(track, key=track_key(track))
            same = self.run is not None and self.run.track_key == track_key(track)
            self.scene.set_run_visible(same)
            if not same:
                cam = self.client.camera._state
                pos, c = preview_camera(track.x_m, track.y_m, cam.fov, cam.image_width, cam.image_height)
                if self.camera_mode != "free":
                    self._camera_before_preview = self.camera_mode
                self.w_camera.value = "free"
                self.camera_mode = "free"
                # (viser's position setter moves the look-at point along: set both at once, or the
                # preview looks past the track's centre)
                with contextlib.suppress(ValueError):  # a browser that has not reported its camera yet
                    move_camera(self.client.camera, pos, c)

    # jobs ----------------------------------------------------------------------------
    def on_job(self, job: Job, run: Run | None) -> None:
        """A job changed state (called from the job runner's thread)."""
        for t in self.tabs:
            try:
                t.on_job(job, run)
            except Exception:  # one tab's bug must not hide the others' status
                log.exception("tab %s on_job failed", type(t).__name__)

    # runs ----------------------------------------------------------------------------
    def default_compares(self, run: Run) -> list[Run]:
        """What a newly shown run is compared with: the run shown so far, if on the same road."""
        prev = self.run if self.run is not None and self.run is not run else (self.compares[0] if self.compares else None)
        if prev is None or prev is run or prev.track_key != run.track_key:
            return []
        return [prev]

    def on_runs_changed(self, select_latest: bool = False) -> None:
        runs = self.dash.store.list()
        with self.lock:
            for t in self.tabs:
                t.on_runs_changed()
            if self.w_plots:  # a new run may join the shown run's time-energy front
                self.front.update()
            if select_latest and runs and self.run is None:
                first = runs[0]
                second = next((r for r in runs[1:] if r.origin == first.origin and r.track_key == first.track_key), None)
                self.select_run(first, [second] if second is not None else [])

    def select_run(self, run: Run, compares: Run | list[Run] | None = None) -> None:
        """Show ``run`` with ``compares`` (up to three runs on the same road) overlaid: scene,
        timeline, first frame, then the plots. Instant for cached sets; the first frame goes out
        before the plots so the scene is alive while plotly.js draws."""
        t0 = time.perf_counter()
        cs = [] if compares is None else [compares] if isinstance(compares, Run) else list(compares)
        seen: set[str] = {run.key}
        keep = []
        for c in cs:
            if c is None or c.key in seen or c.track_key != run.track_key:
                continue
            seen.add(c.key)
            keep.append(c)
        cs = keep[:plots.MAX_RUNS - 1]
        with self.lock:
            self.run, self.compares = run, cs
            data = run.data
            if self._camera_before_preview is not None:  # back from a track preview
                self.camera_mode, self._camera_before_preview = self._camera_before_preview, None
                self.w_camera.value = self.camera_mode
                self._cam_applied = False
            self.scene.set_geometry(run.geometry)
            with self.client.atomic():
                self.scene.show_track(run.track, key=run.track_key)
                self.scene.show_run(data, [c.data for c in cs])
                self.scene.set_run_visible(True)
                self.w_time.max = math.ceil(max(data.t1, data.t0 + 0.01) * 100) / 100
                self.w_time.min = math.floor(data.t0 * 100) / 100
                self.w_time.value = self.w_time.min
                self.w_time_msg.visible = False
                v = 3.6 * run.traj["speed_mps"]
                self.w_legend.content = gradient_html(float(np.min(v)), float(np.max(v)))
                for t in self.tabs:
                    t.on_run_selected(run, cs)
            self.t = data.t0
            self._cam_heading = None
            self.render(force_readout=True)
            self.client.flush()
            self._send_plots()
            self.last_switch_s = time.perf_counter() - t0
        if cs:
            # the swapped pair is a likely next choice: build its figures while the user looks
            threading.Thread(target=cs[0].figures_json, args=([run] + cs[1:], self.x_axis), daemon=True).start()

    def _send_plots(self) -> None:
        """Create the plotly elements with their first figures (no empty placeholder: replacing a
        figure while plotly.js is still laying out the previous one raises in the browser), then
        replace their JSON on later switches. Nothing while the plots are held back for the first
        frame (:meth:`release_plots` sends those of the run shown by then)."""
        if self._plots_held:
            return
        figs = self.run.figures_json(self.compares, self.x_axis)
        with self.client.atomic():
            if not self.w_plots:
                from app.dashboard.runs import PLOT_CONFIG

                shown = [self.run.traj] + [c.traj for c in self.compares]
                with self.dash.plots_tab:
                    for p in plots.PANEL_LIST:
                        self.w_plots[p.name] = self.client.gui.add_plotly(figs[p.name][0], config=PLOT_CONFIG,
                                                                          aspect=p.aspect, visible=p.applies(shown))
            else:
                for name, h in self.w_plots.items():
                    if name in figs:
                        _set_plotly_json(h, figs[name][1])
            shown = [self.run.traj] + [c.traj for c in self.compares]
            for p in plots.PANEL_LIST:  # e.g. the energy panels only for runs of the energy model
                if p.name in self.w_plots and self.w_plots[p.name].visible != p.applies(shown):
                    self.w_plots[p.name].visible = p.applies(shown)
            self.front.update()
        self._send_cursor(self.run.data.frame(self.t), force=True)

    # playback ------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        with self.lock:
            dt = now - self._last_tick
            self._last_tick = now
            if self.run is None:
                return
            if not self._cam_applied and self.camera_mode != "free" and not self.playing and not self.dirty:
                # the browser has not reported its camera yet: retry the camera only (a full frame
                # 30 times a second would load a browser that is still drawing the first screen)
                with self.client.atomic():
                    self._update_camera(self.run.data.frame(self.t))
            if self.playing:
                data = self.run.data
                self.t += dt * self.speed
                if self.t >= data.t1:
                    self.t = data.t0  # loop
                    self._cam_heading = None
                self.dirty = True
            if self.dirty:
                self.render()

    def render(self, force_readout: bool = False) -> None:
        """Send one frame of this client's playback: scene, ghosts, plot cursors, readout."""
        with self.lock:
            if self.run is None:
                return
            t0 = time.perf_counter()
            fs = self.run.data.frame(self.t)
            now = time.perf_counter()
            with self.client.atomic():
                self.scene.update(fs)
                if self.compares:
                    self.scene.update_ghosts([c.data.pose(self.t) for c in self.compares])
                self._update_camera(fs)
                self._send_cursor(fs)
                if self.playing and now - self._last_slider > 0.1:
                    self._last_slider = now
                    self.w_time.value = round(fs.t_s, 2)
                if force_readout or now - self._last_readout > 0.12:
                    self._last_readout = now
                    self.w_readout.content = _readout(fs)
            self.dirty = False
            self.frame_times.append(time.perf_counter() - t0)
            if len(self.frame_times) > 2000:
                del self.frame_times[:1000]
        self.first_frame_sent.set()

    def _send_cursor(self, fs, force: bool = False) -> None:
        x = fs.s_m if self.x_axis == "s" else fs.t_s
        self.bridge.cursor(x, fs.ay_mps2 / 9.81, fs.ax_mps2 / 9.81, float(fs.position_m[0]), float(fs.position_m[1]),
                           force=force)

    def _update_camera(self, fs) -> None:
        cam = self.client.camera
        try:
            cam.update_timestamp  # noqa: B018 - raises until the browser reported its camera
        except AssertionError:
            return
        if self.camera_mode == "free":
            self.scene.face_label(fs, cam.position, cam.look_at)
            return
        if self._cam_heading is None or not self.playing:
            # paused (a scrub, a click in a plot): behind the car at once, not a smoothed turn
            self._cam_heading = fs.yaw_rad
        else:
            d = math.atan2(math.sin(fs.yaw_rad - self._cam_heading), math.cos(fs.yaw_rad - self._cam_heading))
            self._cam_heading += 0.12 * d
        if self.camera_mode == "follow":
            pos, look = follow_camera(fs, self._cam_heading)
        else:
            d = np.array([math.cos(self._cam_heading), math.sin(self._cam_heading), 0.0])
            pos, look = fs.position_m - 8.0 * d + np.array([0.0, 0.0, 60.0]), fs.position_m
        move_camera(cam, pos, look)
        self.scene.face_label(fs, pos, look)
        self._cam_applied = True


def _set_plotly_json(handle, json_str: str) -> None:
    """Replace a plotly figure with an already serialised one (skips plotly's own to_json)."""
    if hasattr(handle, "_plotly_json_str"):
        handle._plotly_json_str = json_str
    else:  # pragma: no cover - other viser versions
        import plotly.io as pio

        handle.figure = pio.from_json(json_str)


def _readout(fs) -> str:
    w = ("FL", "FR", "RL", "RR")
    rows = " | ".join(w)
    tq = " | ".join(f"{x:.0f}" for x in fs.torque_nm)
    eta = " | ".join(f"{x:.2f}" for x in fs.friction_use)
    st = " | ".join(f"{math.degrees(x):.1f}" for x in fs.steer_rad)
    return (
        f"t {fs.t_s:.2f} s · s {fs.s_m:.0f} m · **{3.6 * fs.speed_mps:.0f} km/h** · "
        f"a<sub>x</sub> {fs.ax_mps2 / 9.81:+.2f} g · a<sub>y</sub> {fs.ay_mps2 / 9.81:+.2f} g\n\n"
        f"| | {rows} |\n|---|---|---|---|---|\n| T [N m] | {tq} |\n| η² | {eta} |\n| δ [°] | {st} |"
    )


__all__ = ["Session", "esc", "error_md"]
