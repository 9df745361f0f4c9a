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

from app.dashboard.fields import range_text
from core.params import MU_MAX, V0_RANGE_KMH
from core.trajectory import Trajectory, scenario_hash
from core.validation import check_number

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


ENERGY_MODES = ("off", "account", "budget")
"""Energy model of a minimum-time request (``core.energy``): none, with it but no budget, or with a budget."""
ENERGY_RANGE_KWH = (1e-3, 100.0)
"""Accepted energy budgets, kWh."""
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
    """Entry speed, km/h, in :data:`core.params.V0_RANGE_KMH` (the minimum-time scenario's range)."""
    mu: float = 1.0
    """Peak tyre-road friction coefficient, in (0, :data:`core.params.MU_MAX`]."""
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
    rear_slip_rule: str = "tyre"
    """With ``follow``: how a 2WS car's side slip is corrected at a speed scale != 1
    (:data:`core.control.reference.REAR_SLIP_RULES`: ``tyre`` or ``linear``)."""
    plant: str = "design"
    """Closed loop only: ``design`` or ``rich`` (:mod:`core.plant`)."""
    controller: str = "sliding-mode"
    """Closed loop only: ``sliding-mode`` or ``driver-2ws`` (:mod:`core.control.driver`)."""
    fault: str = ""
    """One motor fault, or empty. A closed-loop run: ``WHEEL:KIND@T_S`` (:mod:`core.faults`: from T_S on);
    a minimum-time solve: ``WHEEL:lost`` or ``WHEEL:derated:F`` for the whole run (``Scenario.faults``,
    checked by :func:`core.faultcheck.mintime_faults`, which does not load the OCP)."""
    energy: str = "off"
    """Minimum-time solves only: ``off`` (no energy model), ``account`` (losses, regeneration and the
    battery energy, no budget) or ``budget`` (minimum time with at most :attr:`energy_kwh`)."""
    energy_kwh: float = 0.5
    """With ``energy = "budget"``: the net battery energy allowed over the manoeuvre or lap, kWh."""

    def __post_init__(self) -> None:
        if self.powertrain not in POWERTRAINS:
            raise RequestError(f"unknown powertrain {self.powertrain!r}; choose one of {', '.join(POWERTRAINS)}")
        if self.allocation not in ALLOCATIONS:
            raise RequestError(f"unknown allocation {self.allocation!r}; choose one of {', '.join(ALLOCATIONS)}")
        if self.limits not in LIMITS:
            raise RequestError(f"unknown limit set {self.limits!r}; choose one of {', '.join(LIMITS)}")
        if self.follow and not self.closed_loop:
            raise RequestError("driving a run needs an online allocator (online qp12, ...)")
        # (v0_kmh and mu: core's ranges, so the dashboard refuses what the solver would and nothing else)
        for name, lo, hi, lo_open, unit in (("v0_kmh", *V0_RANGE_KMH, False, "km/h"), ("mu", 0.0, MU_MAX, True, ""),
                                            ("ds_m", 0.1, 50.0, False, "m"), ("track_width_m", 1.0, 50.0, False, "m"),
                                            ("speed_scale", 1e-3, 1.2, False, "")):
            check_number(getattr(self, name), name, RequestError, lo=lo, hi=hi, lo_open=lo_open,
                         what=f"a number from {range_text(lo, hi, unit, lo_open)}")
        from core.control.reference import REAR_SLIP_RULES

        if self.rear_slip_rule not in REAR_SLIP_RULES:
            raise RequestError(f"unknown rear slip rule {self.rear_slip_rule!r}; choose one of {', '.join(REAR_SLIP_RULES)}")
        if self.plant not in CLOSED_LOOP_PLANTS:
            raise RequestError(f"unknown plant {self.plant!r}; choose one of {', '.join(CLOSED_LOOP_PLANTS)}")
        if self.controller not in CLOSED_LOOP_CONTROLLERS:
            raise RequestError(f"unknown controller {self.controller!r}; choose one of {', '.join(CLOSED_LOOP_CONTROLLERS)}")
        if self.energy not in ENERGY_MODES:
            raise RequestError(f"unknown energy mode {self.energy!r}; choose one of {', '.join(ENERGY_MODES)}")
        if self.energy != "off" and self.closed_loop:
            raise RequestError("the energy model and budget apply to minimum-time solves (optimal / causal), "
                               "not to closed-loop runs")
        lo, hi = ENERGY_RANGE_KWH
        if not isinstance(self.energy_kwh, (int, float)) or isinstance(self.energy_kwh, bool) \
                or not lo <= self.energy_kwh <= hi:
            raise RequestError(f"energy_kwh must lie in [{lo:g}, {hi:g}], got {self.energy_kwh!r}")
        if self.fault and not self.closed_loop:   # core.mintime.Scenario's own rules, without importing it
            from core.faultcheck import mintime_faults

            (fault,) = mintime_faults(self.fault, allocation=self.allocation, limits=self.limits,
                                      powertrain=self.powertrain, error=RequestError, limits_choice="Limits 'motors'")
            object.__setattr__(self, "fault", fault)   # normalised (RL:Lost -> rl:lost): one key, one label
        elif self.fault:
            from core.faults import FaultError, parse_fault

            try:
                fault = parse_fault(self.fault)
            except FaultError as exc:
                raise RequestError(f"fault: {exc}") from None
            if fault.kind == "derated" and self.limits != "motors":   # core.closedloop refuses it too
                raise RequestError(f"fault {fault.spec()}: a derating scales the motor limits, and the "
                                   f"{self.limits} limit set has none; choose Limits 'motors'")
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
        if self.energy != "budget":
            d.pop("energy_kwh")
        if self.energy == "off":  # requests without the energy model keep their keys
            d.pop("energy")
        return scenario_hash({"dashboard-request": d})

    @property
    def closed_loop(self) -> bool:
        """True for an online allocator (a closed-loop simulation, not a minimum-time solve)."""
        return self.allocation.startswith(ONLINE_PREFIX)

    @property
    def label(self) -> str:
        name = self.track_label or self.track
        # ("μ 1 motors" read as a count of motors; the run list adds "friction limits" to the others)
        lim = "" if self.limits == "friction" else f" · {self.limits} limits"
        if self.follow:
            alloc = self.allocation[len(ONLINE_PREFIX):]
            extra = ("" if self.plant == "design" else f" · {self.plant} plant") + \
                ("" if self.rear_slip_rule == "tyre" else f" · {self.rear_slip_rule} rear slip")
            return f"{self.follow_label or name} · driven by {alloc} at {self.speed_scale:g} × its speed{extra}"
        if self.closed_loop:   # the plant, a driver instead of the allocator and a fault tell runs apart
            ctl = self.allocation if self.controller == "sliding-mode" else self.controller
            extra = ("" if self.plant == "design" else f" · {self.plant} plant") + (f" · fault {self.fault}" if self.fault else "")
            return f"{name} · {ctl} · closed loop · {self.v0_kmh:g} km/h · μ {self.mu:g}{lim}{extra}"
        en = {"off": "", "account": " · energy", "budget": f" · ≤ {self.energy_kwh:g} kWh"}[self.energy]
        fault = f" · fault {self.fault}" if self.fault else ""
        return f"{name} · {self.powertrain} · {self.allocation} · {self.v0_kmh:g} km/h · μ {self.mu:g}{lim}{en}{fault}"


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
                    limits=req.limits, ds_m=req.ds_m, v0_kmh=req.v0_kmh, mu=req.mu, energy=req.energy == "account",
                    energy_kwh=req.energy_kwh if req.energy == "budget" else None,
                    faults=(req.fault,) if req.fault else ())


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
    """The :class:`core.closedloop.ClosedLoopScenario` of an ``online ...`` request.

    The point-mass speed profile plans with the scenario's default 0.6 g, or with the road's
    friction below mu = 0.6 (the GUI offers any mu core takes, (0, 2]; planning beyond the friction the
    controller expects is refused by :mod:`core.closedloop`)."""
    from core.closedloop import ClosedLoopScenario

    name = req.track.lower()
    accel = min(ClosedLoopScenario.accel_max_g, float(req.mu))
    return ClosedLoopScenario(
        track=req.track, allocator=req.allocation[len(ONLINE_PREFIX):], speed_kmh=req.v0_kmh,
        speed_profile="constant" if name == "dlc" else "point-mass", accel_max_g=accel,
        mu_true=req.mu, mu_estimate=req.mu,
        vehicle=CLOSED_LOOP_VEHICLE, limits=req.limits, plant=req.plant, controller=req.controller,
        faults=(req.fault,) if req.fault else (),
    )


