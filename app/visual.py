"""Visual conventions shared by the dashboard scene and the Rerun recording.

One speed colour map (a coarse turbo: slow = blue, fast = red) and one yaw quaternion, so a run
looks the same in the browser and in the Rerun viewer.
"""
from __future__ import annotations

import numpy as np

TURBO = np.array([  # a coarse turbo colormap (Google, Apache-2.0), 11 stops
    [48, 18, 59], [70, 107, 227], [40, 170, 240], [25, 228, 189], [106, 253, 106],
    [183, 249, 52], [240, 204, 58], [254, 155, 45], [234, 79, 13], [188, 29, 2], [122, 4, 3],
], dtype=float)
"""RGB stops of the speed colour map, slow to fast."""


def speed_colors(values: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """RGB uint8 colours (..., 3) for speeds with the :data:`TURBO` map (slow = blue, fast = red).

    ``vmin``/``vmax`` default to the finite range of ``values``; a value that is not finite
    gets the slowest colour.
    """
    v = np.asarray(values, float)
    finite = v[np.isfinite(v)]
    lo = (float(finite.min()) if finite.size else 0.0) if vmin is None else float(vmin)
    hi = (float(finite.max()) if finite.size else 1.0) if vmax is None else float(vmax)
    span = hi - lo if hi > lo else 1.0
    u = np.clip(np.nan_to_num((v - lo) / span, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0) * (len(TURBO) - 1)
    i = np.minimum(u.astype(int), len(TURBO) - 2)
    w = (u - i)[..., None]
    return ((1 - w) * TURBO[i] + w * TURBO[i + 1]).round().astype(np.uint8)


def quat_z(angle, order: str = "wxyz") -> np.ndarray:
    """Quaternion(s) of a rotation by ``angle`` (rad) about +z, shape (..., 4).

    ``order`` is ``wxyz`` (viser) or ``xyzw`` (Rerun).
    """
    a = np.asarray(angle, float) / 2
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    if order == "wxyz":
        return np.stack([c, z, z, s], axis=-1)
    if order == "xyzw":
        return np.stack([z, z, s, c], axis=-1)
    raise ValueError(f"quaternion order must be 'wxyz' or 'xyzw', got {order!r}")


__all__ = ["TURBO", "quat_z", "speed_colors"]
