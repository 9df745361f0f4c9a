"""Minimum-time manoeuvres of a four-wheel-motor car (de Castro et al. 2014, Sections 3-5).

Public API::

    from core.mintime import Scenario, MinTimeProblem, solve

    traj = solve(Scenario(track="hairpin", v0_kmh=100))               # cached by scenario hash
    traj = MinTimeProblem(Scenario(track="norisring", ds_m=3)).solve(progress=print)

See :mod:`core.mintime.ocp` for the formulation and :mod:`core.mintime.problem` for the solve.
"""
from .api import cache_dir, cache_path, load_cached, solve
from .problem import OK_STATUSES, STATUSES, MinTimeProblem, SolveProgress
from .scenario import ALLOCATIONS, SCHEMES, SUPPORTED_POWERTRAINS, MinTimeError, Scenario, SolveOptions

__all__ = [
    "Scenario", "SolveOptions", "MinTimeProblem", "SolveProgress", "MinTimeError", "solve", "load_cached", "cache_dir",
    "cache_path", "STATUSES", "OK_STATUSES", "ALLOCATIONS", "SCHEMES", "SUPPORTED_POWERTRAINS",
]
