"""Finished runs, keyed by :func:`core.trajectory.scenario_hash`, shared by every browser.

Each :class:`Run` keeps what switching to it needs ready-made: the Trajectory, its track
(for the road ribbon), the playback arrays and, per comparison run, the plotly figures
serialised once. Runs are also written to a cache directory so a restarted server lists them
again.
"""
from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app import carmesh, plots
from app.dashboard.solvejob import SolveRequest
from app.outcome import Outcome, outcome_of
from app.scene import PlaybackData
from core.trajectory import Trajectory, TrajectoryError, scenario_hash

log = logging.getLogger(__name__)

DEFAULT_POWERTRAIN = "4wim-2ws"
"""``core.mintime.Scenario``'s default powertrain (the paper's 4WIM+2WS): short names leave it out
(a test checks it is the Scenario's; core.mintime is imported lazily, it pulls in CasADi)."""
PLOT_CONFIG = {"displaylogo": False}


@dataclass
class Run:
    """A finished run and its display caches."""

    key: str
    traj: Trajectory
    track: Any = None
    """The :class:`core.track.Track` driven (None if it cannot be resolved)."""
    request: SolveRequest | None = None
    index: int = 0
    """Order of arrival (1, 2, ...), shown in the run list."""
    origin: str = ""
    """``example`` (bundled), ``loaded`` (``serve --example FILE|DIR``), ``solved``, ``cache``, ``study``."""
    _data: PlaybackData | None = None
    _figures: dict[tuple, dict[str, tuple[Any, str]]] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _outcome: Outcome | None = None

    @property
    def outcome(self) -> Outcome:
        """How the run ended (:func:`app.outcome.outcome_of`); only a completed run has a time."""
        if self._outcome is None:
            self._outcome = outcome_of(self.traj)
        return self._outcome

    @property
    def title(self) -> str:
        """The run's entry in the GUI's run lists (unique): the time only if it completed,
        else its outcome badge."""
        o = self.outcome
        tail = f"{self.traj.duration_s:.2f} s" if o.completed else o.badge
        return f"#{self.index} {self.name} · {tail}"

    @property
    def name(self) -> str:
        """The label plus the grid step and the limit set (runs at different steps differ)."""
        base = self.request.label if self.request is not None else (self.traj.label or self.key)
        sc = self.traj.scenario or {}
        extra = []
        if sc.get("kind") == "mintime" and isinstance(sc.get("ds_m"), (int, float)) and "ds " not in base:
            extra.append(f"ds {float(sc['ds_m']):g} m")
        lim = sc.get("limits")
        if isinstance(lim, str) and "limits" not in base:
            extra.append(f"{lim} limits")
        return " · ".join([base] + extra)

    @property
    def short(self) -> str:
        """``#3 causal``: the run's number and allocation, for sentences; a minimum-time run of
        another powertrain than the default 4WIM+2WS names it (``#4 axle-diff optimal``): a run
        family has several, and "#4 optimal is 0.3 s slower than #2 optimal" hid that #4 had
        axle motors. A minimum-time run with motor faults names them (``#5 optimal (fault rl:lost)``):
        "#5 optimal is 0.4 s slower than #1 optimal" did not say why."""
        sc = self.traj.scenario or {}
        alloc = sc.get("allocation") or sc.get("allocator") or ""
        if sc.get("kind") == "closedloop" and alloc:   # a driver-2ws run has no allocator: it names the driver
            alloc = "driver-2ws" if sc.get("controller") == "driver-2ws" else f"online {alloc}"
        pt = sc.get("powertrain")
        if sc.get("kind") == "mintime" and isinstance(pt, str) and pt != DEFAULT_POWERTRAIN:
            alloc = f"{pt} {alloc}"
        faults = sc.get("faults")
        if sc.get("kind") == "mintime" and isinstance(faults, list) and faults:
            alloc = f"{alloc} (fault {' '.join(str(f) for f in faults)})"
        return f"#{self.index} {alloc}".strip()

    @property
    def energy_kwh(self) -> float | None:
        """The net battery energy the run used (``stats.extra["energy_kwh"]``, kWh); None without
        the energy model or a finite figure."""
        st = self.traj.stats
        e = (st.extra or {}).get("energy_kwh") if st is not None else None
        return float(e) if isinstance(e, (int, float)) and math.isfinite(e) else None

    @property
    def conditions(self) -> dict[str, str]:
        """What the run's time depends on besides the car and its allocation, in words: the entry
        speed (open roads; a closed-loop run's speed), the friction μ, the energy model (its
        battery power limits), an energy budget or a time bound, the speed scale of a driven optimum. Runs are ranked together, and compared as
        times without a caveat, only under the same conditions."""
        sc = self.traj.scenario or {}
        num = (int, float)
        out: dict[str, str] = {}
        if sc.get("kind") == "closedloop":
            if sc.get("follow"):
                if isinstance(sc.get("speed_scale"), num):
                    out["speed"] = f"{float(sc['speed_scale']):g} × the optimum's"
            elif isinstance(sc.get("speed_kmh"), num):  # it enters at the speed it holds
                out["entry speed"] = f"{float(sc['speed_kmh']):g} km/h"
            mu = sc.get("mu_true")
        else:
            if not getattr(self.track, "closed", False) and isinstance(sc.get("v0_kmh"), num):
                out["entry speed"] = f"{float(sc['v0_kmh']):g} km/h"
            mu = sc.get("mu")
            if not isinstance(mu, num):  # the vehicle's own
                mu = getattr(self.traj.vehicle(), "mu_max", None)
        if isinstance(mu, num):
            out["μ"] = f"{float(mu):g}"
        en = sc.get("energy") if isinstance(sc.get("energy"), dict) else {}
        if isinstance(sc.get("energy"), dict) and sc.get("kind") != "closedloop":
            # the battery's power limits apply (the hairpin under friction limits: 9.023 s with them,
            # 8.714 s without); the closed loop applies none, whatever it accounts
            out["energy model"] = "on"
        if isinstance(en.get("budget_kwh"), num):
            out["energy budget"] = f"≤ {float(en['budget_kwh']):g} kWh"
        if isinstance(en.get("time_s"), num):
            out["time bound"] = f"≤ {float(en['time_s']):g} s"
        return out

    @property
    def plot_name(self) -> str:
        """The run in plot legends: ``#5 optimal ≤ 0.01 kWh (left the road)``: number, allocation,
        an energy budget or time bound (runs of a family differ by it alone), the outcome."""
        c = self.conditions
        bound = c.get("energy budget") or (f"in {c['time bound']}" if "time bound" in c else "")
        tail = "" if self.outcome.completed else f"({self.outcome.label})"
        return " ".join(x for x in (self.short, bound, tail) if x)

    def conditions_against(self, other: Run) -> str:
        """How ``other``'s conditions differ from this run's (``entry speed 87 km/h against 100
        km/h``), empty when they are the same."""
        a, b = self.conditions, other.conditions
        diff = [f"{k} {b.get(k, 'none')} against {a.get(k, 'none')}" for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)]
        return "; ".join(diff)

    @property
    def road_name(self) -> str:
        """The track's name (an upload's file name)."""
        if self.request is not None:
            return self.request.track_label or self.request.track
        t = (self.traj.scenario or {}).get("track")
        return t if isinstance(t, str) else getattr(self.track, "name", "") or "this road"

    @property
    def data(self) -> PlaybackData:
        with self._lock:
            if self._data is None:
                self._data = PlaybackData(self.traj)
            return self._data

    @property
    def geometry(self) -> carmesh.CarGeometry:
        return carmesh.CarGeometry.from_params(vehicle_of(self.traj))

    @property
    def track_key(self) -> str:
        """Identifies the road (runs are compared only on the same road)."""
        return track_key(self.track) if self.track is not None else f"unknown:{self.key}"

    def figures_json(self, compares: Run | list[Run] | None = None, x: str = "s") -> dict[str, tuple[Any, str]]:
        """The plotly figures (this run the reference, ``compares`` overlaid in their colours),
        each as (Figure, JSON string with :data:`PLOT_CONFIG`), built once per set and x axis."""
        cs = [] if compares is None else [compares] if isinstance(compares, Run) else list(compares)
        ck = (tuple(c.key for c in cs), x)
        with self._lock:
            cached = self._figures.get(ck)
        if cached is not None:
            return cached
        names = [r.plot_name for r in [self] + cs]
        figs = plots.dashboard_figures(self.traj, [c.traj for c in cs], x=x, names=[n.strip() for n in names])
        out = {}
        cfg = json.dumps(PLOT_CONFIG)
        for name, fig in figs.items():
            js = fig.to_json()  # '{"data": [...], "layout": {...}}': add viser's "config" key
            out[name] = (fig, js[:js.rindex("}")] + f', "config": {cfg}}}')
        with self._lock:
            self._figures[ck] = out
        return out


