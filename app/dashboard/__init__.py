"""The TorqueLab dashboard: a viser web app to pick a scenario, solve it and watch the car.

``serve(host, port, example=...)`` starts it (``torquelab serve`` calls this). Structure:

* :class:`Dashboard` owns the viser server, the shared :class:`~app.dashboard.runs.RunStore`
  (finished runs, keyed by scenario hash), the :class:`~app.dashboard.jobs.JobRunner` (solves
  in a worker process, so a solve never freezes the UI) and one playback ticker thread.
* :class:`~app.dashboard.session.Session` is one browser tab: its own GUI widgets
  (``client.gui``), its own 3D scene (``client.scene``), its own selected run, comparison run,
  playback time, speed factor and camera, so several browsers never interfere.

See ``docs/dashboard.md``.
"""
from __future__ import annotations

import logging
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.dashboard import firstscreen

# Only the standard library and firstscreen at import: `torquelab serve` starts viser's server
# first and imports the solver side (jobs, runs, the scene, core) while the browser loads the page
# (Dashboard.__init__); the solver's worker process imports this package too.
if TYPE_CHECKING:
    from app.dashboard.jobs import Job
    from app.dashboard.runs import Run
    from app.dashboard.solvejob import SolveRequest
    from core.trajectory import Trajectory

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES_DIR = ROOT / "assets" / "examples"
FRAME_RATE_HZ = 30.0
DEFAULT_EXAMPLE = "hairpin"
TITLE_MD = "**TorqueLab** · minimum-time manoeuvres with four in-wheel motors"

__all__ = ["serve", "Dashboard", "DashboardError", "SolveRequest", "EXAMPLES_DIR"]

READY_TIMEOUT_S = 120.0
"""How long a browser that connected while the dashboard was still starting waits for it."""