def simulate(req: SolveRequest, *, progress: Callable[[Any], None], cancel: threading.Event) -> Trajectory:
    """Run an ``online ...`` request with :func:`core.closedloop.simulate` (safety paper section 6)."""
    from core.closedloop import simulate as run_closed_loop
    from core.track import load_track

    if req.follow:   # "Drive this run": the closed loop follows a minimum-time run (core.control.follow)
        from core.closedloop import follow_scenario
        from core.control import ReferenceOptions

        sc = follow_scenario(req.follow, req.speed_scale, allocator=req.allocation[len(ONLINE_PREFIX):], plant=req.plant,
                             reference=ReferenceOptions(policy="follow-beta", rear_slip_rule=req.rear_slip_rule))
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


# -----------------------------------------------------------------------------------------
# Studies (the Study tab): a sweep of one parameter, and the per-node sensitivity of a run
# -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepParameter:
    """A scenario parameter the Study tab can sweep, in the GUI's unit."""

    name: str
    """The study axis name (:mod:`core.study.spec`: a scenario field or ``vehicle.<field>``)."""
    label: str
    """What the GUI calls it."""
    unit: str
    """The GUI's unit (empty: none)."""
    si_per_unit: float
    """SI value of one GUI unit (1000 for kW -> W)."""
    lo: float
    """Smallest value the GUI accepts, in its unit."""
    hi: float
    """Largest value the GUI accepts, in its unit."""
    default: tuple[float, float]
    """The range offered first (from, to), in the GUI's unit."""
    needs_motors: bool = False
    """True for a motor limit: it only matters with the ``motors`` limit set."""
    lo_open: bool = False
    """``lo`` itself is refused (friction: above 0)."""

    @property
    def range_text(self) -> str:
        """The valid range in words, in the GUI's unit (``0 (excluded) to 2``)."""
        return range_text(self.lo, self.hi, self.unit, self.lo_open)

    def accepts(self, si_value: Any) -> bool:
        """Whether an SI value lies in the range (to 1e-9 of an end, for the unit conversion)."""
        lo, hi, tol = self.lo * self.si_per_unit, self.hi * self.si_per_unit, 1e-9
        try:
            check_number(si_value, self.name, RequestError, lo=lo if self.lo_open else lo - tol, hi=hi + tol,
                         lo_open=self.lo_open)
        except RequestError:
            return False
        return True

    def text(self, si_value: float) -> str:
        """``0.8`` / ``120 km/h`` / ``36 kW`` of an SI value."""
        v = float(si_value) / self.si_per_unit
        return f"{v:.4g} {self.unit}".rstrip()


