"""What a study is: a base scenario plus axes (a full grid) or an explicit list of cases.

A :class:`Study` is written as a TOML file (see ``docs/studies.md``)::

    name = "hairpin-friction"
    kind = "mintime"                      # or "closedloop"
    continuation = "check"                # check (default) | warm | cold

    [base]                                # any Scenario field; [base.vehicle] / [base.options] too
    track = "hairpin"
    limits = "motors"

    [axes]                                # the full grid of these values
    powertrain = ["4wim-2ws", "axle-diff"]
    mu = [0.6, 0.8, 1.0]
    "vehicle.mass_kg" = [1000.0, 1100.0]  # any numeric VehicleParams field by name

or with ``[[cases]]`` tables instead of (or after) ``[axes]``: each one case of its own values.

Names are checked before anything runs: an unknown field, an empty axis, a value of the wrong
type or out of range is a one-line :class:`StudyError` naming the axis (and the case).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..validation import is_number

KINDS = ("mintime", "closedloop")
"""Which solver a study's cases run: :func:`core.mintime.solve` or :func:`core.closedloop.simulate`."""
CONTINUATIONS = ("check", "warm", "cold")
"""``check`` (the default): a case of a numeric axis starts from its solved neighbour (the warm
start of ``core.mintime``) and is also solved cold; the faster solved one is kept and the table
records both, so a warm start never silently returns a worse local optimum (on the 48-case
hairpin benchmark it did in about half the warm-started cases, by up to 1.2 s:
``docs/benchmarks.md``). ``warm``: the warm start only (fewer iterations, but it may keep a
slower local optimum); ``cold``: every case from the point-mass guesses."""

ALIASES = {
    "mass": "vehicle.mass_kg", "power": "vehicle.motor_power_max_w", "torque": "vehicle.motor_torque_max_nm",
    "h_cog": "vehicle.cog_height_m", "inertia": "vehicle.yaw_inertia_kgm2", "friction": "mu",
}
"""Short names accepted for axes and ``torquelab sensitivity --param``."""

MAX_CASES = 100_000
"""More cases than this is refused (a typo in a range, not a study)."""


class StudyError(ValueError):
    """A study that cannot be run as written (one-line message naming the axis or field)."""


@dataclass(frozen=True)
class Axis:
    """One axis of a grid study."""

    name: str
    """A scenario field (``mu``, ``track``, ...) or ``vehicle.<VehicleParams field>``."""
    values: tuple[Any, ...]
    """Its values, in the order given."""

    @property
    def numeric(self) -> bool:
        """True when every value is a number (such an axis can carry continuation)."""
        return all(is_number(v) for v in self.values)


@dataclass(frozen=True)
class Case:
    """One case of a study: the axis values and the scenario they make."""

    index: int
    """Position in the study's case list (0-based); the table's ``case`` column."""
    values: tuple[tuple[str, Any], ...]
    """(axis name, value) of this case, in the study's axis order."""
    scenario: Any
    """The :class:`core.mintime.Scenario` or :class:`core.closedloop.ClosedLoopScenario`."""
    scenario_hash: str
    """``core.trajectory.scenario_hash`` of the scenario (names the result file)."""

    def value(self, name: str) -> Any:
        return dict(self.values).get(name)


