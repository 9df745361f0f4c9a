"""A plant richer than the controller's model: the safety paper's CarSim stand-in (section 6).

The safety paper tests its controller in CarSim, "a high-fidelity simulator" whose dynamics the
controller never modelled (suspension, compliance, roll and pitch). :class:`RichPlant` adds, on
top of the design plant :class:`core.closedloop.Plant` (``body_ode`` of safety eqs 4-12 + motor
limits + slip limiter), each switched on or off by its table in a plant file (``assets/plants/``):

* **suspension** (:class:`Suspension`): roll and pitch of the sprung mass on springs, anti-roll
  bars and dampers about roll and pitch centres, so the load transfer lags the accelerations
  instead of following them quasi-statically (eq 9). Per axle the lateral transfer is
  (k_phi,axle phi + c_phi,axle phi' + m a_y (l_other / l) h_rc,axle) / c, the longitudinal one
  (k_theta theta + c_theta theta' + m a_x h_pc) / l, with

      I_phi phi''     = m e_r a_y + m g e_r phi     - k_phi phi     - c_phi phi'
      I_theta theta'' = m e_p a_x + m g e_p theta   - k_theta theta - c_theta theta'

  (phi > 0: the body leans to the right, loading the right wheels; theta > 0: nose up, loading
  the rear; e_r, e_p the CoG heights above the roll axis and the pitch centre; the whole mass is
  taken as sprung, heave is not modelled, so the loads always sum to m g). The loop between the
  tyre forces and the geometric (roll/pitch-centre) part of the loads is closed exactly with
  :func:`core.vehicle.solve_load_loop`, the same function ``body_ode`` uses;
* **tyre relaxation** (:class:`TyreRelaxation`): first-order slip dynamics in the slip-velocity
  form, sigma_x kappa' = (omega r - v_L) - |v_L| kappa and sigma_y tan(alpha)' = -v_C - |v_L|
  tan(alpha) (Pacejka 2002, ch. 7), which settle on the kinematic slips of eq (5) and, unlike
  them, stay finite at standstill (docs/pitfalls.md "A richer plant": they remove the wheel-spin stiffness);
* **actuators** (:class:`Actuators`): motor torque with a first-order lag and a rate limit,
  friction brakes with their own lag (the motor regenerates down to minus its drive limit, the
  brake takes the rest), steering with a lag and a rate limit;
* **sensors** (:class:`Sensors`): what the controller reads (v, the pose) is delayed and noisy;
* **parameters that differ** from the controller's (``[vehicle]`` table: mass, yaw inertia, CoG
  height, tyre B and C, ...).

With every table off the rich plant runs exactly the design plant's equations (same functions of
:mod:`core.vehicle`, same actuator limits; tested to round-off). Motor faults
(:mod:`core.faults`) enter as a per-wheel input of the step function.

State layout: :data:`LAYOUT` (named blocks; the first ten entries are the design plant's state
:data:`core.closedloop.STATE_NAMES`, the extra states stay constant when their table is off).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from . import tyre, vehicle
from .closedloop import BRAKE_FADE_RADPS, INPUT, OMEGA_POWER_MIN_RADPS, SLIP_GAIN_1PS, Plant
from .layout import VectorLayout
from .params import ParameterError, VehicleParams
from .paths import ASSETS_DIR
from .validation import check_number, check_positive

PLANTS_DIR = ASSETS_DIR / "plants"


class PlantError(ValueError):
    """A bad plant file or plant option (one-line message naming the field)."""


# ---------------------------------------------------------------------------------------------
# State layout
# ---------------------------------------------------------------------------------------------

LAYOUT = VectorLayout((
    ("vx", 1), ("vy", 1), ("r", 1), ("omega", 4), ("x", 1), ("y", 1), ("psi", 1),     # design plant
    ("roll", 1), ("roll_rate", 1), ("pitch", 1), ("pitch_rate", 1),                     # suspension
    ("kappa", 4), ("tan_alpha", 4),                                                     # tyre relaxation
    ("motor_torque", 4), ("brake_torque", 4), ("steer", 4),                             # actuators
))
"""State of :class:`RichPlant`: body velocities, wheel speeds, pose (as the design plant), roll and
pitch angles and rates (rad, rad/s), relaxed slips kappa and tan(alpha), motor and brake torques
(N m) and steer angles (rad) per wheel (fl, fr, rl, rr)."""

FAULT = VectorLayout((("drive_scale", 4), ("stuck", 4), ("stuck_torque", 4)))
"""Per-wheel fault input of the step function: drive scale, stuck flag, stuck torque (N m)."""
FAULT_INPUTS = FAULT.size
"""Length of the fault input."""
NO_FAULT = np.concatenate([np.ones(4), np.zeros(8)])
"""The fault input of a healthy car."""


# ---------------------------------------------------------------------------------------------
# Parameter groups (one table each in a plant file)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Suspension:
    """Roll and pitch of the sprung mass on springs, anti-roll bars and dampers (values at the wheel)."""

    wheel_rate_front_npm: float
    """Spring rate per front wheel at the wheel centre, N/m."""
    wheel_rate_rear_npm: float
    """Spring rate per rear wheel, N/m."""
    damper_front_nspm: float
    """Damper rate per front wheel at the wheel, N s/m."""
    damper_rear_nspm: float
    """Damper rate per rear wheel, N s/m."""
    antiroll_front_nmprad: float
    """Front anti-roll bar stiffness, N m/rad (0: none)."""
    antiroll_rear_nmprad: float
    """Rear anti-roll bar stiffness, N m/rad."""
    roll_centre_front_m: float
    """Front roll-centre height, m."""
    roll_centre_rear_m: float
    """Rear roll-centre height, m."""
    pitch_centre_m: float
    """Pitch-centre height (0: no anti-dive/anti-squat geometry), m."""
    roll_inertia_kgm2: float
    """Roll inertia of the sprung mass about its CoG, kg m^2."""
    pitch_inertia_kgm2: float
    """Pitch inertia of the sprung mass about its CoG, kg m^2."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            nonneg = f.name.startswith(("antiroll", "pitch_centre"))
            check_number(v, f"suspension.{f.name}", PlantError, lo=0.0, lo_open=not nonneg,
                         what=f"a {'non-negative' if nonneg else 'positive'} number")

    def derived(self, p: VehicleParams) -> dict[str, float]:
        """Axle roll stiffness and damping, pitch stiffness and damping, arms and inertias for ``p``.

        k_phi,axle = k_w c^2 / 2 + k_arb, c_phi,axle = c_w c^2 / 2, k_theta = 2 (k_wf a^2 + k_wr b^2),
        c_theta = 2 (c_wf a^2 + c_wr b^2); the roll axis passes under the CoG at
        h_ra = (h_rf b + h_rr a) / l; e_r = h - h_ra, e_p = h - h_pc; inertias about the axes
        I_phi = I_xx + m e_r^2, I_theta = I_yy + m e_p^2. The effective stiffnesses subtract the
        gravity term m g e (the CoG moving sideways as the body rolls); the damping ratios follow.
        """
        c2 = p.track_width_m ** 2 / 2
        a, b, L, m, g, h = p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m, p.mass_kg, p.gravity_mps2, p.cog_height_m
        k_rf = self.wheel_rate_front_npm * c2 + self.antiroll_front_nmprad
        k_rr = self.wheel_rate_rear_npm * c2 + self.antiroll_rear_nmprad
        c_rf, c_rr = self.damper_front_nspm * c2, self.damper_rear_nspm * c2
        k_p = 2 * (self.wheel_rate_front_npm * a * a + self.wheel_rate_rear_npm * b * b)
        c_p = 2 * (self.damper_front_nspm * a * a + self.damper_rear_nspm * b * b)
        h_ra = (self.roll_centre_front_m * b + self.roll_centre_rear_m * a) / L
        e_r, e_p = h - h_ra, h - self.pitch_centre_m
        i_r, i_p = self.roll_inertia_kgm2 + m * e_r * e_r, self.pitch_inertia_kgm2 + m * e_p * e_p
        k_r_eff, k_p_eff = k_rf + k_rr - m * g * e_r, k_p - m * g * e_p
        d = {"k_roll_front": k_rf, "k_roll_rear": k_rr, "c_roll_front": c_rf, "c_roll_rear": c_rr,
             "k_pitch": k_p, "c_pitch": c_p, "roll_axis_height_m": h_ra, "e_roll_m": e_r, "e_pitch_m": e_p,
             "i_roll": i_r, "i_pitch": i_p, "k_roll_eff": k_r_eff, "k_pitch_eff": k_p_eff}
        if k_r_eff <= 0 or k_p_eff <= 0:
            raise PlantError(f"suspension too soft for this car: roll stiffness {k_rf + k_rr:.0f} N m/rad and pitch "
                             f"stiffness {k_p:.0f} N m/rad must exceed m g e ({m * g * e_r:.0f}, {m * g * e_p:.0f})")
        d["roll_frequency_hz"] = math.sqrt(k_r_eff / i_r) / (2 * math.pi)
        d["pitch_frequency_hz"] = math.sqrt(k_p_eff / i_p) / (2 * math.pi)
        d["roll_damping_ratio"] = (c_rf + c_rr) / (2 * math.sqrt(k_r_eff * i_r))
        d["pitch_damping_ratio"] = c_p / (2 * math.sqrt(k_p_eff * i_p))
        return d


