"""Rerun recordings of a :class:`~core.trajectory.Trajectory` (and optionally its track).

Every function here uses its own :class:`rerun.RecordingStream`, never the global one, so
several recordings (a file being written, a viewer being streamed to) can coexist in one
process. The dashboard imports this module for its "stream to Rerun" button; this module
never imports the dashboard.

Entity layout (+Z up, metres, the world frame is the track's x/y plane)::

    world                                 ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/track/road                      Mesh3D ribbon between the edges (static, with a track)
    world/track/edges                     LineStrips3D, left and right edge (static, with a track)
    world/track/centre_line               LineStrips3D (static, with a track)
    world/racing_line                     LineStrips3D, one segment per sample step, coloured by speed (static)
    world/car                             Transform3D over time: (x_m, y_m, 0), yaw psi_rad about +Z
    world/car/body                        Boxes3D (static, sized from the vehicle's axle distances and track width)
    world/car/wheels/{fl,fr,rl,rr}        Transform3D over time: the wheel's contact point, yaw steer_rad
    world/car/wheels/{w}/tyre             Boxes3D (static)
    world/car/wheels/{w}/friction_circle  LineStrips3D over time: circle of radius mu F_z * force_scale,
                                          1.35 m above the wheel's contact point (over the roof)
    world/car/wheels/{w}/force            Arrows3D over time: (F_L, F_C) * force_scale in the wheel frame,
                                          from the circle's centre
    world/car/wheels/{w}/fault            LineStrips3D, a ring on the ground around a wheel whose motor is
                                          faulted, logged at the fault time (runs with motor faults only)
    world/faults                          Points3D + labels where each closed-loop fault happened, and
    world/faults/posts                    LineStrips3D posts over them (static; runs with timed faults only)
    events/faults                         TextLog at each fault time ("fault rl:lost @ 2.00 s", level WARN)
    plots/speed                           Scalars speed_mps
    plots/torque/{w}                      Scalars torque_nm
    plots/friction_use/{w}                Scalars friction_use (eta^2, mintime Fig. 11)
    plots/gamma/{0,1,2}                   Scalars gamma0..2 (mintime eq 22, Fig. 10)
    plots/steer/{w}                       Scalars steer_rad
    plots/accel/{ax,ay}                   Scalars ax_mps2, ay_mps2
    plots/energy/{battery,traction,regen,losses,brakes}
                                          Scalars, kWh cumulated along the run (energy-model runs only):
                                          battery_energy_j (net), and traction_energy_j, regen_energy_j,
                                          loss_energy_j, brake_energy_j summed over the wheels
    plots/energy_wheel/{traction,regen,losses,brakes}/{w}
                                          Scalars, the same per wheel, kWh cumulated (energy-model runs only)
    plots/state_of_energy                 Scalars state_of_energy_kwh, kWh (energy-model runs only)
    info                                  TextDocument (label, solver statistics, scenario; static)

Timelines: ``time`` (a duration timeline, the Trajectory's ``t_s``) and ``distance`` (a
sequence timeline holding the arc length ``s_m`` in integer millimetres). Every time-varying
entity is indexed on both. Series are sent in bulk with ``send_columns``.
"""
from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from app.visual import FAULT_COLOR, fault_marks, quat_z, speed_colors
from core.params import VehicleParams
from core.track import road_edges
from core.trajectory import TEMP_NAME_CHARS, WHEELS, Trajectory, json_default

APPLICATION_ID = "torquelab"
"""Rerun application id of every TorqueLab recording (the viewer groups recordings by it)."""

TIMELINE_TIME = "time"
"""Duration timeline: the Trajectory's ``t_s``."""
TIMELINE_DISTANCE = "distance"
"""Sequence timeline: the Trajectory's ``s_m`` in integer millimetres."""

WHEEL_COLORS = {
    "fl": (31, 119, 180),
    "fr": (255, 127, 14),
    "rl": (44, 160, 44),
    "rr": (214, 39, 40),
}
"""One colour per wheel, the same in every plot and in the 3D view."""