SWEEP_PARAMETERS: dict[str, SweepParameter] = {p.name: p for p in (
    SweepParameter("mu", "Friction μ", "", 1.0, 0.0, MU_MAX, (0.6, 1.2), lo_open=True),
    SweepParameter("v0_kmh", "Entry speed", "km/h", 1.0, *V0_RANGE_KMH, (60.0, 120.0)),
    SweepParameter("vehicle.mass_kg", "Mass", "kg", 1.0, 300.0, 5000.0, (900.0, 1300.0)),
    SweepParameter("vehicle.motor_power_max_w", "Motor power (each)", "kW", 1000.0, 1.0, 300.0, (20.0, 60.0),
                   needs_motors=True),
    SweepParameter("vehicle.motor_torque_max_nm", "Motor torque (each)", "N m", 1.0, 50.0, 3000.0, (400.0, 1000.0),
                   needs_motors=True),
)}
"""What the Study tab sweeps (the study axis names of ``torquelab study``)."""
MAX_SWEEP_CASES = 25
"""More cases than this in one dashboard sweep is refused (``torquelab study run`` has no such limit)."""
SWEEP_CONTINUATIONS = ("check", "warm", "cold")
"""``core.study.spec.CONTINUATIONS`` (listed here so the dashboard process need not import core.study)."""


