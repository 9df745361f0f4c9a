"""The dashboard's 3D scene: road ribbon, racing line, car, friction circles, torque bars, motor faults.

Two layers:

* pure numpy geometry (:func:`road_geometry`, :func:`racing_line`, :class:`PlaybackData`,
  :class:`FrameState`), testable without a browser;
* :class:`RunScene`, which puts that geometry into a viser scene (``server.scene`` or a
  client's ``client.scene``) and updates it once per playback frame with a handful of
  property assignments (car pose, wheel orientations, circle and arrow geometry, bars).

The cameras the dashboard puts a browser's view in are pure geometry too: :func:`follow_camera`
(behind the car), :func:`preview_camera` (a whole track from above), :func:`label_anchor`.

World frame: X, Y on the ground, +Z up (viser's default). Body frame: x forward, y left.
Wheel order (fl, fr, rl, rr) = (1l, 1r, 2l, 2r).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app import carmesh
from app.sceneprops import set_pose, set_props
from app.visual import FAULT_COLOR, TURBO, FaultMark, fault_marks, faulted_at, quat_z, speed_colors
from core.layout import VectorLayout
from core.track import road_edges
from core.trajectory import Trajectory

WHEEL_NAMES = ("fl", "fr", "rl", "rr")
#: Ghost cars and lines of compared runs: :data:`app.plots.RUN_COLORS` 2-4 (Okabe-Ito) as RGB.
GHOST_COLORS = ((213, 94, 0), (0, 158, 115), (204, 121, 167))

#: Side of the square ground grid (m), centred on the origin. A finite grid: viser's infinite one
#: scales its plane by the fade distance (to about 1.2e6 m here), and at that size its depth
#: interpolation was coarse enough for the grid, 0.15 m below the road, to show through it from
#: the overhead camera.
GROUND_SIZE_M = 6000.0
#: Width of the racing line on the road (m).
RACING_LINE_WIDTH_M = 0.35
#: Height of the friction-circle "HUD" above the ground (m), above the car's roof.
HUD_HEIGHT_M = 1.35
#: Radius of a friction circle at the static load, in metres of scene.
CIRCLE_RADIUS_STATIC_M = 0.45
#: Lateral offset of the friction circles outboard of the wheel centres (m).
HUD_OUTBOARD_M = 0.45
#: Height of a torque bar per N m of wheel torque (1 m per kN m, the same for every run).
BAR_M_PER_NM = 1.0e-3
CIRCLE_SEGMENTS = 40
#: Radius of the ring on the ground around a faulted wheel (m) and height of the fault's post on the track (m).
LABEL_AHEAD_M = 8.0
"""Distance of the torque-share label ahead of the front axle, on the ground, m. Seen from the
follow camera (11 m behind, 4.5 m up) the road 2.2 m ahead of the car lies behind the car's body
and its friction circles, so a label there was drawn over the car; 8 m ahead it is seen above
the car's roof (the sight line passes about 1.8 m over the front wheels, the circles float at
1.35 m)."""
FAULT_RING_RADIUS_M = 0.55
FAULT_POST_HEIGHT_M = 2.5


# -- colours -----------------------------------------------------------------------------
#: Friction use eta^2 colours (cividis-like, colour-blind safe): 0, 0.5, 1; above 1: OVER_COLOR.
USE_STOPS = np.array([[0, 50, 110], [125, 124, 120], [250, 225, 50]], float)
OVER_COLOR = (204, 121, 167)
#: Torque bars: drive blue, brake orange (Okabe-Ito), distinct from the red car and the circles.
DRIVE_COLOR = (0, 114, 178)
BRAKE_COLOR = (230, 159, 0)


def vertex_rgb(rgb) -> np.ndarray:
    """sRGB colours (0-255, as everywhere in the dashboard) as viser's per-vertex and per-instance
    colours must be sent (line segments' ``colors``, batched meshes' and arrows' ``batched_colors``).

    viser's client reads those as linear RGB (three.js' colour attributes and ``Color.setRGB``),
    while a mesh's or a line's single ``color`` is read as sRGB, so an sRGB colour sent as is shows
    paler: the speed colour (213, 94, 0) as pale yellow beside a mesh of the same colour
    (screenshot, 2026-12-24), the legend's colours not those in the scene. Converted with the sRGB
    transfer function (IEC 61966-2-1), uint8."""
    c = np.asarray(rgb, float) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.round(255.0 * lin).astype(np.uint8)


def utilisation_colors(eta2: np.ndarray) -> np.ndarray:
    """Friction use eta^2 to RGB: dark blue (0) -> grey (0.5) -> yellow (1); pink above 1."""
    e = np.asarray(eta2, float)
    stops = USE_STOPS
    u = np.clip(e, 0.0, 1.0)
    lo = u < 0.5
    w = np.where(lo, u / 0.5, (u - 0.5) / 0.5)[..., None]
    c = np.where(lo[..., None], (1 - w) * stops[0] + w * stops[1], (1 - w) * stops[1] + w * stops[2])
    c = np.where((e > 1.0 + 1e-6)[..., None], np.array(OVER_COLOR, float), c)
    return c.round().astype(np.uint8)


def _rgb(c) -> str:
    return f"rgb({c[0]:.0f},{c[1]:.0f},{c[2]:.0f})"


def scene_legend_html() -> str:
    """Legend and scale of the scene's friction circles, force arrows and torque bars."""
    use = ", ".join(_rgb(c) for c in USE_STOPS)
    return (
        '<div style="font-size:0.78em;padding:0 0.5em;line-height:1.35">'
        f"<b>circles</b> above the wheels: friction circle, radius ∝ μF<sub>z</sub> "
        f"({CIRCLE_RADIUS_STATIC_M:.2f} m at the static load); arrow: tyre force on the same scale "
        "(arrow / radius = √η²); colour: friction use η²"
        '<div style="display:flex;align-items:center;gap:4px">0<div style="flex:1;height:8px;border-radius:3px;'
        f'background:linear-gradient(to right, {use})"></div>1'
        f'<span style="background:{_rgb(OVER_COLOR)};padding:0 4px;border-radius:3px">&gt;1</span></div>'
        f"<b>bars</b> outboard of the wheels: torque, {1.0 / (BAR_M_PER_NM * 1000):.0f} m per kN m, "
        f'<span style="color:{_rgb(DRIVE_COLOR)}">■ drive</span> '
        f'<span style="color:{_rgb(BRAKE_COLOR)}">■ brake</span>; '
        f'<span style="color:{_rgb(FAULT_COLOR)}">■ motor fault</span>: the wheel\'s ring and bar from the fault '
        "time, a post where it happened; ghost cars: compared runs in their plot colours</div>"
    )


