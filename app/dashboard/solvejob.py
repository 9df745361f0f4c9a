"""What the dashboard asks the solver for, and the one place that calls ``core.mintime``.

:class:`SolveRequest` is built from the GUI in the dashboard process; :func:`run` executes it
in the worker process (:mod:`app.dashboard.worker`). This module imports nothing heavy at
import time, so the dashboard process stays light.
"""
from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from core.trajectory import Trajectory, scenario_hash

POWERTRAINS = ("4wim-2ws", "4wim-4ws", "axle-diff")
MINTIME_ALLOCATIONS = ("optimal", "causal")
"""Allocation modes of the minimum-time problem (``core.mintime``)."""
ONLINE_PREFIX = "online "
ONLINE_ALLOCATORS = ("qp12", "qp6", "pinv-qp", "socp", "causal")
"""``core.allocation.ALLOCATOR_NAMES`` (listed here so the dashboard process need not import
casadi); choosing one runs a closed-loop simulation (``core.closedloop``)."""
ALLOCATIONS = MINTIME_ALLOCATIONS + tuple(ONLINE_PREFIX + a for a in ONLINE_ALLOCATORS)
LIMITS = ("friction", "motors")
CLOSED_LOOP_VEHICLE = "safety2014"
"""The closed-loop runs use the safety paper's car (its controller gains and motors)."""


class RequestError(ValueError):
    """A solve request that cannot be run (bad value, unknown name)."""


CLOSED_LOOP_PLANTS = ("design", "rich")
"""Plants of a closed-loop run (:mod:`core.plant`)."""
CLOSED_LOOP_CONTROLLERS = ("sliding-mode", "driver-2ws")
"""Motion controllers of a closed-loop run."""