_Z_ROAD = 0.0
_Z_LINES = 0.03
_Z_FORCES = 1.35
"""Height of the friction circles and force arrows: a "HUD" above the roof (as in the dashboard's
scene), so the body does not hide them; they are drawn over each wheel's contact point."""

Progress = Callable[[float, str], None]


class RecordingError(ValueError):
    """A recording that cannot be written (bad output path, nothing to stream to, ...)."""


# ---------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------
def record_trajectory(
    traj: Trajectory,
    path: str | Path,
    track: Any = None,
    *,
    vehicle: VehicleParams | None = None,
    mu: float | None = None,
    force_scale_m_per_n: float | None = None,
    progress: Progress | None = None,
) -> Path:
    """Write ``traj`` (and ``track``, if given) to a Rerun ``.rrd`` file, atomically.

    The data go to a temporary file in the destination directory that is renamed over
    ``path`` only once the recording is complete; on any error it is removed, so a failed
    call never leaves a partial file behind.

    Parameters
    ----------
    traj : Trajectory
        The run to record.
    path : str or Path
        Destination; must end in ``.rrd`` and its directory must exist.
    track : core.track.Track, optional
        Drawn as a road ribbon with edges and centre line. Any object with the attributes
        ``x_m, y_m, heading_rad, width_left_m, width_right_m, closed`` works.
    vehicle : VehicleParams, optional
        Sizes the car and places the wheels; defaults to the ``vehicle`` entry of
        ``traj.scenario`` (:meth:`core.trajectory.Trajectory.vehicle`).
    mu : float, optional
        Friction coefficient for the friction circles (radius ``mu F_z``); by default
        taken from the trajectory itself (``|F| / sqrt(friction_use) / F_z``), then from the vehicle.
    force_scale_m_per_n : float, optional
        Metres of arrow per newton; by default a static wheel load at full friction draws a
        0.6 m circle.
    progress : callable(fraction, message), optional
        Called as the recording proceeds.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    RecordingError
        If the path does not end in ``.rrd``, names a directory, or its directory is missing
        or not writable.
    """
    path = Path(path)
    check_output_path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name[:TEMP_NAME_CHARS]}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    rec = rr.RecordingStream(APPLICATION_ID)
    try:
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a recording is an ordinary, shareable file
        rec.save(tmp, default_blueprint=blueprint())
        log_trajectory(rec, traj, track, vehicle=vehicle, mu=mu, force_scale_m_per_n=force_scale_m_per_n,
                       progress=progress)
        rec.flush()
        rec.disconnect()  # finalises the file sink (footer) before the rename
        if tmp.stat().st_size == 0:
            raise RecordingError(f"{path.name}: Rerun wrote an empty file")
        os.replace(tmp, path)
    except BaseException:
        try:
            rec.disconnect()
        except Exception:  # best effort while already failing
            pass
        tmp.unlink(missing_ok=True)
        raise
    return path


def stream_trajectory(
    traj: Trajectory,
    spawn: bool = False,
    connect_url: str | None = None,
    track: Any = None,
    *,
    vehicle: VehicleParams | None = None,
    mu: float | None = None,
    force_scale_m_per_n: float | None = None,
    flush_timeout_s: float = 10.0,
) -> rr.RecordingStream:
    """Send ``traj`` to a live Rerun viewer and return the recording stream.

    Parameters
    ----------
    spawn : bool
        Start a local viewer (the ``rerun`` executable) and stream to it.
    connect_url : str, optional
        A viewer or gRPC server to stream to, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
    flush_timeout_s : float
        How long to wait for the data to leave this process.

    Other parameters are as for :func:`record_trajectory`.
    """
    if spawn == bool(connect_url):
        raise RecordingError("stream_trajectory needs exactly one of spawn=True or connect_url")
    if connect_url and not connect_url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise RecordingError(
            f"not a Rerun URL: {connect_url!r} (expected rerun+http://HOST:PORT/proxy)"
        )
    if connect_url:
        _check_listening(connect_url)
    if spawn:
        _check_display()
    rec = rr.RecordingStream(APPLICATION_ID)
    bp = blueprint()
    if spawn:
        try:
            rr.spawn(executable_path=_viewer_executable(), default_blueprint=bp, recording=rec)
        except RuntimeError as exc:  # no viewer executable, or it did not start
            first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "unknown error")
            raise RecordingError(f"cannot start a Rerun viewer: {first}") from None
    else:
        rec.connect_grpc(connect_url, default_blueprint=bp)
    log_trajectory(rec, traj, track, vehicle=vehicle, mu=mu, force_scale_m_per_n=force_scale_m_per_n)
    try:
        rec.flush(timeout_sec=flush_timeout_s)
    except RuntimeError:  # "Flush timed out": the viewer went away or never came up
        target = "the spawned viewer (does this machine have a display?)" if spawn else connect_url
        raise RecordingError(f"could not deliver the run to {target} within {flush_timeout_s:g} s") from None
    return rec