def speed_range(vmin: float, vmax: float, min_span: float) -> tuple[float, float]:
    """``(vmin, vmax)`` widened symmetrically to at least ``min_span`` (a constant-speed run would
    otherwise map noise onto the whole colour scale)."""
    if vmax - vmin >= min_span:
        return vmin, vmax
    mid = 0.5 * (vmin + vmax)
    return mid - 0.5 * min_span, mid + 0.5 * min_span


def gradient_html(vmin_kmh: float, vmax_kmh: float) -> str:
    """A small HTML colour bar for the speed legend (spanning at least 10 km/h)."""
    vmin_kmh, vmax_kmh = speed_range(vmin_kmh, vmax_kmh, 10.0)
    stops = ", ".join(f"rgb({r:.0f},{g:.0f},{b:.0f})" for r, g, b in TURBO)
    return (
        '<div style="font-size:0.8em;padding:0 0.5em">'
        '<div style="display:flex;justify-content:space-between">'
        f"<span>{vmin_kmh:.0f} km/h</span><span>racing line speed</span><span>{vmax_kmh:.0f} km/h</span></div>"
        f'<div style="height:10px;border-radius:3px;background:linear-gradient(to right, {stops})"></div></div>'
    )


# -- rotations ---------------------------------------------------------------------------
def quat_zy(yaw, pitch) -> np.ndarray:
    """wxyz of R_z(yaw) R_y(pitch) (a steered wheel, then its spin about its own axle)."""
    cz, sz = np.cos(np.asarray(yaw, float) / 2), np.sin(np.asarray(yaw, float) / 2)
    cy, sy = np.cos(np.asarray(pitch, float) / 2), np.sin(np.asarray(pitch, float) / 2)
    # (cz, 0, 0, sz) * (cy, 0, sy, 0)
    return np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=-1)


# -- static geometry ---------------------------------------------------------------------
@dataclass(frozen=True)
class RoadGeometry:
    """The road ribbon and its edge lines, in world coordinates (z = 0)."""

    vertices: np.ndarray
    """Ribbon vertices, (2N, 3): left edge then right edge."""
    faces: np.ndarray
    """Ribbon triangles, (2(N-1), 3) (plus the closing strip for a closed track)."""
    left: np.ndarray
    """Left edge polyline, (N, 3)."""
    right: np.ndarray
    """Right edge polyline, (N, 3)."""
    centre: np.ndarray
    """Centre line polyline, (N, 3)."""
    closed: bool
    """Whether the polylines wrap around."""


def road_geometry(track) -> RoadGeometry:
    """Ribbon and edges of a track.

    ``track`` is a :class:`core.track.Track` or anything with the arrays ``x_m``, ``y_m``,
    ``heading_rad``, ``width_left_m``, ``width_right_m`` and a ``closed`` flag. The edges are
    :func:`core.track.road_edges` (the centre line offset along its left normal).
    """
    x = np.asarray(track.x_m, float)
    y = np.asarray(track.y_m, float)
    closed = bool(getattr(track, "closed", False))
    z = np.zeros_like(x)
    left_xy, right_xy = road_edges(track)
    left = np.column_stack([left_xy, z])
    right = np.column_stack([right_xy, z])
    centre = np.stack([x, y, z], axis=1)
    n = len(x)
    verts = np.concatenate([left, right]).astype(np.float32)
    idx = np.arange(n - 1)
    # left i, right i, right i+1 / left i, right i+1, left i+1: counter-clockwise seen from +z
    # when travelling forward (left is +y of the path).
    f1 = np.stack([idx, n + idx, n + idx + 1], axis=1)
    f2 = np.stack([idx, n + idx + 1, idx + 1], axis=1)
    faces = [f1, f2]
    if closed:
        faces.append(np.array([[n - 1, 2 * n - 1, n], [n - 1, n, 0]]))
    return RoadGeometry(verts, np.concatenate(faces).astype(np.uint32), left, right, centre, closed)


def polyline_segments(points: np.ndarray, closed: bool = False) -> np.ndarray:
    """Consecutive points as line segments, (M, 2, 3)."""
    p = np.asarray(points, np.float32)
    if closed:
        p = np.concatenate([p, p[:1]])
    return np.stack([p[:-1], p[1:]], axis=1)


