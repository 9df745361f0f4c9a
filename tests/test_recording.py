"""Rerun recordings: the file verifies, and reading it back gives the layout and the values.

The trajectory is built here (a constant-speed circle with steady-state load transfer,
tests/helpers.py); nothing depends on the solver.
"""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import rerun as rr
import rerun.chunk as rc
from helpers import (
    circle_track,
    circle_trajectory,
    free_port,
    listening_viewer,
    read_received,
    rerun_cli,
    scalars,
    temporal,
)

from app import recording
from app.recording import RecordingError, record_trajectory, stream_trajectory
from core.trajectory import WHEELS

EXPECTED_ENTITIES = (
    ["/world", "/world/track/road", "/world/track/edges", "/world/track/centre_line", "/world/racing_line",
     "/world/car", "/world/car/body", "/plots/speed", "/info"]
    + [f"/world/car/wheels/{w}{leaf}" for w in WHEELS for leaf in ("", "/tyre", "/friction_circle", "/force")]
    + [f"/plots/torque/{w}" for w in WHEELS]
    + [f"/plots/friction_use/{w}" for w in WHEELS]
    + [f"/plots/steer/{w}" for w in WHEELS]
    + [f"/plots/gamma/{j}" for j in range(3)]
    + ["/plots/accel/ax", "/plots/accel/ay"]
)


@pytest.fixture(scope="module")
def run():
    return circle_trajectory(speed_mps=12.0, radius_m=30.0, n=201)


@pytest.fixture(scope="module")
def rrd(tmp_path_factory, run):
    path = tmp_path_factory.mktemp("rec") / "circle.rrd"
    out = record_trajectory(run, path, track=circle_track(30.0))
    assert out == path
    return path


def test_rrd_verify_passes(rrd):
    res = subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "verified without error" in (res.stdout + res.stderr)


def test_entities_and_blueprint(rrd):
    reader = rc.RrdReader(rrd)
    assert [s.application_id for s in reader.recordings()] == [recording.APPLICATION_ID]
    store = reader.store()
    entities = {c.entity_path for c in store.stream().to_chunks()}
    missing = sorted(set(EXPECTED_ENTITIES) - entities)
    assert not missing, f"missing entities: {missing}"
    # The blueprint: one 3D view and the time-series views.
    bps = reader.blueprints()
    assert len(bps) == 1
    bstore = reader.store(store=bps[0])
    views = []  # (class, origin)
    for ch in bstore.stream().to_chunks():
        rb = ch.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            def first(col, rb=rb):
                return [x[0] if isinstance(x, list) else x for x in rb.column(col).to_pylist()]
            views += zip(first("ViewBlueprint:class_identifier"),
                         ["/" + o.strip("/") for o in first("ViewBlueprint:space_origin")])
    spatial = sorted(o for k, o in views if k == "3D")
    assert spatial == ["/world", "/world/car"]  # the track, and the close-up from the car
    series = {o for k, o in views if k == "TimeSeries"}
    assert {"/plots/speed", "/plots/torque", "/plots/friction_use", "/plots/gamma", "/plots/steer"} <= series


def test_time_and_distance_ranges(rrd, run):
    store = rc.RrdReader(rrd).store()
    for entity in ("/plots/speed", "/world/car", "/world/car/wheels/rr/force", "/plots/gamma/2"):
        t, d, _ = temporal(store, entity)
        assert len(t) == run.n_samples
        assert t[0] == pytest.approx(run["t_s"][0], abs=1e-9)
        assert t[-1] == pytest.approx(run["t_s"][-1], abs=1e-9)
        np.testing.assert_allclose(t, run["t_s"], atol=1e-9)
        np.testing.assert_array_equal(d, np.round(run["s_m"] * 1000).astype(np.int64))
    # one lap of a 30 m circle: 2 pi 30 m at 12 m/s
    assert t[-1] == pytest.approx(2 * math.pi * 30.0 / 12.0, abs=1e-9)  # ns resolution


def test_series_equal_the_trajectory(rrd, run):
    store = rc.RrdReader(rrd).store()
    _, _, v = scalars(store, "/plots/speed")
    np.testing.assert_array_equal(v, run["speed_mps"])
    assert np.ptp(v) > 0.01  # the fixture's speed is not constant, so this compares something
    for i, w in enumerate(WHEELS):
        np.testing.assert_array_equal(scalars(store, f"/plots/torque/{w}")[2], run["torque_nm"][:, i])
        np.testing.assert_array_equal(scalars(store, f"/plots/friction_use/{w}")[2], run["friction_use"][:, i])
        np.testing.assert_array_equal(scalars(store, f"/plots/steer/{w}")[2], run["steer_rad"][:, i])
    for j in range(3):
        np.testing.assert_array_equal(scalars(store, f"/plots/gamma/{j}")[2], run[f"gamma{j}"])


