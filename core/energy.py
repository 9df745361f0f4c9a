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
  (copper losses; speed-dependent iron and friction/windage losses)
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

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            check_number(v, f"energy.{f.name}", EnergyError, what="a finite number")
            if v < 0:
                raise EnergyError(f"energy.{f.name} must be >= 0, got {v!r}")
        if not 0 < self.inverter_efficiency <= 1:
            raise EnergyError(f"energy.inverter_efficiency must lie in (0, 1], got {self.inverter_efficiency!r}")
        for name in ("regen_torque_max_nm", "regen_power_max_w", "battery_discharge_max_w", "battery_charge_max_w",
                     "usable_energy_kwh"):
            if getattr(self, name) <= 0:
                raise EnergyError(f"energy.{name} must be positive, got {getattr(self, name)!r}")

    @property
    def loss_free(self) -> bool:
        """No motor or inverter losses."""
        return (self.copper_loss_w_per_nm2 == 0 and self.iron_loss_w_per_radps == 0
                and self.windage_loss_w_per_radps2 == 0 and self.inverter_efficiency == 1)

    def replace(self, **changes) -> EnergyParams:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def energy_from_dict(data: Any, *, source: str = "<dict>") -> EnergyParams:
    """:class:`EnergyParams` from the ``[energy]`` table of a vehicle TOML (unknown keys are errors)."""
    if not isinstance(data, dict):
        raise EnergyError(f"{source}: [energy] must be a table")
    known = {f.name for f in fields(EnergyParams)}
    bad = [k for k in data if k not in known]
    if bad:
        raise EnergyError(f"{source}: unknown energy parameter {bad[0]!r}")
    try:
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
    """Motor losses P_loss = k_c T_m^2 + k_i |omega| + k_w omega^2, W (per motor)."""
    w_abs = _abs(omega_radps, 1e-3)
    return (e.copper_loss_w_per_nm2 * torque_nm * torque_nm + e.iron_loss_w_per_radps * w_abs
            + e.windage_loss_w_per_radps2 * omega_radps * omega_radps)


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


def account(dt_s, motor_torque_nm, brake_torque_nm, omega_radps, e: EnergyParams) -> EnergyAccount:
    """Cumulate the energy of a run from per-step values.

    Parameters
    ----------
    dt_s : (M,) array
        Duration of each step.
    motor_torque_nm, brake_torque_nm, omega_radps : (M, 4) arrays
        Per step and wheel: motor torque, friction-brake torque (<= 0) and the wheel speed at
        which the step's power is evaluated (the OCP's quadrature point: the mean velocity of the
        step under Euler; for the trapezoidal scheme pass the node values and average outside).

    Returns
    -------
    EnergyAccount
        Arrays of M + 1 samples (0 at the start).
    """
    import numpy as np

    dt = np.asarray(dt_s, float)[:, None]
    tm, tb, om = (np.asarray(a, float) for a in (motor_torque_nm, brake_torque_nm, omega_radps))
    pm = tm * om
    loss = np.asarray(losses_w(tm, om, e), float) * np.ones_like(pm)

    def cum(a):
        return np.vstack([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])

    trac, regen = cum(np.maximum(pm, 0) * dt), cum(np.maximum(-pm, 0) * dt)
    lost, brake = cum(loss * dt), cum(-tb * om * dt)
    batt = cum((pm + loss).sum(axis=1, keepdims=True) * dt)[:, 0]
    return EnergyAccount(trac, regen, lost, brake, batt)


def regen_first_split(torque_nm, omega_radps, e: EnergyParams):
    """Motor and friction-brake torques of a wheel torque, regeneration first (numpy).

    The closed loop's plant applies wheel torques without a brake split; its energy is accounted
    as if the motors regenerate as much as their regeneration torque and power allow and the
    friction brakes take the rest (T = T_m + T_b, T_b <= 0). Returns (T_m, T_b).
    """
    import numpy as np

    t, om = np.asarray(torque_nm, float), np.asarray(omega_radps, float)
    with np.errstate(divide="ignore"):
        p_lim = np.where(om > 1e-6, e.regen_power_max_w / np.maximum(om, 1e-6), np.inf)
    floor = -np.minimum(e.regen_torque_max_nm, p_lim)
    tm = np.maximum(t, floor)
    return tm, t - tm


def trajectory_energy(samples, e: EnergyParams) -> tuple[dict, dict]:
    """Energy fields (the Trajectory's optional energy arrays) and totals (kWh) of a run without a
    brake split of its own (the closed loop): regeneration first (:func:`regen_first_split`),
    each sample's power held over the interval to the next sample."""
    import numpy as np

    t = np.asarray(samples["t_s"], float)
    tq, om = np.asarray(samples["torque_nm"], float), np.asarray(samples["omega_radps"], float)
    tm, tb = regen_first_split(tq, om, e)
    acc = account(np.diff(t), tm[:-1], tb[:-1], om[:-1], e)
    fields = {"motor_torque_nm": tm, "brake_torque_nm": tb, "traction_energy_j": acc.traction_energy_j,
              "regen_energy_j": acc.regen_energy_j, "loss_energy_j": acc.loss_energy_j,
              "brake_energy_j": acc.brake_energy_j, "battery_energy_j": acc.battery_energy_j,
              "state_of_energy_kwh": e.usable_energy_kwh - acc.battery_energy_j / J_PER_KWH}
    totals = {"energy_kwh": acc.energy_kwh, "regen_kwh": acc.regen_kwh, "losses_kwh": acc.losses_kwh,
              "traction_kwh": acc.traction_kwh, "brake_kwh": acc.brake_kwh}
    return fields, totals