def sweep_values(parameter: str, lo: float, hi: float, n: int) -> tuple[float, ...]:
    """``n`` evenly spaced SI values from ``lo`` to ``hi`` (GUI units), rounded to 6 significant digits."""
    p = SWEEP_PARAMETERS.get(parameter)
    if p is None:
        raise RequestError(f"unknown sweep parameter {parameter!r}; choose one of {', '.join(SWEEP_PARAMETERS)}")
    if not isinstance(n, int) or isinstance(n, bool) or not 2 <= n <= MAX_SWEEP_CASES:
        raise RequestError(f"number of cases must be a whole number from 2 to {MAX_SWEEP_CASES}, got {n!r}")
    if lo == hi:
        raise RequestError(f"{p.label}: from and to are both {lo:g}; give a range")
    vals = [lo + (hi - lo) * k / (n - 1) for k in range(n)]
    return tuple(float(f"{v * p.si_per_unit:.6g}") for v in vals)


@dataclass(frozen=True)
class StudyRequest:
    """A one-parameter sweep around the Scenario tab's settings (a :class:`core.study.spec.Study`)."""

    base: SolveRequest
    """The scenario every case shares (a minimum-time request)."""
    parameter: str
    """The swept axis, a key of :data:`SWEEP_PARAMETERS`."""
    values: tuple[float, ...]
    """Its values, SI (the study's axis values)."""
    continuation: str = "check"
    """``check`` (warm start and cold start, the faster kept), ``warm`` or ``cold``."""
    out: str = ""
    """The study directory (results.csv, runs/); the dashboard sets it from :attr:`key`."""

    kind = "study"
    closed_loop = False

    def __post_init__(self) -> None:
        if isinstance(self.base, dict):
            object.__setattr__(self, "base", SolveRequest.from_dict(self.base))
        object.__setattr__(self, "values", tuple(self.values))
        p = SWEEP_PARAMETERS.get(self.parameter)
        if p is None:
            raise RequestError(f"unknown sweep parameter {self.parameter!r}; choose one of {', '.join(SWEEP_PARAMETERS)}")
        b = self.base
        if b.closed_loop:
            raise RequestError("a sweep runs minimum-time solves: choose the allocation optimal or causal")
        if b.track.lower().endswith((".geojson", ".json")):
            raise RequestError("a sweep of a GeoJSON upload is not supported: upload the track as a TUM CSV")
        if p.needs_motors and b.limits != "motors":
            raise RequestError(f"{p.label} only matters with the motor limits: choose Limits = motors")
        if self.continuation not in SWEEP_CONTINUATIONS:
            raise RequestError(f"continuation must be one of {', '.join(SWEEP_CONTINUATIONS)}, got {self.continuation!r}")
        if not 2 <= len(self.values) <= MAX_SWEEP_CASES:
            raise RequestError(f"a sweep has 2 to {MAX_SWEEP_CASES} cases, got {len(self.values)}")
        for v in self.values:
            if not p.accepts(v):
                raise RequestError(f"{p.label}: {v!r} refused, valid range {p.range_text}")
        if len(set(self.values)) != len(self.values):
            raise RequestError(f"{p.label}: a value is given twice")

    @property
    def sweep(self) -> SweepParameter:
        return SWEEP_PARAMETERS[self.parameter]

    def to_dict(self) -> dict[str, Any]:
        return {"base": self.base.to_dict(), "parameter": self.parameter, "values": list(self.values),
                "continuation": self.continuation, "out": self.out}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StudyRequest:
        return cls(base=SolveRequest.from_dict(d["base"]), parameter=d["parameter"], values=tuple(d["values"]),
                   continuation=d.get("continuation", "check"), out=d.get("out", ""))

    @property
    def key(self) -> str:
        """Hash of the sweep (the same sweep resumes in the same directory)."""
        d = self.to_dict()
        d.pop("out")
        d["base"] = {k: v for k, v in d["base"].items() if k not in ("track_label", "follow_label")}
        return scenario_hash({"dashboard-study": d})

    @property
    def label(self) -> str:
        b, p = self.base, self.sweep
        name = b.track_label or b.track
        fault = f" · fault {b.fault}" if b.fault else ""
        return (f"{name} · {b.powertrain} · {b.allocation}{fault} · sweep {p.label} {p.text(min(self.values))} to "
                f"{p.text(max(self.values))} ({len(self.values)} cases)")


