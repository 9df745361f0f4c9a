"""A procedurally built, low-poly open-wheel car for the dashboard's 3D scene.

Everything is generated here from numpy (vertices and triangle faces), sized from the
vehicle's wheelbase, CoG position, track width and wheel radius, so no mesh file is
downloaded or shipped. The geometry is the project's own work (MIT, like the code).

Body frame: x forward, y left, z up, origin on the ground below the CoG. The wheels are
open (outside the body) so that their steer angle and their spin stay visible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MeshPart:
    """One single-coloured triangle mesh."""

    vertices: np.ndarray
    """Vertex positions, shape (V, 3), float32, metres in the body (or wheel) frame."""
    faces: np.ndarray
    """Triangles as vertex indices, shape (F, 3), uint32, counter-clockwise seen from outside."""
    color: tuple[int, int, int]
    """RGB colour."""


@dataclass(frozen=True)
class CarGeometry:
    """Where the wheels sit, from the vehicle parameters."""

    cog_to_front_m: float = 1.2
    """a: CoG to front axle."""
    cog_to_rear_m: float = 1.3
    """b: CoG to rear axle."""
    track_width_m: float = 1.6
    """c: track width."""
    wheel_radius_m: float = 0.3
    """r: wheel radius."""
    wheel_width_m: float = 0.24
    """Tyre width (cosmetic)."""

    @classmethod
    def from_params(cls, params) -> CarGeometry:
        """Build from a :class:`core.params.VehicleParams` (or anything with the same fields)."""
        return cls(
            cog_to_front_m=float(params.cog_to_front_m),
            cog_to_rear_m=float(params.cog_to_rear_m),
            track_width_m=float(params.track_width_m),
            wheel_radius_m=float(params.wheel_radius_m),
        )

    @property
    def wheel_positions_m(self) -> np.ndarray:
        """Wheel centres in the body frame, shape (4, 3), order (fl, fr, rl, rr)."""
        a, b, h = self.cog_to_front_m, self.cog_to_rear_m, self.track_width_m / 2
        r = self.wheel_radius_m
        return np.array([[a, h, r], [a, -h, r], [-b, h, r], [-b, -h, r]], dtype=float)


BODY_COLOR = (214, 40, 40)
DARK_COLOR = (40, 42, 48)
TYRE_COLOR = (30, 30, 30)
RIM_COLOR = (200, 200, 205)
HELMET_COLOR = (250, 200, 30)


# -- primitives --------------------------------------------------------------------------
def box(center, size, color) -> MeshPart:
    """An axis-aligned box."""
    c = np.asarray(center, float)
    s = np.asarray(size, float) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    v = c + corners * s
    # corner index = 4*ix + 2*iy + iz
    quads = [
        (0, 1, 3, 2),  # x-
        (4, 6, 7, 5),  # x+
        (0, 4, 5, 1),  # y-
        (2, 3, 7, 6),  # y+
        (0, 2, 6, 4),  # z-
        (1, 5, 7, 3),  # z+
    ]
    f = []
    for q in quads:
        f += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
    return MeshPart(v.astype(np.float32), np.asarray(f, np.uint32), color)


def cylinder_y(radius: float, width: float, color, segments: int = 24, center=(0.0, 0.0, 0.0)) -> MeshPart:
    """A closed cylinder whose axis is the y axis (a wheel's spin axis)."""
    th = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(th), np.zeros_like(th), radius * np.sin(th)], axis=1)
    yl, yr = width / 2, -width / 2
    v = np.concatenate([ring + [0, yl, 0], ring + [0, yr, 0], [[0, yl, 0], [0, yr, 0]]])
    n = segments
    cl, cr = 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [(i, j, n + j), (i, n + j, n + i)]  # side
        f += [(cl, j, i)]  # left cap (normal +y)
        f += [(cr, n + i, n + j)]  # right cap (normal -y)
    v = v + np.asarray(center, float)
    return MeshPart(v.astype(np.float32), _orient_outward(v, np.asarray(f, np.uint32)), color)


