"""The energy model: in-wheel motor and inverter losses, regeneration limits, the battery.

Written once, with operations that work on CasADi symbols and on numpy arrays alike, so the
minimum-time OCP (``core.mintime.ocp``, section "energy"), the outputs
(``core.mintime.output``, :func:`account`) and the closed loop use the same expressions.

Neither paper models energy (the minimum-time paper names "the joint optimisation of
performance and energy efficiency" as future work); the model and its default values are a
stated assumption, see :class:`EnergyParams` and ``docs/energy.md``.

Per motor, with the motor torque T_m at the wheel (direct drive) and the wheel speed omega:

* mechanical power        P_m = T_m omega  (> 0 traction, < 0 regeneration)
* motor losses            P_loss = k_c T_m^2 + k_i |omega| + k_w omega^2
  (copper losses; speed-dependent iron and friction/windage losses), plus or instead the
  losses of a motor efficiency map on a torque x speed grid (:class:`EfficiencyMap`, a cubic
  B-spline of the map's losses)
* inverter losses         (1 - eta_inv) |P_m|   (|.| smoothed, ``ABS_EPS_W``)
* electrical power        P_el = P_m + P_loss + (1 - eta_inv) |P_m|
* battery power           P_b = sum over motors of P_el  (drawn from the battery when > 0)

The wheel torque of the vehicle model is T = T_m + T_b with a friction-brake torque T_b <= 0;
the OCP chooses the split. Regeneration is bounded by the motor (T_m >= -T_regen,
T_m omega >= -P_regen) and by the battery (P_b >= -P_charge); traction by P_b <= P_discharge.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any

from .validation import check_number

ABS_EPS_W = 1000.0
"""Smoothing of |P_m| in the inverter loss: sqrt(P^2 + eps^2) - eps (W); it adds at most
(1 - eta_inv) eps to a loss and keeps the loss model twice differentiable for IPOPT."""
J_PER_KWH = 3.6e6


class EnergyError(ValueError):
    """Bad energy parameters or an energy budget no run can meet (one-line message)."""


class BoundError(EnergyError):
    """An energy budget or time bound below the least energy or minimum time found (the message
    gives that figure; ``torquelab ... --json`` reports status ``refused``)."""


MAP_MIN_POINTS = 4
"""Grid points per axis an efficiency map needs (a cubic B-spline: CasADi's ``bspline`` interpolant)."""
MAP_ABS_EPS = (1.0, 1e-2)
"""Smoothing of |T| (N m) and |omega| (rad/s) before the map is read, sqrt(x^2 + eps^2) (twice
differentiable at 0; off by eps^2 / (2 |x|) elsewhere: 0.6 mN m at 800 N m)."""


def _axis(values: Any, name: str) -> tuple[float, ...]:
    """A map axis: at least MAP_MIN_POINTS finite numbers >= 0, strictly increasing."""
    if not isinstance(values, (list, tuple)) or len(values) < MAP_MIN_POINTS:
        raise EnergyError(f"energy.efficiency_map.{name} must be a list of at least {MAP_MIN_POINTS} numbers, got {values!r}")
    out = []
    for i, v in enumerate(values):
        check_number(v, f"energy.efficiency_map.{name}[{i}]", EnergyError, what="a finite number")
        if v < 0:
            raise EnergyError(f"energy.efficiency_map.{name}[{i}] must be >= 0 (the map is read at |value|), got {v!r}")
        if out and not v > out[-1]:
            raise EnergyError(f"energy.efficiency_map.{name} must be strictly increasing: {name}[{i}] = {v!r} "
                              f"after {out[-1]!r}")
        out.append(float(v))
    return tuple(out)


@dataclass(frozen=True)
class EfficiencyMap:
    """A motor's efficiency on a torque x speed grid (``[energy.efficiency_map]`` of a vehicle TOML).

    The efficiency eta(|T|, |omega|) = |P_m| / (|P_m| + P_loss) is read as the loss
    P_loss = |T omega| (1 / eta - 1) at each grid point, and the losses are interpolated by a
    cubic B-spline (CasADi ``bspline``: twice differentiable, the same function for the OCP and
    the outputs) in |T| and |omega|, each smoothed at zero (:data:`MAP_ABS_EPS`). Stated
    assumptions: regeneration loses what traction at the same |T|, |omega| loses (a map symmetric
    in the four quadrants); outside the grid the loss of the nearest grid edge (clamped: give the
    map over the whole operating range); a grid point at zero torque or speed has no power, so
    its loss is 0 (start the grid above zero or add no-load losses by the coefficients).
    """

    torque_nm: tuple[float, ...]
    """Torque grid |T_m|, N m: >= 0, strictly increasing, at least :data:`MAP_MIN_POINTS` values."""
    speed_radps: tuple[float, ...]
    """Speed grid |omega|, rad/s: >= 0, strictly increasing, at least :data:`MAP_MIN_POINTS` values."""
    efficiency: tuple[tuple[float, ...], ...]
    """eta in (0, 1], one row per torque, one column per speed."""

    def __post_init__(self) -> None:
        t = _axis(self.torque_nm, "torque_nm")
        w = _axis(self.speed_radps, "speed_radps")
        rows = self.efficiency
        if not isinstance(rows, (list, tuple)) or len(rows) != len(t):
            raise EnergyError(f"energy.efficiency_map.efficiency must have one row per torque ({len(t)} rows), "
                              f"got {len(rows) if isinstance(rows, (list, tuple)) else type(rows).__name__}")
        eta = []
        for i, row in enumerate(rows):
            if not isinstance(row, (list, tuple)) or len(row) != len(w):
                raise EnergyError(f"energy.efficiency_map.efficiency[{i}] must have one value per speed ({len(w)}), "
                                  f"got {row!r}")
            for j, v in enumerate(row):
                check_number(v, f"energy.efficiency_map.efficiency[{i}][{j}]", EnergyError, what="a finite number")
                if not 0 < v <= 1:
                    raise EnergyError(f"energy.efficiency_map.efficiency[{i}][{j}] must lie in (0, 1], got {v!r}")
            eta.append(tuple(float(v) for v in row))
        for i, tv in enumerate(t):  # the losses the spline interpolates: finite (1 / 5e-324 or 1e308 * 1e308 are not)
            for j, wv in enumerate(w):
                check_number(tv * wv * (1.0 / eta[i][j] - 1.0),
                             f"energy.efficiency_map: the loss at torque_nm[{i}] = {tv!r}, speed_radps[{j}] = {wv!r} "
                             f"and efficiency {eta[i][j]!r}", EnergyError, what="a finite number of watts")
        object.__setattr__(self, "torque_nm", t)
        object.__setattr__(self, "speed_radps", w)
        object.__setattr__(self, "efficiency", tuple(eta))

    def loss_grid_w(self):
        """The losses at the grid points, |T omega| (1 / eta - 1), W, shape (torques, speeds)."""
        import numpy as np

        p = np.outer(self.torque_nm, self.speed_radps)
        return p * (1.0 / np.asarray(self.efficiency) - 1.0)

    def to_dict(self) -> dict[str, list]:
        return {"torque_nm": list(self.torque_nm), "speed_radps": list(self.speed_radps),
                "efficiency": [list(r) for r in self.efficiency]}

    @classmethod
    def from_losses(cls, torque_nm, speed_radps, loss_w) -> EfficiencyMap:
        """The map of given losses on a grid (torque and speed > 0): eta = P / (P + loss)."""
        import numpy as np

        p = np.outer(torque_nm, speed_radps)
        eta = p / (p + np.asarray(loss_w, float))
        return cls(tuple(float(v) for v in torque_nm), tuple(float(v) for v in speed_radps),
                   tuple(tuple(float(v) for v in row) for row in eta))


_MAP_FUNCTIONS: dict[EfficiencyMap, Any] = {}


def map_loss_function(m: EfficiencyMap):
    """The map's loss as a ``casadi.Function`` (T, omega) -> W (built once per map)."""
    fn = _MAP_FUNCTIONS.get(m)
    if fn is None:
        import casadi as ca
        import numpy as np

        grid = m.loss_grid_w()
        spline = ca.interpolant("efficiency_map_loss", "bspline", [list(m.torque_nm), list(m.speed_radps)],
                                np.asarray(grid).ravel(order="F").tolist())
        t, w = ca.SX.sym("torque_nm"), ca.SX.sym("omega_radps")
        ta = (t * t + MAP_ABS_EPS[0] ** 2) ** 0.5  # |T| + eps^2 / (2 |T|): no offset where the map matters
        wa = (w * w + MAP_ABS_EPS[1] ** 2) ** 0.5
        tc = ca.fmin(ca.fmax(ta, m.torque_nm[0]), m.torque_nm[-1])
        wc = ca.fmin(ca.fmax(wa, m.speed_radps[0]), m.speed_radps[-1])
        fn = ca.Function("map_loss", [t, w], [spline(ca.vertcat(tc, wc))], ["torque_nm", "omega_radps"], ["loss_w"])
        _MAP_FUNCTIONS[m] = fn
    return fn


def _map_loss_w(torque_nm, omega_radps, m: EfficiencyMap):
    """The map's loss of CasADi expressions (elementwise) or numpy arrays (broadcast)."""
    import casadi as ca
    import numpy as np

    fn = map_loss_function(m)
    if isinstance(torque_nm, (ca.SX, ca.MX)) or isinstance(omega_radps, (ca.SX, ca.MX)):
        t, w = ca.SX(torque_nm) if not isinstance(torque_nm, (ca.SX, ca.MX)) else torque_nm, omega_radps
        w = ca.SX(w) if not isinstance(w, (ca.SX, ca.MX)) else w
        n = max(t.numel(), w.numel())
        if n == 1:
            return fn(t, w)
        return ca.vertcat(*[fn(t[i] if t.numel() > 1 else t, w[i] if w.numel() > 1 else w) for i in range(n)])
    t, w = np.broadcast_arrays(np.asarray(torque_nm, float), np.asarray(omega_radps, float))
    if t.size == 0:
        return np.zeros(t.shape)
    out = np.asarray(fn(t.reshape(1, -1), w.reshape(1, -1))).reshape(t.shape)
    return out if out.ndim else float(out)


@dataclass(frozen=True)
class EnergyParams:
    """Powertrain energy parameters per in-wheel motor and of the battery (``[energy]`` in a vehicle TOML).

    The defaults are an assumption (neither paper gives an efficiency): a direct-drive in-wheel
    permanent-magnet motor of the safety paper's rating (777 N m, 36 kW), with copper losses of
    4 kW at peak torque, iron and windage losses of about 0.5 kW at 100 km/h, and a 98 % inverter.
    That gives 90-95 % motor + inverter efficiency over most of the operating range and about
    80 % at peak torque at low speed, in line with published in-wheel motor maps (peak 92-96 %).
    Regeneration at the drive rating, a battery of 160 kW discharge / 100 kW charge and 20 kWh usable.
    """

    copper_loss_w_per_nm2: float = 0.006626
    """k_c: copper (and inverter conduction) loss P = k_c T_m^2, W/(N m)^2."""
    iron_loss_w_per_radps: float = 3.0
    """k_i: iron/friction loss P = k_i |omega|, W/(rad/s)."""
    windage_loss_w_per_radps2: float = 0.025
    """k_w: speed-squared (eddy current, windage) loss P = k_w omega^2, W/(rad/s)^2."""
    inverter_efficiency: float = 0.98
    """eta_inv in (0, 1]: the inverter loses (1 - eta_inv) |P_m|."""
    regen_torque_max_nm: float = 777.0
    """T_regen: largest braking torque a motor can regenerate with, N m (per wheel motor)."""
    regen_power_max_w: float = 36_000.0
    """P_regen: largest mechanical power a motor can regenerate, W (per wheel motor)."""
    battery_discharge_max_w: float = 160_000.0
    """P_discharge: largest battery output power, W (all motors together)."""
    battery_charge_max_w: float = 100_000.0
    """P_charge: largest battery charge power, W (limits regeneration of all motors together)."""
    usable_energy_kwh: float = 20.0
    """Usable battery energy, kWh (the state of energy starts there; no run may use more)."""
    efficiency_map: EfficiencyMap | None = None
    """A motor efficiency map (:class:`EfficiencyMap`): its losses are added to the coefficient
    losses above (set those to 0 for the map alone; in a TOML ``[energy]`` table with an
    ``[energy.efficiency_map]`` the coefficients default to 0). The inverter loss applies on top
    unless ``inverter_efficiency = 1`` (a map of motor and inverter together). None: coefficients only."""

    def __post_init__(self) -> None:
        if self.efficiency_map is not None and not isinstance(self.efficiency_map, EfficiencyMap):
            raise EnergyError(f"energy.efficiency_map must be an EfficiencyMap, got {type(self.efficiency_map).__name__}")
        for f in fields(self):
            if f.name == "efficiency_map":
                continue
            v = getattr(self, f.name)
            check_number(v, f"energy.{f.name}", EnergyError, what="a finite number")
        # one rule per field, whatever the value (a negative and a zero value get the same words)
        if not 0 < self.inverter_efficiency <= 1:
            raise EnergyError(f"energy.inverter_efficiency must lie in (0, 1], got {self.inverter_efficiency!r}")
        for name in ("regen_torque_max_nm", "regen_power_max_w", "battery_discharge_max_w", "battery_charge_max_w",
                     "usable_energy_kwh"):
            if getattr(self, name) <= 0:
                raise EnergyError(f"energy.{name} must be positive, got {getattr(self, name)!r}")
        for name in COEFFICIENTS:
            if getattr(self, name) < 0:
                raise EnergyError(f"energy.{name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def loss_free(self) -> bool:
        """No motor or inverter losses."""
        return (self.copper_loss_w_per_nm2 == 0 and self.iron_loss_w_per_radps == 0
                and self.windage_loss_w_per_radps2 == 0 and self.inverter_efficiency == 1
                and self.efficiency_map is None)

    def replace(self, **changes) -> EnergyParams:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``[energy]`` table (the map only when there is one: a vehicle without describes itself as before)."""
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "efficiency_map"}
        if self.efficiency_map is not None:
            d["efficiency_map"] = self.efficiency_map.to_dict()
        return d


COEFFICIENTS = ("copper_loss_w_per_nm2", "iron_loss_w_per_radps", "windage_loss_w_per_radps2")
"""The loss coefficients, 0 by default in a TOML ``[energy]`` table that has an efficiency map."""


def energy_from_dict(data: Any, *, source: str = "<dict>") -> EnergyParams:
    """:class:`EnergyParams` from the ``[energy]`` table of a vehicle TOML (unknown keys are errors)."""
    if not isinstance(data, dict):
        raise EnergyError(f"{source}: [energy] must be a table")
    known = {f.name for f in fields(EnergyParams)}
    bad = [k for k in data if k not in known]
    if bad:
        raise EnergyError(f"{source}: unknown energy parameter {bad[0]!r}")
    data = dict(data)
    try:
        if "efficiency_map" in data:
            m = data["efficiency_map"]
            if not isinstance(m, dict):
                raise EnergyError("[energy.efficiency_map] must be a table with torque_nm, speed_radps and efficiency")
            mknown = {f.name for f in fields(EfficiencyMap)}
            extra = [k for k in m if k not in mknown]
            missing = [k for k in sorted(mknown) if k not in m]
            if extra or missing:
                raise EnergyError(f"energy.efficiency_map: {'unknown key ' + repr(extra[0]) if extra else 'missing ' + repr(missing[0])}")
            data["efficiency_map"] = EfficiencyMap(**m)
            for k in COEFFICIENTS:
                data.setdefault(k, 0.0)
        return EnergyParams(**data)
    except EnergyError as exc:
        raise EnergyError(f"{source}: {exc}") from None


# ----------------------------------------------------------------------------------------
# The model (CasADi symbols or numpy arrays)
# ----------------------------------------------------------------------------------------
def _abs(x, eps: float):
    """sqrt(x^2 + eps^2) - eps: smooth |x| (0 at 0)."""
    return (x * x + eps * eps) ** 0.5 - eps


def motor_loss_w(torque_nm, omega_radps, e: EnergyParams):
    """Motor losses P_loss = k_c T_m^2 + k_i |omega| + k_w omega^2 (+ the efficiency map's), W (per motor)."""
    w_abs = _abs(omega_radps, 1e-3)
    loss = (e.copper_loss_w_per_nm2 * torque_nm * torque_nm + e.iron_loss_w_per_radps * w_abs
            + e.windage_loss_w_per_radps2 * omega_radps * omega_radps)
    if e.efficiency_map is not None:
        loss = loss + _map_loss_w(torque_nm, omega_radps, e.efficiency_map)
    return loss


def inverter_loss_w(torque_nm, omega_radps, e: EnergyParams):
    """Inverter losses (1 - eta_inv) |T_m omega|, W (per motor)."""
    if e.inverter_efficiency == 1:
        return 0.0 * torque_nm
    return (1.0 - e.inverter_efficiency) * _abs(torque_nm * omega_radps, ABS_EPS_W)


def electrical_power_w(torque_nm, omega_radps, e: EnergyParams):
    """P_el = T_m omega + P_loss + inverter loss: power a motor draws from the battery, W."""
    return torque_nm * omega_radps + motor_loss_w(torque_nm, omega_radps, e) + inverter_loss_w(torque_nm, omega_radps, e)


def losses_w(torque_nm, omega_radps, e: EnergyParams):
    """Motor plus inverter losses, W (per motor)."""
    return motor_loss_w(torque_nm, omega_radps, e) + inverter_loss_w(torque_nm, omega_radps, e)


# ----------------------------------------------------------------------------------------
# Accounting of a run (numpy)
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnergyAccount:
    """Energy of a run, per step and cumulated along s (numpy arrays; J unless the name says kWh).

    Per-wheel arrays have shape (N, 4) in the order fl, fr, rl, rr; cumulated arrays start at 0.
    """

    traction_energy_j: Any
    """Cumulated mechanical traction energy per wheel motor, integral of max(T_m omega, 0)."""
    regen_energy_j: Any
    """Cumulated regenerated mechanical energy per wheel motor, integral of max(-T_m omega, 0)."""
    loss_energy_j: Any
    """Cumulated motor + inverter losses per wheel motor."""
    brake_energy_j: Any
    """Cumulated friction-brake dissipation per wheel, integral of -T_b omega."""
    battery_energy_j: Any
    """Cumulated net energy from the battery (N,): traction - regeneration + losses."""

    @property
    def energy_kwh(self) -> float:
        """Net energy from the battery over the run, kWh."""
        return float(self.battery_energy_j[-1] / J_PER_KWH)

    @property
    def regen_kwh(self) -> float:
        return float(self.regen_energy_j[-1].sum() / J_PER_KWH)

    @property
    def losses_kwh(self) -> float:
        return float(self.loss_energy_j[-1].sum() / J_PER_KWH)

    @property
    def traction_kwh(self) -> float:
        return float(self.traction_energy_j[-1].sum() / J_PER_KWH)

    @property
    def brake_kwh(self) -> float:
        return float(self.brake_energy_j[-1].sum() / J_PER_KWH)


def account(dt_s, motor_torque_nm, brake_torque_nm, omega_radps, e: EnergyParams, connected=1.0) -> EnergyAccount:
    """Cumulate the energy of a run from per-step values.

    Parameters
    ----------
    dt_s : (M,) array
        Duration of each step.
    motor_torque_nm, brake_torque_nm, omega_radps : (M, 4) arrays
        Per step and wheel: motor torque, friction-brake torque (<= 0) and the wheel speed at
        which the step's power is evaluated (the OCP's quadrature point: the mean velocity of the
        step under Euler; for the trapezoidal scheme pass the node values and average outside).
    connected : scalar, (4,) or (M, 4) array of 0 / 1
        Whether each motor's inverter is on (:func:`motor_connected`): a lost motor (0) draws
        nothing from the battery, its losses included.

    Returns
    -------
    EnergyAccount
        Arrays of M + 1 samples (0 at the start).
    """
    import numpy as np

    dt = np.asarray(dt_s, float)[:, None]
    tm, tb, om = (np.asarray(a, float) for a in (motor_torque_nm, brake_torque_nm, omega_radps))
    pm = tm * om
    loss = np.asarray(losses_w(tm, om, e), float) * np.asarray(connected, float) * np.ones_like(pm)

    def cum(a):
        return np.vstack([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])

    trac, regen = cum(np.maximum(pm, 0) * dt), cum(np.maximum(-pm, 0) * dt)
    lost, brake = cum(loss * dt), cum(-tb * om * dt)
    batt = cum((pm + loss).sum(axis=1, keepdims=True) * dt)[:, 0]
    return EnergyAccount(trac, regen, lost, brake, batt)


def motor_connected(drive_scale):
    """1 where a motor's inverter is on, 0 where the motor is lost (drive scale 0, :mod:`core.faults`).

    A lost motor gives neither drive nor regeneration and draws nothing from the battery: its
    inverter is off, so its copper, iron and windage losses are not the battery's (the drag of its
    spinning rotor on the wheel is not modelled). A derated or stuck motor stays connected.
    """
    import numpy as np

    return (np.asarray(drive_scale, float) > 0).astype(float)


def regen_first_split(torque_nm, omega_radps, e: EnergyParams, drive_scale=1.0, held_nm=None):
    """Motor and friction-brake torques of a wheel torque, regeneration first (numpy).

    The closed loop's plant applies wheel torques without a brake split; its energy is accounted
    as if the motors regenerate as much as their regeneration torque and power allow and the
    friction brakes take the rest (T = T_m + T_b, T_b <= 0). Returns (T_m, T_b).

    Parameters
    ----------
    torque_nm, omega_radps : arrays, (..., 4)
        Applied wheel torque and wheel speed.
    drive_scale : scalar or array broadcasting to ``torque_nm``
        Motor faults (:mod:`core.faults`): the factor on each motor's limits, regeneration
        included (0: a lost motor regenerates nothing; F: a derated one at most F of its limits).
    held_nm : array like ``torque_nm`` or None
        A stuck motor's torque as the plant applies it (within its limits at the wheel's speed),
        NaN where the motor is not stuck: the motor gives that torque and the brake the rest.
    """
    import numpy as np

    t, om = np.asarray(torque_nm, float), np.asarray(omega_radps, float)
    with np.errstate(divide="ignore"):
        p_lim = np.where(om > 1e-6, e.regen_power_max_w / np.maximum(om, 1e-6), np.inf)
    floor = -np.asarray(drive_scale, float) * np.minimum(e.regen_torque_max_nm, p_lim)
    tm = np.maximum(t, floor)
    if held_nm is not None:
        held = np.broadcast_to(np.asarray(held_nm, float), t.shape)
        stuck = np.isfinite(held)
        # the brake can only add braking torque: what the wheel got above the held torque is the motor's
        tm = np.where(stuck, t - np.minimum(t - np.where(stuck, held, 0.0), 0.0), tm)
    return tm, t - tm


def trajectory_energy(samples, e: EnergyParams, drive_scale=1.0, held_nm=None) -> tuple[dict, dict]:
    """Energy fields (the Trajectory's optional energy arrays) and totals (kWh) of a run without a
    brake split of its own (the closed loop): regeneration first (:func:`regen_first_split`),
    each sample's power held over the interval to the next sample.

    ``drive_scale`` and ``held_nm`` ((N, 4) per sample, or broadcasting) are the motor faults
    acting at each sample (:func:`regen_first_split`); a lost motor draws nothing (:func:`motor_connected`)."""
    import numpy as np

    t = np.asarray(samples["t_s"], float)
    tq, om = np.asarray(samples["torque_nm"], float), np.asarray(samples["omega_radps"], float)
    scale = np.broadcast_to(np.asarray(drive_scale, float), tq.shape)
    held = None if held_nm is None else np.broadcast_to(np.asarray(held_nm, float), tq.shape)
    tm, tb = regen_first_split(tq, om, e, scale, held)
    conn = motor_connected(scale)
    if held is not None:  # a stuck motor (drive scale 0) is connected: it gives its held torque
        conn = np.where(np.isfinite(held), 1.0, conn)
    acc = account(np.diff(t), tm[:-1], tb[:-1], om[:-1], e, conn[:-1])
    fields = {"motor_torque_nm": tm, "brake_torque_nm": tb, "traction_energy_j": acc.traction_energy_j,
              "regen_energy_j": acc.regen_energy_j, "loss_energy_j": acc.loss_energy_j,
              "brake_energy_j": acc.brake_energy_j, "battery_energy_j": acc.battery_energy_j,
              "state_of_energy_kwh": e.usable_energy_kwh - acc.battery_energy_j / J_PER_KWH}
    totals = {"energy_kwh": acc.energy_kwh, "regen_kwh": acc.regen_kwh, "losses_kwh": acc.losses_kwh,
              "traction_kwh": acc.traction_kwh, "brake_kwh": acc.brake_kwh}
    return fields, totals