def study_of(req: StudyRequest):
    """The :class:`core.study.spec.Study` of a sweep request: the base request's fields, one axis."""
    from core.study.spec import Axis, Study

    b = req.base
    base = {"track": b.track, "vehicle": b.vehicle, "powertrain": b.powertrain, "allocation": b.allocation,
            "limits": b.limits, "ds_m": b.ds_m, "v0_kmh": b.v0_kmh, "mu": b.mu}
    if b.energy == "account":  # the Scenario tab's energy model (SolveRequest.energy), as scenario_for
        base["energy"] = True
    elif b.energy == "budget":
        base["energy_kwh"] = b.energy_kwh
    if b.fault:  # a minimum-time fault (the Scenario tab's Motor fault) holds in every case
        base["faults"] = (b.fault,)
    base.pop(req.parameter, None)
    return Study(name=f"dashboard-{req.parameter}", base=tuple(base.items()),
                 axes=(Axis(req.parameter, tuple(req.values)),), continuation=req.continuation,
                 description=f"dashboard sweep: {req.label}")


@dataclass(frozen=True)
class StudyProgressReport:
    """The running case's solver progress, shaped like :class:`core.mintime.SolveProgress`."""

    stage: str
    iteration: int
    objective: float
    infeasibility: float
    fraction: float
    objective_unit: str = "s"
    """The case's objective unit (``SolveProgress.objective_unit``)."""


def run_study(request: dict[str, Any] | StudyRequest, *, progress: Callable[[Any], None], cancel: threading.Event,
              on_case: Callable[[dict], None], max_case_wall_s: float = MAX_WALL_S) -> dict[str, Any]:
    """Run a sweep with :func:`core.study.run.run_study` in this process (the serial executor).

    ``on_case(row)`` gets each results-table row: the rows already in the directory first (a
    resumed sweep), then each case as it finishes. ``progress`` gets the running case's IPOPT
    iterations (stage ``case k of n``, fraction of the whole sweep). Returns ``path`` (the study
    directory), ``status`` (``done`` or ``cancelled``) and ``message`` (``3 of 3 cases solved``).
    """
    from core.study.run import TABLE_NAME
    from core.study.run import run_study as core_run_study
    from core.study.table import TableError, read_table

    req = request if isinstance(request, StudyRequest) else StudyRequest.from_dict(request)
    if not req.out:
        raise RequestError("a sweep needs its directory (StudyRequest.out)")
    study = study_of(req)
    state = {"done": 0, "total": len(req.values)}

    def on_progress(p) -> None:
        state["done"], state["total"] = p.done, p.total
        if p.last is None:  # the first report: the rows a previous run of this sweep left
            try:
                for row in read_table(f"{req.out}/{TABLE_NAME}")[1]:
                    on_case(row)
            except TableError:
                pass
        else:
            on_case(p.last)

    def on_case_progress(p) -> None:
        n, k = state["total"], min(state["done"] + 1, state["total"])
        frac = getattr(p, "fraction", float("nan"))
        frac = float(frac) if frac == frac else 0.0
        progress(StudyProgressReport(f"case {k} of {n}", int(getattr(p, "iteration", 0)),
                                     float(getattr(p, "objective", float("nan"))),
                                     float(getattr(p, "infeasibility", float("nan"))),
                                     (state["done"] + min(max(frac, 0.0), 1.0)) / max(n, 1),
                                     str(getattr(p, "objective_unit", "s"))))

    res = core_run_study(study, req.out, executor="serial", progress=on_progress, cancel=cancel,
                         case_progress=on_case_progress, max_case_wall_s=max_case_wall_s)
    if res.cancelled:
        return {"path": str(res.directory), "status": "cancelled", "message": f"{res.n_ok + res.n_failed} of "
                f"{res.n_cases} cases done before the cancel"}
    return {"path": str(res.directory), "status": "done",
            "message": f"{res.n_ok} of {res.n_cases} cases solved" + (f", {res.n_failed} not" if res.n_failed else "")}