def ellipsoid(center, radii, color, n_lat: int = 8, n_lon: int = 12) -> MeshPart:
    """A UV ellipsoid (used for the driver's helmet)."""
    c = np.asarray(center, float)
    r = np.asarray(radii, float)
    verts = [[0, 0, 1]]
    for i in range(1, n_lat):
        phi = np.pi * i / n_lat
        for j in range(n_lon):
            th = 2 * np.pi * j / n_lon
            verts.append([np.sin(phi) * np.cos(th), np.sin(phi) * np.sin(th), np.cos(phi)])
    verts.append([0, 0, -1])
    v = np.asarray(verts) * r + c
    f = []
    for j in range(n_lon):
        f.append((0, 1 + j, 1 + (j + 1) % n_lon))
    for i in range(n_lat - 2):
        a0 = 1 + i * n_lon
        b0 = a0 + n_lon
        for j in range(n_lon):
            j1 = (j + 1) % n_lon
            f += [(a0 + j, b0 + j, b0 + j1), (a0 + j, b0 + j1, a0 + j1)]
    last = len(v) - 1
    a0 = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        f.append((last, a0 + (j + 1) % n_lon, a0 + j))
    return MeshPart(v.astype(np.float32), _orient_outward(v, np.asarray(f, np.uint32)), color)


def loft(stations: np.ndarray, half_widths: np.ndarray, z_bottom: np.ndarray, z_top: np.ndarray,
         color, corner: float = 0.35) -> MeshPart:
    """A closed body lofted through rounded-rectangle cross-sections along x.

    Parameters
    ----------
    stations, half_widths, z_bottom, z_top : numpy.ndarray
        Per-section x position, half width, bottom and top height (shape (K,)).
    corner : float
        Fraction of the half width / half height cut off at the section's corners.
    """
    # An octagon-ish section: 8 points, counter-clockwise seen from +x.
    unit = np.array([
        [1.0, -1 + corner], [1.0, 1 - corner], [1 - corner, 1.0], [-(1 - corner), 1.0],
        [-1.0, 1 - corner], [-1.0, -(1 - corner)], [-(1 - corner), -1.0], [1 - corner, -1.0],
    ])  # (y, z) in [-1, 1]^2
    m = len(unit)
    verts = []
    for x, w, zb, zt in zip(stations, half_widths, z_bottom, z_top):
        zc, hz = (zt + zb) / 2, (zt - zb) / 2
        for yy, zz in unit:
            verts.append([x, yy * w, zc + zz * hz])
    k = len(stations)
    verts.append([stations[0], 0.0, (z_bottom[0] + z_top[0]) / 2])
    verts.append([stations[-1], 0.0, (z_bottom[-1] + z_top[-1]) / 2])
    v = np.asarray(verts, float)
    f = []
    for s in range(k - 1):
        for i in range(m):
            i1 = (i + 1) % m
            a, b, c, d = s * m + i, s * m + i1, (s + 1) * m + i1, (s + 1) * m + i
            f += [(a, b, c), (a, c, d)]
    c0, c1 = k * m, k * m + 1
    for i in range(m):
        i1 = (i + 1) % m
        f.append((c0, i1, i))
        f.append((c1, (k - 1) * m + i, (k - 1) * m + i1))
    return MeshPart(v.astype(np.float32), _orient_outward(v, np.asarray(f, np.uint32)), color)


