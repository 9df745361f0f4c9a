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
import secrets
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .validation import is_positive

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
#: Optional (N,) arrays: energy-model runs (``core.energy``): the net energy drawn from the battery
#: since the start and the battery's state of energy (usable energy minus that)
OPTIONAL_SCALAR_FIELDS = ("battery_energy_j", "state_of_energy_kwh")
#: Optional (N, 4) arrays of energy-model runs: motor and friction-brake torque, and per wheel the
#: cumulated traction energy, regenerated energy, motor + inverter losses and friction-brake dissipation
OPTIONAL_WHEEL_FIELDS = ("motor_torque_nm", "brake_torque_nm", "traction_energy_j", "regen_energy_j",
                         "loss_energy_j", "brake_energy_j")


FINITE_FIELDS = ("t_s", "s_m", "x_m", "y_m")
"""Sample arrays a loaded run must have finite everywhere (playback and plots index by them)."""

FORMAT = "torquelab-trajectory/2"
"""The sidecar's ``format``: version 2 adds ``scenario_hash``, ``npz_sha256`` and ``n_samples``."""
FORMAT_VERSION = 2
"""The number in :data:`FORMAT`."""
_FORMATS = {"torquelab-trajectory/1": 1, FORMAT: FORMAT_VERSION}
STATUSES = ("solved", "acceptable", "infeasible", "failed", "cancelled", "timeout", "simulated")
"""Every ``SolverStats.status`` a run may carry."""
MAX_SIDECAR_BYTES = 16 * 2**20
"""Largest sidecar JSON :meth:`Trajectory.load` reads."""
MAX_NPZ_BYTES = 1 * 2**30
"""Largest total (uncompressed) size of a run's arrays :meth:`Trajectory.load` reads."""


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
            want = ((n,) if k in SCALAR_FIELDS or k in OPTIONAL_SCALAR_FIELDS
                    else (n, 4) if k in WHEEL_FIELDS or k in OPTIONAL_WHEEL_FIELDS else None)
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
            if is_positive(v):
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

    def vehicle(self, default=None):
        """The :class:`core.params.VehicleParams` this run was computed with.

        From the scenario's ``vehicle``: a preset name or TOML path (:func:`core.params.load_vehicle`)
        or a dict of fields (:func:`core.params.vehicle_from_dict`; keys it does not know, e.g. from
        another version, are dropped). ``default`` (else ``VehicleParams()``) when the scenario
        names none or it cannot be rebuilt.
        """
        import dataclasses as dc

        from .params import ParameterError, VehicleParams, load_vehicle, vehicle_from_dict

        v = self.scenario.get("vehicle") if isinstance(self.scenario, dict) else None
        try:
            if isinstance(v, str):
                return load_vehicle(v)
            if isinstance(v, dict):
                known = {f.name for f in dc.fields(VehicleParams)} | {"max_steer_deg"}
                return vehicle_from_dict({k: x for k, x in v.items() if k in known}, source="scenario")
        except (ParameterError, ValueError, TypeError, OSError):
            pass
        return VehicleParams() if default is None else default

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
        """The sidecar's content (without ``npz_sha256``, which :meth:`save` adds)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "label": self.label,
            "scenario": self.scenario,
            "scenario_hash": scenario_hash(self.scenario),
            "n_samples": self.n_samples,
            "stats": dataclasses.asdict(self.stats),
        }

    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write ``path`` (``.npz``) and its ``.json`` sidecar as a pair; return the npz path.

        Both files are written to temporary names in the target directory, flushed, then renamed,
        the JSON last: a reader sees the old pair, the new pair, or (after a crash between the two
        renames) an npz whose sidecar does not match it, which :meth:`load` refuses. The sidecar
        records the npz's SHA-256, the scenario hash and the format version.

        A path without the ``.npz`` suffix gets it. Refused with :class:`TrajectoryError`: an empty
        name, a path that is a directory or a special file (``/dev/null``), and, unless ``force``,
        an existing sidecar that TorqueLab did not write (see :func:`check_output`).
        """
        path = check_output(path, force=force).path
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = self.metadata()
        jpath = path.with_suffix(".json")
        tmp_npz = _write_temp(path, lambda fh: np.savez_compressed(fh, **self.samples))
        tmp_json = None
        try:
            meta["npz_sha256"] = _sha256_file(tmp_npz)
            text = json.dumps(meta, indent=1, default=json_default, allow_nan=True)
            tmp_json = _write_temp(jpath, lambda fh: fh.write(text.encode()))
            os.replace(tmp_npz, path)
            tmp_npz = None
            try:
                os.replace(tmp_json, jpath)
                tmp_json = None
            except BaseException:
                _unlink(path)  # an npz without its (new) sidecar is not a run: remove it
                raise
        finally:
            for t in (tmp_npz, tmp_json):
                if t is not None:
                    _unlink(t)
        return path

    @classmethod
    def load(cls, path: str | Path, *, expect_hash: str | None = None) -> Trajectory:
        """Read a trajectory written by :meth:`save`, checking everything it can.

        Both files must exist; the sidecar must be a JSON object of a known format whose fields
        have the right types, whose ``scenario_hash`` matches its scenario and whose
        ``npz_sha256`` matches the npz (format 2; files of format 1, written before these fields
        existed, are checked for everything else); the arrays must have the shapes of
        :data:`SCALAR_FIELDS` / :data:`WHEEL_FIELDS`, times, distances and positions finite and
        times non-decreasing. ``expect_hash`` (a cache's key) must equal the scenario's hash.
        Anything else raises :class:`TrajectoryError` with one line naming the file and the field.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        jpath = path.with_suffix(".json")
        if path.is_dir():
            raise TrajectoryError(f"{path}: is a directory, not a trajectory file")
        if not path.exists():
            raise TrajectoryError(f"trajectory file not found: {path}")
        if not path.is_file():
            raise TrajectoryError(f"{path}: not a regular file")
        if not jpath.is_file():
            raise TrajectoryError(f"{path.name}: not a trajectory run (its metadata sidecar {jpath.name} is missing)")
        meta = _read_sidecar(jpath)
        version = _FORMATS.get(meta.get("format"))
        if version is None:
            raise TrajectoryError(f"{jpath.name}: unknown format {meta.get('format')!r} (expected {FORMAT!r})")
        where = jpath.name
        label = meta.get("label", "")
        if not isinstance(label, str):
            raise TrajectoryError(f"{where}: field 'label' must be a string, got {type(label).__name__}")
        scenario = meta.get("scenario", {})
        if not isinstance(scenario, dict):
            raise TrajectoryError(f"{where}: field 'scenario' must be an object, got {type(scenario).__name__}")
        stats = _stats_from(meta.get("stats", {}), where)
        if version >= 2:
            h = meta.get("scenario_hash")
            if h != scenario_hash(scenario):
                raise TrajectoryError(f"{where}: field 'scenario_hash' {h!r} does not match its scenario")
            digest = meta.get("npz_sha256")
            if not isinstance(digest, str) or digest != _sha256_file(path):
                raise TrajectoryError(f"{where}: field 'npz_sha256' does not match {path.name} (not its sidecar)")
        if expect_hash is not None and scenario_hash(scenario) != expect_hash:
            raise TrajectoryError(f"{where}: holds scenario {scenario_hash(scenario)}, not {expect_hash}")
        samples = _read_npz(path)
        try:
            traj = cls(samples=samples, scenario=scenario, stats=stats, label=label)
        except TrajectoryError as exc:
            raise TrajectoryError(f"{path.name}: {exc}") from None
        n = meta.get("n_samples")
        if version >= 2 and n != traj.n_samples:
            raise TrajectoryError(f"{where}: field 'n_samples' is {n!r}, the npz holds {traj.n_samples}")
        for k in FINITE_FIELDS:
            if not np.all(np.isfinite(traj.samples[k])):
                raise TrajectoryError(f"{path.name}: sample {k!r} is not finite everywhere")
        if np.any(np.diff(traj.samples["t_s"]) < 0):
            raise TrajectoryError(f"{path.name}: sample 't_s' decreases")
        return traj


@dataclass(frozen=True)
class OutputCheck:
    """What :func:`check_output` found out about a place to save a trajectory."""

    path: Path
    """The npz path (``.npz`` added when the name had no suffix)."""
    replaces: tuple[Path, ...] = ()
    """Existing files of an earlier TorqueLab run (or, with ``force``, foreign files) the save replaces."""


def check_output(path: str | Path, *, force: bool = False) -> OutputCheck:
    """Check a place to :meth:`Trajectory.save` to, before any long computation; raise :class:`TrajectoryError`.

    ``path`` names the npz (``.npz`` is added to a name without a suffix; another suffix is an
    error, so ``results.json`` never turns into a sidecar over the user's file). Refused: an
    empty name, a directory or special file (``/dev/null``, a FIFO) at the npz or sidecar path,
    a file where a folder of the path should be, a folder that cannot be written, and an existing
    sidecar that is not a TorqueLab trajectory sidecar (unless ``force``).
    """
    text = str(path)
    if not text.strip():
        raise TrajectoryError("output name is empty")
    p = Path(path)
    if p.exists() and not p.is_file():
        raise TrajectoryError(f"{p}: is a {'directory' if p.is_dir() else 'special file'}, not a place for a run file")
    if p.name == ".npz":  # no suffix for pathlib (a dot file): '--out .npz' wrote .npz.npz and .npz.json
        raise TrajectoryError(f"{p}: output name is empty")
    if p.suffix == "":
        p = p.with_suffix(".npz")
    elif p.suffix != ".npz":
        raise TrajectoryError(f"{p}: a run file name ends in .npz (its .json sidecar is written next to it)")
    anc = p.parent
    while not (anc.exists() or anc.is_symlink()) and anc != anc.parent:  # save() creates the missing folders
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise TrajectoryError(f"{p}: {anc} is a file, not a folder")
    if anc.is_dir() and not os.access(anc, os.W_OK | os.X_OK):
        raise TrajectoryError(f"{p}: folder {anc} is not writable")
    jp = p.with_suffix(".json")
    replaces = []
    for q in (p, jp):
        if q.exists() or q.is_symlink():
            if not q.is_file():
                raise TrajectoryError(f"{q}: is a {'directory' if q.is_dir() else 'special file'}, "
                                      "not a place for a run file")
            replaces.append(q)
    if jp.exists() and not force and not _is_our_sidecar(jp):
        raise TrajectoryError(f"{jp}: exists and was not written by TorqueLab; not replaced (choose another "
                              "name, or --force)")
    return OutputCheck(path=p, replaces=tuple(replaces))


def scenario_hash(scenario: dict[str, Any]) -> str:
    """A stable 16-hex-digit hash of a JSON-able scenario (the cache key)."""
    blob = json.dumps(scenario, sort_keys=True, default=json_default, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy arrays and scalars, dataclasses and paths as JSON."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


# -- reading, checked ---------------------------------------------------------------------------
def _is_our_sidecar(jpath: Path) -> bool:
    try:
        if jpath.stat().st_size > MAX_SIDECAR_BYTES:
            return False
        meta = json.loads(jpath.read_text())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(meta, dict) and meta.get("format") in _FORMATS


def _read_sidecar(jpath: Path) -> dict[str, Any]:
    try:
        size = jpath.stat().st_size
        if size > MAX_SIDECAR_BYTES:
            raise TrajectoryError(f"{jpath.name}: {size} bytes, more than a sidecar's {MAX_SIDECAR_BYTES}")
        meta = json.loads(jpath.read_bytes().decode("utf-8"))
    except TrajectoryError:
        raise
    except UnicodeDecodeError:
        raise TrajectoryError(f"{jpath.name}: not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise TrajectoryError(f"{jpath.name}: invalid JSON ({exc})") from None
    except ValueError as exc:  # an integer of more than 4300 digits (sys.get_int_max_str_digits)
        raise TrajectoryError(f"{jpath.name}: invalid JSON ({str(exc).split(';')[0]})") from None
    except RecursionError:
        raise TrajectoryError(f"{jpath.name}: JSON nested too deeply") from None
    except OSError as exc:
        raise TrajectoryError(f"{jpath.name}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(meta, dict):
        raise TrajectoryError(f"{jpath.name}: must hold a JSON object, got {type(meta).__name__}")
    return meta


_STATS_TYPES: dict[str, tuple[type, ...]] = {
    "status": (str,), "message": (str,), "iterations": (int,), "wall_s": (int, float),
    "n_variables": (int,), "n_constraints": (int,), "objective": (int, float, type(None)), "extra": (dict,),
}


def _stats_from(st: Any, where: str) -> SolverStats:
    if not isinstance(st, dict):
        raise TrajectoryError(f"{where}: field 'stats' must be an object, got {type(st).__name__}")
    kw: dict[str, Any] = {}
    for name, types in _STATS_TYPES.items():
        if name not in st:
            continue
        v = st[name]
        if isinstance(v, bool) or not isinstance(v, types):
            raise TrajectoryError(f"{where}: field 'stats.{name}' has the wrong type ({type(v).__name__})")
        kw[name] = float("nan") if v is None else v
    if kw.get("status", "solved") not in STATUSES:
        raise TrajectoryError(f"{where}: field 'stats.status' is {kw['status']!r}, not one of {', '.join(STATUSES)}")
    return SolverStats(**kw)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(i.file_size for i in zf.infolist())
        if total > MAX_NPZ_BYTES:
            raise TrajectoryError(f"{path.name}: {total} bytes of arrays, more than {MAX_NPZ_BYTES}")
        with np.load(path, allow_pickle=False) as z:
            samples = {k: z[k] for k in z.files}
    except TrajectoryError:
        raise
    except Exception as exc:  # numpy and zipfile raise several types for corrupt files
        raise TrajectoryError(f"{path.name}: not a trajectory npz ({' '.join(str(exc).split())})") from None
    for k, a in samples.items():
        if a.dtype.kind not in "biuf":
            raise TrajectoryError(f"{path.name}: sample {k!r} holds {a.dtype} values, not numbers")
    return samples


# -- writing ------------------------------------------------------------------------------------
def _sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _unlink(path: str | Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


TEMP_NAME_CHARS = 48
"""How much of a file's name its temporary name beside it keeps (48 characters are at most 192
UTF-8 bytes, so the temporary name fits in a file system's 255 whenever the name itself does)."""


def _write_temp(path: Path, writer) -> str:
    """Write a new temporary file beside ``path`` with ``writer(fh)``, flushed to disk; return its name.

    The file is created with mode 0666 minus the process umask (like ``open``), without changing
    the umask (reading it would mean setting it, which races with other threads).
    """
    for _ in range(100):
        # the name cut to TEMP_NAME_CHARS: a 245-character name (255 bytes allowed) failed after
        # the solve with 'File name too long' for its longer temporary name
        tmp = str(path.parent / f".{path.name[:TEMP_NAME_CHARS]}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 48 random bits
        raise FileExistsError(f"no free temporary name beside {path}")
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        _unlink(tmp)
        raise
    return tmp


def atomic_write(path: Path, writer) -> None:
    """Write ``path`` with ``writer(fh)`` (a binary file object) atomically: a temporary file
    beside it, flushed and synced, then a rename, so a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = _write_temp(path, writer)
    try:
        os.replace(tmp, path)
    except BaseException:
        _unlink(tmp)
        raise