@dataclass(frozen=True)
class SolveRequest:
    """One minimum-time solve, as picked in the GUI."""

    track: str = "hairpin"
    """A track name (:func:`core.track.track_names`) or the path of an uploaded CSV/GeoJSON file."""
    powertrain: str = "4wim-2ws"
    """``4wim-2ws``, ``4wim-4ws`` or ``axle-diff``."""
    allocation: str = "optimal"
    """``optimal`` (free wheel torques) or ``causal`` (mintime eqs 22-26 as constraints): a
    minimum-time solve; ``online NAME`` (``online qp12``, ...): a closed-loop simulation of the
    sliding-mode controller with that online allocator at the entry speed."""
    v0_kmh: float = 100.0
    """Entry speed."""
    mu: float = 1.0
    """Peak tyre-road friction coefficient."""
    ds_m: float = 5.0
    """Step of the spatial grid."""
    limits: str = "friction"
    """``friction`` (no motor limits) or ``motors`` (777 N m, 36 kW per motor)."""
    vehicle: str = "mintime2014"
    """Vehicle preset."""
    track_width_m: float = 8.0
    """Road width for GeoJSON uploads (a centre line only)."""
    track_label: str = ""
    """Display name of the track (an upload's file name)."""
    follow: str = ""
    """"Drive this run": the file of a minimum-time run for the closed loop to follow
    (:mod:`core.control.follow`; with an ``online ...`` allocation), else empty."""
    speed_scale: float = 1.0
    """With ``follow``: the run's speed times this, in (0, 1.2]."""
    follow_label: str = ""
    """Display name of the followed run."""
    plant: str = "design"
    """Closed loop only: ``design`` or ``rich`` (:mod:`core.plant`)."""
    controller: str = "sliding-mode"
    """Closed loop only: ``sliding-mode`` or ``driver-2ws`` (:mod:`core.control.driver`)."""
    fault: str = ""
    """Closed loop only: one motor fault ``WHEEL:KIND@T_S`` (:mod:`core.faults`), or empty."""

    def __post_init__(self) -> None:
        if self.powertrain not in POWERTRAINS:
            raise RequestError(f"unknown powertrain {self.powertrain!r}; choose one of {', '.join(POWERTRAINS)}")
        if self.allocation not in ALLOCATIONS:
            raise RequestError(f"unknown allocation {self.allocation!r}; choose one of {', '.join(ALLOCATIONS)}")
        if self.limits not in LIMITS:
            raise RequestError(f"unknown limit set {self.limits!r}; choose one of {', '.join(LIMITS)}")
        if self.follow and not self.closed_loop:
            raise RequestError("driving a run needs an online allocator (online qp12, ...)")
        for name, lo, hi in (("v0_kmh", 1.0, 400.0), ("mu", 0.05, 2.0), ("ds_m", 0.1, 50.0),
                             ("track_width_m", 1.0, 50.0), ("speed_scale", 1e-3, 1.2)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise RequestError(f"{name} must lie in [{lo:g}, {hi:g}], got {v!r}")
        if self.plant not in CLOSED_LOOP_PLANTS:
            raise RequestError(f"unknown plant {self.plant!r}; choose one of {', '.join(CLOSED_LOOP_PLANTS)}")
        if self.controller not in CLOSED_LOOP_CONTROLLERS:
            raise RequestError(f"unknown controller {self.controller!r}; choose one of {', '.join(CLOSED_LOOP_CONTROLLERS)}")
        if self.fault:
            from core.faults import FaultError, parse_fault

            try:
                parse_fault(self.fault)
            except FaultError as exc:
                raise RequestError(f"fault: {exc}") from None
            if self.allocation == ONLINE_PREFIX + "causal" and self.controller == "sliding-mode":
                raise RequestError("fault: the causal gamma rule cannot redistribute around a faulty motor")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SolveRequest:
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    @property
    def key(self) -> str:
        """Hash of the request (identical requests are solved once)."""
        d = self.to_dict()
        d.pop("track_label")
        d.pop("follow_label")
        return scenario_hash({"dashboard-request": d})

    @property
    def closed_loop(self) -> bool:
        """True for an online allocator (a closed-loop simulation, not a minimum-time solve)."""
        return self.allocation.startswith(ONLINE_PREFIX)

    @property
    def label(self) -> str:
        name = self.track_label or self.track
        lim = "" if self.limits == "friction" else " motors"
        if self.follow:
            alloc = self.allocation[len(ONLINE_PREFIX):]
            return f"{self.follow_label or name} · driven by {alloc} at {self.speed_scale:g} × its speed"
        if self.closed_loop:
            return f"{name} · {self.allocation} · closed loop · {self.v0_kmh:g} km/h · μ {self.mu:g}{lim}"
        return f"{name} · {self.powertrain} · {self.allocation} · {self.v0_kmh:g} km/h · μ {self.mu:g}{lim}"


def warm_up() -> None:
    """Import the solver stack once (the worker calls this before saying ``ready``)."""
    import core.mintime  # noqa: F401


MAX_WALL_S = 600.0
"""Wall-time limit of one dashboard solve (IPOPT then stops with status ``timeout``)."""


def scenario_for(req: SolveRequest):
    """The :class:`core.mintime.Scenario` of a request (uploads are loaded here, with their width)."""
    from core.mintime import Scenario
    from core.track import load_track

    track: Any = req.track
    low = req.track.lower()
    if low.endswith((".geojson", ".json")):
        track = load_track(req.track, width_m=req.track_width_m)
    elif low.endswith(".csv"):
        track = load_track(req.track)
    return Scenario(track=track, vehicle=req.vehicle, powertrain=req.powertrain, allocation=req.allocation,
                    limits=req.limits, ds_m=req.ds_m, v0_kmh=req.v0_kmh, mu=req.mu)


def run(request: dict[str, Any] | SolveRequest, *, progress: Callable[[Any], None],
        cancel: threading.Event, max_wall_s: float = MAX_WALL_S) -> Trajectory:
    """Solve ``request`` with :func:`core.mintime.solve` and return its Trajectory.

    ``progress`` receives :class:`core.mintime.SolveProgress` reports (stage, iteration,
    objective, infeasibility, fraction); setting ``cancel`` stops IPOPT at its next iteration
    (the result then has status ``cancelled``). Results are labelled with the request.
    """
    req = request if isinstance(request, SolveRequest) else SolveRequest.from_dict(request)
    if req.closed_loop:
        return simulate(req, progress=progress, cancel=cancel)
    from core.mintime import solve

    traj = solve(scenario_for(req), progress=progress, cancel=cancel, max_wall_s=max_wall_s)
    if not traj.label or traj.label != req.label:
        traj = dataclasses.replace(traj, label=req.label)
    return traj


class Cancelled(Exception):
    """Raised from a progress callback to stop a simulation that has no cancel hook of its own."""


@dataclass(frozen=True)
class SimulationProgress:
    """Progress of a closed-loop run, shaped like :class:`core.mintime.SolveProgress`."""

    stage: str
    iteration: int
    objective: float
    infeasibility: float
    fraction: float


def closed_loop_scenario(req: SolveRequest):
    """The :class:`core.closedloop.ClosedLoopScenario` of an ``online ...`` request."""
    from core.closedloop import ClosedLoopScenario

    name = req.track.lower()
    return ClosedLoopScenario(
        track=req.track, allocator=req.allocation[len(ONLINE_PREFIX):], speed_kmh=req.v0_kmh,
        speed_profile="constant" if name == "dlc" else "point-mass", mu_true=req.mu, mu_estimate=req.mu,
        vehicle=CLOSED_LOOP_VEHICLE, limits=req.limits, plant=req.plant, controller=req.controller,
        faults=(req.fault,) if req.fault else (),
    )


def simulate(req: SolveRequest, *, progress: Callable[[Any], None], cancel: threading.Event) -> Trajectory:
    """Run an ``online ...`` request with :func:`core.closedloop.simulate` (safety paper section 6)."""
    from core.closedloop import simulate as run_closed_loop
    from core.track import load_track

    if req.follow:   # "Drive this run": the closed loop follows a minimum-time run (core.control.follow)
        from core.closedloop import follow_scenario

        sc = follow_scenario(req.follow, req.speed_scale, allocator=req.allocation[len(ONLINE_PREFIX):])
        track = load_track(sc.track)
    else:
        sc = closed_loop_scenario(req)
        low = req.track.lower()
        track = load_track(req.track, width_m=req.track_width_m) if low.endswith((".geojson", ".json")) else load_track(req.track)
    steps = [0]

    def on_fraction(f: float) -> None:
        steps[0] += 1
        if steps[0] % 10 == 0:
            progress(SimulationProgress(f"closed loop, {sc.allocator}", steps[0], float("nan"), float("nan"), float(f)))
        if cancel.is_set():
            raise Cancelled("cancelled")

    traj = run_closed_loop(sc, progress=on_fraction, track=track)
    return dataclasses.replace(traj, label=req.label)