def _orient_outward(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Flip faces whose normal points towards the part's centroid (convex-ish parts)."""
    c = v.mean(axis=0)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    inward = np.einsum("ij,ij->i", n, (p0 + p1 + p2) / 3 - c) < 0
    f = f.copy()
    f[inward] = f[inward][:, ::-1]
    return f.astype(np.uint32)


def merge(parts: list[MeshPart], color=None) -> MeshPart:
    """Concatenate parts into one mesh (one colour)."""
    vs, fs, off = [], [], 0
    for p in parts:
        vs.append(p.vertices)
        fs.append(p.faces + off)
        off += len(p.vertices)
    return MeshPart(np.concatenate(vs).astype(np.float32), np.concatenate(fs).astype(np.uint32),
                    color if color is not None else parts[0].color)


# -- the car -----------------------------------------------------------------------------
def body_parts(geom: CarGeometry) -> list[MeshPart]:
    """The sprung body as a few single-coloured meshes (in the body frame)."""
    a, b, c, r = geom.cog_to_front_m, geom.cog_to_rear_m, geom.track_width_m, geom.wheel_radius_m
    inner = c / 2 - geom.wheel_width_m / 2 - 0.06  # clear of the tyres
    nose, tail = a + 0.95, -b - 0.55
    xs = np.array([nose, a + 0.4, a - 0.2, 0.5, -0.2, -b + 0.3, -b - 0.2, tail])
    hw = np.array([0.10, 0.16, 0.24, 0.30, 0.30, 0.26, 0.20, 0.16]) * (inner / 0.55)
    zb = np.full_like(xs, 0.10)
    zt = np.array([0.26, 0.38, 0.55, 0.62, 0.72, 0.66, 0.60, 0.50])
    tub = loft(xs, hw, zb, zt, BODY_COLOR)
    pods = box(((a - b) / 2 - 0.1, 0.0, 0.28), (max(a + b - 1.3, 0.6), 2 * inner, 0.34), BODY_COLOR)
    fwing = box((nose - 0.05, 0.0, 0.09), (0.35, c + 0.2, 0.04), DARK_COLOR)
    fplates = [box((nose - 0.05, s * (c / 2 + 0.1), 0.14), (0.42, 0.02, 0.16), DARK_COLOR) for s in (1, -1)]
    rwing = box((tail + 0.05, 0.0, 0.95), (0.30, c - 0.1, 0.05), DARK_COLOR)
    pylons = [box((tail + 0.08, s * 0.2, 0.72), (0.12, 0.03, 0.45), DARK_COLOR) for s in (1, -1)]
    cockpit = box((-0.05, 0.0, 0.66), (0.75, 0.34 * (inner / 0.55), 0.08), DARK_COLOR)
    helmet = ellipsoid((-0.15, 0.0, 0.80), (0.14, 0.12, 0.13), HELMET_COLOR)
    arms = []
    for x in (a, -b):
        for s in (1, -1):
            y0, y1 = s * 0.2, s * (c / 2 - geom.wheel_width_m / 2)
            arms.append(box((x, (y0 + y1) / 2, r), (0.06, abs(y1 - y0), 0.04), DARK_COLOR))
    return [
        merge([tub, pods], BODY_COLOR),
        merge([fwing, *fplates, rwing, *pylons, cockpit, *arms], DARK_COLOR),
        helmet,
    ]


def wheel_parts(geom: CarGeometry, segments: int = 28) -> tuple[MeshPart, MeshPart]:
    """(tyre, rim) of one wheel, centred at its hub, spin axis along y.

    The rim carries five spokes and a coloured marker so that the spin is visible.
    """
    r, w = geom.wheel_radius_m, geom.wheel_width_m
    tyre = cylinder_y(r, w, TYRE_COLOR, segments=segments)
    spokes = []
    for k in range(5):
        th = 2 * np.pi * k / 5
        # a thin box from the hub to 0.85 r, rotated about y by th
        sp = box((0.0, 0.0, 0.42 * r), (0.06 * r / 0.3, w + 0.02, 0.78 * r), RIM_COLOR)
        ct, st = np.cos(th), np.sin(th)
        rot = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
        spokes.append(MeshPart((sp.vertices @ rot.T).astype(np.float32), sp.faces, RIM_COLOR))
    hub = cylinder_y(0.12 * r / 0.3, w + 0.03, RIM_COLOR, segments=12)
    rim = merge([hub, *spokes], RIM_COLOR)
    return tyre, rim
