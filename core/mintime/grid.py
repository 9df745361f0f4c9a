"""The discretisation grid: waylines (mintime eq 19) at uniformly spaced arc lengths.

Node k sits on the wayline through the centre-line point c(s_k), normal to the road: the CoG
is c(s_k) + n_k N(s_k), with the lateral offset n_k bounded by the road widths. This is eq (19)
written with one variable instead of three: (19b) puts the CoG on the normal line, (19a) bounds
it by the road edges of eq (18). The steps use the exact centre-line geometry between nodes
(displacement and heading change from ``Track.at``), so no per-step curvature approximation
enters the dynamics (docs/pitfalls.md "Curvature per step" does not arise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.track import MONACO_LAST_M, Track, load_track, monaco_start_finish_s

from .scenario import MinTimeError, Scenario


@dataclass(frozen=True, eq=False)
class Grid:
    """Waylines and step geometry of one scenario (numpy arrays, read-only by convention)."""

    track: Track
    """The track the problem is solved on (the segment plus any run-in)."""
    closed: bool
    """Periodic lap: node N is node 0 (``n_nodes == n_steps``)."""
    ds_m: float
    """Step length along the centre line, m."""
    s_m: np.ndarray
    """Arc length of each node, m (closed: N nodes, s_N = length implied; open: N + 1 nodes)."""
    x_m: np.ndarray
    """Centre-line point of each wayline, m (x coordinate)."""
    y_m: np.ndarray
    """Centre-line point of each wayline, m (y coordinate; ``x_m`` holds x)."""
    heading_rad: np.ndarray
    """Centre-line heading at each node (unwrapped), rad."""
    curvature_1pm: np.ndarray
    """Centre-line curvature at each node, 1/m (only bounds n on the inside of bends)."""
    n_lo_m: np.ndarray
    """Lower bound of the lateral offset (right road edge, margin, turn clearance), m."""
    n_hi_m: np.ndarray
    """Upper bound of the lateral offset (left road edge), m."""
    step_dt_m: np.ndarray
    """Per step: centre-line displacement c_{k+1} - c_k along the tangent of node k, m."""
    step_dn_m: np.ndarray
    """Per step: the same along the left normal of node k, m."""
    step_dtheta_rad: np.ndarray
    """Per step: heading change of the centre line from node k to k + 1, rad."""
    timed_from: int = 0
    """First node of the timed part (> 0 with a run-in)."""

    @property
    def n_nodes(self) -> int:
        return int(self.s_m.size)

    @property
    def n_steps(self) -> int:
        return int(self.step_dt_m.size)

    @property
    def length_m(self) -> float:
        return float(self.track.length_m)

    def next_index(self) -> np.ndarray:
        """Index of node k + 1 for each step k (wraps to 0 on a closed lap)."""
        return (np.arange(self.n_steps) + 1) % self.n_nodes


_SEGMENTS = {"monaco-last900": "monaco"}
"""Named open tracks that are cut from a loop (so a run-in can be prepended)."""


MAX_STEPS = 20_000
"""Most steps a grid may have (a Norisring lap at 0.25 m has about 9 200): a finer step is refused
with a clear error instead of building an NLP that runs the machine out of memory."""


def _steps_for(length: float, ds: float, name: str) -> int:
    if ds > length:
        raise MinTimeError(f"step ds_m = {ds:g} m is longer than the track {name!r} ({length:.1f} m)")
    n = int(round(length / ds))
    if n < 2:
        raise MinTimeError(f"track {name!r} ({length:.1f} m) is shorter than two steps of {ds:g} m")
    _check_steps(n, ds, name, length)
    return n


def _check_steps(n: int, ds: float, name: str, length: float) -> None:
    if n > MAX_STEPS:
        raise MinTimeError(f"step ds_m = {ds:g} m gives {n} steps on {name!r} ({length:.1f} m), more than "
                           f"{MAX_STEPS}; use a larger step")


def _solve_track(sc: Scenario) -> tuple[Track, int, int]:
    """The track to solve on, its number of steps and the index of the first timed node."""
    base = sc.track_obj()
    if sc.run_in_m <= 0:
        return base, _steps_for(base.length_m, sc.ds_m, base.name), 0
    name = sc.track_name.lower()
    if isinstance(sc.track, Track) or name not in _SEGMENTS:
        raise MinTimeError(f"run_in_m needs a track cut from a loop ({', '.join(_SEGMENTS)}), got {sc.track_name!r}")
    n_seg = _steps_for(base.length_m, sc.ds_m, base.name)
    ds = base.length_m / n_seg
    n_run = max(int(round(sc.run_in_m / ds)), 1)
    loop = load_track(_SEGMENTS[name])
    room_m = loop.length_m - MONACO_LAST_M
    if n_run * ds >= room_m:
        raise MinTimeError(f"run_in_m = {sc.run_in_m:g} m is longer than the rest of the loop "
                           f"{_SEGMENTS[name]!r} before {name!r} ({room_m:.1f} m)")
    _check_steps(n_seg + n_run, ds, f"{name}+run-in", (n_seg + n_run) * ds)
    s_end = monaco_start_finish_s(loop)
    s_start = s_end - MONACO_LAST_M - n_run * ds
    track = loop.segment(s_start % loop.length_m, s_end, name=f"{name}+run-in")
    return track, n_seg + n_run, n_run


def make_grid(sc: Scenario) -> Grid:
    """Sample the waylines of a scenario's track (raises :class:`MinTimeError` on a bad grid)."""
    track, n, timed_from = _solve_track(sc)
    closed = sc.is_closed()
    if closed and not track.closed:
        raise MinTimeError(f"track {track.name!r} is open; a periodic lap needs a closed track")
    length = track.length_m
    s_all = np.linspace(0.0, length, n + 1)
    p = track.at(s_all)
    x, y, th = p["x_m"], p["y_m"], p["heading_rad"]
    dx, dy = np.diff(x), np.diff(y)
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    step_t = c * dx + s * dy
    step_n = -s * dx + c * dy
    dth = np.diff(th)
    k = slice(None, n) if closed else slice(None)
    kap = p["curvature_1pm"][k]
    margin = sc.options.road_margin_m
    hi = p["width_left_m"][k] - margin
    lo = -(p["width_right_m"][k] - margin)
    # keep 1 - n kappa >= clearance on the inside of bends (docs/pitfalls.md "Norisring")
    reach = (1.0 - sc.options.min_turn_clearance) / np.maximum(np.abs(kap), 1e-9)
    hi = np.where(kap > 0, np.minimum(hi, reach), hi)
    lo = np.where(kap < 0, np.maximum(lo, -reach), lo)
    if np.any(hi <= lo):
        i = int(np.flatnonzero(hi <= lo)[0])
        raise MinTimeError(f"road margin {margin:g} m leaves no road at s = {s_all[i]:.1f} m of {track.name!r}")
    return Grid(
        track=track, closed=closed, ds_m=length / n, s_m=s_all[k], x_m=x[k], y_m=y[k], heading_rad=th[k],
        curvature_1pm=kap, n_lo_m=lo, n_hi_m=hi, step_dt_m=step_t, step_dn_m=step_n, step_dtheta_rad=dth,
        timed_from=timed_from,
    )