@dataclass(frozen=True)
class TyreRelaxation:
    """First-order slip dynamics (relaxation lengths)."""

    longitudinal_m: float
    """Longitudinal relaxation length sigma_x, m."""
    lateral_m: float
    """Lateral relaxation length sigma_y, m."""

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(getattr(self, f.name), f"relaxation.{f.name}", PlantError)


@dataclass(frozen=True)
class Actuators:
    """Motor, friction-brake and steering actuator dynamics."""

    motor_time_constant_s: float
    """First-order lag of the motor torque, s."""
    motor_rate_nmps: float
    """Largest rate of change of the motor torque, N m/s."""
    brake_time_constant_s: float
    """First-order lag of the friction-brake torque, s."""
    steer_time_constant_s: float
    """First-order lag of the steer angle, s."""
    steer_rate_radps: float
    """Largest steer rate at the wheel, rad/s."""

    def __post_init__(self) -> None:
        for f in fields(self):
            check_positive(getattr(self, f.name), f"actuators.{f.name}", PlantError)


@dataclass(frozen=True)
class Sensors:
    """What the controller reads: the state delayed and with white noise (seeded)."""

    delay_s: float
    """Measurement delay of v, the wheel speeds and the pose, s (rounded to whole control periods)."""
    noise_vx_mps: float
    """Standard deviation of the noise on v_x, m/s."""
    noise_vy_mps: float
    """Standard deviation of the noise on v_y, m/s."""
    noise_yaw_rate_radps: float
    """Standard deviation of the noise on the yaw rate, rad/s."""
    seed: int = 0
    """Seed of the noise generator (runs are reproducible)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "seed":
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise PlantError(f"sensors.seed must be a non-negative integer, got {v!r}")
                continue
            check_number(v, f"sensors.{f.name}", PlantError, lo=0.0, what="a non-negative number")


VEHICLE_OVERRIDES = ("mass_kg", "yaw_inertia_kgm2", "cog_height_m", "tyre_b", "tyre_c", "wheel_inertia_kgm2",
                     "cog_to_front_m", "cog_to_rear_m")
"""Vehicle parameters a plant file may set differently from the controller's vehicle."""