def segment_ribbons(segments: np.ndarray, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Line segments ``(N, 2, 3)`` as flat quads ``width_m`` wide in the ground plane (a mesh).

    Returns vertices ``(4N, 3)`` and faces ``(2N, 3)``. A zero-length segment gives a degenerate
    quad. The dashboard draws the road's edges, centre dashes and start line, and compared runs'
    lines, this way: one mesh program shared with the road and the car instead of viser's
    world-unit line shader (two programs and an alpha-blended fringe pass per line), which in
    software WebGL cost more of the first screen than the rest of the scene
    (``app/dashboard/firstscreen.py``).
    """
    seg = np.asarray(segments, np.float64)
    a, b = seg[:, 0, :], seg[:, 1, :]
    d = b[:, :2] - a[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    safe = np.where(length > 0, length, 1.0)
    normal = np.zeros_like(a)
    normal[:, 0], normal[:, 1] = -d[:, 1] / safe, d[:, 0] / safe
    normal *= (0.5 * width_m) * (length > 0)[:, None]
    v = np.stack([a - normal, b - normal, b + normal, a + normal], axis=1).reshape(-1, 3)
    k = 4 * np.arange(len(seg), dtype=np.uint32)[:, None]
    f = np.concatenate([k + np.array([0, 1, 2], np.uint32), k + np.array([0, 2, 3], np.uint32)], axis=1).reshape(-1, 3)
    return v.astype(np.float32), f.astype(np.uint32)


def segment_instances(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line segments ``(N, 2, 3)`` as instances of :func:`unit_strip` (a unit-long quad along x):
    positions ``(N, 3)`` (each segment's start), orientations ``(N, 4)`` (wxyz, about z) and
    scales ``(N, 3)`` (the segment's length along x, 1 across)."""
    seg = np.asarray(segments, np.float64)
    d = seg[:, 1, :] - seg[:, 0, :]
    wxyz = quat_z(np.arctan2(d[:, 1], d[:, 0]))
    length = np.hypot(d[:, 0], d[:, 1])
    scales = np.stack([length, np.ones_like(length), np.ones_like(length)], axis=1)
    return seg[:, 0, :].astype(np.float32), np.asarray(wxyz, np.float32).reshape(-1, 4), scales.astype(np.float32)


def unit_strip(width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A quad from x = 0 to 1, ``width_m`` wide across y, in the ground plane (vertices, faces)."""
    h = 0.5 * width_m
    v = np.array([[0.0, -h, 0.0], [1.0, -h, 0.0], [1.0, h, 0.0], [0.0, h, 0.0]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def racing_line(traj: Trajectory, z_m: float = 0.04, vmin_mps: float | None = None,
                vmax_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The CoG path as segments coloured by speed: (points (N-1, 2, 3), colors (N-1, 2, 3) uint8)."""
    x, y, v = traj["x_m"], traj["y_m"], traj["speed_mps"]
    vmin = float(np.min(v)) if vmin_mps is None else vmin_mps
    vmax = float(np.max(v)) if vmax_mps is None else vmax_mps
    vmin, vmax = speed_range(vmin, vmax, 10.0 / 3.6)
    p = np.stack([x, y, np.full_like(x, z_m)], axis=1)
    seg = polyline_segments(p)
    col = speed_colors(v, vmin, vmax)
    colors = np.stack([col[:-1], col[1:]], axis=1)
    return seg, colors


def unit_circle(segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    """A unit circle as (segments, 2, 2) segments in the xy plane."""
    th = np.linspace(0.0, 2 * np.pi, segments + 1)
    p = np.stack([np.cos(th), np.sin(th)], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def estimate_mu(traj: Trajectory, default: float = 1.0) -> float:
    """The friction coefficient the run used (:meth:`core.trajectory.Trajectory.friction_coefficient`)."""
    return traj.friction_coefficient(default)


# -- playback ----------------------------------------------------------------------------
@dataclass
class FrameState:
    """Everything the scene shows at one instant."""

    t_s: float
    position_m: np.ndarray
    """CoG on the ground, (3,)."""
    yaw_rad: float
    speed_mps: float
    wheel_wxyz: np.ndarray
    """Per-wheel orientation in the body frame (steer then spin), (4, 4)."""
    circle_radius_m: np.ndarray
    """Friction circle radius per wheel in scene metres, proportional to mu F_z, (4,)."""
    force_m: np.ndarray
    """Tyre force per wheel in the body frame, in the same scene scale, (4, 2)."""
    friction_use: np.ndarray
    """eta^2 per wheel, (4,)."""
    torque_nm: np.ndarray
    """Wheel torque, (4,)."""
    steer_rad: np.ndarray
    """Steer angle per wheel, (4,)."""
    gamma: np.ndarray
    """(gamma0, gamma1, gamma2)."""
    ax_mps2: float
    ay_mps2: float
    s_m: float
    faulted: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4, bool))
    """Per wheel (4,): its motor is faulted at this instant (:func:`app.visual.faulted_at`)."""


class PlaybackData:
    """The few sample arrays a playback frame needs, stacked for a single interpolation.

    The wheel spin angle is the time integral of omega (trapezoidal rule), so the rims turn at
    the run's wheel speed.
    """

    ROW = VectorLayout((("x", 1), ("y", 1), ("psi", 1), ("v", 1), ("ax", 1), ("ay", 1), ("s", 1), ("steer", 4),
                        ("spin", 4), ("radius", 4), ("fx", 4), ("fy", 4), ("use", 4), ("torque", 4), ("gamma", 3)))
    """Columns of a playback row: pose, speed, accelerations, arc length, then per wheel the steer,
    spin angle, friction-circle radius and force arrow (scene m), friction use and torque, and the
    three allocation ratios."""

    def __init__(self, traj: Trajectory, mu: float | None = None) -> None:
        self.traj = traj
        self.mu = estimate_mu(traj) if mu is None else float(mu)
        t = np.asarray(traj["t_s"], float)
        self.t = t
        steer = traj["steer_rad"]
        omega = traj["omega_radps"]
        spin = np.concatenate([np.zeros((1, 4)), np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t)[:, None], axis=0)])
        fz = traj["fz_n"]
        fz_ref = float(np.mean(fz[0])) if np.all(np.isfinite(fz[0])) and np.mean(fz[0]) > 0 else float(np.mean(fz))
        fz_ref = max(fz_ref, 1.0)
        #: Scene metres per newton for circles and arrows.
        self.scale_m_per_n = CIRCLE_RADIUS_STATIC_M / (self.mu * fz_ref)
        # Tyre force in the body frame, F_xy = W(delta) F_LC (mintime eq 5), as core stored it.
        fx, fy = traj["fx_n_wheel"], traj["fy_n_wheel"]
        tq = traj["torque_nm"]
        #: Scene metres per N m for the torque bars.
        self.bar_m_per_nm = BAR_M_PER_NM
        k = self.scale_m_per_n
        psi = np.unwrap(np.asarray(traj["psi_rad"], float))
        blocks = {
            "x": traj["x_m"], "y": traj["y_m"], "psi": psi, "v": traj["speed_mps"], "ax": traj["ax_mps2"],
            "ay": traj["ay_mps2"], "s": traj["s_m"], "steer": steer, "spin": spin, "radius": k * self.mu * fz,
            "fx": k * fx, "fy": k * fy, "use": traj["friction_use"], "torque": tq,
            "gamma": np.column_stack([traj["gamma0"], traj["gamma1"], traj["gamma2"]]),
        }
        m = np.empty((t.size, self.ROW.size))
        for name, arr in blocks.items():
            m[:, self.ROW[name]] = np.asarray(arr, float).reshape(t.size, -1)
        self.m = np.nan_to_num(m)
        #: The run's motor faults (wheel, time, place), :func:`app.visual.fault_marks`.
        self.faults: list[FaultMark] = fault_marks(traj)

    @property
    def t0(self) -> float:
        return float(self.t[0])

    @property
    def t1(self) -> float:
        return float(self.t[-1])

    def row(self, t_s: float) -> np.ndarray:
        """The stacked columns linearly interpolated at ``t_s`` (clamped)."""
        t = self.t
        tt = min(max(float(t_s), t[0]), t[-1])
        i = int(np.searchsorted(t, tt, side="right")) - 1
        i = min(max(i, 0), len(t) - 2)
        dt = t[i + 1] - t[i]
        w = 0.0 if dt <= 0 else (tt - t[i]) / dt
        return (1 - w) * self.m[i] + w * self.m[i + 1]

    def time_at_distance(self, s_m: float) -> float:
        """The playback time at distance ``s_m`` (first passage; clamped to the run)."""
        s = np.maximum.accumulate(self.m[:, self.ROW.index("s")])
        return float(np.interp(float(s_m), s, self.t))

    def pose(self, t_s: float) -> tuple[np.ndarray, float]:
        """(CoG position (3,), yaw) at ``t_s``: what a ghost car needs."""
        t = self.t
        tt = min(max(float(t_s), t[0]), t[-1])
        L = self.ROW
        x, y, psi = (float(np.interp(tt, t, self.m[:, L.index(k)])) for k in ("x", "y", "psi"))
        return np.array([x, y, 0.0]), psi

    def frame(self, t_s: float) -> FrameState:
        r = self.row(t_s)
        L = self.ROW

        def one(name: str) -> float:
            return float(r[L.index(name)])

        steer, spin = r[L["steer"]].copy(), r[L["spin"]]
        tt = float(min(max(t_s, self.t0), self.t1))
        return FrameState(
            t_s=tt,
            position_m=np.array([one("x"), one("y"), 0.0]),
            yaw_rad=one("psi"),
            speed_mps=one("v"),
            wheel_wxyz=quat_zy(steer, spin),
            circle_radius_m=r[L["radius"]].copy(),
            force_m=np.stack([r[L["fx"]], r[L["fy"]]], axis=1),
            friction_use=r[L["use"]].copy(),
            torque_nm=r[L["torque"]].copy(),
            steer_rad=steer,
            gamma=r[L["gamma"]].copy(),
            ax_mps2=one("ax"),
            ay_mps2=one("ay"),
            s_m=one("s"),
            faulted=faulted_at(self.faults, tt),
        )


