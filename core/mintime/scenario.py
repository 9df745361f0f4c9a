"""What to solve: :class:`Scenario` (the manoeuvre) and :class:`SolveOptions` (how).

Both are frozen dataclasses; :meth:`Scenario.to_dict` is the JSON-able description stored in
every :class:`~core.trajectory.Trajectory` and hashed (``core.trajectory.scenario_hash``) to
name the cache entry.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from core.params import MU_MAX, V0_RANGE_KMH, VehicleParams, load_vehicle
from core.powertrain import LIMIT_SETS, POWERTRAINS, Powertrain, get_powertrain
from core.track import Track, load_track
from core.validation import check_positive, is_number, is_positive

FORMULATION_VERSION = 1
"""Bumped whenever the transcription changes what it solves (its feasible set, its objective, so its
optima), so cached results of older code are not reused. Not bumped for a change of form alone,
such as dropping rows without bounds (docs/pitfalls.md "Unbounded rows"): a result of the older
code is a solution of the same NLP."""

ALLOCATIONS = ("optimal", "causal")
"""``optimal``: wheel torques free (mintime Section 3); ``causal``: torques follow eq (22)."""
SCHEMES = ("euler", "trapezoidal")
"""``euler``: forward Euler as in the paper (Section 3.3); ``trapezoidal``: second order."""
SUPPORTED_POWERTRAINS = ("4wim-2ws", "4wim-4ws", "axle-diff")
"""Powertrains of mintime Remark 5.1 that the minimum-time problem accepts."""
CAUSAL_STARTS = ("from-optimal", "from-guess", "continuation")
"""Starts of the causal problem (:attr:`SolveOptions.causal_starts`)."""


class MinTimeError(ValueError):
    """A scenario the minimum-time problem cannot be built for (one-line message)."""


@dataclass(frozen=True)
class SolveOptions:
    """How the minimum-time problem is transcribed and solved (defaults are the project's)."""

    tol: float = 1e-6
    """IPOPT ``tol`` (scaled NLP error)."""
    acceptable_tol: float = 1e-4
    """IPOPT ``acceptable_tol``; a stop there is reported as ``acceptable``."""
    max_iter: int = 1500
    """IPOPT iteration limit per start (a start that hits it is ``failed``)."""
    road_margin_m: float = 0.0
    """Kept between the CoG and each road edge, m. 0 is the paper's eq (19) (the CoG may reach
    the edge); half the car width (0.8 m) keeps the whole car on the road."""
    min_turn_clearance: float = 0.1
    """Lower bound on 1 - n kappa (the inner road edge may reach the centre of curvature on
    Norisring's hairpins; docs/pitfalls.md "Norisring"): |n| <= 0.9 R on the inside of a bend."""
    slip_bound: float = 0.4
    """|kappa_i| <= slip_bound (the force peaks at |sigma| = 0.21 for Table A1's B, C)."""
    smoothing_weight: float = 0.1
    """Weight w of the penalty on input changes along the road, added to the manoeuvre time:
    w / L * sum_k ds [((delta_{k+1} - delta_k)/(0.02 ds))^2 + sum_i ((kappa_{i,k+1} - kappa_{i,k})/(0.01 ds))^2 / 4],
    in seconds (a steer rate of 0.02 rad/m or a slip rate of 0.01 1/m held over the whole road
    costs w). It removes the flat directions of the torque split and of the steering: on
    Norisring at 3 m IPOPT needs 96 iterations instead of 187 (55 at w = 0.3) for a lap 0.015 %
    longer; the hairpin at 5 m gets 0.11 % longer (0.3 % at w = 0.3, mostly from the slip
    term). 0 gives the paper's pure minimum time."""
    guess_mu_scales: tuple[float, ...] = (1.0, 0.85)
    """Point-mass initial guesses at these fractions of mu are tried in turn (docs/pitfalls.md
    "Several starts"); ``keep_best`` decides whether all are solved or only until one solves."""
    keep_best: bool = False
    """Solve every start and keep the fastest solved one (slower, more robust); otherwise stop
    at the first start that solves."""
    causal_starts: tuple[str, ...] = ("from-optimal", "from-guess")
    """Starts of the causal problem; the fastest solved end point is kept (the causal NLP has
    many local optima, docs/pitfalls.md "The causal rule"). ``from-optimal``: the optimal-allocation
    solution of the same scenario; ``from-guess``: the point-mass guess; ``continuation``: the
    point-mass guess, then the gamma0 regularisation eps lowered along
    ``gamma0_continuation`` to ``gamma0_eps``, each stage warm-started. A start that fails at
    ``gamma0_eps`` directly is retried by continuation."""
    gamma0_eps: float = 0.25
    """Half-width of the smooth passage of gamma0 through its pole in the causal rule the
    result obeys (``core.causal.GAMMA0_EPS``)."""
    gamma0_continuation: tuple[float, ...] = (1.0, 0.5)
    """The larger eps values a ``continuation`` start (or a retry) passes through first."""
    symbolics: Literal["blocks", "sx"] = "blocks"
    """``blocks``: derivatives of the node and step functions assembled per block
    (``core.mintime.blocks``, fast to build and to evaluate); ``sx``: one flat SX graph that
    CasADi differentiates whole (a cross-check; slow to build on long tracks)."""
    print_level: int = 0
    """IPOPT print level (0 silent, 5 verbose)."""
    ipopt: tuple[tuple[str, Any], ...] = ()
    """Extra IPOPT options as (name, value) pairs, e.g. ``(("mu_strategy", "monotone"),)``."""

    def __post_init__(self) -> None:
        for name in ("tol", "acceptable_tol", "slip_bound"):
            check_positive(getattr(self, name), f"options.{name}", MinTimeError)
        if not (isinstance(self.max_iter, int) and self.max_iter > 0):
            raise MinTimeError(f"options.max_iter must be a positive integer, got {self.max_iter!r}")
        if not (0 < self.min_turn_clearance < 1):
            raise MinTimeError(f"options.min_turn_clearance must lie in (0, 1), got {self.min_turn_clearance!r}")
        if self.road_margin_m < 0 or self.smoothing_weight < 0:
            raise MinTimeError("options.road_margin_m and options.smoothing_weight must be >= 0")
        if not self.guess_mu_scales or not all(0 < m <= 1.5 for m in self.guess_mu_scales):
            raise MinTimeError(f"options.guess_mu_scales must be fractions in (0, 1.5], got {self.guess_mu_scales!r}")
        bad = [s for s in self.causal_starts if s not in CAUSAL_STARTS]
        if bad or not self.causal_starts:
            raise MinTimeError(f"options.causal_starts: unknown start {bad!r}; use {', '.join(CAUSAL_STARTS)}")
        if not (self.gamma0_eps > 0 and all(e > self.gamma0_eps for e in self.gamma0_continuation)):
            raise MinTimeError("options.gamma0_eps must be positive and below every gamma0_continuation value")


@dataclass(frozen=True)
class Scenario:
    """A minimum-time manoeuvre (mintime eq 20) and the grid it is solved on.

    Examples
    --------
    >>> Scenario(track="hairpin", v0_kmh=100.0)                          # Section 5.1
    >>> Scenario(track="norisring", ds_m=3.0)                            # a closed lap
    >>> Scenario(track="hairpin", allocation="causal", limits="motors")
    """

    track: str | Track = "hairpin"
    """A track name for ``core.track.load_track`` (or a file path), or a :class:`Track`."""
    vehicle: str | VehicleParams = "mintime2014"
    """A vehicle preset name or TOML path, or :class:`VehicleParams`."""
    powertrain: Literal["4wim-2ws", "4wim-4ws", "axle-diff"] = "4wim-2ws"
    """Powertrain (``core.powertrain``), one of :data:`SUPPORTED_POWERTRAINS`."""
    allocation: Literal["optimal", "causal"] = "optimal"
    """Torque allocation, one of :data:`ALLOCATIONS`."""
    limits: Literal["friction", "motors"] = "friction"
    """Limit set (``core.powertrain.limit_set``): tyres only, or 777 N m / 36 kW per motor too (with
    the energy model the battery's discharge and charge power limits apply in either)."""
    ds_m: float = 5.0
    """Requested step along the centre line, m (adjusted so the steps divide the length)."""
    scheme: Literal["euler", "trapezoidal"] = "euler"
    """Transcription, one of :data:`SCHEMES`."""
    v0_kmh: float | None = 100.0
    """Open manoeuvres: speed at the start, km/h (heading along the road, no side slip or yaw
    rate, on the centre line); ``None`` leaves the initial speed free. Ignored for closed laps."""
    mu: float | None = None
    """Peak friction coefficient; ``None`` takes the vehicle's ``mu_max``."""
    closed: bool | None = None
    """Periodic lap (end state = start state) or open manoeuvre (given start, end on the last
    wayline); ``None`` follows the track (``Track.closed``)."""
    end: Literal["free", "centre"] = "free"
    """Open manoeuvres: ``free`` ends anywhere on the last wayline; ``centre`` ends on the
    centre line heading along the road (a fixed final point p_f as in eq 20)."""
    run_in_m: float = 0.0
    """Open manoeuvres on a segment of a loop (``monaco-last900``): distance of the loop solved
    before the segment but not timed, so the entry speed is the car's own (docs/pitfalls.md "Monaco
    entry speed"). The result covers the segment only."""
    options: SolveOptions = field(default_factory=SolveOptions)
    """How to solve (tolerances, starts, continuation)."""
    # -- energy (core.energy; the vehicle's [energy] section) --------------------------------
    energy: bool = False
    """Solve with the energy model (friction brakes, regeneration, battery limits and the
    battery energy along s) even without a budget; implied by :attr:`energy_kwh` and :attr:`time_s`."""
    energy_kwh: float | None = None
    """Energy budget: minimum time with at most this net battery energy over the manoeuvre (a lap,
    or the timed segment), kWh."""
    time_s: float | None = None
    """Minimum battery energy with a manoeuvre time of at most this, s (instead of minimum time)."""
    faults: tuple[str, ...] = ()
    """Motor faults for the whole run, ``WHEEL:lost`` or ``WHEEL:derated:F`` (:mod:`core.faults`): the
    wheel's motor torque and power limits times 0 or F (its friction brake still works). Needs the
    ``motors`` limit set, a wheel-motor powertrain and the optimal allocation (the causal rule has no
    redistribution for a faulty motor)."""

    def __post_init__(self) -> None:
        if self.powertrain not in SUPPORTED_POWERTRAINS:
            if self.powertrain in POWERTRAINS:
                raise MinTimeError(f"powertrain {self.powertrain!r} is not supported by the minimum-time problem; "
                                   f"choose one of: {', '.join(SUPPORTED_POWERTRAINS)}")
            raise MinTimeError(f"unknown powertrain {self.powertrain!r}; choose one of: {', '.join(SUPPORTED_POWERTRAINS)}")
        if self.allocation not in ALLOCATIONS:
            raise MinTimeError(f"unknown allocation {self.allocation!r}; choose one of: {', '.join(ALLOCATIONS)}")
        if self.limits not in LIMIT_SETS:
            raise MinTimeError(f"unknown limit set {self.limits!r}; choose one of: {', '.join(LIMIT_SETS)}")
        if self.scheme not in SCHEMES:
            raise MinTimeError(f"unknown scheme {self.scheme!r}; choose one of: {', '.join(SCHEMES)}")
        if not is_positive(self.ds_m):
            raise MinTimeError(f"ds_m must be a positive number, got {self.ds_m!r}")
        lo, hi = V0_RANGE_KMH
        if self.v0_kmh is not None and not (is_number(self.v0_kmh) and lo <= self.v0_kmh <= hi):
            raise MinTimeError(f"v0_kmh must lie in [{lo:g}, {hi:g}] km/h or be None, got {self.v0_kmh!r}")
        if self.mu is not None and not (is_number(self.mu) and 0 < self.mu <= MU_MAX):
            raise MinTimeError(f"mu must lie in (0, {MU_MAX:g}], got {self.mu!r}")
        if self.end not in ("free", "centre"):
            raise MinTimeError(f"unknown end condition {self.end!r}; choose free or centre")
        if not (is_number(self.run_in_m) and self.run_in_m >= 0):
            raise MinTimeError(f"run_in_m must be >= 0, got {self.run_in_m!r}")
        if not isinstance(self.options, SolveOptions):
            raise MinTimeError("options must be a SolveOptions")
        if not isinstance(self.energy, bool):
            raise MinTimeError(f"energy must be True or False, got {self.energy!r}")
        if self.energy_kwh is not None and not is_positive(self.energy_kwh):
            raise MinTimeError(f"energy budget must be a positive number of kWh, got {self.energy_kwh!r}")
        if self.time_s is not None and not is_positive(self.time_s):
            raise MinTimeError(f"time bound must be a positive number of seconds, got {self.time_s!r}")
        if self.energy_kwh is not None and self.time_s is not None:
            raise MinTimeError("give an energy budget (minimum time) or a time bound (minimum energy), not both")
        if isinstance(self.faults, (str, list)):
            object.__setattr__(self, "faults", (self.faults,) if isinstance(self.faults, str) else tuple(self.faults))
        if self.faults:  # (the rules are core.faultcheck's, shared with the dashboard's request check)
            from ..faultcheck import mintime_faults

            object.__setattr__(self, "faults", mintime_faults(self.faults, allocation=self.allocation, limits=self.limits,
                                                              powertrain=self.powertrain, error=MinTimeError))

    @property
    def wheel_drive_scale(self) -> tuple[float, float, float, float]:
        """Factor on each wheel motor's torque and power limits (fl, fr, rl, rr) from :attr:`faults`."""
        from ..faults import parse_fault

        scale = [1.0, 1.0, 1.0, 1.0]
        for f in self.faults:
            m = parse_fault(f, need_time=False)
            scale[m.index] = m.drive_scale
        return tuple(scale)

    @property
    def energy_active(self) -> bool:
        """True when the energy model is part of the problem."""
        return self.energy or self.energy_kwh is not None or self.time_s is not None

    @property
    def objective(self) -> str:
        """``time`` (minimum time, the paper's eq 21) or ``energy`` (minimum energy for :attr:`time_s`)."""
        return "energy" if self.time_s is not None else "time"

    # -- resolved objects ---------------------------------------------------------------------
    def replace(self, **changes) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def vehicle_params(self) -> VehicleParams:
        """The vehicle, with ``mu_max`` replaced by :attr:`mu` when given."""
        p = self.vehicle if isinstance(self.vehicle, VehicleParams) else load_vehicle(self.vehicle)
        return p if self.mu is None else p.replace(mu_max=float(self.mu))

    def powertrain_obj(self) -> Powertrain:
        return get_powertrain(self.powertrain)

    def track_obj(self) -> Track:
        """The track as given (not cut for the run-in)."""
        return self.track if isinstance(self.track, Track) else load_track(self.track)

    @property
    def track_name(self) -> str:
        return self.track.name if isinstance(self.track, Track) else str(self.track)

    def is_closed(self) -> bool:
        return self.track_obj().closed if self.closed is None else bool(self.closed)

    def label(self) -> str:
        """A short human label, e.g. ``hairpin 4wim-2ws optimal friction`` (``, <= 1.2 kWh`` with a
        budget, ``, min energy in 9.5 s`` with a time bound, ``, energy`` with the energy model alone:
        its battery power limits apply, so it is another run than the one without)."""
        text = f"{self.track_name} {self.powertrain} {self.allocation} {self.limits}"
        if self.energy_kwh is not None:
            text += f", <= {self.energy_kwh:g} kWh"
        elif self.time_s is not None:
            text += f", min energy in {self.time_s:g} s"
        elif self.energy:
            text += ", energy"
        if self.faults:
            text += ", fault " + " ".join(self.faults)
        return text

    def to_dict(self) -> dict[str, Any]:
        """The JSON-able description (stored with results, hashed for the cache)."""
        if isinstance(self.track, Track):
            t = self.track
            h = hashlib.sha256()
            for a in (t.s_m, t.x_m, t.y_m, t.heading_rad, t.curvature_1pm, t.width_left_m, t.width_right_m):
                h.update(np.ascontiguousarray(a, dtype=float).tobytes())
            track: Any = {"name": t.name, "closed": t.closed, "length_m": t.length_m, "sha256": h.hexdigest()[:16]}
        else:
            track = str(self.track)
        vehicle = self.vehicle.to_dict() if isinstance(self.vehicle, VehicleParams) else str(self.vehicle)
        opts = dataclasses.asdict(self.options)
        opts["ipopt"] = [list(kv) for kv in self.options.ipopt]
        opts.pop("print_level")
        out = {
            "kind": "mintime", "formulation": FORMULATION_VERSION, "track": track, "vehicle": vehicle,
            "powertrain": self.powertrain, "allocation": self.allocation, "limits": self.limits,
            "ds_m": float(self.ds_m), "scheme": self.scheme,
            "v0_kmh": None if self.v0_kmh is None else float(self.v0_kmh),
            "mu": None if self.mu is None else float(self.mu), "closed": self.closed,
            "end": self.end, "run_in_m": float(self.run_in_m), "options": opts,
        }
        if self.faults:
            out["faults"] = list(self.faults)
        # A track or vehicle given as a file path: the file's content is part of the scenario, so an
        # edited file (or the same relative path from another directory) never reuses a stale result.
        files = {key: digest for key, value in (("track", self.track), ("vehicle", self.vehicle))
                 if (digest := _file_sha256(value, _FILE_SUFFIXES[key])) is not None}
        if files:
            out["file_sha256"] = files
        if self.energy_active:  # only then: a scenario without energy hashes as before
            out["energy"] = {"objective": self.objective,
                             "budget_kwh": None if self.energy_kwh is None else float(self.energy_kwh),
                             "time_s": None if self.time_s is None else float(self.time_s)}
        return out


_FILE_SUFFIXES = {"track": (".csv", ".geojson", ".json"), "vehicle": (".toml",)}


def _file_sha256(value: Any, suffixes: tuple[str, ...]) -> str | None:
    """First 16 hex digits of the SHA-256 of a track or vehicle file named by ``value``, else None."""
    if not isinstance(value, str) or not value.lower().endswith(suffixes):
        return None
    try:
        return hashlib.sha256(Path(value).read_bytes()).hexdigest()[:16]
    except OSError:
        return None  # a missing file is reported by the loader with its own message