@dataclass(frozen=True)
class PlantSpec:
    """Which extras the plant has, and their parameters (``None``: the extra is off)."""

    name: str = "design"
    """Label: the file's ``name``, else its stem (``design`` for the design plant); it names the
    plant in a run's label, its JSON ``plant`` field and its vehicle (``safety2014+rich``)."""
    suspension: Suspension | None = None
    """Roll and pitch dynamics; off: quasi-static loads (eq 9)."""
    relaxation: TyreRelaxation | None = None
    """Tyre relaxation; off: kinematic slips (eq 5)."""
    actuators: Actuators | None = None
    """Actuator dynamics; off: commands act at once (the paper's section 2.5 assumption)."""
    sensors: Sensors | None = None
    """Measurement delay and noise; off: the controller reads the true state."""
    vehicle: tuple[tuple[str, float], ...] = ()
    """Plant parameters that differ from the controller's, as (name, value) pairs."""
    source: str = "built in: the design plant (every extra off)"
    """Where the spec came from."""
    vehicle_written_for: str | None = None
    """The vehicle preset the :attr:`vehicle` values were written for (``[vehicle] written_for``
    in the file): with another controller vehicle each value is scaled by its ratio to that
    preset's (the bundled rich plant's +60 kg on safety2014's 1100 kg is +5.5 % of any car's
    mass; taken as they are, its safety2014 values gave a mintime2014 controller a plant with
    58 % of its yaw inertia). ``None``: the values are taken as they are, whatever the vehicle."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise PlantError(f"name must be a non-empty string, got {self.name!r}")
        for k, v in self.vehicle:
            if k not in VEHICLE_OVERRIDES:
                raise PlantError(f"vehicle.{k} cannot differ in the plant; allowed: {', '.join(VEHICLE_OVERRIDES)}")
            check_positive(v, f"vehicle.{k}", PlantError)

    @property
    def is_design(self) -> bool:
        """True when every extra is off (the plant is then the design plant)."""
        return all(x is None for x in (self.suspension, self.relaxation, self.actuators, self.sensors)) and not self.vehicle

    def vehicle_params(self, controller_params: VehicleParams) -> VehicleParams:
        """The plant's vehicle: the controller's with the ``[vehicle]`` overrides."""
        if not self.vehicle:
            return controller_params
        values = dict(self.vehicle)
        if self.vehicle_written_for is not None:
            from .params import load_vehicle

            ref = load_vehicle(self.vehicle_written_for)
            # the same ratio to the controller's value as to the preset's (exactly the file's value
            # when the controller's equals the preset's)
            values = {k: v if getattr(controller_params, k) == getattr(ref, k)
                      else v / getattr(ref, k) * getattr(controller_params, k) for k, v in values.items()}
        try:
            return controller_params.replace(name=f"{controller_params.name}+{self.name}", **values)
        except ParameterError as exc:
            raise PlantError(f"plant {self.name}: {exc}") from None

    def to_dict(self) -> dict:
        out: dict = {"name": self.name}
        for key in ("suspension", "relaxation", "actuators", "sensors"):
            g = getattr(self, key)
            out[key] = None if g is None else {f.name: getattr(g, f.name) for f in fields(g)}
        out["vehicle"] = dict(self.vehicle)
        if self.vehicle_written_for is not None:
            out["vehicle_written_for"] = self.vehicle_written_for
        return out


_GROUPS = {"suspension": Suspension, "relaxation": TyreRelaxation, "actuators": Actuators, "sensors": Sensors}


def plant_from_dict(data: dict, *, name: str = "custom", source: str = "<dict>") -> PlantSpec:
    """Build a :class:`PlantSpec` from a mapping as read from a plant TOML.

    Each of ``[suspension]``, ``[relaxation]``, ``[actuators]``, ``[sensors]`` holds ``enabled``
    (bool) and every field of its dataclass; ``[vehicle]`` the overrides. ``name`` (a non-empty
    string; default ``name``, the file's stem) labels the plant, ``description`` is for people (a
    string, not read further). Missing, unknown or non-physical values raise :class:`PlantError`
    naming the field (an unknown top-level key: with the allowed ones).
    """
    if not isinstance(data, dict):
        raise PlantError(f"{source}: a plant file must be a TOML table")
    known = ("name", "description", *_GROUPS, "vehicle")
    for key in data:
        if key not in known:
            raise PlantError(f"{source}: unknown plant table or key {key!r} (allowed: {', '.join(known)})")
    # (name = 3 was taken as the name "3", name = true as "True": refused, as a vehicle file's name is)
    label = data.get("name", name)
    if not isinstance(label, str) or not label.strip():
        raise PlantError(f"{source}: name must be a non-empty string, got {label!r}")
    desc = data.get("description", "")
    if not isinstance(desc, str):  # (read by people only: the file's one-line summary)
        raise PlantError(f"{source}: description must be a string, got {desc!r}")
    kw: dict = {"name": label, "source": source}
    for key, cls in _GROUPS.items():
        tab = data.get(key)
        if tab is None:
            continue
        if not isinstance(tab, dict):
            raise PlantError(f"{source}: [{key}] must be a table")
        en = tab.get("enabled", True)
        if not isinstance(en, bool):
            raise PlantError(f"{source}: {key}.enabled must be true or false, got {en!r}")
        names = {f.name for f in fields(cls)}
        for k in tab:
            if k != "enabled" and k not in names:
                raise PlantError(f"{source}: unknown parameter {key}.{k}")
        required = [f.name for f in fields(cls) if f.name != "seed"]
        missing = [k for k in required if k not in tab]
        if missing:
            raise PlantError(f"{source}: missing {key}.{missing[0]}")
        try:
            group = cls(**{k: v for k, v in tab.items() if k != "enabled"})
        except PlantError as exc:
            raise PlantError(f"{source}: {exc}") from None
        if en:
            kw[key] = group
    veh = data.get("vehicle", {})
    if not isinstance(veh, dict):
        raise PlantError(f"{source}: [vehicle] must be a table")
    veh = dict(veh)
    written_for = veh.pop("written_for", None)
    if written_for is not None:
        from .params import vehicle_presets

        if not isinstance(written_for, str) or written_for not in vehicle_presets():
            raise PlantError(f"{source}: vehicle.written_for must name a vehicle preset "
                             f"({', '.join(vehicle_presets())}), got {written_for!r}")
        kw["vehicle_written_for"] = written_for
    try:
        return PlantSpec(vehicle=tuple(sorted(veh.items())), **kw)
    except PlantError as exc:
        raise PlantError(f"{source}: {exc}") from None


def load_plant(name_or_path: str | Path) -> PlantSpec:
    """``design`` (every extra off), a bundled plant by name (``rich``) or a plant TOML file."""
    if isinstance(name_or_path, PlantSpec):
        return name_or_path
    if str(name_or_path) == "design":
        return PlantSpec()
    p = Path(name_or_path)
    if p.suffix != ".toml":
        cand = PLANTS_DIR / f"{name_or_path}.toml"
        if not cand.exists():
            raise PlantError(f"unknown plant {str(name_or_path)!r}; choose design, {', '.join(plant_presets())} or a TOML file")
        p = cand
    if not p.is_file():
        raise PlantError(f"plant file not found: {p}")
    if p.stat().st_size > 1_000_000:
        raise PlantError(f"{p.name}: plant file larger than 1 MB")
    try:
        data = tomllib.loads(p.read_text())
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an integer of more than 4300 digits
        raise PlantError(f"{p.name}: not valid TOML ({str(exc).split(';')[0]})") from None
    except RecursionError:
        raise PlantError(f"{p.name}: not valid TOML (nested too deeply)") from None
    return plant_from_dict(data, name=p.stem, source=p.name)


def plant_presets() -> list[str]:
    """Names of the bundled plant files."""
    return sorted(f.stem for f in PLANTS_DIR.glob("*.toml"))


# ---------------------------------------------------------------------------------------------
# The plant
# ---------------------------------------------------------------------------------------------

class RichPlant(Plant):
    """The design plant plus the extras of a :class:`PlantSpec` (see the module docstring).

    Parameters
    ----------
    params : VehicleParams
        The controller's vehicle; the plant applies ``spec.vehicle`` on top.
    spec : PlantSpec
    plant_dt_s, substeps, limits, brake_torque_min_nm, slip_limiter
        As :class:`core.closedloop.Plant`.

    :meth:`step` and :meth:`outputs` take a fault input (:data:`FAULT_INPUTS` values,
    :meth:`core.faults.FaultSchedule.plant_input`); without one the car is healthy.
    """

    def __init__(self, params: VehicleParams, spec: PlantSpec | None = None, **kw):
        self.spec = spec or PlantSpec()
        super().__init__(self.spec.vehicle_params(params), **kw)
        self.susp = None if self.spec.suspension is None else self.spec.suspension.derived(self.params)

    # -- symbolic pieces --------------------------------------------------------------------
    def _torque_bounds(self, om, fault):
        """Per-wheel drive bound (motor torque and power limits times the drive scale) and stuck data.

        A stuck motor holds its torque only within what the machine can give at this wheel speed
        (the torque and power limits, either sign): 2000 N m from a 777 N m / 36 kW motor, or
        777 N m at 80 km/h (57 kW), would be torque from nowhere."""
        p = self.params
        if self.limits == "motors":
            t_hi = ca.fmin(p.motor_torque_max_nm, p.motor_power_max_w / ca.fmax(om, OMEGA_POWER_MIN_RADPS))
        else:
            t_hi = ca.DM.ones(4) * 1e5
        scale, stuck, t_stuck = fault[FAULT["drive_scale"]], fault[FAULT["stuck"]], fault[FAULT["stuck_torque"]]
        return scale * t_hi, stuck, ca.fmin(ca.fmax(t_stuck, -t_hi), t_hi)

    def _slip_limit(self, t, om, f_l, v_l, t_hi):
        """The design plant's ideal slip limiter (ABS / traction control) on a torque."""
        p = self.params
        r, J = p.wheel_radius_m, p.wheel_inertia_kgm2
        kappa = (om * r - v_l) / vehicle.smooth_abs(v_l)
        gain = J * SLIP_GAIN_1PS * vehicle.smooth_abs(v_l) / r
        t_slip_hi = r * f_l + gain * (self.kappa_max - kappa)
        t_slip_lo = r * f_l + gain * (self.kappa_min - kappa)
        t = ca.fmin(ca.fmax(t, t_slip_lo), t_slip_hi)
        return ca.fmin(ca.fmax(t, self.brake_min), t_hi)

    def _rhs_rich(self, x, u, mu, fault):
        """x' and the algebraic outputs (the design plant's equations where an extra is off)."""
        p, L, spec = self.params, LAYOUT, self.spec
        vx, vy, r = x[L.index("vx")], x[L.index("vy")], x[L.index("r")]
        om = x[L["omega"]]
        lim = p.max_steer_rad
        delta_cmd = ca.fmin(ca.fmax(u[INPUT["steer"]], -lim), lim)
        dx = ca.SX.zeros(LAYOUT.size)
        act = spec.actuators
        if act is not None:
            delta = x[L["steer"]]
            rate = ca.fmin(ca.fmax((delta_cmd - delta) / act.steer_time_constant_s, -act.steer_rate_radps), act.steer_rate_radps)
            dx[L["steer"]] = rate
        else:
            delta = delta_cmd
        v_l, v_c = vehicle.wheel_velocities(vx, vy, r, delta, p)
        rel = spec.relaxation
        if rel is not None:
            kappa, tan_a = x[L["kappa"]], x[L["tan_alpha"]]
            vls = vehicle.smooth_abs(v_l)
            dx[L["kappa"]] = (om * p.wheel_radius_m - v_l - vls * kappa) / rel.longitudinal_m
            dx[L["tan_alpha"]] = (-v_c - vls * tan_a) / rel.lateral_m
        else:
            kappa, alpha = vehicle.slips(vx, vy, r, delta, om, p)
            tan_a = ca.tan(alpha)
        sl, sc = tyre.theoretical_slips(kappa, tan_a)
        ul, uc = tyre.forces_from_theoretical(sl, sc, 1.0, mu, p.tyre_b, p.tyre_c)
        gx, gy = vehicle.rotate_to_body(ul, uc, delta)
        res = vehicle.resistance(vx, vy, p)
        s = self.susp
        if s is not None:
            sp = spec.suspension
            phi, dphi = x[L.index("roll")], x[L.index("roll_rate")]
            th, dth = x[L.index("pitch")], x[L.index("pitch_rate")]
            a, b, lw, c, m = p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m, p.track_width_m, p.mass_kg
            fz0 = ca.DM(p.static_loads_n)

            def loads(ax, ay):
                d_f = (s["k_roll_front"] * phi + s["c_roll_front"] * dphi + m * ay * (b / lw) * sp.roll_centre_front_m) / c
                d_r = (s["k_roll_rear"] * phi + s["c_roll_rear"] * dphi + m * ay * (a / lw) * sp.roll_centre_rear_m) / c
                d_p = (s["k_pitch"] * th + s["c_pitch"] * dth + m * ax * sp.pitch_centre_m) / lw
                return fz0 + ca.vertcat(-d_p / 2 - d_f, -d_p / 2 + d_f, d_p / 2 - d_r, d_p / 2 + d_r)
        else:
            def loads(ax, ay):
                return vehicle.vertical_loads(ax, ay, p)
        ax, ay, fz = vehicle.solve_load_loop(gx, gy, loads, res, p.mass_kg)
        f_l, f_c = ul * fz, uc * fz
        fx, fy = vehicle.rotate_to_body(f_l, f_c, delta)
        gen = vehicle.generalised_forces(fx, fy, p)
        acc = vehicle.body_accelerations(vx, vy, r, gen, p)
        if s is not None:
            g, m = p.gravity_mps2, p.mass_kg
            dx[L.index("roll")] = dphi
            dx[L.index("roll_rate")] = (m * s["e_roll_m"] * (ay + g * phi) - (s["k_roll_front"] + s["k_roll_rear"]) * phi
                                        - (s["c_roll_front"] + s["c_roll_rear"]) * dphi) / s["i_roll"]
            dx[L.index("pitch")] = dth
            dx[L.index("pitch_rate")] = (m * s["e_pitch_m"] * (ax + g * th) - s["k_pitch"] * th - s["c_pitch"] * dth) / s["i_pitch"]
        # Actuators: drive bound per wheel (faults scale it), stuck motors, slip limiter, brake fade.
        t_hi, stuck, t_stuck = self._torque_bounds(om, fault)
        t_hi_eff = ca.if_else(stuck > 0.5, t_stuck, t_hi)
        t_cmd = u[INPUT["torque"]]
        if act is None:
            t = ca.fmin(ca.fmax(t_cmd, self.brake_min), t_hi_eff)
            if self.slip_limiter:
                t = self._slip_limit(t, om, f_l, v_l, t_hi_eff)
        else:
            t_c = ca.fmin(ca.fmax(t_cmd, self.brake_min), t_hi_eff)
            if self.slip_limiter:
                t_c = self._slip_limit(t_c, om, f_l, v_l, t_hi_eff)
            m_cmd = ca.fmin(ca.fmax(t_c, -t_hi), t_hi)                 # the motor regenerates down to -its bound
            m_out = ca.if_else(stuck > 0.5, t_stuck, m_cmd)
            b_cmd = ca.fmax(ca.fmin(t_c - m_out, 0), self.brake_min)    # the friction brake takes the rest
            tm, tb = x[L["motor_torque"]], x[L["brake_torque"]]
            dx[L["motor_torque"]] = ca.fmin(ca.fmax((m_cmd - tm) / act.motor_time_constant_s, -act.motor_rate_nmps),
                                            act.motor_rate_nmps)
            dx[L["brake_torque"]] = (b_cmd - tb) / act.brake_time_constant_s
            t = ca.if_else(stuck > 0.5, t_stuck, tm) + tb
        fade = ca.tanh(ca.fmax(om, 0) / BRAKE_FADE_RADPS)
        torque = ca.if_else(t < 0, t * fade, t)
        dx[L["omega"]] = vehicle.wheel_acceleration(torque, f_l, p)
        psi = x[L.index("psi")]
        dx[L.span("vx", "r")] = acc
        dx[L.index("x")] = vx * ca.cos(psi) - vy * ca.sin(psi)
        dx[L.index("y")] = vx * ca.sin(psi) + vy * ca.cos(psi)
        dx[L.index("psi")] = r
        alpha = ca.atan(tan_a)
        return dx, {"fz": fz, "f_l": f_l, "f_c": f_c, "gen": gen, "torque": torque, "delta": delta,
                    "kappa": kappa, "alpha": alpha, "a_cog": ca.vertcat(ax, ay)}

    @cached_property
    def step_function(self) -> ca.Function:
        """(x, u(8), mu, fault(12)) -> x after ``substeps`` RK4 steps with u held."""
        x0 = ca.SX.sym("x", LAYOUT.size)
        u = ca.SX.sym("u", 8)
        mu = ca.SX.sym("mu")
        fl = ca.SX.sym("fault", FAULT_INPUTS)
        h = self.dt
        f = ca.Function("f", [x0, u, mu, fl], [self._rhs_rich(x0, u, mu, fl)[0]])
        x = x0
        for _ in range(self.substeps):
            k1 = f(x, u, mu, fl)
            k2 = f(x + h / 2 * k1, u, mu, fl)
            k3 = f(x + h / 2 * k2, u, mu, fl)
            k4 = f(x + h * k3, u, mu, fl)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("rich_plant_step", [x0, u, mu, fl], [x], ["x", "u", "mu", "fault"], ["x_next"])

    @cached_property
    def output_function(self) -> ca.Function:
        """(x, u, mu, fault) -> (xdot, fz, f_l, f_c, gen, torque, delta, kappa, alpha, a_cog(2))."""
        x = ca.SX.sym("x", LAYOUT.size)
        u = ca.SX.sym("u", 8)
        mu = ca.SX.sym("mu")
        fl = ca.SX.sym("fault", FAULT_INPUTS)
        xdot, o = self._rhs_rich(x, u, mu, fl)
        names = ["xdot", "fz", "f_l", "f_c", "gen", "torque", "delta", "kappa", "alpha", "a_cog"]
        return ca.Function("rich_plant_outputs", [x, u, mu, fl], [xdot] + [o[n] for n in names[1:]],
                           ["x", "u", "mu", "fault"], names)

    @cached_property
    def _advance(self):
        """One buffered call: the outputs at (x, u) and the state one control period later."""
        x = ca.SX.sym("x", LAYOUT.size)
        u = ca.SX.sym("u", 8)
        mu = ca.SX.sym("mu")
        fl = ca.SX.sym("fault", FAULT_INPUTS)
        outs = self.output_function(x, u, mu, fl)
        fn = ca.Function("rich_plant_advance", [x, u, mu, fl], [*outs, self.step_function(x, u, mu, fl)])
        ins = [np.zeros(LAYOUT.size), np.zeros(8), np.zeros(1), np.zeros(FAULT_INPUTS)]
        res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        buf, ev = fn.buffer()
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate(res):
            buf.set_res(i, memoryview(a))
        return fn, buf, ev, ins, res

    # -- numeric ----------------------------------------------------------------------------
    def advance(self, x, u, mu: float, fault=None) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """(:meth:`outputs` at (x, u), :meth:`step` from x) in one call (what the closed loop needs)."""
        _fn, _buf, ev, ins, res = self._advance
        ins[0][:] = x
        ins[1][:] = u
        ins[2][0] = mu
        ins[3][:] = NO_FAULT if fault is None else fault
        ev()
        names = ["xdot", "fz", "f_l", "f_c", "gen", "torque", "delta", "kappa", "alpha", "a_cog"]
        return {n: r.copy() for n, r in zip(names, res)}, res[-1].copy()

    def step(self, x, u, mu: float, fault=None) -> np.ndarray:
        """The state one control period later (``substeps`` RK4 steps)."""
        f = NO_FAULT if fault is None else fault
        return np.asarray(self.step_function(x, u, mu, f)).reshape(LAYOUT.size)

    def outputs(self, x, u, mu: float, fault=None) -> dict[str, np.ndarray]:
        """Forces, applied torques, slips and accelerations at (x, u)."""
        f = NO_FAULT if fault is None else fault
        res = self.output_function(x, u, mu, f)
        names = ["xdot", "fz", "f_l", "f_c", "gen", "torque", "delta", "kappa", "alpha", "a_cog"]
        return {n: np.asarray(v).reshape(-1) for n, v in zip(names, res)}

    def initial_state(self, speed_mps: float, x_m: float = 0.0, y_m: float = 0.0, psi_rad: float = 0.0) -> np.ndarray:
        """Straight running at ``speed_mps``: wheels rolling without slip, body level, slips, torques and steers zero."""
        x = np.zeros(LAYOUT.size)
        x[LAYOUT.span("vx", "psi")] = super().initial_state(speed_mps, x_m, y_m, psi_rad)
        return x

    def suspension_energy(self, x) -> float:
        """Energy stored in roll and pitch (kinetic + effective potential), J (0 without suspension)."""
        s = self.susp
        if s is None:
            return 0.0
        x = np.asarray(x, float)
        L = LAYOUT
        return 0.5 * (s["i_roll"] * x[L.index("roll_rate")] ** 2 + s["k_roll_eff"] * x[L.index("roll")] ** 2
                      + s["i_pitch"] * x[L.index("pitch_rate")] ** 2 + s["k_pitch_eff"] * x[L.index("pitch")] ** 2)


