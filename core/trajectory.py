"""The one result type: a :class:`Trajectory` of samples plus its scenario and solver statistics.

Produced by the minimum-time solver (``core.mintime``) and by online allocation replays;
consumed by the dashboard, the plots and the Rerun recordings. Saved as ``.npz`` (arrays)
plus ``.json`` (metadata) with atomic writes, so a crash never leaves a half-written run.

Wheel order everywhere is (1l, 1r, 2l, 2r) = (front-left, front-right, rear-left, rear-right).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

WHEELS = ("fl", "fr", "rl", "rr")
"""Short wheel names, in the papers' order (1l, 1r, 2l, 2r)."""

#: Sample arrays of shape (N,)
SCALAR_FIELDS = (
    "t_s", "s_m", "x_m", "y_m", "psi_rad", "n_m", "vx_mps", "vy_mps", "yaw_rate_radps",
    "ax_mps2", "ay_mps2", "speed_mps", "fx_n", "fy_n", "mz_nm", "delta_mz_nm",
    "u_t_nm", "gamma0", "gamma1", "gamma2",
)
#: Per-wheel sample arrays of shape (N, 4)
WHEEL_FIELDS = (
    "steer_rad", "torque_nm", "fz_n", "fl_n", "fc_n", "fx_n_wheel", "fy_n_wheel",
    "slip", "slip_angle_rad", "friction_use", "omega_radps", "power_w",
)