def test_car_pose_follows_the_trajectory(rrd, run):
    store = rc.RrdReader(rrd).store()
    _, _, rb = temporal(store, "/world/car")
    tr = np.array([x[0] for x in rb.column("Transform3D:translation").to_pylist()])
    q = np.array([x[0] for x in rb.column("Transform3D:quaternion").to_pylist()])
    np.testing.assert_allclose(tr[:, 0], run["x_m"], atol=1e-4)
    np.testing.assert_allclose(tr[:, 1], run["y_m"], atol=1e-4)
    assert np.all(tr[:, 2] == 0)  # +Z up, the car on the ground plane
    yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - run["psi_rad"]))), 0, atol=1e-6)


def test_friction_circles_and_forces_are_consistent(rrd, run):
    """Each arrow lies inside its circle exactly as much as friction_use says: |F|/(mu Fz) = sqrt(eta^2)."""
    store = rc.RrdReader(rrd).store()
    for i, w in enumerate(WHEELS):
        _, _, rb = temporal(store, f"/world/car/wheels/{w}/friction_circle")
        strips = rb.column("LineStrips3D:strips").to_pylist()
        radius = np.array([np.hypot(*np.array(s[0])[:, :2].T).mean() for s in strips])
        _, _, rb = temporal(store, f"/world/car/wheels/{w}/force")
        vec = np.array([x[0] for x in rb.column("Arrows3D:vectors").to_pylist()])
        ratio = np.hypot(vec[:, 0], vec[:, 1]) / radius
        np.testing.assert_allclose(ratio, np.sqrt(run["friction_use"][:, i]), rtol=1e-5)
    # The outer (right) wheels carry more load in this left turn: bigger circles, in the
    # ratio of the loads.
    r = {}
    for w in WHEELS:
        _, _, rb = temporal(store, f"/world/car/wheels/{w}/friction_circle")
        r[w] = np.hypot(*np.array(rb.column("LineStrips3D:strips").to_pylist()[0][0])[:, :2].T).mean()
    assert r["fr"] > r["fl"] and r["rr"] > r["rl"]
    assert r["fr"] / r["fl"] == pytest.approx(run["fz_n"][0, 1] / run["fz_n"][0, 0], rel=1e-5)


def test_explicit_force_scale(tmp_path, run):
    path = record_trajectory(run, tmp_path / "scaled.rrd", mu=1.0, force_scale_m_per_n=1e-3)
    store = rc.RrdReader(path).store()
    _, _, rb = temporal(store, "/world/car/wheels/fl/friction_circle")
    strip = np.array(rb.column("LineStrips3D:strips").to_pylist()[0][0])
    assert np.hypot(strip[:, 0], strip[:, 1]).mean() == pytest.approx(1e-3 * run["fz_n"][0, 0], rel=1e-5)


def test_without_track_there_is_no_track_entity(tmp_path, run):
    path = record_trajectory(run, tmp_path / "notrack.rrd")
    entities = {c.entity_path for c in rc.RrdReader(path).store().stream().to_chunks()}
    assert "/world/racing_line" in entities
    assert not any(e.startswith("/world/track") for e in entities)


def test_two_recordings_coexist(tmp_path, run):
    """Separate RecordingStreams: recording one file does not leak into another."""
    slow = circle_trajectory(speed_mps=5.0, n=51)
    a = record_trajectory(run, tmp_path / "a.rrd")
    b = record_trajectory(slow, tmp_path / "b.rrd")
    va = scalars(rc.RrdReader(a).store(), "/plots/speed")[2]
    vb = scalars(rc.RrdReader(b).store(), "/plots/speed")[2]
    np.testing.assert_array_equal(va, run["speed_mps"])
    np.testing.assert_array_equal(vb, slow["speed_mps"])


@pytest.mark.parametrize("bad", ["missing_dir/run.rrd", "run.npz", "."])
def test_bad_output_path_is_a_clear_error(tmp_path, run, bad):
    target = tmp_path / bad
    with pytest.raises(RecordingError) as err:
        record_trajectory(run, target)
    msg = str(err.value)
    assert "\n" not in msg and ("does not exist" in msg or ".rrd" in msg or "directory" in msg)
    assert sorted(p.name for p in tmp_path.rglob("*")) == []


def test_failure_mid_recording_leaves_no_file(tmp_path, run):
    class BrokenTrack:
        closed = False

        @property
        def x_m(self):
            raise RuntimeError("track exploded")

    with pytest.raises(RuntimeError, match="track exploded"):
        record_trajectory(run, tmp_path / "run.rrd", track=BrokenTrack())
    assert list(tmp_path.iterdir()) == []


