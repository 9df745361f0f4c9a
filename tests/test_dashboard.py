"""The Dashboard object without a browser: start-up example, port check, shutdown."""
from __future__ import annotations

import socket
import time

import pytest
from helpers import free_port

from app.dashboard import EXAMPLES_DIR, Dashboard, DashboardError, check_port_free
from core.trajectory import Trajectory


def test_a_taken_port_is_an_error_not_a_silent_move():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(DashboardError, match=f"127.0.0.1:{port}"):
            check_port_free("127.0.0.1", port)
        with pytest.raises(DashboardError):
            Dashboard(port=port, example="none", cache_dir=None, verbose=False)
    check_port_free("127.0.0.1", port)  # free again


def test_bundled_example_is_a_real_solve_shown_optimal_first():
    files = sorted(EXAMPLES_DIR.glob("hairpin*.npz"))
    assert files, "assets/examples/hairpin*.npz missing: run assets/examples/make_examples.py"
    for f in files:
        t = Trajectory.load(f)
        assert t.scenario.get("kind") == "mintime" and t.stats.status in ("solved", "acceptable")
        assert t.stats.iterations > 0 and t.stats.n_variables > 0
    dash = Dashboard(port=free_port(), example=None, cache_dir=None, verbose=False)
    try:
        runs = dash.store.list()
        assert [r.traj.scenario["allocation"] for r in runs] == ["optimal", "causal"]
        assert all(r.origin == "example" and r.track is not None for r in runs)
        # the causal rule costs time on the hairpin (mintime Section 5.1: +0.8 %)
        assert runs[1].traj.duration_s > runs[0].traj.duration_s
        assert not dash.jobs.active()  # nothing to solve at start-up
    finally:
        dash.stop()


def test_empty_start_and_clean_stop():
    dash = Dashboard(port=free_port(), example="none", cache_dir=None, verbose=False)
    try:
        assert len(dash.store) == 0
        end = time.time() + 60
        while dash.jobs._proc is None and time.time() < end:  # the worker is pre-started
            time.sleep(0.05)
        proc = dash.jobs._proc
        assert proc is not None
    finally:
        dash.stop()
    assert proc.poll() is not None, "the solver process outlived the dashboard"


def test_bundled_examples_match_the_current_formulation():
    """The bundled runs must be what the solver would produce today (else the first screen
    shows a stale result): their scenario equals the one make_examples.py builds now.
    Regenerate with ``.venv/bin/python assets/examples/make_examples.py`` when this fails."""
    import json

    from helpers import load_script

    from app.dashboard.solvejob import scenario_for

    mod = load_script(EXAMPLES_DIR / "make_examples.py")
    for name, req in mod.EXAMPLES.items():
        traj = Trajectory.load(EXAMPLES_DIR / f"{name}.npz")
        now = json.loads(json.dumps(scenario_for(req).to_dict()))
        assert traj.scenario == now, f"{name} is stale: regenerate assets/examples"
        assert traj.label == req.label


# -- "Stream to Rerun" (Runs tab) -------------------------------------------------------------
def _stream_button(run, url: str):
    """Press a session's Stream to Rerun button: ``RunsTab._stream_rerun`` on stand-in widgets."""
    from types import SimpleNamespace

    from app.dashboard.tabs.runs import RunsTab

    fake = SimpleNamespace(session=SimpleNamespace(run=run), w_rerun_url=SimpleNamespace(value=url),
                           w_rerun_status=SimpleNamespace(content=""))
    RunsTab._stream_rerun(fake)
    return fake.w_rerun_status.content


def test_stream_to_rerun_errors_are_one_line_messages():
    from helpers import circle_trajectory

    from app.dashboard.runs import Run

    assert "no run selected" in _stream_button(None, "")
    run = Run(key="k", traj=circle_trajectory(speed_mps=10.0, n=41))
    msg = _stream_button(run, "http://localhost:9876")
    assert msg.startswith('<span style="color:#c0392b">⚠') and "not a Rerun URL" in msg and "\n" not in msg
    msg = _stream_button(run, f"rerun+http://127.0.0.1:{free_port()}/proxy")
    assert "no Rerun viewer listening" in msg and "\n" not in msg


