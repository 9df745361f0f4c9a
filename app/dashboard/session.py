"""One browser tab of the dashboard: its GUI, its 3D scene and its playback state.

Everything here goes through ``client.gui`` and ``client.scene``, so each browser has its own
selected run, comparison run, playback clock, speed factor and camera.
"""
from __future__ import annotations

import hashlib
import logging
import math
import re
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from app import plots
from app.dashboard.jobs import CANCELLED, DONE, FAILED, RUNNING, Job
from app.dashboard.runs import Run
from app.dashboard.solvejob import ALLOCATIONS, CLOSED_LOOP_VEHICLE, LIMITS, ONLINE_PREFIX, POWERTRAINS, SolveRequest
from app.scene import RunScene, follow_camera, gradient_html

if TYPE_CHECKING:
    from app.dashboard import Dashboard

log = logging.getLogger(__name__)

NO_RUN = "(no runs yet)"
NO_COMPARE = "(none)"
UPLOAD_PREFIX = "upload: "
CAMERAS = ("follow", "overhead", "free")
MAX_UPLOAD_BYTES = 20_000_000
#: Plot height / width in the plots panel (viser draws height = width * aspect).
PLOT_ASPECT = {"gg": 0.95}
GENERATOR_FIRST = ("hairpin", "corner-90", "corner-130", "corner-180", "l90", "dlc", "monaco-last900")


def _esc(s: str) -> str:
    return s.replace("<", "&lt;").replace(">", "&gt;")


def error_md(msg: str) -> str:
    return f'<span style="color:#c0392b">⚠ {_esc(msg)}</span>'


def track_choices() -> list[str]:
    """Generators and segments first, then the bundled circuits."""
    from core.track import track_names

    names = track_names()
    first = [n for n in GENERATOR_FIRST if n in names]
    return first + [n for n in names if n not in first]