def blueprint() -> rrb.Blueprint:
    """The default layout: the track and a close-up from the car, beside the plots."""
    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="plots/speed", name="Speed (m/s)"),
        rrb.TimeSeriesView(origin="plots/torque", name="Wheel torque (N m)"),
        rrb.TimeSeriesView(origin="plots/friction_use", name="Friction use (eta^2)"),
        rrb.Tabs(
            rrb.TimeSeriesView(origin="plots/gamma", name="Allocation ratios gamma"),
            rrb.TimeSeriesView(origin="plots/steer", name="Steer (rad)"),
            rrb.TimeSeriesView(origin="plots/accel", name="Acceleration (m/s^2)"),
            rrb.TimeSeriesView(origin="plots/sensitivity", name="Time sensitivity"),
            rrb.TimeSeriesView(origin="plots/energy", name="Energy (kWh, cumulated)"),
            rrb.TimeSeriesView(origin="plots/state_of_energy", name="Battery state of energy (kWh)"),
            rrb.Tabs(*(rrb.TimeSeriesView(origin=f"plots/energy_wheel/{leaf}", name=f"{title} per wheel (kWh)")
                       for _, leaf, title, _ in ENERGY_SERIES[1:]), name="Energy per wheel"),
            rrb.TextDocumentView(origin="info", name="Run"),
            rrb.TextLogView(origin="events", name="Events (motor faults)"),
        ),
        row_shares=[1, 1, 1, 1],
    )
    overview = rrb.Spatial3DView(origin="world", name="Track")
    # Seen from the car: its frame is the view's, so the car, its friction circles and force
    # arrows stay in the middle and the road moves under it.
    close_up = rrb.Spatial3DView(
        origin="world/car", contents=["/world/**"], name="Car: friction circles and tyre forces",
        eye_controls=rrb.EyeControls3D(position=(-7.5, -5.5, 6.5), look_target=(0.3, 0.0, 0.6), eye_up=(0.0, 0.0, 1.0)),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(overview, close_up, row_shares=[1, 1]), plots, column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE_TIME),
        collapse_panels=True,
    )


def log_trajectory(
    rec: rr.RecordingStream,
    traj: Trajectory,
    track: Any = None,
    *,
    vehicle: VehicleParams | None = None,
    mu: float | None = None,
    force_scale_m_per_n: float | None = None,
    progress: Progress | None = None,
) -> None:
    """Log every entity of the layout (see the module docstring) into ``rec``."""
    report = progress or (lambda fraction, message: None)
    veh = vehicle or traj.vehicle()
    mu_eff = float(mu) if mu is not None else _infer_mu(traj, veh)
    fz_mean = float(np.mean(traj["fz_n"]))
    if force_scale_m_per_n is None:
        force_scale_m_per_n = 0.6 / (mu_eff * fz_mean) if fz_mean > 0 else 1e-3
    k = float(force_scale_m_per_n)

    if traj.label:
        rec.send_recording_name(traj.label)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("info", rr.TextDocument(_info_markdown(traj, mu_eff, k), media_type="text/markdown"), static=True)
    report(0.05, "track")
    if track is not None:
        _log_track(rec, track)
    _log_racing_line(rec, traj)
    report(0.2, "car")
    idx = _indexes(traj)
    _log_car(rec, traj, veh, mu_eff, k, idx)
    _log_faults(rec, traj, veh)
    report(0.7, "plots")
    _log_plots(rec, traj, idx)
    report(1.0, "done")