def test_stream_to_rerun_spawn_without_a_display(monkeypatch):
    """Empty URL = spawn a viewer on the server; a headless server (Docker) says so at once."""
    import sys

    from helpers import circle_trajectory

    from app.dashboard.runs import Run

    monkeypatch.setattr(sys, "platform", "linux")
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    msg = _stream_button(Run(key="k", traj=circle_trajectory(speed_mps=10.0, n=41)), "")
    assert "no display" in msg and "\n" not in msg


def test_stream_to_rerun_delivers_the_selected_run(tmp_path):
    import numpy as np
    from helpers import circle_trajectory, listening_viewer, read_received, scalars

    from app.dashboard.runs import Run

    traj = circle_trajectory(speed_mps=12.0, n=41)
    out = tmp_path / "received.rrd"
    with listening_viewer(out) as url:
        msg = _stream_button(Run(key="k", traj=traj), url)
    assert msg.startswith("sent ") and url in msg, msg
    np.testing.assert_array_equal(scalars(read_received(out), "/plots/speed")[2], traj["speed_mps"])


# -- a bad --example fails at once, with one line --------------------------------------------
def test_example_resolution():
    from app.dashboard import resolve_example

    assert resolve_example("none") == ([], None) and resolve_example(False) == ([], None)
    trajs, solve = resolve_example(None)
    assert solve is None and [t.scenario["allocation"] for t in trajs][0] == "optimal"
    assert resolve_example("l90") == ([], "l90")  # no bundled result: solved at start-up
    with pytest.raises(DashboardError, match="nonexistent.npz"):
        resolve_example("/nonexistent.npz")
    with pytest.raises(DashboardError, match="no-such-track"):
        resolve_example("no-such-track")


@pytest.mark.parametrize("example", ["/nonexistent.npz", "no-such-track"])
def test_serve_with_a_bad_example_is_a_one_line_error(example, tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path))
    env.pop("TORQUELAB_DEBUG", None)
    res = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", str(free_port()), "--example", example],
                         capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 1, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    (line,) = [l for l in res.stderr.splitlines() if l.strip()]
    assert line.startswith("torquelab: error: example") and example in line
    assert "viser" not in res.stdout  # refused before the server started (its banner)


def test_which_examples_are_loaded_after_the_server_started():
    """Only nothing or a bundled example's runs wait until viser's server listens; a user's file or
    directory and a track to solve are resolved (or refused) before it starts."""
    from app.dashboard import _bundled_example

    assert _bundled_example(None) and _bundled_example(True) and _bundled_example("hairpin")
    assert _bundled_example(False) and _bundled_example("none") and _bundled_example("")
    assert not _bundled_example("no-such-track") and not _bundled_example("l90")
    assert not _bundled_example("/nonexistent.npz") and not _bundled_example("assets/examples")
    assert not _bundled_example("hair*")