@dataclass(frozen=True)
class Study:
    """A base scenario and the cases to run around it (a grid of axes and/or explicit cases)."""

    name: str
    """A label (the report's title)."""
    kind: str = "mintime"
    """One of :data:`KINDS`."""
    base: tuple[tuple[str, Any], ...] = ()
    """Scenario fields shared by every case ((name, value) pairs; ``vehicle.X`` for vehicle parameters)."""
    axes: tuple[Axis, ...] = ()
    """The grid (every combination of the values, the last axis varying fastest)."""
    cases: tuple[tuple[tuple[str, Any], ...], ...] = ()
    """Explicit cases after the grid, each as (name, value) pairs."""
    continuation: str = "check"
    """One of :data:`CONTINUATIONS`."""
    description: str = ""
    """Free text shown in the report."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise StudyError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.continuation not in CONTINUATIONS:
            raise StudyError(f"continuation must be one of {', '.join(CONTINUATIONS)}, got {self.continuation!r}")
        if not self.axes and not self.cases:
            raise StudyError("a study needs [axes] or [[cases]]")
        names = [a.name for a in self.axes]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise StudyError(f"axis {sorted(dup)[0]!r} is given twice")
        for a in self.axes:
            if not a.values:
                raise StudyError(f"axis {a.name!r} is empty")
        n = math.prod(len(a.values) for a in self.axes) if self.axes else 0
        if n + len(self.cases) > MAX_CASES:
            raise StudyError(f"{n + len(self.cases)} cases: more than {MAX_CASES}")

    # -- names ----------------------------------------------------------------------------
    @property
    def axis_names(self) -> list[str]:
        """Every name that varies: the grid's axes, then names only explicit cases set."""
        out = [a.name for a in self.axes]
        for c in self.cases:
            out += [k for k, _ in c if k not in out]
        return out

    def numeric_axes(self) -> list[str]:
        """Axes whose values are all numbers, in order (the last one carries continuation)."""
        vals: dict[str, list] = {}
        for c in self.expand():
            for k, v in c:
                vals.setdefault(k, []).append(v)
        return [k for k in self.axis_names if all(is_number(v) for v in vals.get(k, [None]))]

    # -- cases ----------------------------------------------------------------------------
    def expand(self) -> list[tuple[tuple[str, Any], ...]]:
        """The (name, value) tuples of every case: the grid, then the explicit cases."""
        out = []
        if self.axes:
            for combo in itertools.product(*(a.values for a in self.axes)):
                out.append(tuple(zip((a.name for a in self.axes), combo)))
        out += list(self.cases)
        return out

    def build_cases(self) -> list[Case]:
        """Every case with its scenario, validated (raises :class:`StudyError` before anything runs)."""
        from core.trajectory import scenario_hash

        base = dict(self.base)
        out, checked_tracks = [], {}
        for i, values in enumerate(self.expand()):
            fields = {**base, **dict(values)}
            try:
                sc = make_scenario(self.kind, fields)
                if self.kind == "mintime":
                    key = (str(sc.track), sc.ds_m, sc.closed, sc.run_in_m)
                    if key not in checked_tracks:
                        from core.mintime.grid import make_grid

                        make_grid(sc)  # the track loads and the grid fits it
                        checked_tracks[key] = True
                    if sc.energy_active and sc.vehicle_params().energy is None:  # (each case failed on it, one by one)
                        raise StudyError(f"case {i}: vehicle {sc.vehicle_params().name!r} has no [energy] section: "
                                         "an energy budget, a time bound or energy = true needs one")
            except StudyError:
                raise
            except (ValueError, OSError) as exc:
                desc = ", ".join(f"{k}={v!r}" for k, v in values)
                raise StudyError(f"case {i} ({desc}): {' '.join(str(exc).split())}") from None
            out.append(Case(i, tuple(values), sc, scenario_hash(sc.to_dict())))
        hashes = [c.scenario_hash for c in out]
        if len(set(hashes)) != len(hashes):
            first = next(h for h in hashes if hashes.count(h) > 1)
            dup = [c.index for c in out if c.scenario_hash == first]
            raise StudyError(f"cases {dup[0]} and {dup[1]} are the same scenario")
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description (stored in the study directory, compared on resume)."""
        return {
            "name": self.name, "kind": self.kind, "continuation": self.continuation, "description": self.description,
            "base": {k: v for k, v in self.base}, "axes": {a.name: list(a.values) for a in self.axes},
            "cases": [dict(c) for c in self.cases],
        }


# -----------------------------------------------------------------------------------------
# Scenarios from names
# -----------------------------------------------------------------------------------------
def canonical_name(name: str) -> str:
    """An axis or parameter name with its alias resolved (``mass`` -> ``vehicle.mass_kg``)."""
    return ALIASES.get(name, name)


def _scenario_class(kind: str):
    if kind == "mintime":
        from core.mintime import Scenario

        return Scenario
    from core.closedloop import ClosedLoopScenario

    return ClosedLoopScenario


@functools.cache
def _field_types(cls) -> dict[str, Any]:
    """The resolved annotation of each field of a scenario class (cached: ``typing.get_type_hints``
    evaluates every string annotation again on each call, 8 ms a call, 0.3 s for a 48-case study)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _accepts(tp, value) -> bool:
    """Whether a TOML value fits a field annotation (numbers for floats, strings for names)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_accepts(a, value) for a in typing.get_args(tp) if a is not type(None))
    if origin is typing.Literal:
        return isinstance(value, str)
    if tp is float:
        return is_number(value)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is bool:
        return isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    return True  # Track/VehicleParams objects: checked by the scenario itself


def check_name(kind: str, name: str) -> str:
    """The canonical name, or :class:`StudyError` if it is no field of the scenario or vehicle."""
    name = canonical_name(name)
    if name.startswith("vehicle."):
        if kind != "mintime":
            raise StudyError(f"axis {name!r}: vehicle parameters can only vary in a mintime study")
        from core.params import VehicleParams

        numeric = [f.name for f in dataclasses.fields(VehicleParams) if f.name not in ("name", "controller")]
        if name[len("vehicle."):] not in numeric:
            raise StudyError(f"axis {name!r}: no such vehicle parameter (known: {', '.join(numeric)})")
        return name
    known = [n for n in _field_types(_scenario_class(kind)) if n not in ("options", "reference")]
    if name not in known:
        raise StudyError(f"axis {name!r}: no such {kind} scenario field (known: {', '.join(known)}, vehicle.<parameter>)")
    return name


def make_scenario(kind: str, fields: dict[str, Any]):
    """The scenario of ``kind`` from flat fields (``vehicle.X`` overrides the base vehicle)."""
    cls = _scenario_class(kind)
    types = _field_types(cls)
    kw: dict[str, Any] = {}
    veh: dict[str, Any] = {}
    for name, value in fields.items():
        if name in ("options", "reference"):
            kw[name] = value
            continue
        cname = check_name(kind, name)
        if cname.startswith("vehicle."):
            if not is_number(value):
                raise StudyError(f"axis {cname!r}: expected a number, got {value!r}")
            veh[cname[len("vehicle."):]] = float(value)
            continue
        if not _accepts(types[cname], value):
            if isinstance(value, float) and not math.isfinite(value) and _accepts(types[cname], 0.0):
                # (nan, inf, or a number too large for a float: 1e400 reads as inf)
                raise StudyError(f"axis {cname!r}: value {value!r} is not a finite number")
            raise StudyError(f"axis {cname!r}: value {value!r} has the wrong type (expected {_type_name(types[cname])})")
        takes_float = types[cname] is float or float in typing.get_args(types[cname])
        kw[cname] = float(value) if takes_float and is_number(value) else value
    if kind == "mintime":
        from core.mintime import SolveOptions

        bound = next((n for n in ("energy_kwh", "time_s") if kw.get(n) is not None), None)
        if kw.get("energy") is False and bound is not None:
            # (a budget or a time bound turns the energy model on: energy = false beside one contradicts it)
            raise StudyError(f"energy = false with {bound} = {kw[bound]:g}: a budget or a time bound needs the "
                             "energy model; drop energy = false")

        opts = kw.get("options")
        if isinstance(opts, dict):
            known = {f.name for f in dataclasses.fields(SolveOptions)}
            bad = sorted(set(opts) - known)
            if bad:
                raise StudyError(f"base.options: unknown option {bad[0]!r}")
            kw["options"] = SolveOptions(**{k: tuple(v) if isinstance(v, list) else v for k, v in opts.items()})
        if veh:
            from core.params import load_vehicle

            base = kw.get("vehicle", "mintime2014")
            vp = base if not isinstance(base, str) else load_vehicle(base)
            kw["vehicle"] = vp.replace(**veh)
    return cls(**kw)


def _type_name(tp) -> str:
    args = [a for a in typing.get_args(tp) if a is not type(None)] if typing.get_args(tp) else [tp]
    if typing.get_origin(tp) is typing.Literal:
        return "one of " + ", ".join(map(str, typing.get_args(tp)))
    return " or ".join(getattr(a, "__name__", str(a)) for a in args)



# -----------------------------------------------------------------------------------------
# TOML
# -----------------------------------------------------------------------------------------
def _flatten(table: dict[str, Any], where: str) -> dict[str, Any]:
    """``{"vehicle": {"mass_kg": x}}`` -> ``{"vehicle.mass_kg": x}`` (``vehicle.mass_kg = x`` in TOML)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict) and k == "vehicle":
            for kk, vv in v.items():
                out[f"vehicle.{kk}"] = vv
        elif isinstance(v, dict) and k not in ("options", "reference"):
            raise StudyError(f"{where}.{k}: a table is not a value")
        else:
            out[k] = v
    return out