# ---------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------
def check_output_path(path: str | Path) -> Path:
    """Raise :class:`RecordingError` unless ``path`` can take a new ``.rrd`` file; return it as a Path."""
    path = Path(path)
    if path.suffix != ".rrd":
        raise RecordingError(f"recording path must end in .rrd: {path}")
    if path.is_dir():
        raise RecordingError(f"recording path is a directory: {path}")
    parent = path.parent
    if not parent.is_dir():
        raise RecordingError(f"output directory does not exist: {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RecordingError(f"output directory is not writable: {parent}")
    return path


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer of this environment (rerun-sdk ships it), even when its bin/ is not on PATH."""
    import shutil
    import sys

    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).with_name("rerun")
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    sibling = Path(sys.executable).with_name("rerun")
    if sibling.exists():
        return str(sibling)
    return shutil.which("rerun")


def _check_display() -> None:
    """Raise :class:`RecordingError` where a spawned viewer cannot open a window (Linux, no display).

    Without this the viewer process dies at once, the SDK waits for it ~25 s and the terminal
    fills with the viewer's and the SDK's own log lines.
    """
    import sys

    if sys.platform.startswith("linux") and not any(
            os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        raise RecordingError("cannot spawn a Rerun viewer here: no display (DISPLAY and WAYLAND_DISPLAY are "
                             "unset); record to a file, or stream to a running viewer at rerun+http://HOST:9876/proxy")


def _check_listening(url: str, timeout_s: float = 3.0) -> None:
    """Raise :class:`RecordingError` unless something accepts TCP connections at ``url``'s host:port.

    The SDK itself would connect lazily and drop the data quietly when nobody listens.
    """
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    try:
        port = parts.port or (443 if parts.scheme == "rerun+https" else 9876)
    except ValueError:
        raise RecordingError(f"bad port in {url!r}") from None
    host = parts.hostname or "127.0.0.1"
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RecordingError(f"no Rerun viewer listening at {url} ({exc.strerror or exc})") from None


def _indexes(traj: Trajectory) -> list[rr.TimeColumn]:
    t = np.asarray(traj["t_s"], dtype=float)
    s_mm = np.round(np.asarray(traj["s_m"], dtype=float) * 1000.0).astype(np.int64)
    return [
        rr.TimeColumn(TIMELINE_TIME, duration=t),
        rr.TimeColumn(TIMELINE_DISTANCE, sequence=s_mm),
    ]


def _infer_mu(traj: Trajectory, veh: VehicleParams) -> float:
    """mu of the drawn friction circles (:meth:`core.trajectory.Trajectory.friction_coefficient`)."""
    return traj.friction_coefficient(default=float(veh.mu_max))


def _lift(xy: np.ndarray, z: float) -> np.ndarray:
    return np.column_stack([xy, np.full(len(xy), z)])


def _log_track(rec: rr.RecordingStream, track: Any) -> None:
    left, right = road_edges(track)
    centre = np.column_stack([np.asarray(track.x_m, float), np.asarray(track.y_m, float)])
    if bool(getattr(track, "closed", False)):
        centre, left, right = (np.vstack([a, a[:1]]) for a in (centre, left, right))
    n = len(centre)
    verts = np.empty((2 * n, 3))
    verts[0::2] = _lift(left, _Z_ROAD)
    verts[1::2] = _lift(right, _Z_ROAD)
    i = np.arange(n - 1)
    tris = np.concatenate([
        np.stack([2 * i, 2 * i + 1, 2 * i + 2], axis=1),
        np.stack([2 * i + 1, 2 * i + 3, 2 * i + 2], axis=1),
    ]).astype(np.uint32)
    rec.log("world/track/road", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris,
                                          albedo_factor=(90, 90, 96, 255)), static=True)
    rec.log("world/track/edges", rr.LineStrips3D(
        [_lift(left, _Z_LINES), _lift(right, _Z_LINES)],
        colors=[(240, 240, 240), (240, 240, 240)], radii=rr.Radius.ui_points(1.5)), static=True)
    rec.log("world/track/centre_line", rr.LineStrips3D(
        [_lift(centre, _Z_LINES)], colors=[(170, 170, 170)], radii=rr.Radius.ui_points(0.75)), static=True)


def _log_racing_line(rec: rr.RecordingStream, traj: Trajectory) -> None:
    p = _lift(np.column_stack([traj["x_m"], traj["y_m"]]), 2 * _Z_LINES)
    v = np.asarray(traj["speed_mps"], dtype=float)
    segments = np.stack([p[:-1], p[1:]], axis=1)
    colors = speed_colors(0.5 * (v[:-1] + v[1:]), float(np.nanmin(v)), float(np.nanmax(v)))
    rec.log("world/racing_line", rr.LineStrips3D(segments, colors=colors, radii=rr.Radius.ui_points(3.0)),
            static=True)


def _log_car(rec: rr.RecordingStream, traj: Trajectory, veh: VehicleParams, mu: float, k: float,
             idx: list[rr.TimeColumn]) -> None:
    n = traj.n_samples
    a, b, c, r = veh.cog_to_front_m, veh.cog_to_rear_m, veh.track_width_m, veh.wheel_radius_m
    pos = np.column_stack([traj["x_m"], traj["y_m"], np.zeros(n)])
    rec.send_columns("world/car", indexes=idx,
                     columns=rr.Transform3D.columns(translation=pos, quaternion=quat_z(traj["psi_rad"], order="xyzw")))
    body_len = a + b + 2 * 0.6 * r + 0.4
    front = a + r + 0.3
    rec.log("world/car/body", rr.Boxes3D(
        centers=[(front - body_len / 2, 0.0, r + 0.35)], half_sizes=[(body_len / 2, c / 2 + 0.08, 0.35)],
        colors=[(200, 200, 210, 110)], fill_mode="solid"), static=True)
    offsets = {"fl": (a, c / 2), "fr": (a, -c / 2), "rl": (-b, c / 2), "rr": (-b, -c / 2)}
    circle = np.linspace(0.0, 2 * np.pi, 49)
    unit = np.column_stack([np.cos(circle), np.sin(circle), np.full(circle.size, _Z_FORCES)])
    ones = np.ones(n, dtype=np.int64)
    for i, w in enumerate(WHEELS):
        base = f"world/car/wheels/{w}"
        ox, oy = offsets[w]
        rec.send_columns(base, indexes=idx, columns=rr.Transform3D.columns(
            translation=np.tile([ox, oy, 0.0], (n, 1)), quaternion=quat_z(traj["steer_rad"][:, i], order="xyzw")))
        rec.log(f"{base}/tyre", rr.Boxes3D(centers=[(0.0, 0.0, r)], half_sizes=[(r, 0.11, r)],
                                           colors=[(30, 30, 30)], fill_mode="solid"), static=True)
        radius = mu * np.maximum(np.asarray(traj["fz_n"][:, i], dtype=float), 0.0) * k
        strips = unit[None, :, :] * np.column_stack([radius, radius, np.ones(n)])[:, None, :]
        rec.log(f"{base}/friction_circle", rr.LineStrips3D.from_fields(
            colors=[WHEEL_COLORS[w]], radii=rr.Radius.ui_points(1.5)), static=True)
        rec.send_columns(f"{base}/friction_circle", indexes=idx,
                         columns=rr.LineStrips3D.columns(strips=list(strips)).partition(ones))
        vec = np.column_stack([traj["fl_n"][:, i] * k, traj["fc_n"][:, i] * k, np.zeros(n)])
        rec.log(f"{base}/force", rr.Arrows3D.from_fields(
            origins=[(0.0, 0.0, _Z_FORCES)], colors=[WHEEL_COLORS[w]], radii=rr.Radius.ui_points(3.0)), static=True)
        rec.send_columns(f"{base}/force", indexes=idx,
                         columns=rr.Arrows3D.columns(vectors=vec).partition(ones))


_FAULT_RING_RADIUS_M = 0.55
_FAULT_POST_HEIGHT_M = 2.5


def _log_faults(rec: rr.RecordingStream, traj: Trajectory, veh: VehicleParams) -> None:
    """Motor faults (:func:`app.visual.fault_marks`): from each fault's time a ring around the wheel,
    a text-log event, and (for a fault that happened during the run) a labelled post on the track."""
    marks = fault_marks(traj)
    if not marks:
        return
    circle = np.linspace(0.0, 2 * np.pi, 49)
    ring = np.column_stack([_FAULT_RING_RADIUS_M * np.cos(circle), _FAULT_RING_RADIUS_M * np.sin(circle),
                            np.full(circle.size, 0.05)])
    for m in marks:
        rec.set_time(TIMELINE_TIME, duration=m.t_s)
        rec.set_time(TIMELINE_DISTANCE, sequence=int(round(m.s_m * 1000.0)))
        rec.log(f"world/car/wheels/{m.wheel_name}/fault", rr.LineStrips3D(
            [ring], colors=[FAULT_COLOR], radii=rr.Radius.ui_points(3.0), labels=[m.text]))
        rec.log("events/faults", rr.TextLog(m.label, level=rr.TextLogLevel.WARN))
    rec.reset_time()
    timed = [m for m in marks if m.timed]
    if timed:
        xy = np.array([[m.x_m, m.y_m] for m in timed])
        rec.log("world/faults", rr.Points3D(_lift(xy, _FAULT_POST_HEIGHT_M), colors=[FAULT_COLOR],
                                            radii=rr.Radius.ui_points(8.0), labels=[m.label for m in timed]),
                static=True)
        rec.log("world/faults/posts", rr.LineStrips3D(
            [np.array([[x, y, 0.0], [x, y, _FAULT_POST_HEIGHT_M]]) for x, y in xy], colors=[FAULT_COLOR],
            radii=rr.Radius.ui_points(2.0)), static=True)


SENSITIVITY_CHANNELS = (
    ("time_density_spm", "plots/sensitivity/time_density", "dt/ds (s/m)", (31, 119, 180)),
    ("d_time_d_mu_local", "plots/sensitivity/d_time_d_mu_local", "d T / d mu at this node (s)", (214, 39, 40)),
)
"""Optional sample channels (name, entity path, label, colour) logged when a trajectory has them."""


def _series(rec: rr.RecordingStream, path: str, values: np.ndarray, idx: list[rr.TimeColumn],
            name: str, color: tuple[int, int, int]) -> None:
    rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[1.5]), static=True)
    rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))


ENERGY_SERIES = (
    ("battery_energy_j", "battery", "Battery, net", (31, 119, 180)),
    ("traction_energy_j", "traction", "Traction", (230, 159, 0)),
    ("regen_energy_j", "regen", "Regenerated", (44, 160, 44)),
    ("loss_energy_j", "losses", "Motor + inverter losses", (214, 39, 40)),
    ("brake_energy_j", "brakes", "Friction brakes", (204, 121, 167)),
)
"""(Trajectory field, entity leaf, name, colour) of the energy series: the battery's (N,), the
others (N, 4) per wheel (logged summed under ``plots/energy`` and per wheel under
``plots/energy_wheel/<leaf>/<w>``)."""


def _log_energy(rec: rr.RecordingStream, traj: Trajectory, idx: list[rr.TimeColumn]) -> None:
    """The energy channels of an energy-model run (``core.energy``), kWh; nothing for other runs."""
    kwh = 1.0 / 3.6e6
    for fld, leaf, name, color in ENERGY_SERIES:
        if fld not in traj.samples:
            continue
        a = np.asarray(traj.samples[fld], dtype=float) * kwh
        total = a if a.ndim == 1 else a.sum(axis=1)
        _series(rec, f"plots/energy/{leaf}", total, idx, f"{name.lower()} (kWh)", color)
        if a.ndim == 2:
            for i, w in enumerate(WHEELS):
                _series(rec, f"plots/energy_wheel/{leaf}/{w}", a[:, i], idx, f"{w} {name.lower()} (kWh)",
                        WHEEL_COLORS[w])
    if "state_of_energy_kwh" in traj.samples:
        _series(rec, "plots/state_of_energy", traj.samples["state_of_energy_kwh"], idx, "state of energy (kWh)",
                (31, 119, 180))


def _log_plots(rec: rr.RecordingStream, traj: Trajectory, idx: list[rr.TimeColumn]) -> None:
    _series(rec, "plots/speed", traj["speed_mps"], idx, "speed (m/s)", (20, 20, 20))
    for i, w in enumerate(WHEELS):
        _series(rec, f"plots/torque/{w}", traj["torque_nm"][:, i], idx, f"{w} torque (N m)", WHEEL_COLORS[w])
        _series(rec, f"plots/friction_use/{w}", traj["friction_use"][:, i], idx, f"{w} eta^2", WHEEL_COLORS[w])
        _series(rec, f"plots/steer/{w}", traj["steer_rad"][:, i], idx, f"{w} steer (rad)", WHEEL_COLORS[w])
    gamma_colors = ((148, 103, 189), (140, 86, 75), (227, 119, 194))
    for j in range(3):
        _series(rec, f"plots/gamma/{j}", traj[f"gamma{j}"], idx, f"gamma{j}", gamma_colors[j])
    _series(rec, "plots/accel/ax", traj["ax_mps2"], idx, "a_x (m/s^2)", (31, 119, 180))
    _series(rec, "plots/accel/ay", traj["ay_mps2"], idx, "a_y (m/s^2)", (214, 39, 40))
    _log_energy(rec, traj, idx)
    # channels of `torquelab sensitivity --out` (core.study.sensitivity): where the time is spent
    # and where it depends on the friction
    for name, path, label, color in SENSITIVITY_CHANNELS:
        if name in traj.samples:
            _series(rec, path, traj.samples[name], idx, label, color)


def _energy_lines(traj: Trajectory) -> list[str]:
    """The run's energy account for the info text (energy-model runs only), kWh over the run."""
    if "battery_energy_j" not in traj.samples:
        return []
    kwh = 1.0 / 3.6e6
    parts = [f"{name.lower()} {float(np.sum(np.asarray(traj.samples[fld], dtype=float)[-1])) * kwh:.4f}"
             for fld, _, name, _ in ENERGY_SERIES if fld in traj.samples]
    return ["- energy over the run (kWh): " + ", ".join(parts)]


def _info_markdown(traj: Trajectory, mu: float, k: float) -> str:
    st = traj.stats
    lines = [
        f"# {traj.label or 'TorqueLab run'}",
        "",
        f"- duration: {traj.duration_s:.3f} s over {float(traj['s_m'][-1] - traj['s_m'][0]):.1f} m "
        f"({traj.n_samples} samples)",
        (f"- closed loop: {st.message or 'no message'}, {st.iterations} plant steps, {st.wall_s:.2f} s wall"
         if st.status == "simulated" else   # a simulation has steps, not solver iterations (as the dashboard says)
         f"- solver: {st.status} ({st.message or 'no message'}), {st.iterations} iterations, {st.wall_s:.2f} s wall"),
        f"- friction circles: radius mu F_z with mu = {mu:.3f}; forces drawn at {k * 1000:.4f} mm/N",
        "- timelines: `time` (s) and `distance` (arc length in mm)",
        *_energy_lines(traj),
        "",
        "## Scenario",
        "",
        "```json",
        json.dumps(traj.scenario, indent=1, default=json_default, sort_keys=True),
        "```",
    ]
    return "\n".join(lines)