def track_key(track) -> str:
    """A key of a :class:`core.track.Track`'s geometry: name, points, length and start point."""
    return f"{getattr(track, 'name', '')}:{len(track.s_m)}:{float(track.s_m[-1]):.3f}:" \
           f"{float(track.x_m[0]):.3f}:{float(track.y_m[0]):.3f}"


def vehicle_of(traj: Trajectory):
    """The VehicleParams of a run's scenario (:meth:`core.trajectory.Trajectory.vehicle`)."""
    return traj.vehicle()


def track_of(traj: Trajectory, fallback: Any = None):
    """The run's track from its scenario (name, path or a dict naming one), else ``fallback``."""
    from core.track import TrackError, load_track

    sc = traj.scenario or {}
    t = sc.get("track")
    cands = []
    if isinstance(t, str):
        cands.append(t)
    elif isinstance(t, dict):
        for k in ("path", "name"):
            if isinstance(t.get(k), str):
                cands.append(t[k])
    for c in cands:
        try:
            return load_track(c)
        except (TrackError, OSError, ValueError):
            continue
    return fallback


def run_key(traj: Trajectory) -> str:
    """The key of a run in the store and its cache file name: its scenario hash."""
    if traj.scenario:
        return scenario_hash(traj.scenario)
    return scenario_hash({"label": traj.label, "t": traj.duration_s})