# -- viser -------------------------------------------------------------------------------
class RunScene:
    """The 3D scene of one selected run in one viser scene (a client's or the server's).

    Build once per selected run with :meth:`show_run`; call :meth:`update` with a
    :class:`FrameState` each playback frame.
    """

    OVERLAYS = ("circles", "arrows", "bars", "fault_rings", "gamma_label")
    """Handles of the per-wheel overlays (friction circles, force arrows, torque bars, fault rings,
    the torque-share label): built hidden when ``overlays_visible`` is False, shown by
    :meth:`show_overlays`."""
    DEFERRED = OVERLAYS + ("ground",)
    """What ``overlays_visible=False`` builds hidden: the :data:`OVERLAYS` and the ground grid (its
    shader shades every pixel of the canvas)."""

    def __init__(self, scene, geom: carmesh.CarGeometry | None = None, prefix: str = "/tl", *,
                 material: str = "standard", overlays_visible: bool = True, mesh_lines: bool = False) -> None:
        """``material``: viser's mesh material for the car, the road and the ghosts (``standard``,
        ``toon3``, ``toon5``); ``overlays_visible``: False builds the :data:`DEFERRED` objects hidden
        (a hidden object's shaders are compiled when it is first shown: the first screen,
        ``app/dashboard/firstscreen.py``); ``mesh_lines``: the road's edges, centre dashes and start
        line, the racing line and compared runs' lines as flat meshes in the car's material
        (:func:`segment_ribbons`, :func:`segment_instances`) instead of viser's world-unit lines."""
        self.scene = scene
        self.prefix = prefix
        self.material = material
        self.overlays_visible = bool(overlays_visible)
        self.mesh_lines = bool(mesh_lines)
        self.geom = geom or carmesh.CarGeometry()
        self.track_key: object = None
        self.handles: dict[str, object] = {}
        self.bar_m_per_nm = BAR_M_PER_NM
        self._label_text = ""
        self.n_ghosts = 0
        self._build_static()
        self._build_car()

    # building -----------------------------------------------------------------------
    def _build_static(self) -> None:
        sc, p = self.scene, self.prefix
        self.handles["ground"] = sc.add_grid(
            f"{p}/ground", width=GROUND_SIZE_M, height=GROUND_SIZE_M, plane="xy", cell_size=10.0, section_size=50.0,
            cell_color=(200, 214, 200), section_color=(170, 190, 170), position=(0.0, 0.0, -0.15),
            infinite_grid=False, fade_distance=600.0, shadow_opacity=0.0, visible=self.overlays_visible,
        )
        sc.add_light_hemisphere(f"{p}/sky", sky_color=(235, 240, 255), ground_color=(120, 130, 110), intensity=1.2)

    def _build_car(self) -> None:
        sc, p, g = self.scene, self.prefix, self.geom
        for old in ("car",):
            h = self.handles.pop(old, None)
            if h is not None:
                h.remove()
        car = sc.add_frame(f"{p}/car", show_axes=False)
        self.handles["car"] = car
        for i, part in enumerate(carmesh.body_parts(g)):
            sc.add_mesh_simple(f"{p}/car/body{i}", part.vertices, part.faces, color=part.color,
                               flat_shading=True, cast_shadow=False, receive_shadow=False, material=self.material)
        tyre, rim = carmesh.wheel_parts(g)
        pos = g.wheel_positions_m
        ident = np.tile([1.0, 0, 0, 0], (4, 1))
        self.handles["tyres"] = sc.add_batched_meshes_simple(
            f"{p}/car/tyres", tyre.vertices, tyre.faces, batched_wxyzs=ident, batched_positions=pos,
            batched_colors=vertex_rgb(tyre.color), flat_shading=True, cast_shadow=False, receive_shadow=False, lod="off",
            material=self.material)
        self.handles["rims"] = sc.add_batched_meshes_simple(
            f"{p}/car/rims", rim.vertices, rim.faces, batched_wxyzs=ident, batched_positions=pos,
            batched_colors=vertex_rgb(rim.color), flat_shading=True, cast_shadow=False, receive_shadow=False, lod="off",
            material=self.material)
        # Friction circles and force arrows float above each wheel, in the body frame, pushed
        # outboard so that neighbouring circles do not overlap.
        side = np.sign(pos[:, 1])
        self._hud_xy = np.stack([pos[:, 0], pos[:, 1] + side * HUD_OUTBOARD_M], axis=1)
        self._circle = unit_circle()
        pts, cols = self._circle_geometry(np.full(4, CIRCLE_RADIUS_STATIC_M), np.zeros(4))
        shown = self.overlays_visible
        self.handles["circles"] = sc.add_line_segments(f"{p}/car/circles", pts, vertex_rgb(cols), thickness=3.0,
                                                       thickness_units="screen", visible=shown)
        self.handles["arrows"] = sc.add_arrows(
            f"{p}/car/forces", self._arrow_points(np.zeros((4, 2))), vertex_rgb(utilisation_colors(np.zeros(4))),
            shaft_radius=0.035, head_radius=0.08, head_length=0.14, visible=shown)
        # Torque bars: outboard of each wheel, standing on the ground; green drive, red brake.
        side = np.sign(pos[:, 1])
        self._bar_xy = np.stack([pos[:, 0], pos[:, 1] + side * (g.wheel_width_m / 2 + 0.22)], axis=1)
        v, f = _unit_cube()
        self.handles["bars"] = sc.add_batched_meshes_simple(
            f"{p}/car/torque_bars", v, f, batched_wxyzs=ident, batched_positions=self._bar_positions(np.zeros(4)),
            batched_scales=self._bar_scales(np.zeros(4)), batched_colors=vertex_rgb(self._bar_colors(np.zeros(4))),
            cast_shadow=False, receive_shadow=False, lod="off", material=self.material, visible=shown)
        # a ring on the ground around each faulted wheel (collapsed onto the wheel while it is healthy)
        self._faulted = np.zeros(4, bool)
        self.handles["fault_rings"] = sc.add_line_segments(
            f"{p}/car/fault_rings", self._fault_ring_points(self._faulted), FAULT_COLOR, thickness=5.0,
            thickness_units="screen", visible=shown)
        # the torque-share label sits on the ground ahead of the front axle, its text running away
        # from the car on the screen (:meth:`face_label`), so it is never drawn over the car
        self._label_local = np.array([float(np.max(pos[:, 0])) + LABEL_AHEAD_M, 0.0, 0.1])
        self.handles["gamma_label"] = sc.add_label(
            f"{p}/car/gamma", "", position=tuple(self._label_local), font_screen_scale=0.8, anchor="center-left",
            visible=shown)
        self._label_text = ""

    def show_overlays(self) -> None:
        """Show the :data:`DEFERRED` objects built hidden (and build any later car with them shown)."""
        self.overlays_visible = True
        for name in self.DEFERRED:
            h = self.handles.get(name)
            if h is not None and not h.visible:
                h.visible = True

    def set_geometry(self, geom: carmesh.CarGeometry) -> None:
        """Rebuild the car if the vehicle's dimensions changed."""
        if geom != self.geom:
            self.geom = geom
            self._build_car()

    def show_track(self, track, key: object) -> None:
        """Draw (or replace) the road ribbon and its edges; a no-op if ``key`` is unchanged."""
        if key is not None and key == self.track_key:
            return
        for name in ("road", "edges", "centre", "start"):
            h = self.handles.pop(name, None)
            if h is not None:
                h.remove()
        self.track_key = key
        if track is None:
            return
        sc, p = self.scene, self.prefix
        rg = road_geometry(track)
        self.handles["road"] = sc.add_mesh_simple(f"{p}/road", rg.vertices, rg.faces, color=(95, 98, 105),
                                                  side="double", cast_shadow=False, receive_shadow=False,
                                                  material=self.material)
        lift = np.array([0.0, 0.0, 0.02], np.float32)
        edges = np.concatenate([polyline_segments(rg.left + lift, rg.closed), polyline_segments(rg.right + lift, rg.closed)])
        centre = polyline_segments(rg.centre + lift, rg.closed)[::2]  # dashed
        start = np.array([[rg.left[0] + lift, rg.right[0] + lift]], np.float32)
        for name, segs, color, width_m in (("edges", edges, (245, 245, 245), 0.25), ("centre", centre, (200, 200, 200), 0.08),
                                           ("start", start, (255, 255, 255), 0.6)):
            self.handles[name] = self._line(name, segs, color, width_m)

    def _line(self, name: str, segments: np.ndarray, color, width_m: float):
        """Segments ``(N, 2, 3)`` of one colour, ``width_m`` wide: a flat mesh (``mesh_lines``) or viser's line."""
        sc, p = self.scene, self.prefix
        if not self.mesh_lines:
            return sc.add_line_segments(f"{p}/{name}", segments, color, thickness=width_m)
        v, f = segment_ribbons(segments, width_m)
        return sc.add_mesh_simple(f"{p}/{name}", v, f, color=color, side="double", cast_shadow=False,
                                  receive_shadow=False, material=self.material)

    def show_run(self, data: PlaybackData, compares: Sequence[PlaybackData | Trajectory] | PlaybackData
                 | Trajectory | None = None) -> None:
        """Draw the run's racing line (coloured by speed) and, per compared run, its line and a
        ghost car in the run's plot colour (:data:`GHOST_COLORS`)."""
        sc, p = self.scene, self.prefix
        for name in [n for n in self.handles if n == "line" or n.startswith(("compare_line", "ghost", "fault_"))
                     and n != "fault_rings"]:
            self.handles.pop(name).remove()
        vmin = float(np.min(data.traj["speed_mps"]))
        vmax = float(np.max(data.traj["speed_mps"]))
        pts, cols = racing_line(data.traj, vmin_mps=vmin, vmax_mps=vmax)
        if self.mesh_lines:  # one flat strip per step in the colour of the speed at its middle
            v, f = unit_strip(RACING_LINE_WIDTH_M)
            pos, wxyz, scales = segment_instances(pts)
            mid = np.round(0.5 * (cols[:, 0, :].astype(float) + cols[:, 1, :])).astype(np.uint8)
            self.handles["line"] = sc.add_batched_meshes_simple(
                f"{p}/line", v, f, batched_wxyzs=wxyz, batched_positions=pos, batched_scales=scales,
                batched_colors=vertex_rgb(mid), side="double", cast_shadow=False, receive_shadow=False, lod="off",
                material=self.material)
        else:
            self.handles["line"] = sc.add_line_segments(f"{p}/line", pts, vertex_rgb(cols), thickness=RACING_LINE_WIDTH_M)
        if compares is None:
            cs = []
        elif isinstance(compares, (PlaybackData, Trajectory)):
            cs = [compares]
        else:
            cs = list(compares)
        g = self.geom
        self.n_ghosts = 0
        for k, c in enumerate(cs[:len(GHOST_COLORS)]):
            traj = c.traj if isinstance(c, PlaybackData) else c
            color = GHOST_COLORS[k]
            cpts, _ = racing_line(traj, z_m=0.03)
            self.handles[f"compare_line{k}"] = self._line(f"compare_line{k}", cpts, color, 0.2)
            length = float(g.cog_to_front_m + g.cog_to_rear_m + 1.0)
            self.handles[f"ghost{k}"] = sc.add_box(
                f"{p}/ghost{k}", color=color, dimensions=(length, float(g.track_width_m) + 0.3, 0.9), opacity=0.3,
                position=(0.0, 0.0, 0.45), cast_shadow=False, receive_shadow=False, material=self.material)
            self.n_ghosts += 1
        self.bar_m_per_nm = data.bar_m_per_nm
        # where each fault of a closed-loop run happened: a post on the track with its label
        for k, m in enumerate(f for f in data.faults if f.timed):
            post = np.array([[[m.x_m, m.y_m, 0.0], [m.x_m, m.y_m, FAULT_POST_HEIGHT_M]]], np.float32)
            self.handles[f"fault_post{k}"] = sc.add_line_segments(f"{p}/fault_post{k}", post, FAULT_COLOR, thickness=0.3)
            self.handles[f"fault_label{k}"] = sc.add_label(
                f"{p}/fault_label{k}", m.label, position=(m.x_m, m.y_m, FAULT_POST_HEIGHT_M + 0.2),
                font_screen_scale=0.8, anchor="bottom-center")

    def update_ghosts(self, poses: Sequence[tuple[np.ndarray, float]]) -> None:
        """Move the ghost cars (one (position, yaw) per compared run)."""
        for k, (pos, yaw) in enumerate(poses[:self.n_ghosts]):
            set_pose(self.handles[f"ghost{k}"], (float(pos[0]), float(pos[1]), 0.45), quat_z(yaw))

    def set_run_visible(self, visible: bool) -> None:
        """Show or hide the run's car, lines and ghosts (hidden while previewing another track)."""
        for name, h in self.handles.items():
            if name in ("car", "line") or name.startswith(("compare_line", "ghost", "fault_post", "fault_label")):
                if getattr(h, "visible", visible) != visible:
                    h.visible = visible

    # per frame ----------------------------------------------------------------------
    def _circle_geometry(self, radius: np.ndarray, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seg = self._circle[None, :, :, :] * np.asarray(radius)[:, None, None, None] + self._hud_xy[:, None, None, :]
        pts = np.concatenate([seg, np.full(seg.shape[:-1] + (1,), HUD_HEIGHT_M)], axis=-1).reshape(-1, 2, 3)
        col = np.repeat(utilisation_colors(use), len(self._circle), axis=0)
        return pts.astype(np.float32), np.repeat(col[:, None, :], 2, axis=1)

    def _arrow_points(self, force_m: np.ndarray) -> np.ndarray:
        start = np.concatenate([self._hud_xy, np.full((4, 1), HUD_HEIGHT_M)], axis=1)
        f = np.asarray(force_m, float)
        # viser's arrows need a non-zero length
        tiny = np.hypot(f[:, 0], f[:, 1]) < 1e-4
        f = np.where(tiny[:, None], np.array([1e-4, 0.0]), f)
        end = start + np.concatenate([f, np.zeros((4, 1))], axis=1)
        return np.stack([start, end], axis=1).astype(np.float32)

    def _bar_positions(self, torque: np.ndarray) -> np.ndarray:
        h = np.maximum(np.abs(torque) * self.bar_m_per_nm, 0.01)
        return np.concatenate([self._bar_xy, (h / 2)[:, None]], axis=1)

    def _bar_scales(self, torque: np.ndarray) -> np.ndarray:
        h = np.maximum(np.abs(torque) * self.bar_m_per_nm, 0.01)
        return np.stack([np.full(4, 0.16), np.full(4, 0.16), h], axis=1)

    @staticmethod
    def _bar_colors(torque: np.ndarray, faulted: np.ndarray | None = None) -> np.ndarray:
        c = np.where((np.asarray(torque) >= 0)[:, None], np.array(DRIVE_COLOR), np.array(BRAKE_COLOR))
        if faulted is not None:
            c = np.where(np.asarray(faulted, bool)[:, None], np.array(FAULT_COLOR), c)
        return c.astype(np.uint8)

    def _fault_ring_points(self, faulted: np.ndarray) -> np.ndarray:
        """Segments of a ground ring around each faulted wheel; a healthy wheel's ring has zero radius."""
        pos = self.geom.wheel_positions_m
        radius = np.where(np.asarray(faulted, bool), FAULT_RING_RADIUS_M, 0.0)
        seg = self._circle[None, :, :, :] * radius[:, None, None, None] + pos[:, None, None, :2]
        return np.concatenate([seg, np.full(seg.shape[:-1] + (1,), 0.05)], axis=-1).reshape(-1, 2, 3).astype(np.float32)

    def update(self, fs: FrameState) -> None:
        """Move the car and refresh its per-wheel overlays (call inside ``atomic()``)."""
        h = self.handles
        # one message per node (app.sceneprops), not one per property
        set_pose(h["car"], fs.position_m, quat_z(fs.yaw_rad))
        set_props(h["tyres"], batched_wxyzs=fs.wheel_wxyz)
        set_props(h["rims"], batched_wxyzs=fs.wheel_wxyz)
        pts, cols = self._circle_geometry(fs.circle_radius_m, fs.friction_use)
        set_props(h["circles"], points=pts, colors=vertex_rgb(cols))
        set_props(h["arrows"], points=self._arrow_points(fs.force_m), colors=vertex_rgb(utilisation_colors(fs.friction_use)))
        set_props(h["bars"], batched_positions=self._bar_positions(fs.torque_nm),
                  batched_scales=self._bar_scales(fs.torque_nm),
                  batched_colors=vertex_rgb(self._bar_colors(fs.torque_nm, fs.faulted)))
        self._update_fault_rings_and_label(fs)

    def face_label(self, fs: FrameState, camera_position, camera_look_at) -> None:
        """Anchor the torque-share label so that its text runs away from the car on the screen of
        a camera at ``camera_position`` looking at ``camera_look_at`` (:func:`label_anchor`)."""
        h = self.handles.get("gamma_label")
        if h is None:
            return
        c, s_ = math.cos(fs.yaw_rad), math.sin(fs.yaw_rad)
        lx, ly, lz = self._label_local
        label = np.asarray(fs.position_m, float) + np.array([c * lx - s_ * ly, s_ * lx + c * ly, lz])
        anchor = label_anchor(fs.position_m, label, camera_position, camera_look_at, h.anchor)
        if anchor != h.anchor:
            h.anchor = anchor

    def _update_fault_rings_and_label(self, fs: FrameState) -> None:
        """The parts of a frame that change rarely: fault rings and the torque-share label."""
        h = self.handles
        faulted = np.asarray(fs.faulted, bool)
        if not np.array_equal(faulted, self._faulted):  # only when a fault starts (or playback goes back)
            self._faulted = faulted.copy()
            h["fault_rings"].points = self._fault_ring_points(faulted)
        text = _shares_text(fs.torque_nm)
        if text != self._label_text:
            h["gamma_label"].text = text
            self._label_text = text


def _shares_text(torque_nm: np.ndarray) -> str:
    """``front 55 % · left F 40 % R 42 %`` (shares of |T|, as the plots), or ``coasting``."""
    a = np.abs(np.asarray(torque_nm, float))
    tot, f, r = a.sum(), a[0] + a[1], a[2] + a[3]
    if tot < 1.0:
        return "coasting"
    fl = f"{100 * a[0] / f:.0f} %" if f >= 1.0 else "–"
    rl = f"{100 * a[2] / r:.0f} %" if r >= 1.0 else "–"
    return f"front {100 * f / tot:.0f} % · left F {fl} R {rl}"


def _unit_cube() -> tuple[np.ndarray, np.ndarray]:
    b = carmesh.box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0, 0, 0))
    return b.vertices, b.faces