def __getattr__(name: str) -> Any:
    if name == "SolveRequest":  # re-exported, imported on first use (see the imports above)
        from app.dashboard.solvejob import SolveRequest

        return SolveRequest
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class DashboardError(ValueError):
    """The dashboard cannot start (the port is taken, the address is not local, ...)."""


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`DashboardError` if ``host:port`` cannot be bound.

    viser would silently move to the next free port, which a browser bookmark, ``make serve``
    or a Docker ``-p 8080:8080`` mapping would then miss.
    """
    if port == 0:
        return
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise DashboardError(f"cannot listen on {host}:{port}: {exc.strerror or exc} "
                                 f"(another server there? choose --port)") from None


def default_cache_dir() -> Path:
    """``dashboard/`` in the project's cache (:func:`core.paths.cache_dir`: ``$TORQUELAB_CACHE``,
    else ``~/.cache/torquelab``)."""
    from core.paths import cache_dir

    return cache_dir() / "dashboard"


def resolve_example(example: Any) -> tuple[list[Trajectory], str | None]:
    """What ``example`` (see :class:`Dashboard`) shows first: (loaded runs, track to solve or None).

    Raises :class:`DashboardError` with a one-line message for a ``.npz`` that does not load or a
    name that is neither a bundled example nor a track ``core.track.load_track`` knows, so that
    ``torquelab serve --example ...`` fails at once instead of serving an empty page.
    """
    from core.trajectory import Trajectory, TrajectoryError

    if example is False or (isinstance(example, str) and example.strip().lower() in ("", "none")):
        return [], None
    if example is None or example is True:
        example = DEFAULT_EXAMPLE
    p = Path(str(example))
    if p.is_dir():  # a directory of runs (``torquelab pareto --save-runs DIR``): all of them, in name order
        trajs, bad = [], []
        for f in sorted(p.glob("*.npz"), key=lambda f: ("optimal" not in f.stem, f.stem)):
            try:
                trajs.append(Trajectory.load(f))
            except TrajectoryError as exc:
                bad.append(f"{f.name}: {exc}")
        if not trajs:
            raise DashboardError(f"example directory {str(p)!r} holds no readable run (.npz)"
                                 + (f": {bad[0]}" if bad else ""))
        for b in bad:
            log.warning("example run not loaded: %s", b)
        return trajs, None
    if p.suffix == ".npz":
        try:
            return [Trajectory.load(p)], None
        except TrajectoryError as exc:
            raise DashboardError(f"example run not loaded: {exc}") from None
    trajs: list[Trajectory] = []
    for f in _bundled_files(str(example)):
        try:
            trajs.append(Trajectory.load(f))
        except TrajectoryError as exc:
            log.warning("example %s not loaded: %s", f, exc)
    if trajs:
        return trajs, None
    # no bundled result: the track must exist, it is solved at start-up
    from core.track import TrackError, load_track

    try:
        load_track(str(example))
    except (TrackError, ValueError, OSError) as exc:
        msg = " ".join(str(exc).split())
        raise DashboardError(f"example {str(example)!r} is neither a bundled example nor a track: {msg}") from None
    return [], str(example)


def _bundled_files(name: str) -> list[Path]:
    """The bundled runs ``assets/examples/NAME*.npz`` of an example's name, optimal first (it is
    shown, the others (causal) are its comparison); none for a path, a file name or a pattern (a
    track file is never a bundled example's name)."""
    plain = Path(name).name == name and not Path(name).suffix and not any(c in name for c in "*?[]")
    if not plain:
        return []
    return sorted(EXAMPLES_DIR.glob(f"{name}*.npz"), key=lambda f: ("optimal" not in f.stem, f.stem))


def _bundled_example(example: Any) -> bool:
    """Whether ``example`` (see :class:`Dashboard`) is nothing or a bundled example's name with its
    runs in ``assets/examples`` (no file read: a glob)."""
    if example is False:
        return True
    name = DEFAULT_EXAMPLE if example is None or example is True else str(example)
    if name.strip().lower() in ("", "none"):
        return True
    return not Path(name).is_dir() and bool(_bundled_files(name))


def _is_user_file(example: Any) -> bool:
    """Whether ``--example`` named a run file or a directory of runs (not a bundled example's name)."""
    if example is None or isinstance(example, bool):
        return False
    p = Path(str(example))
    return p.is_dir() or p.suffix == ".npz"


class Dashboard:
    """The running dashboard (use :func:`serve`, or this class directly in tests and benchmarks).

    Parameters
    ----------
    host, port : str, int
        Where viser listens.
    example : str, path, bool or None
        What the first screen shows: ``"hairpin"`` (also what ``None`` and ``True`` mean) loads
        the bundled results ``assets/examples/hairpin*.npz`` (made by
        ``assets/examples/make_examples.py`` with the real solver) or, when there are none,
        solves the hairpin at start-up; another name loads ``assets/examples/NAME*.npz`` or
        solves track NAME; a path to a ``.npz`` loads that Trajectory, a directory every ``.npz``
        in it (``torquelab pareto --save-runs DIR``); ``"none"`` or ``False``
        starts empty.
    cache_dir : path, ``"default"`` or None
        Where finished runs are kept across restarts (:func:`default_cache_dir` for
        ``"default"``); None keeps them in memory only.
    worker_cmd : list of str, optional
        Command of the solver process (default ``python -m app.dashboard.worker``).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, example: Any = None, *,
                 cache_dir: str | Path | None = "default", worker_cmd: list[str] | None = None,
                 verbose: bool = True, allowed_origins: tuple[str, ...] = (),
                 allow_remote_rerun: bool = False) -> None:
        import viser

        from app.dashboard import guard
        from core import compiled

        firstscreen.mode()  # a bad TORQUELAB_FIRST_SCREEN fails here, before anything starts
        # so does a bad TORQUELAB_COMPILE (the worker inherits it: each solve refused it, reported
        # on every dashboard solve while the server ran)
        compiled.mode()
        self.t_created = time.perf_counter()
        check_port_free(host, port)
        self.sessions: dict[int, Any] = {}
        self._sessions_lock = threading.Lock()
        self._job_tracks: dict[int, Any] = {}
        self.status_lines: list[str] = []
        self._stop = threading.Event()
        self._ready = threading.Event()  # set once the runs, the solver and the GUI's modules are in place
        self._failed: str | None = None
        # the start-up work held back while a browser draws its first screen (_warm_up)
        self._first_screen_done = threading.Event()
        self._page_asked_at: float | None = None
        self.deferred_reason = ""
        """Why the held-back start-up work went on (:meth:`_wait_first_screens`); empty until then."""
        self.policy = guard.OriginPolicy(allowed_origins=tuple(allowed_origins))
        self.allow_remote_rerun = bool(allow_remote_rerun)
        # The server first, with its layout, so that the browser loads viser's page while the rest
        # starts (below): a browser that connects meanwhile waits in _on_connect for _ready.
        # (TORQUELAB_FIRST_SCREEN=viser: the former order, the server last, for the benchmark's baseline)
        server_first = firstscreen.mode() == "fast"
        try:
            # a user's run file or directory, or a track to solve: loaded (or refused, in one line)
            # before anything listens; the bundled example's runs load while the browser loads the page
            plan = None if _bundled_example(example) else resolve_example(example)
            if not server_first:
                self._start_solver_side(example, cache_dir, worker_cmd, plan)
            with guard.guarded_serve(self.policy, on_request=self._page_asked):  # Origin/Host checks and security headers (guard.py)
                self.server = viser.ViserServer(host=host, port=port, label="TorqueLab", verbose=verbose)
            self._layout()
            self.server.on_client_connect(self._on_connect)
            self.server.on_client_disconnect(self._on_disconnect)
            if server_first:
                self._start_solver_side(example, cache_dir, worker_cmd, plan)
            self._limit_uploads()
        except BaseException as exc:
            self._failed = " ".join(str(exc).split()) or type(exc).__name__
            self._ready.set()
            self.stop()
            raise
        self._ready.set()
        self._ticker = threading.Thread(target=self._tick_loop, name="torquelab-playback", daemon=True)
        self._ticker.start()

    def _layout(self) -> None:
        """The server-level layout, in place before any browser's session builds its widgets."""
        self.server.scene.set_up_direction("+z")
        firstscreen.configure_lighting(self.server.scene)  # no environment map, no shadow maps
        self.server.gui.configure_theme(control_width="large", show_share_button=False,
                                        brand_color=(214, 40, 40))
        # The layout is set here, before any browser connects: controls docked left, plots docked
        # right. (Docking per client races with the first plots: the dock re-parents a panel's
        # content, plotly.js is purged mid-draw and throws in the browser.) Each browser's own
        # plots go into the shared "Plots" tab (viser nests client elements in server containers).
        # One server-level element in the controls before any browser connects: viser shows its
        # own developer panel (server controls) while the root of the GUI is empty, which would
        # flash until a browser's session has built its widgets.
        self.server.gui.add_markdown(TITLE_MD)
        main = self.server.gui.main_panel
        main.dock_left()
        main.set_width(400)
        self.plots_panel = self.server.gui.add_panel()
        self.plots_tab = self.plots_panel.add_tab("Plots", icon="chart-line")
        self.plots_panel.dock_right()
        self.plots_panel.set_width(470)
        self.server.initial_camera.position = (-40.0, -60.0, 45.0)
        self.server.initial_camera.look_at = (40.0, 20.0, 0.0)

    def _start_solver_side(self, example: Any, cache_dir: Any, worker_cmd: list[str] | None,
                           plan: tuple[list[Trajectory], str | None] | None = None) -> None:
        """The example runs (``plan``, if :func:`resolve_example` has already been called), the run
        store and cache, the solver's worker process and the session's modules: imported and started
        while the browser loads the page."""
        from app.dashboard.jobs import JobRunner
        from app.dashboard.runs import RunStore
        from app.dashboard.session import Session

        self._Session = Session
        # (a bundled example that does not load fails here, and the server stops)
        example_plan = resolve_example(example) if plan is None else plan
        cdir = default_cache_dir() if cache_dir == "default" else (Path(cache_dir) if cache_dir else None)
        if cdir is not None:
            try:
                cdir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                log.warning("run cache disabled (%s): %s", cdir, exc)
                cdir = None
        self._tmp = tempfile.TemporaryDirectory(prefix="torquelab-dashboard-")
        self.workdir = Path(self._tmp.name)
        self.uploads_dir = self.workdir / "uploads"
        self.uploads_dir.mkdir()
        self.store = RunStore(cdir)
        self.jobs = JobRunner(self._on_job, self.workdir / "jobs", worker_cmd=worker_cmd)
        if firstscreen.mode() != "fast":  # (viser: the former start, the worker at once: the benchmark's baseline)
            self.jobs.prestart()
        self.store.on_add(self._on_run_added)
        self._load_example(example_plan, bundled=not _is_user_file(example))
        if cdir is not None:
            self.store.load_cache()
        threading.Thread(target=self._warm_up, name="torquelab-warmup", daemon=True).start()

    def _limit_uploads(self) -> None:
        from app.dashboard import guard
        from app.dashboard.tabs.scenario import MAX_UPLOAD_BYTES

        guard.limit_uploads(self.server, MAX_UPLOAD_BYTES, self._on_upload_refused)

    # example -------------------------------------------------------------------------
    def _load_example(self, plan: tuple[list[Trajectory], str | None], bundled: bool = True) -> None:
        """Show the runs :func:`resolve_example` loaded (``bundled``: from ``assets/examples``, else
        the user's own file or directory), or solve its track now (coarse, seconds)."""
        trajs, solve_track = plan
        for traj in trajs:
            self.store.add(traj, origin="example" if bundled else "loaded", persist=False)
        if solve_track is not None:
            from app.dashboard.solvejob import SolveRequest

            for alloc in ("optimal", "causal"):
                self.submit(SolveRequest(track=solve_track, allocation=alloc, ds_m=5.0), owner=None)

    def _warm_up(self) -> None:
        """Build what the first browser will need (viser's icons, the example's car, plotly's
        validators and the example's figures); in the fast first screen, start the solver's worker
        and build the figures only once no browser is drawing its first screen
        (:meth:`_wait_first_screens`)."""
        from app.dashboard.tabs import TABS

        fast = firstscreen.mode() == "fast"  # (viser: the former warm-up, the benchmark's baseline)
        if fast:
            firstscreen.warm_icons(firstscreen.GUI_ICONS + tuple(t.icon for t in TABS))
        runs = self.store.list()
        first = runs[0] if runs else None
        if first is not None:
            first.data  # noqa: B018
            if fast:
                first.geometry  # noqa: B018 (imports the vehicle parameters' module)
        if fast:
            self.deferred_reason = self._wait_first_screens()
            if self._stop.is_set():
                return
            self.jobs.prestart()
        if first is not None:
            first.figures_json(next((r for r in runs[1:] if r.origin == first.origin), None))

    def _wait_first_screens(self) -> str:
        """Return once no browser is drawing its first screen (see
        :data:`~app.dashboard.firstscreen.DEFER_IDLE_S`), saying why: ``"first frame"`` (a
        browser's first frame drawn, its plots released), ``"idle"`` (no page asked for within
        ``DEFER_IDLE_S`` of the start), ``"timeout"`` (``DEFER_MAX_S`` after the last request
        without a first frame) or ``"stopped"``."""
        t_start = time.monotonic()
        while not self._stop.is_set():
            if self._first_screen_done.wait(0.05):
                return "first frame"
            now, asked = time.monotonic(), self._page_asked_at
            if asked is None and now - t_start >= firstscreen.DEFER_IDLE_S:
                return "idle"
            if asked is not None and now - asked >= firstscreen.DEFER_MAX_S:
                return "timeout"
        return "stopped"

    def first_screen_done(self) -> None:
        """A browser's first screen is drawn (``Session.release_plots``): the deferred start-up
        work (:meth:`_warm_up`) may go on."""
        self._first_screen_done.set()

    def _page_asked(self, path: str) -> None:
        """Any request reached viser's server (a page, its files, a websocket)."""
        self._page_asked_at = time.monotonic()

    # jobs ----------------------------------------------------------------------------
    def submit(self, request: SolveRequest, owner: int | None, track: Any = None) -> Job:
        job = self.jobs.submit(request, owner)
        if track is not None:
            self._job_tracks[job.id] = track
        return job

    def _on_job(self, job: Job) -> None:
        from app.dashboard.jobs import DONE
        from core.trajectory import Trajectory, TrajectoryError

        run = None
        if job.state == DONE and job.result_path and getattr(job.request, "kind", "solve") == "solve":
            try:  # (a sweep's or a sensitivity's result is read by the Study tab)
                traj = Trajectory.load(job.result_path)
                run = self.store.add(traj, track=self._job_tracks.pop(job.id, None), request=job.request,
                                     origin="example" if job.owner is None else "solved")
            except TrajectoryError as exc:
                log.warning("job %s: result unreadable: %s", job.id, exc)
                job.message = "result unreadable (see the server log)"
        for s in self._sessions():
            s.on_job(job, run)

    def _on_run_added(self, run: Run) -> None:
        for s in self._sessions():
            s.on_runs_changed()

    # clients -------------------------------------------------------------------------
    def _sessions(self) -> list[Any]:
        with self._sessions_lock:
            return list(self.sessions.values())

    def _on_connect(self, client) -> None:
        # (viser runs this on its thread pool: a browser that connected while the dashboard was
        # starting waits here, its page already loaded)
        if not self._ready.wait(READY_TIMEOUT_S) or self._failed is not None or self._stop.is_set():
            return
        from app.dashboard import guard
        from app.dashboard.tabs.scenario import MAX_UPLOAD_BYTES

        # this browser's GUI has its own upload buffers: the limit is enforced on them, after viser's handlers
        guard.limit_uploads(client, MAX_UPLOAD_BYTES, self._on_upload_refused)
        s = self._Session(self, client)
        with self._sessions_lock:
            self.sessions[client.client_id] = s
        # Gone meanwhile (a reload while it waited for _ready)? viser drops a client from
        # get_clients() before it runs the disconnect callbacks: either that callback comes after
        # the insertion above and removes the session, or the client is already missing here.
        if client.client_id not in self.server.get_clients():
            self._on_disconnect(client)
            return
        s.start()

    def _on_upload_refused(self, client_id: int, filename: str, size: int) -> None:
        with self._sessions_lock:
            s = self.sessions.get(client_id)
        if s is None:
            return
        from app.dashboard.tabs.scenario import ScenarioTab

        tab = s.tab(ScenarioTab)
        if tab is not None:
            tab.upload_refused(filename, size)

    def _on_disconnect(self, client) -> None:
        # closed before it leaves ``sessions``: a session no longer listed is always closed
        # (``close`` takes the session's lock, so not under the sessions' lock)
        with self._sessions_lock:
            s = self.sessions.get(client.client_id)
        if s is not None:
            s.close()
        with self._sessions_lock:
            self.sessions.pop(client.client_id, None)

    def _tick_loop(self) -> None:
        period = 1.0 / FRAME_RATE_HZ
        while not self._stop.is_set():
            t0 = time.perf_counter()
            for s in self._sessions():
                try:
                    s.tick(t0)
                except Exception:  # a disconnecting client must not stop the others
                    log.debug("tick failed", exc_info=True)
            dt = time.perf_counter() - t0
            self._stop.wait(max(0.002, period - dt))

    # lifecycle -----------------------------------------------------------------------
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def serve_forever(self) -> None:
        try:
            while not self._stop.is_set():
                self._stop.wait(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def stop(self) -> None:
        self._stop.set()
        self._ready.set()  # a browser waiting in _on_connect goes
        jobs = getattr(self, "jobs", None)
        if jobs is not None:
            jobs.stop()
        server = getattr(self, "server", None)
        if server is not None:
            try:
                server.stop()
            except Exception:
                pass
        tmp = getattr(self, "_tmp", None)
        if tmp is not None:
            tmp.cleanup()


def serve(host: str = "127.0.0.1", port: int = 8080, example: Any = None, *,
          cache_dir: str | Path | None = "default", block: bool = True, verbose: bool = True,
          allowed_origins: tuple[str, ...] = (), allow_remote_rerun: bool = False) -> Dashboard:
    """Start the dashboard on ``http://host:port``; block until interrupted unless ``block=False``.

    See :class:`Dashboard` for ``example`` and ``cache_dir``; ``allowed_origins`` (a reverse
    proxy's ``https://...``) and ``allow_remote_rerun`` are the rules of :mod:`app.dashboard.guard`.
    """
    dash = Dashboard(host=host, port=port, example=example, cache_dir=cache_dir, verbose=verbose,
                     allowed_origins=allowed_origins, allow_remote_rerun=allow_remote_rerun)
    if block:
        if threading.current_thread() is threading.main_thread():
            # `docker stop` and service managers send SIGTERM: stop the worker and the server cleanly
            signal.signal(signal.SIGTERM, lambda signum, frame: dash._stop.set())
        dash.serve_forever()
    return dash