class Session:
    """GUI + scene + playback of one client."""

    def __init__(self, dash: Dashboard, client) -> None:
        self.dash = dash
        self.client = client
        self.lock = threading.RLock()
        self.run: Run | None = None
        self.compare: Run | None = None
        self.t = 0.0
        self.playing = False
        self.speed = 1.0
        self.camera_mode = "follow"
        self.dirty = False
        self._last_tick = time.perf_counter()
        self._last_slider = 0.0
        self._last_readout = 0.0
        self._cam_heading: float | None = None
        self._cam_applied = False
        self._uploads: dict[str, tuple[str, Any]] = {}
        self._track_cache: dict[tuple, Any] = {}
        self.my_jobs: set[int] = set()
        self.frame_times: list[float] = []
        self.first_frame_sent = threading.Event()

    # construction --------------------------------------------------------------------
    def start(self) -> None:
        with self.lock:
            self.scene = RunScene(self.client.scene)
            self._build_gui()
            self.on_runs_changed(select_latest=True)

    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.add_markdown("**TorqueLab** · minimum-time manoeuvres with four in-wheel motors")
        # playback, always visible
        with gui.add_folder("Playback"):
            self.w_play = gui.add_button("Play", icon="player-play", hint="play / pause (this browser only)")
            self.w_time = gui.add_slider("Time [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.w_speed = gui.add_slider("Speed factor", min=0.1, max=4.0, step=0.1, initial_value=1.0)
            self.w_camera = gui.add_dropdown("Camera", CAMERAS, initial_value="follow")
            self.w_readout = gui.add_markdown("")
            self.w_legend = gui.add_html("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Scenario", icon="adjustments"):
            self.w_track = gui.add_dropdown("Track", track_choices(), initial_value="hairpin"
                                            if "hairpin" in track_choices() else None)
            self.w_upload = gui.add_upload_button("Upload track (CSV / GeoJSON)", icon="upload",
                                                  mime_type="*/*", hint="TUM CSV x_m,y_m,w_tr_right_m,w_tr_left_m or a GeoJSON centre line")
            self.w_upload_width = gui.add_number("GeoJSON width [m]", 8.0, min=2.0, max=30.0, step=0.5)
            self.w_track_info = gui.add_markdown("")
            self.w_powertrain = gui.add_dropdown("Powertrain", POWERTRAINS, initial_value="4wim-2ws")
            self.w_allocation = gui.add_dropdown("Allocation", self._allocation_choices(), initial_value="optimal",
                                                 hint="optimal / causal: minimum-time solve; online …: "
                                                      "closed-loop simulation with that online allocator")
            self.w_mode_info = gui.add_markdown("")
            self.w_v0 = gui.add_number("Entry speed [km/h]", 100.0, min=5.0, max=300.0, step=5.0)
            self.w_mu = gui.add_slider("Friction μ", min=0.2, max=1.5, step=0.05, initial_value=1.0)
            self.w_ds = gui.add_number("Step ds [m]", 5.0, min=0.5, max=20.0, step=0.5)
            self.w_limits = gui.add_dropdown("Limits", LIMITS, initial_value="friction")
            self.w_solve = gui.add_button("Solve", icon="player-play", color="red")
            self.w_cancel = gui.add_button("Cancel", icon="x", disabled=True)
            self.w_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.w_status = gui.add_markdown("")
        with tabs.add_tab("Runs", icon="list"):
            self.w_run = gui.add_dropdown("Show run", (NO_RUN,))
            self.w_compare = gui.add_dropdown("Compare with", (NO_COMPARE,))
            self.w_run_info = gui.add_markdown("")
            self.w_rerun_url = gui.add_text("Rerun viewer URL", "", hint="empty: spawn a local viewer; "
                                            "or rerun+http://HOST:9876/proxy")
            self.w_rerun = gui.add_button("Stream to Rerun", icon="send")
            self.w_rerun_status = gui.add_markdown("")
        # plots: this browser's own figures in the dashboard's shared, docked "Plots" tab
        self.w_plots: dict[str, Any] = {}

        self.w_play.on_click(lambda e: self.toggle_play())
        self.w_time.on_update(self._on_time)
        self.w_speed.on_update(self._on_speed)
        self.w_camera.on_update(self._on_camera)
        self.w_track.on_update(lambda e: self._on_track_change())
        self.w_allocation.on_update(lambda e: self._on_allocation())
        self.w_upload.on_upload(self._on_upload)
        self.w_solve.on_click(lambda e: self.solve())
        self.w_cancel.on_click(lambda e: self.cancel())
        self.w_run.on_update(self._on_run_select)
        self.w_compare.on_update(self._on_compare_select)
        self.w_rerun.on_click(lambda e: self._stream_rerun())
        self._on_track_change()

    @staticmethod
    def _allocation_choices() -> tuple[str, ...]:
        return ALLOCATIONS

    def _on_allocation(self) -> None:
        online = self.w_allocation.value.startswith(ONLINE_PREFIX)
        self.w_powertrain.disabled = online
        self.w_ds.disabled = online
        if online:
            name = self.w_allocation.value[len(ONLINE_PREFIX):]
            self.w_mode_info.content = (
                f"Closed loop (safety paper §6): the sliding-mode controller follows the centre line at the "
                f"entry speed and the **{_esc(name)}** allocator sets the torques and the four steer angles "
                f"(vehicle {CLOSED_LOOP_VEHICLE}); open tracks only (dlc, l90, corners, hairpin).")
        else:
            self.w_mode_info.content = ""

    # widgets -> state ----------------------------------------------------------------
    def _on_time(self, event) -> None:
        if event.client is None:  # our own slider updates during playback
            return
        with self.lock:
            self.t = float(self.w_time.value)
            self.dirty = True

    def _on_speed(self, event) -> None:
        self.speed = float(self.w_speed.value)

    def _on_camera(self, event) -> None:
        self.camera_mode = self.w_camera.value
        self._cam_heading = None
        self._cam_applied = False
        self.dirty = True

    def toggle_play(self) -> None:
        with self.lock:
            if self.run is None:
                return
            self.playing = not self.playing
            if self.playing and self.t >= self.run.data.t1 - 1e-6:
                self.t = self.run.data.t0
            self._last_tick = time.perf_counter()
            self.w_play.label = "Pause" if self.playing else "Play"
            self.w_play.icon = "player-pause" if self.playing else "player-play"

    def _on_run_select(self, event) -> None:
        if event.client is None:
            return
        run = self.dash.store.by_title(self.w_run.value)
        if run is not None:
            self.select_run(run, self.compare)

    def _on_compare_select(self, event) -> None:
        if event.client is None:
            return
        cmp = self.dash.store.by_title(self.w_compare.value)
        if self.run is not None:
            self.select_run(self.run, cmp)

    # tracks --------------------------------------------------------------------------
    def _resolve_track(self) -> tuple[str, str, Any]:
        """(request track string, display label, Track) of the current choice; raises TrackError."""
        from core.track import load_track

        choice = self.w_track.value
        if choice.startswith(UPLOAD_PREFIX):
            path, track = self._uploads[choice]
            return path, choice[len(UPLOAD_PREFIX):], track
        key = (choice,)
        if key not in self._track_cache:
            self._track_cache[key] = load_track(choice)
        return choice, choice, self._track_cache[key]

    def _on_track_change(self) -> None:
        try:
            _, label, tr = self._resolve_track()
        except Exception as exc:  # noqa: BLE001 - TrackError and anything the loader raises
            self.w_track_info.content = error_md(str(exc))
            return
        kind = "closed loop" if tr.closed else "open"
        self.w_track_info.content = (f"{_esc(label)}: {tr.length_m:.0f} m, {kind}, "
                                     f"min radius {tr.min_radius_m:.1f} m, {tr.n_points} points")

    def _on_upload(self, event) -> None:
        from core.track import load_track

        f = self.w_upload.value
        name = re.sub(r"[^A-Za-z0-9._-]+", "_", f.name or "track")[:80]
        suffix = ("." + name.rsplit(".", 1)[-1].lower()) if "." in name else ""
        if suffix not in (".csv", ".geojson", ".json"):
            self.w_track_info.content = error_md(f"{f.name}: upload a .csv (TUM format) or a .geojson file")
            return
        if len(f.content) > MAX_UPLOAD_BYTES:
            self.w_track_info.content = error_md(f"{f.name}: file too large ({len(f.content) / 1e6:.1f} MB)")
            return
        digest = hashlib.sha256(f.content).hexdigest()[:10]
        path = self.dash.uploads_dir / f"{digest}-{name}"
        path.write_bytes(f.content)
        opts = {"width_m": float(self.w_upload_width.value)} if suffix != ".csv" else {}
        try:
            track = load_track(path, **opts)
        except Exception as exc:  # noqa: BLE001 - TrackError, or a loader bug: shown, not raised
            msg = str(exc).replace(str(path), f.name).replace(path.name, f.name)
            self.w_track_info.content = error_md(msg)
            return
        label = UPLOAD_PREFIX + name
        self._uploads[label] = (str(path), track)
        opts_list = list(self.w_track.options)
        if label not in opts_list:
            opts_list.insert(0, label)
        self.w_track.options = opts_list
        self.w_track.value = label
        self._on_track_change()

    # solving -------------------------------------------------------------------------
    def _request(self) -> tuple[SolveRequest, Any]:
        track_str, label, track = self._resolve_track()
        req = SolveRequest(
            track=track_str, track_label=label if track_str != label else "",
            powertrain=self.w_powertrain.value, allocation=self.w_allocation.value,
            v0_kmh=float(self.w_v0.value), mu=float(self.w_mu.value), ds_m=float(self.w_ds.value),
            limits=self.w_limits.value, track_width_m=float(self.w_upload_width.value),
        )
        return req, track

    def solve(self) -> None:
        try:
            req, track = self._request()
        except Exception as exc:  # noqa: BLE001 - RequestError, TrackError: shown in the GUI
            self.w_status.content = error_md(str(exc))
            return
        cached = self.dash.store.for_request(req)
        if cached is not None:
            self.w_status.content = f"cached: {_esc(cached.title)}"
            self.select_run(cached, self.run if self.run is not cached else self.compare)
            return
        for j in self.dash.jobs.active():
            if j.request.key == req.key:
                self.w_status.content = f"already {j.state}: {_esc(req.label)}"
                self.my_jobs.add(j.id)
                return
        job = self.dash.submit(req, owner=self.client.client_id, track=track)
        self.my_jobs.add(job.id)
        self.on_job(job, None)

    def cancel(self) -> None:
        for j in self.dash.jobs.active():
            if j.id in self.my_jobs:
                self.dash.jobs.cancel(j.id)

    def on_job(self, job: Job, run: Run | None) -> None:
        """A job changed state (called from the job runner's thread)."""
        mine = job.id in self.my_jobs
        active = self.dash.jobs.active()
        running = next((j for j in active if j.state == RUNNING), None)
        shown = running or (job if not job.final else None)
        if shown is not None:
            who = "" if shown.id in self.my_jobs else " (another browser)" if shown.owner is not None else " (start-up example)"
            queued = sum(1 for j in active if j.state != RUNNING)
            self.w_progress.visible = True
            self.w_progress.value = 100.0 * shown.fraction
            self.w_status.content = _esc(shown.summary()) + who + (f" · {queued} queued" if queued else "")
        else:
            self.w_progress.visible = False
        self.w_cancel.disabled = not any(j.id in self.my_jobs for j in active)
        if job.final and (mine or job.owner is None):
            if job.state == DONE and run is not None:
                msg = _esc(job.summary())
                if job.status not in ("solved", "acceptable", "simulated"):
                    msg = error_md(job.summary())
                self.w_status.content = msg
                if mine or self.run is None or run.origin == "example":
                    # compare with what was shown if it is a run on the same road
                    previous = self.run if self.run is not None and self.run is not run else self.compare
                    if previous is not None and previous.track_key != run.track_key:
                        previous = None
                    self.select_run(run, previous)
            elif job.state == FAILED:
                self.w_status.content = error_md(job.summary())
            elif job.state == CANCELLED:
                self.w_status.content = _esc(job.summary())

    # runs ----------------------------------------------------------------------------
    def on_runs_changed(self, select_latest: bool = False) -> None:
        runs = self.dash.store.list()
        with self.lock:
            titles = [r.title for r in runs] or [NO_RUN]
            self.w_run.options = titles
            self.w_compare.options = [NO_COMPARE] + [r.title for r in runs]
            if self.run is not None:
                self.w_run.value = self.run.title
            if self.compare is not None:
                self.w_compare.value = self.compare.title
            if select_latest and runs and self.run is None:
                first = runs[0]
                second = next((r for r in runs[1:] if r.origin == first.origin), None)
                self.select_run(first, second)

    def select_run(self, run: Run, compare: Run | None = None) -> None:
        """Show ``run`` (and ``compare`` overlaid): scene, timeline, first frame, then the plots.

        Instant for cached pairs; the first frame goes out before the plots so the scene is
        alive while plotly.js draws.
        """
        t0 = time.perf_counter()
        if compare is run:
            compare = None
        with self.lock:
            self.run, self.compare = run, compare
            data = run.data
            self.scene.set_geometry(run.geometry)
            with self.client.atomic():
                self.scene.show_track(run.track, key=run.track_key)
                self.scene.show_run(data, compare.traj if compare is not None else None)
                self.w_run.value = run.title
                self.w_compare.value = compare.title if compare is not None else NO_COMPARE
                self.w_time.max = math.ceil(max(data.t1, data.t0 + 0.01) * 100) / 100
                self.w_time.min = math.floor(data.t0 * 100) / 100
                self.w_time.value = self.w_time.min
                v = run.traj["speed_mps"]
                self.w_legend.content = gradient_html(3.6 * float(np.min(v)), 3.6 * float(np.max(v)))
                self.w_run_info.content = _run_info(run, compare)
            self.t = data.t0
            self._cam_heading = None
            self.render(force_readout=True)
            self.client.flush()
            figs = run.figures_json(compare)
            with self.client.atomic():
                self._show_plots(figs)
            self.last_switch_s = time.perf_counter() - t0
        if compare is not None:
            # the swapped pair is a likely next choice: build its figures while the user looks
            threading.Thread(target=compare.figures_json, args=(run,), daemon=True).start()

    def _show_plots(self, figs: dict[str, tuple[Any, str]]) -> None:
        """Create the plotly elements with their first figures (no empty placeholder: replacing a
        figure while plotly.js is still laying out the previous one raises in the browser), then
        replace their JSON on later switches."""
        if not self.w_plots:
            from app.dashboard.runs import PLOT_CONFIG

            with self.dash.plots_tab:
                for name in plots.PANELS:
                    self.w_plots[name] = self.client.gui.add_plotly(
                        figs[name][0], config=PLOT_CONFIG, aspect=PLOT_ASPECT.get(name, 0.62))
            return
        for name, h in self.w_plots.items():
            _set_plotly_json(h, figs[name][1])

    # playback ------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        with self.lock:
            dt = now - self._last_tick
            self._last_tick = now
            if self.run is None:
                return
            if not self._cam_applied and self.camera_mode != "free":
                self.dirty = True  # the browser has not reported its camera yet: retry
            if self.playing:
                data = self.run.data
                self.t += dt * self.speed
                if self.t >= data.t1:
                    self.t = data.t0  # loop
                self.dirty = True
            if self.dirty:
                self.render()

    def render(self, force_readout: bool = False) -> None:
        """Send one frame of this client's playback."""
        with self.lock:
            if self.run is None:
                return
            t0 = time.perf_counter()
            fs = self.run.data.frame(self.t)
            now = time.perf_counter()
            with self.client.atomic():
                self.scene.update(fs)
                self._update_camera(fs)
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

    def _update_camera(self, fs) -> None:
        if self.camera_mode == "free":
            return
        cam = self.client.camera
        try:
            cam.update_timestamp  # noqa: B018 - raises until the browser reported its camera
        except AssertionError:
            return
        if self._cam_heading is None:
            self._cam_heading = fs.yaw_rad
        else:
            d = math.atan2(math.sin(fs.yaw_rad - self._cam_heading), math.cos(fs.yaw_rad - self._cam_heading))
            self._cam_heading += 0.12 * d
        if self.camera_mode == "follow":
            pos, look = follow_camera(fs, self._cam_heading)
        else:
            d = np.array([math.cos(self._cam_heading), math.sin(self._cam_heading), 0.0])
            pos, look = fs.position_m - 8.0 * d + np.array([0.0, 0.0, 60.0]), fs.position_m
        cam.position = pos
        cam.look_at = look
        self._cam_applied = True

    # rerun ---------------------------------------------------------------------------
    def _stream_rerun(self) -> None:
        run = self.run
        if run is None:
            self.w_rerun_status.content = error_md("no run selected")
            return
        url = self.w_rerun_url.value.strip()
        self.w_rerun_status.content = "streaming…"
        try:
            from app.recording import stream_trajectory

            rec = stream_trajectory(run.traj, spawn=not url, connect_url=url or None, track=run.track)
            rec.disconnect()  # flushed already; do not keep one connection per click open
        except Exception as exc:  # noqa: BLE001 - RecordingError, no viewer, network: shown
            self.w_rerun_status.content = error_md(f"Rerun: {exc}".splitlines()[0])
            return
        where = url or "a local viewer"
        self.w_rerun_status.content = f"sent {_esc(run.name)} to {_esc(where)}"


def _set_plotly_json(handle, json_str: str) -> None:
    """Replace a plotly figure with an already serialised one (skips plotly's own to_json)."""
    if hasattr(handle, "_plotly_json_str"):
        handle._plotly_json_str = json_str
    else:  # pragma: no cover - other viser versions
        import plotly.io as pio

        handle.figure = pio.from_json(json_str)


def _run_info(run: Run, compare: Run | None) -> str:
    st = run.traj.stats
    if st.status == "simulated":
        how = f"simulated in {st.wall_s:.2f} s · {st.iterations} steps"
    else:
        how = f"status {st.status} · {st.iterations} iterations · solve {st.wall_s:.2f} s · {st.n_variables} variables"
    lines = [f"**{_esc(run.name)}**", f"time **{run.traj.duration_s:.3f} s** · {how}"]
    if st.message:
        lines.append(_esc(st.message))
    outcome = st.extra.get("outcome") if isinstance(st.extra, dict) else None
    if outcome:
        lines.append(f"closed-loop outcome: **{_esc(str(outcome))}**")
    if run.origin == "example":
        lines.append("(bundled example, solved by `assets/examples/make_examples.py`)")
    if compare is not None:
        d = compare.traj.duration_s - run.traj.duration_s
        rel = 100.0 * d / run.traj.duration_s if run.traj.duration_s > 0 else float("nan")
        lines.append(f"compared with {_esc(compare.name)}: {compare.traj.duration_s:.3f} s "
                     f"({d:+.3f} s, {rel:+.2f} %) · dashed in the plots, grey line in the scene")
    return "  \n".join(lines)


def _readout(fs) -> str:
    w = ("FL", "FR", "RL", "RR")
    rows = " | ".join(w)
    tq = " | ".join(f"{x:.0f}" for x in fs.torque_nm)
    eta = " | ".join(f"{x:.2f}" for x in fs.friction_use)
    st = " | ".join(f"{math.degrees(x):.1f}" for x in fs.steer_rad)
    return (
        f"t {fs.t_s:.2f} s · s {fs.s_m:.0f} m · **{3.6 * fs.speed_mps:.0f} km/h** · "
        f"a<sub>x</sub> {fs.ax_mps2 / 9.81:+.2f} g · a<sub>y</sub> {fs.ay_mps2 / 9.81:+.2f} g  \n"
        f"γ0 {fs.gamma[0]:.2f} · γ1 {fs.gamma[1]:.2f} · γ2 {fs.gamma[2]:.2f}\n\n"
        f"| | {rows} |\n|---|---|---|---|---|\n| T [N m] | {tq} |\n| η² | {eta} |\n| δ [°] | {st} |"
    )