def label_anchor(car_m, label_m, camera_position, camera_look_at, current: str = "center-left",
                 margin: float = 0.02) -> str:
    """``center-left`` (the text runs to the right of its point) when the label's point is to
    the right of the car on the screen of a camera at ``camera_position`` looking at
    ``camera_look_at``, ``center-right`` when it is to the left, so that the text never runs
    across the car; ``current`` while the two are within ``margin`` (a fraction of the screen's
    half width at 90 degrees of view) of each other, as when the car is seen from straight behind
    and the label above it (no flicker while it drives)."""
    # plain floats: called with every playback frame (numpy's small-array calls cost 78 us here)
    cx, cy, cz = (float(v) for v in camera_position[:3])
    fx, fy, fz = (float(a) - b for a, b in zip(camera_look_at[:3], (cx, cy, cz)))
    rx, ry = fy, -fx  # fwd x (0, 0, 1): the screen's right, horizontal
    n = math.hypot(rx, ry)
    if n < 1e-9 or not math.isfinite(n):  # looking straight down (or no camera): keep it
        return current
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)

    def screen_x(px: float, py: float, pz: float) -> float:
        dx_, dy_, dz_ = px - cx, py - cy, pz - cz
        depth = (dx_ * fx + dy_ * fy + dz_ * fz) / fn
        return (dx_ * rx + dy_ * ry) / n / max(depth, 1e-6)

    dx = screen_x(float(label_m[0]), float(label_m[1]), float(label_m[2])) - screen_x(float(car_m[0]), float(car_m[1]), 0.6)
    if abs(dx) < margin:
        return current
    return "center-left" if dx > 0 else "center-right"


