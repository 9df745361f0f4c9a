"""The time-energy Pareto front of a manoeuvre by the epsilon-constraint method (``core.energy``).

For one configuration (powertrain and allocation) the front runs from the minimum-time run
(its energy E_0: the least energy at the minimum time, see :data:`FAST_END_TIME_REL`) to a slow end (the least battery energy within
``slow_factor`` times the minimum time, E_low): ``n_points`` budgets evenly spaced in
[E_low, E_0], each solved for minimum time subject to the budget, in order of decreasing budget,
each warm-started from its neighbour (in this process IPOPT's own primal-dual solution, since the
budget is a bound and all points share one NLP). The points of a front are therefore a chain of
the study engine's kind (``core.study.run``): a loop of its own here, so the study engine can take
it over (one axis ``energy_kwh`` per chain) without changing the result.

Several configurations on one chart (:func:`pareto_fronts`): optimal and causal allocation and
axle motors with open differentials; at equal energy the time gap between the optimal and the
axle-differential fronts is what torque vectoring is worth.

The check (``check``, on by default for causal and axle-diff fronts): the warm-started chain finds local optima,
and the causal NLP has many; following its neighbour a point can stay on a slower branch than a
plain solve of its budget finds (the causal hairpin at 5 m, 4 points: 9.696 s at 0.0020 kWh where
``torquelab solve --energy-kwh 0.0020`` gets 9.656 s; the figure depended on the number of points).
With the check each budget is also solved from the scenario's own default starts (a plain
``MinTimeProblem(...).solve()``, as ``torquelab solve`` does: for causal, the optimal reference
and the point-mass start) and the faster solved run is kept; the next point is warm-started from
it. Each point records which run it is (:attr:`FrontPoint.start`) and the other run's time.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from core.energy import EnergyError
from core.mintime import OK_STATUSES, MinTimeProblem, Scenario
from core.trajectory import Trajectory

FAST_END_TIME_REL = 1e-5
"""The fast end of a front is the least energy within (1 + this) x the minimum time. The minimum
time fixes the time, not the energy: runs of equal time differ in how much they brake by friction
and how they split the torque between the wheels (on the hairpin at 5 m the minimum-time run
used 0.150 kWh, a run 0.03 ms slower 0.123 kWh), so the minimum-time run's own energy is one of
many and would put a dominated point at the front's fast end (lexicographic: time first, then
energy; found by a user walkthrough, 2026-12-24)."""

def check_by_default(scenario: Scenario) -> bool:
    """Whether a front checks its budgets when ``check`` is ``None``: causal allocation and axle
    motors with open differentials yes, free torques of four motors (the optimal front) no.

    Measured on the hairpin at 5 m (motor limits): the unchecked causal chain was up to 40 ms slower
    than a plain solve (4 points: 9.696 s against 9.656 s at 0.0020 kWh), the axle-diff chain up to
    8 ms (10 points: 9.615 s against 9.607 s at 0.0386 kWh); the optimal chain never more than
    1e-7 s (12 checked points). The check costs one plain solve per budget: 4 points 4.7 -> 11.0 s
    causal, 2.7 -> 4.0 s axle-diff (optimal 2.6 -> 3.8 s); 10 points 6.1 -> 23.2 s, 3.7 -> 8.3 s
    (3.7 -> 8.0 s): one-off probes of 2026-12-24 on vm (AMD EPYC, 2 shared cores), not a benchmark.
    """
    return scenario.allocation == "causal" or scenario.powertrain == "axle-diff"


CHECK_TIME_REL = 1e-6
"""The check keeps the plain solve's run only if it is faster than the warm-started one by more than
this (relative; the optimal hairpin's plain and warm-started runs differ by 2e-8 to 5e-8 s: IPOPT's
tolerance, not another branch)."""

FRONTS = {"optimal": ("4wim-2ws", "optimal"), "causal": ("4wim-2ws", "causal"), "axle-diff": ("axle-diff", "optimal")}
"""Named configurations of a front chart: (powertrain, allocation)."""


@dataclass(frozen=True)
class FrontPoint:
    """One solved budget of a front."""

    budget_kwh: float | None
    """The energy budget (``None``: the fast end, the least energy at the minimum time; the slow end is a budget too)."""
    time_s: float
    """Manoeuvre (lap) time, s."""
    energy_kwh: float
    """Net battery energy the run used, kWh (at most the budget, to IPOPT's tolerance)."""
    regen_kwh: float
    """Regenerated energy, kWh."""
    losses_kwh: float
    """Motor + inverter losses, kWh."""
    status: str
    """The solver status (``solved``/``acceptable`` count; anything else is not on the front)."""
    iterations: int
    """IPOPT iterations of this point."""
    wall_s: float
    """Wall time of this point, s (with the check, both solves)."""
    start: str = "neighbour"
    """Which run the point is: ``"neighbour"`` (warm-started from the previous point), ``"default"``
    (the check's plain solve from the scenario's own starts was faster, by more than
    :data:`CHECK_TIME_REL`), ``"minimum time"`` (the
    fast end, warm-started from the minimum-time run)."""
    neighbour_time_s: float | None = None
    """With the check: the warm-started run's time, s (NaN: it did not solve); ``None``: not checked."""
    default_time_s: float | None = None
    """With the check: the plain solve's time, s (NaN: it did not solve); ``None``: not checked."""
    default_status: str | None = None
    """With the check: the plain solve's status (``"refused"``: its budget check refused the budget,
    ``"skipped"``: the wall-time limit came first); ``None``: not checked."""

    @property
    def checked(self) -> bool:
        """The check's plain solve ran for this point (whether or not it solved)."""
        return self.default_status not in (None, "skipped")

    @property
    def gain_s(self) -> float:
        """Time the check saved at this point, s (0 when the neighbour's run was kept or no check ran)."""
        if self.start != "default" or self.neighbour_time_s is None:
            return 0.0
        return self.neighbour_time_s - self.time_s if math.isfinite(self.neighbour_time_s) else math.nan

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES


@dataclass(frozen=True)
class ParetoFront:
    """The time-energy front of one configuration."""

    name: str
    """Configuration name (a key of :data:`FRONTS`, or ``powertrain/allocation``)."""
    label: str
    """The base scenario's label."""
    points: tuple[FrontPoint, ...]
    """The fast end first (the least energy at the minimum time, budget ``None``), then decreasing budgets."""
    minimum_energy_kwh: float
    """E_low: the least energy found within :attr:`slow_time_s` (the front's slow end)."""
    slow_time_s: float
    """The time bound of the minimum-energy run (``slow_factor`` x the minimum time)."""
    wall_s: float
    """Wall time of the whole front, s."""
    extra: dict = field(default_factory=dict)
    """Anything else (iterations of the minimum-energy run, ...)."""

    @property
    def solved(self) -> list[FrontPoint]:
        """The points that solved (the ones drawn and ranked)."""
        return [p for p in self.points if p.ok]

    @property
    def monotone(self) -> bool:
        """A smaller budget never gives a shorter time (to 1e-6 relative) over the solved points."""
        pts = sorted(self.solved, key=lambda p: -p.energy_kwh)
        return all(b.time_s >= a.time_s * (1 - 1e-6) for a, b in zip(pts, pts[1:]))

    def to_dict(self) -> dict:
        return {"name": self.name, "label": self.label, "minimum_energy_kwh": self.minimum_energy_kwh,
                "slow_time_s": self.slow_time_s, "wall_s": self.wall_s, "monotone": self.monotone,
                "points": [{**p.__dict__, "ok": p.ok, "gain_s": p.gain_s} for p in self.points], **self.extra}


def _point(traj, budget, wall, **kw) -> FrontPoint:
    x = traj.stats.extra
    return FrontPoint(budget, traj.duration_s, float(x.get("energy_kwh", math.nan)), float(x.get("regen_kwh", math.nan)),
                      float(x.get("losses_kwh", math.nan)), traj.stats.status, traj.stats.iterations, wall, **kw)


def _ok_time(traj) -> float:
    return traj.duration_s if traj.stats.status in OK_STATUSES else math.nan


def _check_summary(points) -> dict:
    """``front.extra["check"]``: how many budget points the check solved and which it improved, by how much."""
    checked = [p for p in points if p.checked]
    better = [p for p in checked if p.start == "default"]
    gains = [p.gain_s for p in better if math.isfinite(p.gain_s)]
    return {"enabled": True, "checked": len(checked), "improved": len(better),
            "improved_points": [{"budget_kwh": p.budget_kwh, "time_s": p.time_s, "neighbour_time_s": p.neighbour_time_s,
                                 "gain_s": p.gain_s if math.isfinite(p.gain_s) else None} for p in better],
            "max_gain_s": max(gains, default=0.0)}


def pareto_front(base: Scenario, n_points: int = 10, slow_factor: float = 1.3, name: str | None = None,
                 progress: Callable[[float, str], None] | None = None, max_wall_s: float | None = None,
                 fractions: tuple[float, ...] | None = None,
                 on_run: Callable[[str, int, Trajectory], None] | None = None,
                 cancel: threading.Event | None = None, check: bool | None = None) -> ParetoFront:
    """Time against energy for one scenario by the epsilon-constraint method.

    Parameters
    ----------
    base : Scenario
        The manoeuvre (its ``energy_kwh``/``time_s`` are ignored; the vehicle needs ``[energy]``).
    n_points : int
        Points of the front including both ends (>= 2).
    slow_factor : float
        The slow end: the least energy within this many times the minimum time (> 1).
    progress : callable(fraction, message), optional
        Called before every solve.
    max_wall_s : float, optional
        Wall-time limit of the whole front (remaining points are not solved; the front says so:
        ``extra["not_solved"]``, and ``extra["points_requested"]`` is ``n_points``).
    fractions : tuple of float, optional
        Budgets as fractions in (0, 1) of the unconstrained use E_0 instead of the even spacing
        down to E_low; the minimum-energy solve is then skipped (its figure is NaN): a cheaper
        front of a long lap.
    on_run : callable(front name, index, Trajectory), optional
        Called with every run solved for the front (the unconstrained one is index 0, the
        minimum-energy end 1, then the budgets; failed runs too, with their status), e.g. to
        save them (``torquelab pareto --save-runs``); not called for a run stopped by ``cancel``.
    cancel : threading.Event, optional
        Set it to stop: the running solve stops at its next IPOPT iteration and no further point
        is solved; the front returned holds the points solved before (the stopped run is not one;
        a point stopped during its check is not one either).
    check : bool, optional
        Also solve each budget from the scenario's own default starts (a plain
        ``MinTimeProblem(...).solve()``) and keep the faster solved run, the next point's warm
        start (``front.extra["check"]``, :attr:`FrontPoint.start`); one more solve per budget.
        ``None`` (default): :func:`check_by_default` (causal and axle-diff fronts on, optimal off).

    Returns
    -------
    ParetoFront
    """
    if not (isinstance(n_points, int) and n_points >= 2):
        raise EnergyError(f"a front needs at least 2 points, got {n_points!r}")
    if not (math.isfinite(slow_factor) and slow_factor > 1):
        raise EnergyError(f"slow_factor must be > 1, got {slow_factor!r}")
    if fractions is not None and (not fractions or not all(0 < f < 1 for f in fractions)):
        raise EnergyError(f"budget fractions must lie in (0, 1), got {fractions!r}")
    t_start = time.monotonic()
    deadline = math.inf if max_wall_s is None else t_start + max_wall_s
    base = base.replace(energy=True, energy_kwh=None, time_s=None)
    name = name or f"{base.powertrain}/{base.allocation}"
    total = n_points + 1
    if check is None:
        check = check_by_default(base)

    def left():
        return None if not math.isfinite(deadline) else max(deadline - time.monotonic(), 1.0)

    def say(i, text):
        if progress is not None:
            progress(i / total, f"{name}: {text}")

    def stopped() -> bool:
        return cancel is not None and cancel.is_set()

    say(0, "minimum time")
    t0 = time.monotonic()
    fast = MinTimeProblem(base).solve(max_wall_s=left(), cancel=cancel)
    if stopped():
        return ParetoFront(name, base.label(), (), math.nan, math.nan, time.monotonic() - t_start)
    extra: dict = {"points_requested": n_points}
    anchor = fast  # the front's fast end; `fast` (the minimum-time NLP's own solution) warm-starts the budgets
    if fast.stats.status in OK_STATUSES:
        # ---- the fast end: the least energy at the minimum time (FAST_END_TIME_REL) ----
        say(0, "least energy at the minimum time")
        least = MinTimeProblem(base.replace(energy=False, time_s=fast.duration_s * (1 + FAST_END_TIME_REL))).solve(
            warm_start=fast, max_wall_s=left(), cancel=cancel)
        if stopped():
            return ParetoFront(name, base.label(), (), math.nan, math.nan, time.monotonic() - t_start)
        extra["minimum_time_run"] = {"time_s": fast.duration_s, "energy_kwh": fast.stats.extra.get("energy_kwh"),
                                     "iterations": fast.stats.iterations, "fast_end_status": least.stats.status,
                                     "fast_end_iterations": least.stats.iterations}
        if least.stats.status in OK_STATUSES and least.stats.extra["energy_kwh"] <= fast.stats.extra["energy_kwh"]:
            anchor = replace(least, stats=replace(least.stats, iterations=least.stats.iterations + fast.stats.iterations))
    points = [_point(anchor, None, time.monotonic() - t0, start="minimum time")]
    if on_run is not None:
        on_run(name, 0, anchor)
    extra["check"] = {"enabled": False} if not check else _check_summary([])
    if not points[0].ok:
        return ParetoFront(name, base.label(), tuple(points), math.nan, math.nan, time.monotonic() - t_start, extra)
    e0, t_fast = points[0].energy_kwh, points[0].time_s
    if fractions is not None:
        return _chain(base, name, points, fast, [f * e0 for f in sorted(fractions, reverse=True)], math.nan,
                      math.nan, extra, t_start, deadline, say, on_run, cancel, check)
    say(1, "least energy")
    t_slow = slow_factor * t_fast
    t0 = time.monotonic()
    slow = MinTimeProblem(base.replace(energy=False, time_s=t_slow)).solve(warm_start=fast, max_wall_s=left(),
                                                                           cancel=cancel)
    if stopped():
        return ParetoFront(name, base.label(), tuple(points), math.nan, t_slow, time.monotonic() - t_start, extra)
    slow_wall = time.monotonic() - t0
    if on_run is not None:
        on_run(name, 1, slow)
    e_low = float(slow.stats.extra.get("energy_kwh", math.nan)) if slow.stats.status in OK_STATUSES else math.nan
    extra["slow_run"] = {"status": slow.stats.status, "time_s": slow.duration_s, "energy_kwh": e_low,
                         "iterations": slow.stats.iterations, "wall_s": slow_wall}
    if not math.isfinite(e_low) or e_low >= e0:
        return ParetoFront(name, base.label(), tuple(points), e_low, t_slow, time.monotonic() - t_start, extra)
    # budgets must be positive (an open manoeuvre can end slower than it started and harvest energy)
    lo = max(e_low, 0.02 * e0) if e0 > 0 else e_low
    budgets = [e0 - (e0 - lo) * i / (n_points - 1) for i in range(1, n_points)]
    return _chain(base, name, points, fast, budgets, e_low, t_slow, extra, t_start, deadline, say, on_run, cancel,
                  check)


def _chain(base, name, points, fast, budgets, e_low, t_slow, extra, t_start, deadline, say, on_run=None,
           cancel=None, check=False) -> ParetoFront:
    """Solve the budgets in order, each warm-started from the last solved point (with ``check``
    also from the default starts, the faster solved run kept)."""

    def left():
        return None if not math.isfinite(deadline) else max(deadline - time.monotonic(), 1.0)

    def stopped() -> bool:
        return cancel is not None and cancel.is_set()

    warm = fast
    for i, b in enumerate(budgets):
        why = "wall-time limit" if time.monotonic() > deadline else "cancelled" if stopped() else \
            "budget not positive" if b <= 0 else None
        if why is not None:  # the budgets left are not on the front: the front says so
            extra["not_solved"] = {"budgets": len(budgets) - i, "reason": why}
            break
        say(2 + i, f"budget {b:.4f} kWh")
        t0 = time.monotonic()
        problem = MinTimeProblem(base.replace(energy=False, energy_kwh=b))
        traj = problem.solve(warm_start=warm, max_wall_s=left(), cancel=cancel)
        if stopped():
            extra["not_solved"] = {"budgets": len(budgets) - i, "reason": "cancelled"}
            break
        kw = {}
        if check:
            say(2 + i, f"budget {b:.4f} kWh: check from the default starts")
            kept, kw = _checked(base, b, traj, deadline, left, cancel)
            if stopped():  # a point stopped during its check is not on the front
                extra["not_solved"] = {"budgets": len(budgets) - i, "reason": "cancelled"}
                break
            traj = kept
        points.append(_point(traj, b, time.monotonic() - t0, **kw))
        if on_run is not None:
            on_run(name, 2 + i, traj)
        if traj.stats.status in OK_STATUSES:
            warm = traj
    if check:
        extra["check"] = _check_summary(points)
    return ParetoFront(name, base.label(), tuple(points), e_low, t_slow, time.monotonic() - t_start, extra)


def _checked(base, budget, traj, deadline, left, cancel) -> tuple[Trajectory, dict]:
    """The check of one budget: a plain solve from the scenario's default starts (as ``torquelab
    solve`` does), the faster solved of it and the warm-started ``traj``, and the point's record."""
    t_warm = _ok_time(traj)
    if time.monotonic() > deadline:
        return traj, {"neighbour_time_s": t_warm, "default_time_s": math.nan, "default_status": "skipped"}
    try:
        plain = MinTimeProblem(base.replace(energy=False, energy_kwh=budget)).solve(max_wall_s=left(), cancel=cancel)
    except EnergyError:  # the plain solve's budget check refused a budget the warm start met (or did not)
        return traj, {"neighbour_time_s": t_warm, "default_time_s": math.nan, "default_status": "refused"}
    t_plain = _ok_time(plain)
    rec = {"neighbour_time_s": t_warm, "default_time_s": t_plain, "default_status": plain.stats.status}
    if math.isfinite(t_plain) and not t_warm <= t_plain * (1 + CHECK_TIME_REL):  # faster, or the warm start failed
        return plain, {**rec, "start": "default"}
    return traj, rec


def pareto_fronts(base: Scenario, names=("optimal", "causal", "axle-diff"), **kw) -> list[ParetoFront]:
    """:func:`pareto_front` for each named configuration of :data:`FRONTS` (same track, vehicle, limits, grid)."""
    bad = [n for n in names if n not in FRONTS]
    if bad:
        raise EnergyError(f"unknown front {bad[0]!r}; choose from {', '.join(FRONTS)}")
    out = []
    cancel = kw.get("cancel")
    for n in names:
        if cancel is not None and cancel.is_set():
            break
        pt, alloc = FRONTS[n]
        out.append(pareto_front(base.replace(powertrain=pt, allocation=alloc), name=n, **kw))
    return out