def test_failure_keeps_an_existing_file(tmp_path, run):
    good = record_trajectory(run, tmp_path / "run.rrd")
    before = good.read_bytes()

    class BrokenTrack:
        closed = False
        x_m = property(lambda self: (_ for _ in ()).throw(RuntimeError("boom")))

    with pytest.raises(RuntimeError):
        record_trajectory(run, tmp_path / "run.rrd", track=BrokenTrack())
    assert good.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]


def test_real_track(tmp_path, run):
    from core.track import load_track

    track = load_track("hairpin")
    path = record_trajectory(run, tmp_path / "hairpin.rrd", track=track)
    entities = {c.entity_path for c in rc.RrdReader(path).store().stream().to_chunks()}
    assert {"/world/track/road", "/world/track/edges", "/world/track/centre_line"} <= entities


def test_stream_needs_a_target(run):
    with pytest.raises(RecordingError):
        stream_trajectory(run)
    with pytest.raises(RecordingError, match="not a Rerun URL"):
        stream_trajectory(run, connect_url="http://localhost:9876")
    with pytest.raises(RecordingError, match="no Rerun viewer listening"):
        stream_trajectory(run, connect_url=f"rerun+http://127.0.0.1:{free_port()}/proxy")


def test_spawn_without_a_display_is_a_prompt_error(run, monkeypatch):
    """Linux with no DISPLAY/WAYLAND_DISPLAY: a clear error before any viewer is started."""
    monkeypatch.setattr(sys, "platform", "linux")
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    spawned = []
    monkeypatch.setattr(rr, "spawn", lambda *a, **k: spawned.append(a))
    with pytest.raises(RecordingError, match="no display"):
        stream_trajectory(run, spawn=True)
    assert spawned == []


def test_stream_to_a_listening_viewer(tmp_path, run):
    """``connect_url``: a headless Rerun process listening on gRPC saves what it receives."""
    out = tmp_path / "received.rrd"
    with listening_viewer(out) as url:
        rec = stream_trajectory(run, connect_url=url)
        rec.flush(timeout_sec=20)
        rec.disconnect()
    store = read_received(out)
    v = scalars(store, "/plots/speed")[2]
    np.testing.assert_array_equal(v, run["speed_mps"])
    entities = {c.entity_path for c in store.stream().to_chunks()}
    assert "/world/car/wheels/fl/force" in entities


def test_motor_faults_are_marked_from_their_time_and_where_they_happened(tmp_path, run):
    """A closed-loop fault at t_f: the wheel's ring and the event are logged at t_f (so the viewer shows
    them from then on), the post stands where the car was at t_f; a run without faults has none of it."""
    from core.trajectory import Trajectory

    i = 70
    tf = float(run["t_s"][i])
    faulty = Trajectory(samples=dict(run.samples), scenario={**run.scenario, "kind": "closedloop",
                                                             "faults": [f"rr:derated:0.5@{tf}"]},
                        stats=run.stats, label=run.label)
    path = record_trajectory(faulty, tmp_path / "fault.rrd", track=circle_track(30.0))
    store = rc.RrdReader(path).store()
    t, d, rb = temporal(store, "/world/car/wheels/rr/fault")
    assert t.tolist() == pytest.approx([tf], abs=1e-9) and d.tolist() == [int(round(run["s_m"][i] * 1000))]
    ring = np.array(rb.column("LineStrips3D:strips").to_pylist()[0][0])
    assert np.hypot(ring[:, 0], ring[:, 1]) == pytest.approx(0.55, abs=1e-6)  # around the wheel's contact point
    t, _, rb = temporal(store, "/events/faults")
    assert t.tolist() == pytest.approx([tf], abs=1e-9)
    assert rb.column("TextLog:text").to_pylist()[0] == [f"fault rr:derated:0.5 @ {tf:.2f} s"]
    for w in ("fl", "fr", "rl"):
        assert not store.stream().filter(content=f"/world/car/wheels/{w}/fault").to_chunks()
    static = store.stream().filter(content="/world/faults", is_static=True).to_chunks()
    pts = np.array(static[0].to_record_batch().column("Points3D:positions").to_pylist()[0])
    np.testing.assert_allclose(pts[0, :2], [run["x_m"][i], run["y_m"][i]], atol=1e-4)
    entities = {c.entity_path for c in rc.RrdReader(path).store().stream().to_chunks()}
    assert "/world/faults/posts" in entities
    clean = {c.entity_path for c in rc.RrdReader(record_trajectory(run, tmp_path / "ok.rrd")).store().stream().to_chunks()}
    assert not [e for e in clean if "fault" in e]