def test_serve_with_a_bad_compile_setting_is_refused_at_start(tmp_path):
    """TORQUELAB_COMPILE=fast: `serve` started, and each solve of the dashboard failed with
    'TORQUELAB_COMPILE='fast': use auto, on or off' (`solve` refuses it up front since 97953a0).
    Now `serve` refuses it at start like its other start-up errors (a bad example): one line,
    exit 1, no server started."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path), TORQUELAB_COMPILE="fast")
    env.pop("TORQUELAB_DEBUG", None)
    port = free_port()
    res = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--no-example"],
                         capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 1, (res.stdout, res.stderr)
    assert [l for l in res.stderr.splitlines() if l.strip()] == [
        "torquelab: error: TORQUELAB_COMPILE='fast': use auto, on or off"]
    assert "viser" not in res.stdout  # (the server's banner)
    with socket.socket() as s:  # the port was never taken
        s.bind(("127.0.0.1", port))


def _start_held_at_the_example(monkeypatch, port: int):
    """Start a Dashboard on ``port`` in a thread, held inside ``resolve_example`` (the solver side's
    first step) until the returned ``release()``; returns (release, box) with ``box["dash"]`` once built."""
    import threading

    import app.dashboard as dmod

    gate, entered = threading.Event(), threading.Event()
    real = dmod.resolve_example

    def slow(example):
        entered.set()
        assert gate.wait(60)
        return real(example)

    monkeypatch.setattr(dmod, "resolve_example", slow)
    box: dict = {}
    t = threading.Thread(target=lambda: box.setdefault("dash", Dashboard(port=port, example=None, cache_dir=None,
                                                                          verbose=False)))
    t.start()
    assert entered.wait(60)

    def release():
        gate.set()
        t.join(60)
        monkeypatch.setattr(dmod, "resolve_example", real)

    return release, box


def test_the_page_is_served_while_the_solver_side_starts_and_a_failed_start_frees_the_port(tmp_path, monkeypatch):
    """viser's server answers first (the browser loads the page while the runs, the worker and the
    session's modules start); a start that fails (a bad --example) stops the server it had started."""
    import urllib.request

    port = free_port()
    release, box = _start_held_at_the_example(monkeypatch, port)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:  # solver side not started yet
            assert r.status == 200
        assert "dash" not in box
    finally:
        release()
    box["dash"].stop()
    with pytest.raises(DashboardError, match="no-such-track"):
        Dashboard(port=port, example="no-such-track", cache_dir=None, verbose=False)
    check_port_free("127.0.0.1", port)  # the failed start's server is gone


def test_the_former_first_screen_starts_the_server_last(tmp_path, monkeypatch):
    """TORQUELAB_FIRST_SCREEN=viser (the dashboard benchmark's baseline): the solver side first,
    nothing listening until it is done."""
    import urllib.error
    import urllib.request

    monkeypatch.setenv("TORQUELAB_FIRST_SCREEN", "viser")
    port = free_port()
    release, box = _start_held_at_the_example(monkeypatch, port)
    try:
        with pytest.raises(urllib.error.URLError):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5)
    finally:
        release()
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200
    finally:
        box["dash"].stop()


def test_a_browser_gone_while_it_waited_for_the_start_leaves_no_session(monkeypatch):
    """A browser that connected while the dashboard was starting (waiting in _on_connect) and went
    away before the start was done (a reload of the empty page): viser has already run the
    disconnect callback, so its session must not be kept (it would be ticked, and sent frames, for
    ever). A browser still connected gets its session as before."""
    import threading
    from types import SimpleNamespace

    from app.dashboard import guard

    monkeypatch.setattr(guard, "limit_uploads", lambda *a, **k: None)
    dash = Dashboard(port=free_port(), example="none", cache_dir=None, verbose=False)
    try:
        started: list[int] = []

        class FakeSession:
            def __init__(self, d, client):
                self.client_id = client.client_id

            def start(self):
                started.append(self.client_id)

            def tick(self, t):
                pass

            def close(self):
                closed.append(self.client_id)

        closed: list[int] = []
        dash._Session = FakeSession
        gone, here = SimpleNamespace(client_id=10**6), SimpleNamespace(client_id=10**6 + 1)
        monkeypatch.setattr(dash.server, "get_clients", lambda: {here.client_id: here})
        dash._ready.clear()  # as while the solver side starts
        t = threading.Thread(target=dash._on_connect, args=(gone,))
        t.start()
        time.sleep(0.2)  # it waits for _ready
        dash._on_disconnect(gone)  # viser: the browser went away meanwhile
        dash._ready.set()
        t.join(10)
        assert not t.is_alive()
        assert gone.client_id not in dash.sessions and gone.client_id not in started
        assert closed == [gone.client_id]
        dash._on_connect(here)
        assert here.client_id in dash.sessions and started == [here.client_id]
    finally:
        dash.stop()
