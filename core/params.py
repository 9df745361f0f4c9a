"""Vehicle parameters as typed, validated, frozen dataclasses.

Presets reproduce Table A1 of both papers:

* ``mintime2014``: de Castro et al., "Minimum-time manoeuvring in electric vehicles with
  four wheel-individual-motors", VSD 2014, Table A1 (no motor limits are given there).
* ``safety2014``: de Castro et al., "Design of safety-oriented control allocation strategies
  for overactuated electric vehicles", VSD 2014, Table A1 (36 kW, 777 Nm per motor and the
  sliding-mode controller gains).

Both tables label the areas in m; they are m^2 (``docs/pitfalls.md``, "Slips in the papers' text").
Presets live as TOML in ``assets/vehicles/`` and a user's TOML file loads the same way.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from .energy import EnergyError, EnergyParams, energy_from_dict
from .paths import ASSETS_DIR
from .validation import check_number

VEHICLES_DIR = ASSETS_DIR / "vehicles"
MAX_VEHICLE_FILE_BYTES = 1 << 20
"""Largest vehicle TOML :func:`load_vehicle` reads (a real one is about 1 kB)."""
MU_MAX = 2.0
"""Largest peak friction coefficient accepted anywhere, [-]: a vehicle's ``mu_max``, a minimum-time
scenario's ``mu``, the closed loop's true and estimated friction and the CLI's ``--mu`` all lie in
(0, MU_MAX] (racing slicks on dry asphalt reach about 1.8; ``app.cliutil.MU_MAX`` is the CLI's copy)."""
V0_RANGE_KMH = (3.6, 500.0)
"""The start speeds a minimum-time scenario takes (``core.mintime.Scenario.v0_kmh``), km/h, inclusive.
Here beside :data:`MU_MAX` rather than in ``core.mintime`` so that the dashboard's process, which
never loads the solver, checks its entry speed against the same range (``app.cmd_solve.V0_RANGE_KMH``
is the CLI's copy)."""


class ParameterError(ValueError):
    """An invalid parameter value or an unknown parameter name."""


@dataclass(frozen=True)
class SlidingModeGains:
    """Gains of the sliding-mode speed controller (safety paper eqs 19, Table A1).

    Each tuple is ordered (x, y, psi).
    """

    k_a: tuple[float, float, float] = (2.9, 4.9, 2.6)
    """Switching gains k_aj of eq (19a), in m/s^2 (rad/s^2 for psi)."""
    k_eta: tuple[float, float, float] = (2.2, 0.7, 3.1)
    """Conditional-integrator gains k_eta_j of eqs (19b-c), in 1/s."""
    epsilon: tuple[float, float, float] = (1.7, 1.1, 0.14)
    """Boundary-layer widths epsilon_j of eq (19a), in m/s (rad/s for psi)."""
    q_weights: tuple[float, float, float] = (1.0, 1.0, 5.0)
    """Diagonal of the allocation slack weight Q (Table A1), on errors in N, N and N m."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if len(v) != 3 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ParameterError(f"controller.{f.name} must be three positive numbers, got {v!r}")


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of the two-track model (mintime eqs 1-13, safety eqs 1-12).

    Symbols in the papers are given in brackets.
    """

    name: str = "custom"
    """A label for the vehicle."""
    mass_kg: float = 1100.0
    """Vehicle mass [m]."""
    yaw_inertia_kgm2: float = 1800.0
    """Yaw inertia [I_z]."""
    cog_to_front_m: float = 1.2
    """Distance from the CoG to the front axle [a, l1]."""
    cog_to_rear_m: float = 1.3
    """Distance from the CoG to the rear axle [b, l2]."""
    cog_height_m: float = 0.54
    """Height of the CoG [h]."""
    track_width_m: float = 1.6
    """Track width, equal front and rear [c]."""
    wheel_radius_m: float = 0.3
    """Effective wheel radius [r]."""
    wheel_inertia_kgm2: float = 1.0
    """Wheel rotational inertia [J]; not given in either table, a typical value for a wheel with an in-wheel motor."""
    rolling_resistance: float = 0.013
    """Rolling resistance coefficient [f_r]."""
    drag_coeff_x: float = 0.35
    """Frontal aerodynamic drag coefficient [C_x]."""
    drag_coeff_y: float = 3.0
    """Lateral aerodynamic drag coefficient [C_y]."""
    frontal_area_m2: float = 1.8
    """Frontal area [A_x] (the tables print m; m^2 is meant)."""
    lateral_area_m2: float = 2.7
    """Lateral area [A_y] (the tables print m; m^2 is meant)."""
    air_density_kgm3: float = 1.206
    """Air density [rho]."""
    tyre_b: float = 7.0
    """Magic-formula stiffness factor [B] (mintime eq 9, safety eq 7)."""
    tyre_c: float = 1.6
    """Magic-formula shape factor [C]."""
    mu_max: float = 1.0
    """Peak tyre-road friction coefficient [D in mintime eq 9, mu_max in safety eq 7]."""
    max_steer_rad: float = math.radians(35.0)
    """Steering limit per wheel [delta_bar_F] (mintime Table A1: 35 degrees)."""
    roll_split_front: float = 1.0
    """Front lateral load-transfer factor [k_f] (safety eq 9)."""
    roll_split_rear: float = 1.0
    """Rear lateral load-transfer factor [k_r] (safety eq 9)."""
    motor_torque_max_nm: float = 777.0
    """Peak drive torque per in-wheel motor [T_bar] (safety Table A1), used by the ``motors`` limit set."""
    motor_power_max_w: float = 36_000.0
    """Peak drive power per in-wheel motor [P_bar] (safety Table A1), used by the ``motors`` limit set."""
    gravity_mps2: float = 9.81
    """Gravitational acceleration [g]."""
    controller: SlidingModeGains = field(default_factory=SlidingModeGains)
    """Motion-controller gains and allocation weights (safety Table A1)."""
    energy: EnergyParams | None = None
    """Motor/inverter losses, regeneration and battery limits (``[energy]`` table, ``core.energy``);
    ``None``: no energy model (energy-limited solves are refused)."""

    def __post_init__(self) -> None:
        positive = (
            "mass_kg", "yaw_inertia_kgm2", "cog_to_front_m", "cog_to_rear_m", "cog_height_m",
            "track_width_m", "wheel_radius_m", "wheel_inertia_kgm2", "frontal_area_m2",
            "lateral_area_m2", "air_density_kgm3", "tyre_b", "tyre_c", "max_steer_rad",
            "motor_torque_max_nm", "motor_power_max_w", "gravity_mps2",
        )
        if not isinstance(self.name, str):  # `name = 5` in a vehicle file was taken as the name
            raise ParameterError(f"name must be a string, got {self.name!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("name", "controller", "energy"):
                continue
            check_number(v, f.name, ParameterError, what="a finite number")
            if f.name in positive:
                check_number(v, f.name, ParameterError, lo=0.0, lo_open=True, what="positive")
        for name in ("rolling_resistance", "drag_coeff_x", "drag_coeff_y"):
            if getattr(self, name) < 0:
                raise ParameterError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if not 0 < self.mu_max <= MU_MAX:
            raise ParameterError(f"mu_max must lie in (0, {MU_MAX:g}], got {self.mu_max!r}")
        if self.max_steer_rad >= math.pi / 2:
            raise ParameterError(f"max_steer_rad must be below pi/2, got {self.max_steer_rad!r}")
        if self.energy is not None and not isinstance(self.energy, EnergyParams):
            raise ParameterError(f"energy must be EnergyParams or None, got {type(self.energy).__name__}")
        if self.roll_split_front <= 0 or self.roll_split_rear <= 0:
            raise ParameterError("roll_split_front and roll_split_rear must be positive")
        # Safety eq (9): the lateral loads balance the roll moment m h a_y only if
        # (l2 k_f + l1 k_r) / (l1 + l2) = 1 (docs/pitfalls.md, "Roll split").
        balance = (self.cog_to_rear_m * self.roll_split_front + self.cog_to_front_m * self.roll_split_rear) / self.wheelbase_m
        if abs(balance - 1.0) > 1e-9:
            raise ParameterError(
                f"roll_split_front/roll_split_rear break the roll-moment balance: "
                f"(l2 k_f + l1 k_r)/(l1 + l2) = {balance:.6f}, must be 1"
            )

    # Derived quantities --------------------------------------------------------------
    @property
    def wheelbase_m(self) -> float:
        """a + b."""
        return self.cog_to_front_m + self.cog_to_rear_m

    @property
    def aero_x(self) -> float:
        """nu_x = rho/2 C_x A_x, in kg/m (mintime Appendix 2)."""
        return 0.5 * self.air_density_kgm3 * self.drag_coeff_x * self.frontal_area_m2

    @property
    def aero_y(self) -> float:
        """nu_y = rho/2 C_y A_y, in kg/m (mintime Appendix 2)."""
        return 0.5 * self.air_density_kgm3 * self.drag_coeff_y * self.lateral_area_m2

    @property
    def static_loads_n(self) -> tuple[float, float, float, float]:
        """F_z^0 of mintime eq (4), order (1l, 1r, 2l, 2r)."""
        k = self.mass_kg * self.gravity_mps2 / (2 * self.wheelbase_m)
        return (k * self.cog_to_rear_m, k * self.cog_to_rear_m, k * self.cog_to_front_m, k * self.cog_to_front_m)

    def replace(self, **changes) -> VehicleParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["controller"] = {k: list(v) for k, v in d["controller"].items()}
        if d["energy"] is None:
            d.pop("energy")  # a vehicle without an energy model describes itself as before
        else:
            d["energy"] = self.energy.to_dict()  # an efficiency map only when there is one
        return d


_DEG_KEYS = {"max_steer_deg": "max_steer_rad"}


OPTIONAL_IN_FILE = ("name", "gravity_mps2", "controller", "energy")
"""Fields a complete vehicle file may leave out: its name, g (9.81 m/s^2), the controller gains
(Table A1 of the safety paper) and the ``[energy]`` section (without it: no energy model). Every other field of :class:`VehicleParams` must be given, or
the file must name the preset it starts from (``base = "safety2014"``)."""


def vehicle_from_dict(data: dict, *, source: str = "<dict>", complete: bool = False) -> VehicleParams:
    """Build :class:`VehicleParams` from a flat mapping (as read from TOML).

    ``max_steer_deg`` is accepted in place of ``max_steer_rad``; a ``[controller]`` table
    fills :class:`SlidingModeGains`. Unknown keys raise :class:`ParameterError` naming them.
    ``base = "NAME"`` starts from a bundled preset and changes only the fields given; without
    it and with ``complete=True`` (a vehicle file) every field but :data:`OPTIONAL_IN_FILE`
    must be present, otherwise one line lists the missing ones (a file that sets only
    ``mass_kg`` would silently run on default values for everything else).
    """
    data = dict(data)
    known = {f.name for f in fields(VehicleParams)}
    kwargs: dict = {}
    base = data.pop("base", None)
    if base is not None:
        if not isinstance(base, str) or Path(base).suffix or base not in vehicle_presets():
            raise ParameterError(f"{source}: base must name a preset ({', '.join(vehicle_presets())}), got {base!r}")
    given = set(data) | {_DEG_KEYS[k] for k in data if k in _DEG_KEYS}
    ctrl = data.pop("controller", None)
    energy = data.pop("energy", None)
    for key, value in data.items():
        if key in _DEG_KEYS:
            if _DEG_KEYS[key] in data:
                raise ParameterError(f"{source}: give either {key} or {_DEG_KEYS[key]}, not both")
            # checked in the file's degrees (the radian field's message read 'got 3.124' for 179)
            check_number(value, f"{source}: {key}", ParameterError, lo=0.0, lo_open=True,
                         hi=math.nextafter(90.0, 0.0), what="positive and below 90 (degrees)")
            kwargs[_DEG_KEYS[key]] = math.radians(value)
        elif key in known:
            kwargs[key] = value
        else:
            raise ParameterError(f"{source}: unknown vehicle parameter {key!r}")
    if ctrl is not None:
        if not isinstance(ctrl, dict):
            raise ParameterError(f"{source}: [controller] must be a table")
        cknown = {f.name for f in fields(SlidingModeGains)}
        for key in ctrl:
            if key not in cknown:
                raise ParameterError(f"{source}: unknown controller parameter {key!r}")
        gains = {}
        for key, v in ctrl.items():
            try:
                if not isinstance(v, (list, tuple)) or any(isinstance(x, bool) for x in v):
                    raise TypeError
                gains[key] = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ParameterError(f"{source}: controller.{key} must be three positive numbers, got {v!r}") from None
        try:
            kwargs["controller"] = SlidingModeGains(**gains)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None
    if energy is not None:
        try:
            kwargs["energy"] = energy_from_dict(energy, source=source)
        except EnergyError as exc:
            raise ParameterError(str(exc)) from None
    try:
        if base is not None:
            start = load_vehicle(base)
            kwargs.setdefault("name", Path(source).stem if source != "<dict>" else f"{base}-modified")
            return dataclasses.replace(start, **kwargs)
        params = VehicleParams(**kwargs)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    except TypeError as exc:  # a value of the wrong kind reaching the dataclass
        raise ParameterError(f"{source}: {exc}") from None
    if complete:
        missing = [f.name for f in fields(VehicleParams) if f.name not in given and f.name not in OPTIONAL_IN_FILE]
        if missing:
            raise ParameterError(f"{source}: incomplete vehicle, missing {', '.join(missing)} "
                                 f"(or name the preset it starts from: base = \"{vehicle_presets()[-1]}\")")
    return params


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """Load a preset by name (``mintime2014``, ``safety2014``) or a user's TOML file."""
    p = Path(name_or_path)
    if p.suffix != ".toml":
        cand = VEHICLES_DIR / f"{name_or_path}.toml"
        if not cand.exists() and p.is_dir():
            raise ParameterError(f"{p}: is a directory, not a vehicle file (a preset name or a .toml file)")
        if not cand.exists():
            # (none: $TORQUELAB_ASSETS names a folder without vehicles/; the message said only 'presets:')
            raise ParameterError(f"unknown vehicle {str(name_or_path)!r}; presets: "
                                 f"{', '.join(vehicle_presets()) or f'none in {VEHICLES_DIR}'}")
        p = cand
    if p.is_dir():
        raise ParameterError(f"{p}: is a directory, not a vehicle file")
    if not p.exists():
        raise ParameterError(f"vehicle file not found: {p}")
    try:
        size = p.stat().st_size
        if size > MAX_VEHICLE_FILE_BYTES:
            raise ParameterError(f"{p.name}: {size} bytes, more than a vehicle file's {MAX_VEHICLE_FILE_BYTES}")
        data = tomllib.loads(p.read_text())
    except ParameterError:
        raise
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an integer of more than 4300 digits
        raise ParameterError(f"{p.name}: not valid TOML ({' '.join(str(exc).split(';')[0].split())})") from None
    except RecursionError:
        raise ParameterError(f"{p.name}: not valid TOML (nested too deeply)") from None
    return vehicle_from_dict(data, source=p.name, complete=True)


def vehicle_presets() -> list[str]:
    """Names of the bundled vehicle presets."""
    return sorted(f.stem for f in VEHICLES_DIR.glob("*.toml"))