def _blueprint_views(path) -> set[tuple[str, str]]:
    """(class, origin) of every view of the recording's blueprint."""
    reader = rc.RrdReader(path)
    bstore = reader.store(store=reader.blueprints()[0])
    views: set[tuple[str, str]] = set()
    for ch in bstore.stream().to_chunks():
        rb = ch.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            def first(col, rb=rb):
                return [x[0] if isinstance(x, list) else x for x in rb.column(col).to_pylist()]
            views |= set(zip(first("ViewBlueprint:class_identifier"),
                             ["/" + o.strip("/") for o in first("ViewBlueprint:space_origin")]))
    return views


def test_energy_run_logs_every_wheel_and_the_state_of_energy_and_shows_them(tmp_path, run):
    """Issue 11, Deliver 4: per wheel traction, regenerated energy, losses (and friction brakes),
    the battery's state of energy, in kWh, each equal to the Trajectory's; and the default layout
    has views of them (the energy series were logged but no view of the blueprint showed them)."""
    from core.trajectory import Trajectory

    n = run.n_samples
    ramp = np.linspace(0.0, 1.0, n)[:, None] * np.array([1.0, 2.0, 3.0, 4.0])  # a different value per wheel
    kwh = 3.6e6
    wheel = {"traction_energy_j": 0.05 * kwh * ramp, "regen_energy_j": 0.02 * kwh * ramp,
             "loss_energy_j": 0.004 * kwh * ramp, "brake_energy_j": 0.01 * kwh * ramp}
    battery = (wheel["traction_energy_j"] + wheel["loss_energy_j"] - wheel["regen_energy_j"]).sum(axis=1)
    samples = {**run.samples, **wheel, "battery_energy_j": battery, "state_of_energy_kwh": 20.0 - battery / kwh}
    traj = Trajectory(samples=samples, scenario=run.scenario, stats=run.stats, label="energy")
    path = record_trajectory(traj, tmp_path / "energy.rrd", track=circle_track(30.0))
    store = rc.RrdReader(path).store()
    for fld, leaf in (("traction_energy_j", "traction"), ("regen_energy_j", "regen"), ("loss_energy_j", "losses"),
                      ("brake_energy_j", "brakes")):
        np.testing.assert_allclose(scalars(store, f"/plots/energy/{leaf}")[2], wheel[fld].sum(axis=1) / kwh)
        for i, w in enumerate(WHEELS):
            np.testing.assert_allclose(scalars(store, f"/plots/energy_wheel/{leaf}/{w}")[2], wheel[fld][:, i] / kwh)
    np.testing.assert_allclose(scalars(store, "/plots/energy/battery")[2], battery / kwh)
    np.testing.assert_allclose(scalars(store, "/plots/state_of_energy")[2], 20.0 - battery / kwh)
    series = {o for k, o in _blueprint_views(path) if k == "TimeSeries"}
    assert {"/plots/energy", "/plots/state_of_energy", "/plots/energy_wheel/traction", "/plots/energy_wheel/regen",
            "/plots/energy_wheel/losses", "/plots/energy_wheel/brakes"} <= series
    info = store.stream().filter(content="/info").to_chunks()[0].to_record_batch()
    text = str(info.column("TextDocument:text").to_pylist())
    # the run's totals: (0.05 + 0.004 - 0.02) kWh x (1 + 2 + 3 + 4) net, 0.05 x 10 traction
    assert "energy over the run (kWh): battery, net 0.3400, traction 0.5000, regenerated 0.2000" in text


def test_a_run_without_the_energy_model_logs_no_energy(rrd):
    store = rc.RrdReader(rrd).store()
    entities = {c.entity_path for c in store.stream().to_chunks()}
    assert not [e for e in entities if "energy" in e]


def test_a_closed_loop_runs_info_counts_plant_steps_not_solver_iterations(run):
    """The info of a closed-loop recording said 'solver: simulated (completed: ...), 6310 iterations'
    (the dashboard: '6310 steps') (found by a user walkthrough)."""
    import dataclasses

    sim = dataclasses.replace(run, stats=dataclasses.replace(
        run.stats, status="simulated", message="spun: heading -90 deg off the road at s = 129.0 m", iterations=5960))
    text = recording._info_markdown(sim, 1.0, 1e-3)
    assert "- closed loop: spun: heading -90 deg off the road at s = 129.0 m, 5960 plant steps," in text
    assert "iterations" not in text and "solver:" not in text
    solved = dataclasses.replace(run, stats=dataclasses.replace(run.stats, status="solved", iterations=41))
    assert "- solver: solved (" in recording._info_markdown(solved, 1.0, 1e-3)