# ---------------------------------------------------------------------------------------------
# Sensors
# ---------------------------------------------------------------------------------------------

@dataclass
class Sensor:
    """The controller's view of the plant state: delayed by whole control periods, noisy.

    ``read(x)`` is called once per control period with the true state and returns the measured
    one (a copy); without a :class:`Sensors` spec it returns the true state.
    """

    spec: Sensors | None
    control_dt_s: float
    _buf: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.delay_steps = 0 if self.spec is None else int(round(self.spec.delay_s / self.control_dt_s))
        self._rng = np.random.default_rng(0 if self.spec is None else self.spec.seed)

    def reset(self) -> None:
        self._buf = []
        self._rng = np.random.default_rng(0 if self.spec is None else self.spec.seed)

    def read(self, x: np.ndarray) -> np.ndarray:
        if self.spec is None:
            return x
        self._buf.append(np.array(x, float))
        if len(self._buf) > self.delay_steps + 1:
            self._buf.pop(0)
        xm = self._buf[0].copy()
        sd = np.array([self.spec.noise_vx_mps, self.spec.noise_vy_mps, self.spec.noise_yaw_rate_radps])
        v = LAYOUT.span("vx", "r")
        xm[v] = xm[v] + sd * self._rng.standard_normal(3)
        return xm


def make_plant(params: VehicleParams, spec: PlantSpec | str, **kw) -> RichPlant:
    """A :class:`RichPlant` for a spec or a plant name (``design``, ``rich``, a TOML path)."""
    return RichPlant(params, load_plant(spec) if isinstance(spec, (str, Path)) else spec, **kw)


__all__ = ["Actuators", "FAULT", "FAULT_INPUTS", "LAYOUT", "NO_FAULT", "PlantError", "PlantSpec", "RichPlant", "Sensor",
           "Sensors", "Suspension", "TyreRelaxation", "VEHICLE_OVERRIDES", "load_plant", "make_plant",
           "plant_from_dict", "plant_presets"]