class RunStore:
    """Thread-safe list of runs with change listeners."""

    def __init__(self, cache_dir: str | Path | None = None) -> None:
        self._lock = threading.Lock()
        self._runs: dict[str, Run] = {}
        self._by_request: dict[str, str] = {}
        self._listeners: list[Callable[[Run], None]] = []
        self._count = 0
        self.cache_dir = Path(cache_dir) if cache_dir else None

    def on_add(self, fn: Callable[[Run], None]) -> None:
        self._listeners.append(fn)

    def add(self, traj: Trajectory, *, track: Any = None, request: SolveRequest | None = None,
            origin: str = "solved", persist: bool = True) -> Run:
        key = run_key(traj)
        with self._lock:
            run = self._runs.get(key)
            if run is None:
                self._count += 1
                run = Run(key=key, traj=traj, track=track, request=request, index=self._count, origin=origin)
                self._runs[key] = run
                new = True
            else:
                new = False
            if request is not None:
                self._by_request[request.key] = key
        if run.track is None:
            run.track = track_of(traj)
        if new and persist and self.cache_dir is not None:
            self._persist(run)
        if new:
            for fn in list(self._listeners):
                try:
                    fn(run)
                except Exception:
                    log.exception("run listener failed")
        return run

    def _persist(self, run: Run) -> None:
        try:
            run.traj.save(self.cache_dir / f"{run.key}.npz", force=True)  # our own directory
            if run.request is not None:
                (self.cache_dir / f"{run.key}.request.json").write_text(json.dumps(run.request.to_dict()))
        except (OSError, TrajectoryError) as exc:
            log.warning("cannot write the run cache %s: %s", self.cache_dir, exc)

    def load_cache(self, limit: int = 30) -> int:
        """Add the most recent runs found in the cache directory; return how many."""
        if self.cache_dir is None or not self.cache_dir.is_dir():
            return 0
        files = sorted(self.cache_dir.glob("*.npz"), key=lambda p: p.stat().st_mtime)[-limit:]
        n = 0
        for p in files:
            try:
                traj = Trajectory.load(p)
                if run_key(traj) != p.stem:
                    raise TrajectoryError(f"{p.name}: holds run {run_key(traj)}, not {p.stem}")
            except TrajectoryError as exc:
                log.warning("skipping cached run %s: %s", p.name, exc)
                continue
            req = None
            rp = p.with_suffix(".request.json")
            if rp.exists():
                try:
                    req = SolveRequest.from_dict(json.loads(rp.read_text()))
                except (ValueError, TypeError, AttributeError, KeyError, RecursionError) as exc:
                    log.warning("cached run %s: request file ignored (%s)", p.name, type(exc).__name__)
                    req = None
            try:
                self.add(traj, request=req, origin="cache", persist=False)
            except Exception as exc:  # one bad entry never stops the server
                log.warning("skipping cached run %s: %s", p.name, " ".join(str(exc).split())[:200])
                continue
            n += 1
        return n

    def get(self, key: str) -> Run | None:
        with self._lock:
            return self._runs.get(key)

    def for_request(self, request: SolveRequest) -> Run | None:
        with self._lock:
            k = self._by_request.get(request.key)
            return self._runs.get(k) if k else None

    def list(self) -> list[Run]:
        with self._lock:
            return sorted(self._runs.values(), key=lambda r: r.index)

    def by_title(self, title: str) -> Run | None:
        for r in self.list():
            if r.title == title:
                return r
        return None

    def __len__(self) -> int:
        with self._lock:
            return len(self._runs)
