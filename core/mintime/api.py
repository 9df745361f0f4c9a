"""The convenience entry point :func:`solve` with the on-disk result cache."""
from __future__ import annotations

import os
import threading
from pathlib import Path

from core.paths import cache_dir  # re-exported: the one cache location
from core.trajectory import Trajectory, TrajectoryError, scenario_hash

from .problem import OK_STATUSES, MinTimeProblem, ProgressFn
from .scenario import Scenario


def cache_path(scenario: Scenario, directory: str | os.PathLike | None = None) -> Path:
    """Where the result of ``scenario`` is cached: ``<dir>/mintime-<scenario hash>.npz``."""
    d = Path(directory) if directory is not None else cache_dir()
    return d / f"mintime-{scenario_hash(scenario.to_dict())}.npz"


def load_cached(scenario: Scenario, directory: str | os.PathLike | None = None) -> Trajectory | None:
    """The cached result of ``scenario``, or None when there is none or the entry does not hold up.

    An entry is used only if both files load (:meth:`Trajectory.load` checks the pair, the types,
    the format and finite samples), its scenario hashes to the entry's name and equals
    ``scenario.to_dict()`` (an entry copied under another scenario's name is not served), and its
    status is ``solved`` or ``acceptable`` with no start stopped by a wall-time limit. Anything else is treated as absent: the caller solves
    again and the new result replaces the entry.
    """
    path = cache_path(scenario, directory)
    if not path.exists():
        return None
    want = scenario.to_dict()
    try:
        traj = Trajectory.load(path, expect_hash=scenario_hash(want))
    except TrajectoryError:
        return None
    if scenario_hash(traj.scenario) != scenario_hash(want) or not _complete(traj):
        return None
    return traj


def _complete(traj: Trajectory) -> bool:
    """Solved or acceptable, with no start stopped by a wall-time limit: such a run is the best of
    the starts that ran, and a longer limit (or none) may find a faster one, so it is not cached."""
    attempts = traj.stats.extra.get("attempts") or []
    return traj.stats.status in OK_STATUSES and not any(
        isinstance(a, dict) and a.get("status") == "timeout" for a in attempts)


def solve(scenario: Scenario, *, progress: ProgressFn | None = None, cancel: threading.Event | None = None,
          warm_start: Trajectory | None = None, max_wall_s: float | None = None, cache: bool = True,
          cache_directory: str | os.PathLike | None = None) -> Trajectory:
    """Solve a scenario (see :meth:`MinTimeProblem.solve`), reusing a cached result when present.

    Only ``solved`` and ``acceptable`` results none of whose starts ``max_wall_s`` stopped are
    written to the cache; a cached entry is used
    only if it holds up (:func:`load_cached`), otherwise the scenario is solved again. ``cache=False`` always
    solves and writes nothing.

    Examples
    --------
    >>> traj = solve(Scenario(track="norisring", ds_m=3.0))      # closed lap, optimal 4WIM 2WS
    >>> traj.stats.status, traj.duration_s
    """
    path = cache_path(scenario, cache_directory) if cache else None
    if path is not None:
        cached = load_cached(scenario, cache_directory)
        if cached is not None:
            return cached
    traj = MinTimeProblem(scenario).solve(progress=progress, cancel=cancel, warm_start=warm_start, max_wall_s=max_wall_s)
    if path is not None and _complete(traj):
        try:
            traj.save(path, force=True)  # replaces a bad entry of any kind
        except (OSError, TrajectoryError):
            pass
    return traj