@dataclass(frozen=True)
class SensitivityRequest:
    """Where on the road the shown run's time is won or lost (:mod:`core.study.sensitivity`)."""

    run: str
    """The run's Trajectory file (the dashboard saves the shown run there)."""
    label: str = ""
    """Display name of the run."""

    kind = "sensitivity"
    closed_loop = False

    def to_dict(self) -> dict[str, Any]:
        return {"run": self.run, "label": self.label}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SensitivityRequest:
        return cls(run=str(d["run"]), label=str(d.get("label", "")))

    @property
    def key(self) -> str:
        return scenario_hash({"dashboard-sensitivity": self.run})

    @property
    def label_text(self) -> str:
        return f"sensitivity of {self.label or self.run}"


SENSITIVITY_PARAMETERS = ("mu", "vehicle.mass_kg")
"""Global derivatives shown with the per-node split (motor power too under the motor limits)."""


def scenario_of_run(traj: Trajectory):
    """The :class:`core.mintime.Scenario` a minimum-time run was solved for, rebuilt from its
    stored description (its hash must equal the run's, else :class:`RequestError`)."""
    from core.mintime import Scenario, SolveOptions

    sc = dict(traj.scenario or {})
    if sc.get("kind") != "mintime":
        raise RequestError("the sensitivity needs a minimum-time run (not a closed-loop run)")
    if not isinstance(sc.get("track"), str):
        raise RequestError("the sensitivity needs a run on a named track or a CSV file (not a GeoJSON upload)")
    if "energy" in sc:
        raise RequestError("the sensitivity of an energy-model run is not offered here (torquelab sensitivity)")
    opts = dict(sc.get("options") or {})
    known = {f.name for f in dataclasses.fields(SolveOptions)}
    opts = {k: (tuple(tuple(x) for x in v) if k == "ipopt" else tuple(v) if isinstance(v, list) else v)
            for k, v in opts.items() if k in known}
    vehicle = sc.get("vehicle")
    scenario = Scenario(track=sc["track"], vehicle=vehicle if isinstance(vehicle, str) else traj.vehicle(),
                        powertrain=sc.get("powertrain", "4wim-2ws"), allocation=sc.get("allocation", "optimal"),
                        limits=sc.get("limits", "friction"), ds_m=float(sc.get("ds_m", 5.0)),
                        scheme=sc.get("scheme", "euler"), v0_kmh=sc.get("v0_kmh"), mu=sc.get("mu"),
                        closed=sc.get("closed"), end=sc.get("end", "free"), run_in_m=float(sc.get("run_in_m", 0.0)),
                        options=SolveOptions(**opts), faults=tuple(sc.get("faults", ())))
    if scenario_hash(scenario.to_dict()) != scenario_hash(sc):
        raise RequestError("this run's scenario cannot be rebuilt exactly (made by another version?)")
    return scenario


def run_sensitivity(request: dict[str, Any] | SensitivityRequest, *, out: str, progress: Callable[[Any], None],
                    cancel: threading.Event) -> Trajectory:
    """Solve the run's scenario again from the run (warm start) and return it with the channels of
    ``torquelab sensitivity --out``: ``time_density_spm`` (dt/ds) and ``d_time_d_mu_local`` (the
    per-node split of d time / d mu), and ``stats.extra["sensitivity"]`` (the global derivatives)."""
    from core.study.sensitivity import sensitivities

    req = request if isinstance(request, SensitivityRequest) else SensitivityRequest.from_dict(request)
    run_traj = Trajectory.load(req.run)
    scenario = scenario_of_run(run_traj)
    params = list(SENSITIVITY_PARAMETERS) + (["vehicle.motor_power_max_w"] if scenario.limits == "motors" else [])
    res = sensitivities(scenario, params, warm_start=run_traj, max_wall_s=MAX_WALL_S, progress=progress, cancel=cancel)
    traj = res.trajectory
    if res.status not in ("solved", "acceptable"):
        return dataclasses.replace(traj, label=run_traj.label)
    samples = {**traj.samples, "time_density_spm": res.time_density_spm, "d_time_d_mu_local": res.d_time_d_mu_local}
    extra = {**traj.stats.extra, "sensitivity": {**res.to_dict(), "run_time_s": run_traj.duration_s}}
    return Trajectory(samples=samples, scenario=traj.scenario, stats=dataclasses.replace(traj.stats, extra=extra),
                      label=run_traj.label)