class TrajectoryError(ValueError):
    """A trajectory file that is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class SolverStats:
    """How a result was obtained."""

    status: str = "solved"
    """One of ``solved``, ``acceptable``, ``infeasible``, ``failed``, ``cancelled``, ``timeout``, ``simulated``."""
    message: str = ""
    """The solver's own return status or a one-line explanation."""
    iterations: int = 0
    """Solver iterations (IPOPT) or simulation steps."""
    wall_s: float = 0.0
    """Wall-clock time of the solve."""
    n_variables: int = 0
    """Decision variables of the NLP (0 for a simulation)."""
    n_constraints: int = 0
    """Constraints of the NLP (0 for a simulation)."""
    objective: float = float("nan")
    """Final objective value (the manoeuvre time for ``core.mintime``)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything else worth keeping (timings per phase, starts tried, ...)."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples of one run along the track.

    Attributes
    ----------
    samples : dict[str, numpy.ndarray]
        Every name of :data:`SCALAR_FIELDS` with shape (N,) and of :data:`WHEEL_FIELDS`
        with shape (N, 4). ``friction_use`` is eta^2 = (F_L^2 + F_C^2)/(mu F_z)^2
        (mintime Fig. 11); ``delta_mz_nm`` the yaw moment of the torque split (Fig. 5);
        ``gamma0..2`` the allocation ratios of mintime eq (22) (Fig. 10).
    scenario : dict
        The JSON-able description that produced it (track, vehicle, powertrain, allocation,
        grid, initial state, ...). Its hash names the cache entry.
    stats : SolverStats
        Solver statistics.
    label : str
        A short human label (``"hairpin 4wim-2ws optimal"``).
    """

    samples: dict[str, np.ndarray]
    """Per-sample channels by name, SI units in the names: (N,) scalars, (N, 4) per wheel (fl, fr, rl, rr)."""
    scenario: dict[str, Any] = field(default_factory=dict)
    """JSON-able description of what produced the run; its hash names the cache entry."""
    stats: SolverStats = field(default_factory=SolverStats)
    """Solver statistics (status, iterations, wall time, problem size, ...)."""
    label: str = ""
    """Short human label (``"hairpin 4wim-2ws optimal"``)."""

    def __post_init__(self) -> None:
        missing = [k for k in SCALAR_FIELDS + WHEEL_FIELDS if k not in self.samples]
        if missing:
            raise TrajectoryError(f"trajectory lacks sample arrays: {', '.join(missing)}")
        n = np.asarray(self.samples["s_m"]).shape[0]
        if n < 2:
            raise TrajectoryError("trajectory needs at least two samples")
        fixed = {}
        for k, v in self.samples.items():
            a = np.asarray(v, dtype=float)
            want = (n,) if k in SCALAR_FIELDS else (n, 4) if k in WHEEL_FIELDS else None
            if want is not None and a.shape != want:
                raise TrajectoryError(f"sample {k!r} has shape {a.shape}, expected {want}")
            a.setflags(write=False)
            fixed[k] = a
        object.__setattr__(self, "samples", fixed)

    # Convenience ------------------------------------------------------------------
    def friction_coefficient(self, default: float = 1.0) -> float:
        """The peak friction coefficient mu of the road this run was driven on.

        From the scenario when it says (``mu``, ``mu_true``, ``mu_max`` or ``vehicle.mu_max``),
        else from the samples: ``friction_use`` is eta^2 = (F_L^2 + F_C^2) / (mu F_z)^2
        (mintime Fig. 11), so mu = |F| / (F_z sqrt(eta^2)) wherever eta^2 and F_z are not tiny
        (the median over those samples); else ``default``. The dashboard and the recordings
        draw the friction circles (radius mu F_z) and the gg envelope with it.
        """
        sc = self.scenario if isinstance(self.scenario, dict) else {}
        candidates = [sc.get(k) for k in ("mu", "mu_true", "mu_max")]
        veh = sc.get("vehicle")
        if isinstance(veh, dict):
            candidates.append(veh.get("mu_max"))
        for v in candidates:
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
                return float(v)
        f = np.hypot(self.samples["fl_n"], self.samples["fc_n"])
        eta2 = self.samples["friction_use"]
        fz = self.samples["fz_n"]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(f) & np.isfinite(eta2) & np.isfinite(fz) & (eta2 > 0.02) & (fz > 1.0)
        if np.count_nonzero(ok) >= 3:
            mu = float(np.median(f[ok] / (fz[ok] * np.sqrt(eta2[ok]))))
            if math.isfinite(mu) and 0.0 < mu <= 3.0:
                return mu
        return float(default)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.samples[key]

    @property
    def n_samples(self) -> int:
        return int(self.samples["s_m"].shape[0])

    @property
    def duration_s(self) -> float:
        t = self.samples["t_s"]
        return float(t[-1] - t[0])

    def sample_at_time(self, t_s: float) -> dict[str, np.ndarray]:
        """All samples linearly interpolated at time ``t_s`` (clamped to the run)."""
        t = self.samples["t_s"]
        tt = float(np.clip(t_s, t[0], t[-1]))
        i = int(np.clip(np.searchsorted(t, tt) - 1, 0, len(t) - 2))
        w = 0.0 if t[i + 1] == t[i] else (tt - t[i]) / (t[i + 1] - t[i])
        out = {}
        for k, a in self.samples.items():
            if k == "psi_rad":
                d = np.angle(np.exp(1j * (a[i + 1] - a[i])))
                out[k] = a[i] + w * d
            else:
                out[k] = (1 - w) * a[i] + w * a[i + 1]
        return out

    # Persistence ------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        return {
            "format": "torquelab-trajectory/1",
            "label": self.label,
            "scenario": self.scenario,
            "stats": dataclasses.asdict(self.stats),
        }

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (``.npz``) and its ``.json`` sidecar atomically; return the npz path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = json.dumps(self.metadata(), indent=1, default=_json_default, allow_nan=True)
        _atomic_write(path, lambda fh: np.savez_compressed(fh, **self.samples))
        _atomic_write(path.with_suffix(".json"), lambda fh: fh.write(meta.encode()))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save`."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        if not path.exists():
            raise TrajectoryError(f"trajectory file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                samples = {k: z[k] for k in z.files}
        except Exception as exc:  # numpy raises several types for corrupt zips
            raise TrajectoryError(f"{path.name}: not a trajectory npz ({exc})") from None
        meta: dict[str, Any] = {}
        jpath = path.with_suffix(".json")
        if jpath.exists():
            try:
                meta = json.loads(jpath.read_text())
            except json.JSONDecodeError as exc:
                raise TrajectoryError(f"{jpath.name}: invalid JSON ({exc})") from None
        st = meta.get("stats", {})
        known = {f.name for f in dataclasses.fields(SolverStats)}
        stats = SolverStats(**{k: v for k, v in st.items() if k in known})
        return cls(samples=samples, scenario=meta.get("scenario", {}), stats=stats, label=meta.get("label", ""))


def scenario_hash(scenario: dict[str, Any]) -> str:
    """A stable 16-hex-digit hash of a JSON-able scenario (the cache key)."""
    blob = json.dumps(scenario, sort_keys=True, default=_json_default, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


_UMASK = os.umask(0)
os.umask(_UMASK)


def _atomic_write(path: Path, writer) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp creates 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