def study_from_dict(data: dict[str, Any], *, source: str = "<study>") -> Study:
    """A :class:`Study` from the parsed TOML (names checked, aliases resolved)."""
    known = {"name", "kind", "base", "axes", "cases", "continuation", "description"}
    bad = sorted(set(data) - known)
    if bad:
        raise StudyError(f"{source}: unknown key {bad[0]!r} (known: {', '.join(sorted(known))})")
    kind = data.get("kind", "mintime")
    if kind not in KINDS:
        raise StudyError(f"{source}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    base_raw = data.get("base", {})
    if not isinstance(base_raw, dict):
        raise StudyError(f"{source}: [base] must be a table")
    base = []
    for k, v in _flatten(base_raw, "base").items():
        base.append((k if k in ("options", "reference") else check_name(kind, k), v))
    axes = []
    axes_raw = data.get("axes", {})
    if not isinstance(axes_raw, dict):
        raise StudyError(f"{source}: [axes] must be a table")
    for k, v in _flatten(axes_raw, "axes").items():
        name = check_name(kind, k)
        if not isinstance(v, list):
            raise StudyError(f"axis {name!r}: expected a list of values, got {v!r}")
        axes.append(Axis(name, tuple(v)))
    cases = []
    for i, c in enumerate(data.get("cases", [])):
        if not isinstance(c, dict) or not c:
            raise StudyError(f"{source}: cases[{i}] must be a non-empty table")
        cases.append(tuple((check_name(kind, k), v) for k, v in _flatten(c, f"cases[{i}]").items()))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise StudyError(f"{source}: name must be a non-empty string")
    return Study(name=name, kind=kind, base=tuple(base), axes=tuple(axes), cases=tuple(cases),
                 continuation=data.get("continuation", "check"), description=str(data.get("description", "")))


MAX_STUDY_BYTES = 1_000_000


def load_study(path: str | Path) -> Study:
    """Read a study TOML file (:class:`StudyError` for a missing, oversized or invalid file)."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_STUDY_BYTES:
            raise StudyError(f"{p}: larger than {MAX_STUDY_BYTES // 1000} kB, not a study file")
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StudyError(f"{p}: no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{p}: cannot read ({exc})") from None
    except StudyError:
        raise
    except ValueError as exc:  # TOMLDecodeError, an integer of more than 4300 digits
        raise StudyError(f"{p}: invalid TOML ({str(exc).split(';')[0]})") from None
    except RecursionError:
        raise StudyError(f"{p}: invalid TOML (nested too deeply)") from None
    return study_from_dict(data, source=str(p))