def follow_camera(fs: FrameState, heading_rad: float, distance_m: float = 11.0,
                  height_m: float = 4.5) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at point) behind the car along ``heading_rad``."""
    d = np.array([np.cos(heading_rad), np.sin(heading_rad), 0.0])
    pos = fs.position_m - distance_m * d + np.array([0.0, 0.0, height_m])
    look = fs.position_m + 3.0 * d + np.array([0.0, 0.0, 0.6])
    return pos, look


PREVIEW_VIEW = np.array([-0.3, -0.6, 0.8]) / np.linalg.norm([-0.3, -0.6, 0.8])
"""Direction from a previewed track's centre to the camera (from the south-west, 53 degrees up)."""
PREVIEW_MARGIN = 1.08
"""How much room the preview leaves around the track (its bounding circle's radius times this)."""


def preview_camera(x_m, y_m, fov_rad: float, width_px: int, height_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point that show a whole track from above: the look-at point at
    the centre of its bounding box, the camera along :data:`PREVIEW_VIEW` at the distance where the
    box's circumscribed circle (at least 10 m across, :data:`PREVIEW_MARGIN` of room) fits the
    narrower of the view's vertical angle ``fov_rad`` and its horizontal angle (from the canvas'
    ``width_px`` x ``height_px``; the dashboard's canvas between its panels is taller than wide).
    An unknown fov or canvas (0: the browser has not reported them) counts as viser's 75 degrees
    and a square canvas."""
    x, y = np.asarray(x_m, float), np.asarray(y_m, float)
    lo, hi = np.array([x.min(), y.min()]), np.array([x.max(), y.max()])
    c = np.array([*(0.5 * (lo + hi)), 0.0])
    radius = max(0.5 * float(np.hypot(*(hi - lo))), 10.0) * PREVIEW_MARGIN
    fov_v = float(fov_rad) if fov_rad and np.isfinite(fov_rad) and 0 < fov_rad < np.pi else np.radians(75.0)
    aspect = float(width_px) / float(height_px) if width_px and height_px else 1.0
    fov_h = 2.0 * math.atan(math.tan(fov_v / 2.0) * aspect)
    dist = radius / math.sin(min(fov_v, fov_h) / 2.0)
    return c + dist * PREVIEW_VIEW, c
