"""Closed-loop simulation: plant + path-following reference + sliding-mode controller + allocator.

The safety paper's section 6 tests its controller in CarSim. Here the plant is the project's
own full two-track model, richer than what the controller and the allocators assume:

* **body and wheel dynamics** (safety eqs 4-12, :attr:`core.vehicle.VehicleModel.body_ode`): the
  wheels spin with their own inertia (J w' = T - r F_L, eq 12f), the slips follow from the wheel
  speeds, the loads solve the quasi-static load-transfer loop exactly;
* **the true friction** ``mu_true`` may differ from the controller's estimate ``mu_estimate``
  (the allocator and its tyre inversion use the estimate, section 6.2);
* **actuator limits** (eqs 10-11): motor torque T <= T_bar and power T omega <= P_bar per wheel,
  a brake-torque floor, the steering range; a friction brake cannot turn a wheel backwards
  (its torque fades as omega -> 0);
* optionally an ideal **wheel-slip limiter** standing in for the hybrid ABS/traction control
  the paper assumes (ref. [18], end of section 2.6): at the plant rate it caps each wheel's
  torque so that the longitudinal theoretical slip stays within the peak of the magic formula,
  |sigma_L| <= sigma* = tan(pi / 2C) / B (kappa in [-0.176, 0.272] for B = 7, C = 1.6).

The allocator bounds each motor as the paper does, F_x,i <= min(T/r, P/v_x) on the body-frame force
(eq 40f / A4), unless the run has motor faults: then by the wheel-frame force its torque gives
(T_i = r F_L,i, :mod:`core.allocation.model`), so that a lost, derated or stuck motor is asked for no
more than it can give even on a steered wheel (:func:`drive_bound`). The plant is integrated with
classical RK4 at a fixed step (``plant_dt_s``, 1 ms), the reference,
controller and allocator run at ``control_dt_s`` (10 ms) with the commands held in between; the
whole control period is one ``casadi.Function`` call (the RK4 steps unrolled). The controller
and the path follower read the true state (the paper assumes v and the wheel speeds measured).

``simulate(ClosedLoopScenario(...)) -> Trajectory`` samples every control instant and fills every
field of :data:`core.trajectory.SCALAR_FIELDS` and :data:`~core.trajectory.WHEEL_FIELDS` from the
plant, plus the reference, the demand F*, the allocation residual and the controller's sliding
variables (:data:`EXTRA_FIELDS`). Summary figures (cone hits, tracking errors, friction use,
allocator statuses) are in ``stats.extra``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from . import tyre, vehicle
from .allocation.rear import POWERTRAIN_REAR_STEER
from .control import PathFollowingReference, ReferenceOptions, SlidingModeController, SpeedProfile, point_mass_profile
from .control.follow import RoadCheck, build_reference, check_speed_scale, load_run, scenario_defaults
from .layout import VectorLayout
from .params import MU_MAX, VehicleParams, load_vehicle
from .samples import trajectory_samples
from .track import Track, dlc_layout, load_track
from .trajectory import SolverStats, Trajectory
from .validation import check_positive, is_number

FORMULATION_VERSION = 5
"""Bumped when the plant, the controller or the allocators change, so cached results of older code are
not reused (3: the allocators' drive bound on the wheel-frame force, :mod:`core.allocation.model`;
4: that bound only for runs with motor faults, :func:`drive_bound`; 5: a 4WIM+2WS run's side-slip
reference from the tyre curve (:func:`.control.follow.rear_slip_angle_at_scale`) and the rear
curve's reach and adaptive trust region, :mod:`core.allocation.rear`)."""


def drive_bound(scenario) -> str:
    """The allocators' per-wheel drive bound in a closed-loop run (:mod:`core.allocation.model`).

    ``"body"``, the paper's F_x,i <= min(T/r, P/v_x) on the body-frame force (eq 40f, A4), for a healthy
    car; ``"wheel"``, the bound on the wheel-frame force r F_L,i the motor gives, when the run has
    motor faults. On a steered wheel the body-frame bound lets the allocator ask a motor for
    F_y sin(delta) more than its bound: a lost front motor was asked for up to 64 N m on the dlc, which
    the plant never gave. For a healthy car the difference is the plant's cut of F_x at the power
    limit; the wheel-frame bound there costs several solves per call (socp on the dlc 0.31 -> 2.2 ms
    mean in a one-off probe of ``mean_alloc_solve_us``, 2026-12-24, 2-core vm) and, under the paper's weights Q = diag(1, 1, 5), trades lateral force for the drive, which
    cost the bridge's margins (docs/bridge.md) more than it gained: the paper's form is kept.
    """
    return "wheel" if scenario.faults else "body"

EXTRA_FIELDS = (
    "vx_ref_mps", "vy_ref_mps", "yaw_rate_ref_radps", "fx_demand_n", "fy_demand_n", "mz_demand_nm",
    "fx_ff_n", "fy_ff_n", "mz_ff_nm", "residual_fx_n", "residual_fy_n", "residual_mz_nm",
    "sigma_x", "sigma_y", "sigma_psi", "eta_x", "eta_y", "eta_psi", "alloc_solve_s", "alloc_status",
    "road_margin_m", "roll_rad", "pitch_rad",
)
"""Sample arrays beyond the Trajectory's own fields (shape (N,)): reference v_r, demand F*,
feedforward F_r, allocation residual z, sliding variables and integrator states, allocation wall
time, allocator status (index into :data:`core.allocation.STATUSES`), and the smallest distance of
a body corner to the road edge / cone line (negative: outside), and the rich plant's roll and pitch
angles (zero on the design plant, :mod:`core.plant`)."""
EXTRA_WHEEL_FIELDS = ("torque_cmd_nm", "steer_cmd_rad", "friction_use_alloc", "fx_alloc_n", "fy_alloc_n",
                      "fz_alloc_n", "kappa_cmd")
"""Per-wheel extras (N, 4): the torque and steer commands before the actuator limits, the friction
use |F| / (mu_estimate F_z) the allocator planned, its body-frame tyre forces and loads, and the
slip kappa its tyre force inversion expects (NaN where no allocator runs, ``driver-2ws``)."""


CONTROLLERS = ("sliding-mode", "driver-2ws")

CLOSED_LOOP_POWERTRAINS = POWERTRAIN_REAR_STEER
"""Powertrains the closed loop drives, and the allocator's ``rear_steer`` for each
(:mod:`core.allocation.rear`): four free steers, or the rear steers fixed at zero."""
"""Motion controllers of :attr:`ClosedLoopScenario.controller`."""


class ClosedLoopError(ValueError):
    """A closed-loop scenario that cannot be simulated (one-line message)."""


class FaultTimeError(ClosedLoopError):
    """A fault scheduled at or after the end of the manoeuvre (a usage error on the CLI)."""


class ClosedLoopLimitError(ClosedLoopError):
    """A reference the car cannot follow on any account: faster than its top speed on this road,
    or planned with more grip than the controller's own friction estimate (see :func:`check_reference`)."""


# ---------------------------------------------------------------------------------------------
# Scenario
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ClosedLoopScenario:
    """One closed-loop manoeuvre (safety paper section 6). Frozen and JSON-able via :meth:`to_dict`."""

    track: str = "dlc"
    """Track name for :func:`core.track.load_track` (``dlc``, ``l90``, ...)."""
    allocator: str = "qp12"
    """Allocator name for :func:`core.allocation.make_allocator` (``pinv-qp``, ``qpN``, ``socp``)."""
    speed_kmh: float = 80.0
    """Constant speed (``speed_profile='constant'``) or the speed cap of the point-mass profile, km/h."""
    speed_profile: str = "constant"
    """``constant`` (the DLC of section 6.1) or ``point-mass`` (the L90 of section 6.3)."""
    accel_max_g: float = 0.6
    """Radius of the point-mass profile's friction ellipse, in g (lateral, braking and accelerating)."""
    mu_true: float = 1.0
    """Peak friction of the road the plant drives on [mu_max]."""
    mu_estimate: float = 1.0
    """The controller's and the allocator's estimate of the friction peak [mu_hat_max]."""
    vehicle: str = "safety2014"
    """Vehicle preset or TOML path for :func:`core.params.load_vehicle`."""
    limits: str = "motors"
    """Limit set of the allocator and the plant: ``motors`` (eq 10, Table A1) or ``friction``."""
    feedback: bool = True
    """False: feedforward only, F* = F_r (the paper's Fig. 7 comparison)."""
    reference: ReferenceOptions = field(default_factory=ReferenceOptions)
    """Path-following reference (side-slip policy, look-ahead, reference model)."""
    slip_limiter: bool = True
    """Ideal ABS/traction control in the plant (the paper assumes one, ref. [18])."""
    brake_torque_min_nm: float = -2500.0
    """Largest braking torque per wheel [T_underbar of eq 10], N m (the paper gives none)."""
    plant_dt_s: float = 1e-3
    """RK4 step of the plant, s."""
    control_dt_s: float = 1e-2
    """Period of the reference, controller and allocator, s (a multiple of ``plant_dt_s``)."""
    duration_s: float | None = None
    """Simulated time limit, s; ``None``: 1.5 x the nominal time to the end of the track + 2 s."""
    initial_speed_kmh: float | None = None
    """Initial speed; ``None``: the reference speed at s = 0."""
    body_front_m: float = 2.0
    """Car body ahead of the CoG, m (for cone and road-edge checks; not in Table A1)."""
    body_rear_m: float = 2.0
    """Car body behind the CoG, m."""
    body_width_m: float = 1.8
    """Car body width, m (the DLC's cone lanes are laid out for it)."""
    plant: str = "design"
    """``design`` (the controller's model + wheel dynamics and limits), ``rich`` (suspension, tyre
    relaxation, actuator lags, sensor delay and noise, parameters off the controller's;
    ``assets/plants/rich.toml``) or a plant TOML file (:mod:`core.plant`)."""
    controller: str = "sliding-mode"
    """``sliding-mode`` (4WIM + 4WS, sections 4-5) or ``driver-2ws`` (front steer from a pure-pursuit
    driver, rear steer zero, equal torque split; the paper's Fig. 10(a) baseline, :mod:`core.control.driver`)."""
    faults: tuple[str, ...] = ()
    """Motor faults ``WHEEL:KIND@T_S`` (:mod:`core.faults`: ``rl:lost@1.5``, ``fr:derated:0.5@1``, ``rr:stuck:200@1``)."""
    fault_detect_s: float = 0.05
    """Delay before the allocator is told of a fault, s (``inf``: never told)."""
    follow: str | None = None
    """A minimum-time run to drive (``RUN.npz`` or a bundled run's name, :mod:`core.control.follow`):
    its racing line is the path, its speed times ``speed_scale`` the speed profile, its state at
    s = 0 the start (a flying lap on a closed track); ``track`` must be the run's. ``None``: follow
    the track's centre line at ``speed_kmh``. :func:`follow_scenario` fills the run's defaults."""
    speed_scale: float = 1.0
    """F: the followed run's speed profile times F, in (0, 1.2] (only with ``follow``)."""
    powertrain: str = "4wim-4ws"
    """The car the sliding-mode controller's allocator drives (:data:`CLOSED_LOOP_POWERTRAINS`):
    ``4wim-4ws`` (or ``4wim-4ws-indep``) four free steers, the safety paper's 4WIM+4WS allocation;
    ``4wim-2ws`` the rear steers fixed at zero, the rear forces on their combined-slip curves
    (:mod:`core.allocation.rear`). Following a run, the run's powertrain is the default."""

    def __post_init__(self) -> None:
        def pos(name):
            check_positive(getattr(self, name), name, ClosedLoopError)

        for name in ("speed_kmh", "accel_max_g", "mu_true", "mu_estimate", "plant_dt_s", "control_dt_s",
                     "body_front_m", "body_rear_m", "body_width_m"):
            pos(name)
        for name in ("mu_true", "mu_estimate"):
            if getattr(self, name) > MU_MAX:
                raise ClosedLoopError(f"{name} must not exceed {MU_MAX:g}, got {getattr(self, name):g}")
        if self.speed_profile not in ("constant", "point-mass"):
            raise ClosedLoopError(f"speed_profile must be 'constant' or 'point-mass', got {self.speed_profile!r}")
        if self.limits not in ("motors", "friction"):
            raise ClosedLoopError(f"limits must be 'motors' or 'friction', got {self.limits!r}")
        ratio = self.control_dt_s / self.plant_dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ClosedLoopError(f"control_dt_s ({self.control_dt_s:g}) must be a multiple of plant_dt_s ({self.plant_dt_s:g})")
        if self.duration_s is not None:
            pos("duration_s")
        if self.initial_speed_kmh is not None:
            pos("initial_speed_kmh")
        if not (is_number(self.brake_torque_min_nm) and self.brake_torque_min_nm < 0):
            raise ClosedLoopError(f"brake_torque_min_nm must be negative, got {self.brake_torque_min_nm!r}")
        if not isinstance(self.reference, ReferenceOptions):
            raise ClosedLoopError("reference must be a ReferenceOptions")
        check_speed_scale(self.speed_scale)
        if self.follow is None and self.reference.policy == "follow-beta":
            raise ClosedLoopError("the follow-beta policy needs a run to follow (follow=RUN)")
        if self.powertrain not in CLOSED_LOOP_POWERTRAINS:
            raise ClosedLoopError(f"powertrain {self.powertrain!r} cannot be driven in closed loop; choose one of: "
                                  f"{', '.join(CLOSED_LOOP_POWERTRAINS)} (the allocators command each wheel's torque)")
        if self.controller not in CONTROLLERS:
            raise ClosedLoopError(f"unknown controller {self.controller!r}; choose one of: {', '.join(CONTROLLERS)}")
        from .faults import FaultSchedule
        from .plant import load_plant

        if isinstance(self.faults, (str, list)):
            object.__setattr__(self, "faults", (self.faults,) if isinstance(self.faults, str) else tuple(self.faults))
        try:
            spec = load_plant(self.plant)
            sched = FaultSchedule.parse(self.faults, self.fault_detect_s)
        except ValueError as exc:
            raise ClosedLoopError(str(exc)) from None
        # the label's plant: the file's name (its stem was shown, while the JSON "plant" field and the
        # plant's vehicle named it by its `name`); not a field, so not in the scenario's dict or hash
        object.__setattr__(self, "_plant_name", spec.name)
        derated = [f.spec() for f in sched.faults if f.kind == "derated"]
        if derated and self.limits != "motors":   # F x an unlimited motor: no derating at all
            raise ClosedLoopError(f"fault {derated[0]}: a derating scales the motor limits, and limits "
                                  f"{self.limits!r} has none; use limits 'motors' (--limits motors)")
        if sched and self.controller == "sliding-mode" and self.allocator == "causal":
            raise ClosedLoopError("the causal gamma rule (eqs 22-26) has no way to redistribute around a faulty motor; "
                                  "use qp12, qp6, pinv-qp or socp")

    @property
    def fault_schedule(self):
        """The parsed :class:`core.faults.FaultSchedule`."""
        from .faults import FaultSchedule

        return FaultSchedule.parse(self.faults, self.fault_detect_s)

    @property
    def substeps(self) -> int:
        """Plant steps per control period."""
        return int(round(self.control_dt_s / self.plant_dt_s))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["faults"] = list(self.faults)
        if not math.isfinite(self.fault_detect_s):
            d["fault_detect_s"] = "inf"
        if self.plant != "design":
            from .plant import load_plant

            d["plant_spec"] = load_plant(self.plant).to_dict()     # a changed plant file is a new scenario
        d["kind"] = "closedloop"
        d["formulation_version"] = FORMULATION_VERSION
        return d

    def label(self) -> str:
        fb = "" if self.feedback else " FF-only"
        ctl = self.allocator if self.controller == "sliding-mode" else self.controller
        if self.follow is not None:
            run = self.follow if len(self.follow) <= 40 else "..." + self.follow[-37:]
            pt = " 2WS" if CLOSED_LOOP_POWERTRAINS[self.powertrain] == "zero" and self.controller == "sliding-mode" else ""
            extra = ("" if self.plant == "design" else f" plant {self._plant_name}") + "".join(f" {f}" for f in self.faults)
            return f"{self.track} following {run} x{self.speed_scale:g} {ctl}{pt} {self.reference.policy}{fb}{extra}"
        mu = f"mu {self.mu_true:g}" + ("" if self.mu_estimate == self.mu_true else f" (est. {self.mu_estimate:g})")
        extra = ("" if self.plant == "design" else f" plant {self._plant_name}") + "".join(f" {f}" for f in self.faults)
        if CLOSED_LOOP_POWERTRAINS[self.powertrain] == "zero" and self.controller == "sliding-mode":
            extra += " 2WS"
        return f"{self.track} {self.speed_kmh:g} km/h {mu} {ctl} {self.reference.policy}{fb}{extra}"


# ---------------------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------------------

STATE = VectorLayout((("vx", 1), ("vy", 1), ("r", 1), ("omega", 4), ("x", 1), ("y", 1), ("psi", 1)))
"""Plant state: body velocities (m/s, rad/s), wheel speeds (eq 12f, rad/s, fl fr rl rr) and the
world pose of the CoG (m, m, rad). ``STATE.span("vx", "omega")`` is the state of ``body_ode``."""
STATE_NAMES = STATE.element_names
"""One name per plant state entry (``omega_fl`` ... for the wheel speeds)."""
INPUT = VectorLayout((("torque", 4), ("steer", 4)))
"""Plant input: commanded wheel torques (N m) and steers (rad), fl fr rl rr."""

SLIP_GAIN_1PS = 50.0
"""Bandwidth of the ideal slip limiter: the limited slip approaches its bound at this rate, 1/s."""
BRAKE_FADE_RADPS = 1.0
"""Wheel speed over which brake and regenerative torque fade out as the wheel stops, rad/s."""
OMEGA_POWER_MIN_RADPS = 1.0
"""Wheel speed below which the power limit P/omega is evaluated at this speed."""


class Plant:
    """The simulated car: ``body_ode`` plus actuators, pose kinematics and a fixed-step RK4.

    Parameters
    ----------
    params : VehicleParams
    plant_dt_s : float
        RK4 step.
    substeps : int
        RK4 steps per call of :meth:`step` (one control period).
    limits : str
        ``motors`` (T_bar, P_bar of Table A1 per wheel) or ``friction`` (no motor limits).
    brake_torque_min_nm : float
        Braking-torque floor per wheel (T_underbar, eq 10).
    slip_limiter : bool
        Ideal ABS / traction control (see the module docstring).
    """

    def __init__(self, params: VehicleParams, *, plant_dt_s: float = 1e-3, substeps: int = 10,
                 limits: str = "motors", brake_torque_min_nm: float = -2500.0, slip_limiter: bool = True):
        self.params = params
        self.dt = float(plant_dt_s)
        self.substeps = int(substeps)
        self.limits = limits
        self.brake_min = float(brake_torque_min_nm)
        self.slip_limiter = bool(slip_limiter)
        self.model = vehicle.VehicleModel(params)
        sig = tyre.peak_slip(params.tyre_b, params.tyre_c)
        sig = min(sig, 0.9)
        self.kappa_max = sig / (1.0 - sig)
        self.kappa_min = -sig / (1.0 + sig)

    # -- symbolic pieces --------------------------------------------------------------------
    def _actuators(self, x, u, f_l, v_l):
        """Applied wheel torques (4) for commanded u = [T(4), delta(4)] at state x."""
        p = self.params
        om = x[STATE["omega"]]
        t_cmd = u[INPUT["torque"]]
        if self.limits == "motors":
            t_hi = ca.fmin(p.motor_torque_max_nm, p.motor_power_max_w / ca.fmax(om, OMEGA_POWER_MIN_RADPS))
        else:
            t_hi = ca.DM.ones(4) * 1e5
        t = ca.fmin(ca.fmax(t_cmd, self.brake_min), t_hi)
        if self.slip_limiter:
            r, J = p.wheel_radius_m, p.wheel_inertia_kgm2
            kappa = (om * r - v_l) / vehicle.smooth_abs(v_l)
            gain = J * SLIP_GAIN_1PS * vehicle.smooth_abs(v_l) / r
            t_slip_hi = r * f_l + gain * (self.kappa_max - kappa)
            t_slip_lo = r * f_l + gain * (self.kappa_min - kappa)
            t = ca.fmin(ca.fmax(t, t_slip_lo), t_slip_hi)
            t = ca.fmin(ca.fmax(t, self.brake_min), t_hi)
        # A wheel torque that would drive a (nearly) stopped wheel backwards fades out.
        fade = ca.tanh(ca.fmax(om, 0) / BRAKE_FADE_RADPS)
        return ca.if_else(t < 0, t * fade, t)

    def _rhs(self, x, u, mu):
        """x' and the algebraic outputs at (x, u) (steers clipped to the range, eq 11)."""
        p = self.params
        lim = p.max_steer_rad
        delta = ca.fmin(ca.fmax(u[INPUT["steer"]], -lim), lim)
        xv = x[STATE.span("vx", "omega")]
        xdot_v, fz, f_l, f_c, gen = self.model.body_ode(xv, ca.vertcat(u[INPUT["torque"]], delta), mu)
        vx, vy, r = x[STATE.index("vx")], x[STATE.index("vy")], x[STATE.index("r")]
        v_l, v_c = vehicle.wheel_velocities(vx, vy, r, delta, p)
        torque = self._actuators(x, u, f_l, v_l)
        wdot = vehicle.wheel_acceleration(torque, f_l, p)
        psi = x[STATE.index("psi")]
        kin = ca.vertcat(vx * ca.cos(psi) - vy * ca.sin(psi), vx * ca.sin(psi) + vy * ca.cos(psi), r)
        xdot = ca.vertcat(xdot_v[STATE.span("vx", "r")], wdot, kin)
        return xdot, {"fz": fz, "f_l": f_l, "f_c": f_c, "gen": gen, "torque": torque, "delta": delta,
                      "v_l": v_l, "v_c": v_c}

    @cached_property
    def step_function(self) -> ca.Function:
        """(x (:data:`STATE`), u (:data:`INPUT`), mu) -> x after ``substeps`` RK4 steps with u held."""
        x0 = ca.SX.sym("x", STATE.size)
        u = ca.SX.sym("u", INPUT.size)
        mu = ca.SX.sym("mu")
        h = self.dt
        f = ca.Function("f", [x0, u, mu], [self._rhs(x0, u, mu)[0]])
        x = x0
        for _ in range(self.substeps):
            k1 = f(x, u, mu)
            k2 = f(x + h / 2 * k1, u, mu)
            k3 = f(x + h / 2 * k2, u, mu)
            k4 = f(x + h * k3, u, mu)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("plant_step", [x0, u, mu], [x], ["x", "u", "mu"], ["x_next"])

    @cached_property
    def output_function(self) -> ca.Function:
        """(x, u, mu) -> (xdot, fz, f_l, f_c, gen, torque, delta, kappa, alpha, a_cog(2))."""
        p = self.params
        x = ca.SX.sym("x", STATE.size)
        u = ca.SX.sym("u", INPUT.size)
        mu = ca.SX.sym("mu")
        xdot, o = self._rhs(x, u, mu)
        vx, vy, r = x[STATE.index("vx")], x[STATE.index("vy")], x[STATE.index("r")]
        kappa, alpha = vehicle.slips(vx, vy, r, o["delta"], x[STATE["omega"]], p)
        ax, ay = vehicle.cog_accelerations(o["gen"], vx, vy, p)
        outs = [xdot, o["fz"], o["f_l"], o["f_c"], o["gen"], o["torque"], o["delta"], kappa, alpha, ca.vertcat(ax, ay)]
        names = ["xdot", "fz", "f_l", "f_c", "gen", "torque", "delta", "kappa", "alpha", "a_cog"]
        return ca.Function("plant_outputs", [x, u, mu], outs, ["x", "u", "mu"], names)

    # -- numeric ----------------------------------------------------------------------------
    def step(self, x, u, mu: float) -> np.ndarray:
        """The state one control period later (``substeps`` RK4 steps)."""
        return np.asarray(self.step_function(x, u, mu)).reshape(STATE.size)

    def outputs(self, x, u, mu: float) -> dict[str, np.ndarray]:
        """Forces, applied torques, slips and accelerations at (x, u)."""
        res = self.output_function(x, u, mu)
        names = ["xdot", "fz", "f_l", "f_c", "gen", "torque", "delta", "kappa", "alpha", "a_cog"]
        return {n: np.asarray(v).reshape(-1) for n, v in zip(names, res)}

    def initial_state(self, speed_mps: float, x_m: float = 0.0, y_m: float = 0.0, psi_rad: float = 0.0) -> np.ndarray:
        """Straight running at ``speed_mps``, wheels rolling without slip."""
        x = np.zeros(STATE.size)
        x[STATE.index("vx")] = speed_mps
        x[STATE["omega"]] = speed_mps / self.params.wheel_radius_m
        x[STATE.index("x")], x[STATE.index("y")], x[STATE.index("psi")] = x_m, y_m, psi_rad
        return x

    def energy(self, x) -> float:
        """Kinetic energy of body (translation, yaw) and wheels, J."""
        p = self.params
        x = np.asarray(x, float)
        vx, vy, r = x[STATE.index("vx")], x[STATE.index("vy")], x[STATE.index("r")]
        return 0.5 * (p.mass_kg * (vx**2 + vy**2) + p.yaw_inertia_kgm2 * r**2
                      + p.wheel_inertia_kgm2 * float(np.sum(x[STATE["omega"]] ** 2)))


# ---------------------------------------------------------------------------------------------
# Geometry checks: road edges and DLC cones
# ---------------------------------------------------------------------------------------------

def body_corners(x, y, psi, front_m: float, rear_m: float, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of the body's four corners, arrays (N, 4): front-left, front-right, rear-left, rear-right."""
    x, y, psi = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, psi))
    lx = np.array([front_m, front_m, -rear_m, -rear_m])
    ly = np.array([width_m / 2, -width_m / 2, width_m / 2, -width_m / 2])
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    return x[:, None] + c * lx - s * ly, y[:, None] + s * lx + c * ly


def dlc_cones(vehicle_width_m: float = 1.8, offset_m: float = 3.5, spacing_m: float = 2.5) -> np.ndarray:
    """Cone positions (K, 2) along the gated sections of the ISO 3888-1 layout (:func:`core.track.dlc_layout`).

    Both cone lines of the gated sections 1, 3, 5 and 6, with a cone at each end of a section and
    the rest evenly spaced no more than ``spacing_m`` apart (the standard's exact cone count is not
    needed: the body is tested against the cone lines as well, see :func:`dlc_check`).
    """
    lay = dlc_layout(vehicle_width_m, offset_m)
    xb = lay["x_m"]
    out = []
    for j, (w, yc) in enumerate(zip(lay["lane_width_m"], lay["lane_centre_y_m"])):
        if w is None:
            continue
        n = int(math.ceil((xb[j + 1] - xb[j]) / spacing_m)) + 1
        for xc in np.linspace(xb[j], xb[j + 1], n):
            out.append((xc, yc + w / 2))
            out.append((xc, yc - w / 2))
    return np.unique(np.round(np.array(out), 9), axis=0)


DENSE_STEP_M = 0.25
"""Largest move of a body corner between the poses :func:`dlc_check` tests (between samples the
pose is interpolated, so a fast car cannot jump over a cone between two control instants)."""
MAX_DENSE_POSES = 200_000
"""Bound on the interpolated poses :func:`dlc_check` tests (the step grows beyond it)."""


def _densify(x, y, psi, reach_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Poses interpolated between samples so that no body corner moves more than DENSE_STEP_M.

    Returns the dense x, y, psi and, per dense pose, the index of the sample it starts from.
    """
    x, y, psi = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, psi))
    if x.size < 2:
        return x, y, psi, np.zeros(x.size, dtype=int)
    psi_u = np.unwrap(psi)
    move = np.hypot(np.diff(x), np.diff(y)) + np.abs(np.diff(psi_u)) * reach_m
    move = np.where(np.isfinite(move), move, 0.0)
    step = max(DENSE_STEP_M, float(np.sum(move)) / MAX_DENSE_POSES)
    parts = np.maximum(1, np.ceil(move / step)).astype(int)
    seg = np.repeat(np.arange(x.size - 1), parts)
    frac = np.concatenate([np.arange(k) / k for k in parts]) if parts.size else np.zeros(0)
    seg = np.append(seg, x.size - 2)
    frac = np.append(frac, 1.0)

    def lerp(a):
        return a[seg] + frac * (a[seg + 1] - a[seg])

    owner = np.where(frac >= 1.0, seg + 1, seg)
    return lerp(x), lerp(y), lerp(psi_u), owner


def dlc_check(x, y, psi, front_m: float, rear_m: float, width_m: float,
              vehicle_width_m: float = 1.8, offset_m: float = 3.5) -> dict[str, Any]:
    """Cone hits and the margin to the cone lines of a DLC run (track frame = the layout's frame).

    The body is tested at every sample and at poses interpolated between samples (no corner moves
    more than :data:`DENSE_STEP_M` between two tested poses). A cone counts as hit when it is
    inside the body, or when a body corner inside its gated section is beyond its cone line
    nearer to it than to any other cone of that line (the car passed it on the wrong side). The
    margin is the smallest distance from a body corner inside a gated section to its cone lines,
    or minus the depth of a cone inside the body; so ``cone_hits > 0`` exactly when
    ``margin_m < 0``.

    Returns
    -------
    dict
        ``cone_hits`` (number of distinct cones hit), ``hit_cones`` (their positions),
        ``margin_m`` (negative: a cone hit), ``margin_sample`` (index of the sample at or just
        before it), ``per_sample_margin_m`` (the margin at each sample itself).
    """
    lay = dlc_layout(vehicle_width_m, offset_m)
    xb = lay["x_m"]
    cones = dlc_cones(vehicle_width_m, offset_m)
    index = {(round(float(cx), 6), round(float(cy), 6)): i for i, (cx, cy) in enumerate(cones)}
    spacing = 2.5

    def evaluate(xs, ys, ps):
        X, Y = body_corners(xs, ys, ps, front_m, rear_m, width_m)
        margin = np.full(X.shape, np.inf)
        hit = np.zeros(len(cones), dtype=bool)
        for j, (w, yc) in enumerate(zip(lay["lane_width_m"], lay["lane_centre_y_m"])):
            if w is None:
                continue
            inside = (X >= xb[j]) & (X <= xb[j + 1])
            n = int(math.ceil((xb[j + 1] - xb[j]) / spacing)) + 1
            for line_y, m in ((yc + w / 2, yc + w / 2 - Y), (yc - w / 2, Y - (yc - w / 2))):
                margin = np.where(inside, np.minimum(margin, m), margin)
                beyond = inside & (m < 0)
                if np.any(beyond):
                    k = np.rint((X[beyond] - xb[j]) / (xb[j + 1] - xb[j]) * (n - 1)).astype(int)
                    for xc in np.linspace(xb[j], xb[j + 1], n)[np.unique(k)]:
                        hit[index[(round(float(xc), 6), round(float(line_y), 6))]] = True
        # A cone inside the body (strictly, in body coordinates): hit, with minus its depth as margin.
        c, s_ = np.cos(ps)[:, None], np.sin(ps)[:, None]
        dx = cones[None, :, 0] - xs[:, None]
        dy = cones[None, :, 1] - ys[:, None]
        bx, by = c * dx + s_ * dy, -s_ * dx + c * dy
        depth = np.minimum(np.minimum(front_m - bx, bx + rear_m), width_m / 2 - np.abs(by))
        inside_body = depth > 0
        hit |= np.any(inside_body, axis=0)
        per = np.minimum(margin.min(axis=1), np.where(inside_body, -depth, np.inf).min(axis=1))
        return per, hit

    x, y, psi = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, psi))
    per_sample, _ = evaluate(x, y, psi)
    reach = math.hypot(max(front_m, rear_m), width_m / 2)
    xd, yd, pd, owner = _densify(x, y, psi, reach)
    per_dense, hit = evaluate(xd, yd, pd)
    k = int(np.argmin(per_dense))
    return {"cone_hits": int(hit.sum()), "hit_cones": cones[hit].tolist(), "margin_m": float(per_dense[k]),
            "margin_sample": int(owner[k]), "per_sample_margin_m": per_sample}


def road_margin(track: Track, x, y, psi, front_m: float, rear_m: float, width_m: float) -> np.ndarray:
    """Per sample, the smallest distance of a body corner to the road edges (negative: outside), m."""
    X, Y = body_corners(x, y, psi, front_m, rear_m, width_m)
    s, n = track.project(X.ravel(), Y.ravel())
    p = track.at(s)
    m = np.minimum(p["width_left_m"] - n, n + p["width_right_m"])
    return m.reshape(X.shape).min(axis=1)


# ---------------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------------

def _speed_profile(sc: ClosedLoopScenario, track: Track, params: VehicleParams) -> SpeedProfile:
    v = sc.speed_kmh / 3.6
    if sc.speed_profile == "constant":
        return SpeedProfile.constant(v)
    a = sc.accel_max_g * params.gravity_mps2
    v0 = None if sc.initial_speed_kmh is None else sc.initial_speed_kmh / 3.6
    return point_mass_profile(track, v, a, a, a, v_start_mps=v0)


SPEED_MIN_KMH = 5.0
"""Lowest reference speed (and initial speed) a closed-loop run accepts, km/h (the dashboard's
lowest entry speed): near standstill the slips and the allocator's tyre inversion lose their
meaning (the dlc at 0.5 km/h ran at 0.7 km/h and crossed 71 cones, with no slip anywhere)."""


def top_speed_mps(params: VehicleParams, limits: str, mu: float) -> float:
    """The highest steady speed on a level road: drive force = rolling resistance + drag.

    Drive force per speed: the tyres' mu m g (all four wheels driven), and with ``limits =
    'motors'`` also 4 T_bar / r and 4 P_bar / v (safety eq 10); resistance f_r m g + nu_x v^2
    (mintime Appendix 2). Found by bisection (the surplus falls with v).
    """
    p = params
    mg = p.mass_kg * p.gravity_mps2

    def surplus(v: float) -> float:
        drive = mu * mg
        if limits == "motors":
            drive = min(drive, 4 * p.motor_torque_max_nm / p.wheel_radius_m, 4 * p.motor_power_max_w / max(v, 1e-9))
        return drive - (p.rolling_resistance * mg + p.aero_x * v * v)

    lo, hi = 0.0, 2000.0
    if surplus(lo) <= 0:
        return 0.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if surplus(mid) > 0 else (lo, mid)
    return lo


def check_reference(scenario: ClosedLoopScenario, track: Track | None = None,
                    params: VehicleParams | None = None, profile: SpeedProfile | None = None) -> SpeedProfile:
    """Refuse a reference outside what the vehicle and the road allow; return the speed profile.

    Raises :class:`ClosedLoopLimitError` when the reference speed (the constant speed, the
    highest speed of the point-mass profile on this track, or the initial speed) is above the
    car's top speed on this road (:func:`top_speed_mps` at ``mu_true``) or its lowest speed below
    :data:`SPEED_MIN_KMH`, or when the point-mass
    profile is planned with an acceleration radius above the controller's friction estimate
    (``accel_max_g > mu_estimate``: the plan asks for grip the controller itself does not
    expect). A reference the car can reach but the road's true friction cannot hold (the safety
    paper's mu 0.35 runs) is simulated and reported by its outcome and cone hits. ``profile``:
    a speed profile made elsewhere (a followed run's, :mod:`core.control.follow`) to check instead
    of the scenario's own.
    """
    sc = scenario
    params = params or load_vehicle(sc.vehicle)
    track = track or load_track(sc.track)
    if sc.speed_profile == "point-mass" and sc.accel_max_g > sc.mu_estimate * (1 + 1e-9):
        raise ClosedLoopLimitError(
            f"accel_max_g = {sc.accel_max_g:g} is more than the friction estimate mu_estimate = {sc.mu_estimate:g} "
            "allows (the point-mass profile would plan beyond the grip the controller expects)")
    v_top = top_speed_mps(params, sc.limits, sc.mu_true)
    if profile is None:
        profile = _speed_profile(sc, track, params)
        v_ref = profile(track.s_m)
    else:
        v_ref = profile.v_mps
    v_max, v_min = float(np.max(v_ref)), float(np.min(v_ref))
    if sc.initial_speed_kmh is not None:
        v_max = max(v_max, sc.initial_speed_kmh / 3.6)
        v_min = min(v_min, sc.initial_speed_kmh / 3.6)
    if v_min < SPEED_MIN_KMH / 3.6 * (1 - 1e-9):
        raise ClosedLoopLimitError(
            f"reference speed {3.6 * v_min:.3g} km/h is below the closed loop's lowest, {SPEED_MIN_KMH:g} km/h "
            "(near standstill its slips and the allocator's tyre inversion lose their meaning)")
    if v_max > v_top * (1 + 1e-9):
        raise ClosedLoopLimitError(
            f"reference speed {3.6 * v_max:.0f} km/h is above the car's top speed of {3.6 * v_top:.0f} km/h "
            f"({sc.limits} limits, mu {sc.mu_true:g}, level road)")
    return profile


def follow_scenario(run: str | Trajectory, speed_scale: float = 1.0, **overrides: Any) -> ClosedLoopScenario:
    """A scenario that drives a minimum-time run: the run's track, vehicle, limit set and friction,
    its side slip as the policy (``follow-beta``), overridden by ``overrides`` (e.g. ``allocator``).

    ``run`` is a file or bundled name (kept in the scenario), or a loaded Trajectory (then pass it
    to :func:`simulate` as ``run=`` and give a name with ``overrides['follow']``).
    """
    traj = load_run(run) if isinstance(run, str) else run
    kw: dict[str, Any] = {**scenario_defaults(traj), "follow": run if isinstance(run, str) else "run",
                          "speed_scale": speed_scale, "reference": ReferenceOptions(policy="follow-beta")}
    kw.update(overrides)
    return ClosedLoopScenario(**kw)


def _fault_energy_inputs(faults, samples, params: VehicleParams, limits: str):
    """Per sample and wheel, the motor faults the energy account needs (:func:`core.energy.trajectory_energy`):
    the drive scale (0 where a motor is lost) and a stuck motor's held torque within its limits at
    the wheel's speed, as the plant applies it (``core.plant``), NaN where no motor is stuck."""
    t = np.asarray(samples["t_s"], float)
    fin = np.array([faults.plant_input(float(tk)) for tk in t]).reshape(t.size, -1)
    scale, stuck, t_stuck = fin[:, 0:4], fin[:, 4:8] > 0.5, fin[:, 8:12]
    if limits == "motors":
        om = np.maximum(np.asarray(samples["omega_radps"], float), OMEGA_POWER_MIN_RADPS)
        t_hi = np.minimum(params.motor_torque_max_nm, params.motor_power_max_w / om)
        t_stuck = np.clip(t_stuck, -t_hi, t_hi)
    return scale, np.where(stuck, t_stuck, np.nan)


def simulate(scenario: ClosedLoopScenario, *, progress: Callable[[float], None] | None = None,
             track: Track | None = None, params: VehicleParams | None = None,
             run: Trajectory | None = None) -> Trajectory:
    """Run one closed-loop manoeuvre and return its :class:`~core.trajectory.Trajectory`.

    Parameters
    ----------
    scenario : ClosedLoopScenario
    progress : callable, optional
        Called with the fraction of the track covered (0..1) every control step.
    track, params : optional
        Pre-loaded track and vehicle (default: loaded from the scenario's names).
    run : Trajectory, optional
        The pre-loaded run of ``scenario.follow``.

    The run ends at the end of the track (``outcome = 'completed'``), when the CoG is more than
    5 m off the road (``left_road``), the heading is more than 90 degrees off the centre line
    (``spun``), the state stops being finite (``diverged``) or at the time limit (``timeout``).
    Following a run (``scenario.follow``), the path is its racing line, the run ends after one lap
    of a closed track, and ``left_road`` means the CoG more than half the body width beyond a road
    edge; ``stats.extra`` adds the lap time's gap to the optimum and the peak path error.
    """
    from .allocation import STATUSES, VehicleState, make_allocator

    sc = scenario
    t_wall = time.perf_counter()
    params = params or load_vehicle(sc.vehicle)
    track = track or load_track(sc.track)
    follow = road = None
    if sc.follow is not None:
        follow = build_reference(run if run is not None else load_run(sc.follow), track, sc.speed_scale, sc.follow,
                                 rear_steer_zero=CLOSED_LOOP_POWERTRAINS[sc.powertrain] == "zero",
                                 tyre_bc=(params.tyre_b, params.tyre_c), rear_slip_rule=sc.reference.rear_slip_rule)
        road = RoadCheck(track)
    elif track.closed:
        raise ClosedLoopError(f"{track.name}: closed-loop runs need an open track (a manoeuvre with an end), "
                              "or a run to follow (follow=RUN: a flying lap)")
    profile = check_reference(sc, track, params, follow.speed if follow else None)
    try:
        allocator = make_allocator(sc.allocator, params, limits=sc.limits,
                                   rear_steer=CLOSED_LOOP_POWERTRAINS[sc.powertrain], drive_bound=drive_bound(sc))
    except ValueError as exc:
        raise ClosedLoopError(f"{sc.allocator} for {sc.powertrain}: {exc}") from None
    controller = SlidingModeController(params, feedback=sc.feedback)
    path = follow.line if follow else track
    ref = PathFollowingReference(path, profile, sc.reference, beta_profile=follow.beta if follow else None)
    from .control.driver import PathFollowingDriver
    from .plant import LAYOUT, Sensor, load_plant, make_plant

    spec = load_plant(sc.plant)
    try:
        plant = make_plant(params, spec, plant_dt_s=sc.plant_dt_s, substeps=sc.substeps, limits=sc.limits,
                           brake_torque_min_nm=sc.brake_torque_min_nm, slip_limiter=sc.slip_limiter)
    except ValueError as exc:
        raise ClosedLoopError(str(exc)) from None
    sensor = Sensor(spec.sensors, sc.control_dt_s)
    faults = sc.fault_schedule
    driver = PathFollowingDriver(path, profile, params) if sc.controller == "driver-2ws" else None
    start = track.at(0.0)
    psi0 = float(start["heading_rad"])
    v0 = profile(0.0) if sc.initial_speed_kmh is None else sc.initial_speed_kmh / 3.6
    x = plant.initial_state(v0, float(start["x_m"]), float(start["y_m"]), psi0)
    if follow:   # the optimum's state at s = 0 (a flying lap on a closed track)
        for name, value in follow.initial_state.items():
            x[LAYOUT[name]] = value
        psi0 = float(follow.initial_state["psi"])
    ref.reset(psi0)
    controller.reset()
    allocator.reset()
    L = path.length_m
    dt = sc.control_dt_s
    t_max = sc.duration_s if sc.duration_s is not None else 1.5 * float(np.trapezoid(1.0 / profile(path.s_m), path.s_m)) + 2.0
    n_max = int(math.ceil(t_max / dt)) + 1
    # a fault after the reference reaches the end (not the time limit, 1.5 x that + 2 s) would never act
    s_done = L if follow and follow.closed else L - 0.5
    s_ref = np.append(path.s_m[path.s_m < s_done], s_done)
    t_done = min(t_max, float(np.trapezoid(1.0 / profile(s_ref), s_ref)))
    try:
        faults.check_within(t_done)
    except ValueError as exc:
        raise FaultTimeError(str(exc)) from None
    wheel_limits = (np.ones(4), np.zeros(4))
    status_index = {s: i for i, s in enumerate(STATUSES)}

    rec: dict[str, list] = {k: [] for k in ("t", "x", "s", "n", "out", "u", "ref", "ctl", "alloc", "lap")}
    outcome, message = "timeout", f"time limit {t_max:.2f} s reached"
    w_max = float(max(np.max(path.width_left_m), np.max(path.width_right_m)))
    at = STATE.index  # the rich plant's state starts with the design plant's (core.plant.LAYOUT)
    lap_s, s_prev, t_end, s_end = 0.0, None, None, None   # distance along the path (unwrapped on a closed lap)
    for k in range(n_max):
        t = k * dt
        if not np.all(np.isfinite(x)):
            outcome, message = "diverged", f"non-finite plant state at t = {t:.2f} s"
            break
        s, n = ref.project(x[at("x")], x[at("y")])
        lap_prev = lap_s
        if follow and follow.closed:
            if s_prev is not None:
                lap_s += math.remainder(s - s_prev, L)
            s_prev = s
        else:
            lap_s = s
        xm = sensor.read(x)                     # what the controller reads (delayed, noisy on the rich plant)
        hint = (s, n) if xm is x else ref.table.project(xm[at("x")], xm[at("y")], s)
        r_s = ref.update(xm[at("x")], xm[at("y")], xm[at("psi")], dt, s_hint=hint)
        v = xm[STATE.span("vx", "r")]
        if driver is None:
            known = faults.allocator_limits(t, params.wheel_radius_m)
            if not (np.array_equal(known[0], wheel_limits[0]) and np.array_equal(known[1], wheel_limits[1])):
                allocator.set_wheel_limits(*known)
                wheel_limits = known
            c = controller.update(v, r_s.v_r, r_s.v_r_dot, dt)
            a = allocator.allocate(c.force, VehicleState(vx_mps=float(v[0]), vy_mps=float(v[1]),
                                                         yaw_rate_radps=float(v[2]), mu=sc.mu_estimate))
            cmd = a.commands
            u = np.concatenate([cmd.torque_nm, cmd.steer_rad])
        else:
            d = driver.update(xm[at("x")], xm[at("y")], xm[at("psi")], float(v[0]), hint[0], dt)
            u = np.concatenate([d.torque_nm, d.steer_rad])
            c, a = _no_controller(v - r_s.v_r), _NO_ALLOCATION
        if not np.all(np.isfinite(u)):
            u = np.where(np.isfinite(u), u, 0.0)
        fault_in = faults.plant_input(t)
        out, x_next = plant.advance(x, u, sc.mu_true, fault_in)
        for key, val in (("t", t), ("x", x), ("s", s), ("n", n), ("out", out), ("u", u), ("ref", r_s), ("ctl", c),
                         ("alloc", a), ("lap", lap_s)):
            rec[key].append(val)
        if progress is not None:
            progress(min(1.0, max(lap_s, 0.0) / L))
        if follow and follow.closed and lap_s >= L:
            t_end, s_end = t - dt * (lap_s - L) / max(lap_s - lap_prev, 1e-9), L
            outcome, message = "completed", f"completed the lap of {track.name} in {t_end:.2f} s"
            break
        if not (follow and follow.closed) and s >= L - 0.5:
            if follow:
                s_end = L - 0.5
                t_end = t - dt * (lap_s - s_end) / max(lap_s - lap_prev, 1e-9) if k else t
            outcome, message = "completed", f"reached the end of {track.name} at t = {t:.2f} s"
            break
        if road is not None:
            s_road, _, beyond = road.outside_m(x[at("x")], x[at("y")])
            if beyond > sc.body_width_m / 2:
                outcome, message = "left_road", (f"CoG {beyond:.1f} m beyond the road edge at s = {s_road:.1f} m, "
                                                 f"t = {t:.2f} s")
                break
        if abs(n) > w_max + 5.0:
            outcome, message = "left_road", f"CoG {n:+.1f} m off the centre line at s = {s:.1f} m, t = {t:.2f} s"
            break
        e_psi = math.remainder(float(x[at("psi")]) - ref.table.heading_curvature(s)[0], 2 * math.pi)
        if abs(e_psi) > math.pi / 2:
            outcome, message = "spun", f"heading {math.degrees(e_psi):+.0f} deg off the road at s = {s:.1f} m"
            break
        x = x_next
    if len(rec["t"]) < 2:
        raise ClosedLoopError(f"{sc.label()}: the run ended before two samples ({message})")

    traj = _assemble(sc, track, params, plant, rec, status_index, outcome, message, time.perf_counter() - t_wall)
    ex = traj.stats.extra
    ex["max_beta_deg"] = ex["max_abs_beta_deg"]
    ex["max_yaw_rate_error_degps"] = math.degrees(ex["max_abs_error"]["yaw_rate_radps"])
    ex["plant"], ex["controller"], ex["faults"] = spec.name, sc.controller, faults.to_list()
    ex["drive_bound"] = drive_bound(sc)
    if driver is not None:
        ex["allocator_status_counts"] = {}
    if follow:
        traj = follow.annotate(traj, np.array(rec["lap"]), t_end, s_end)
    return traj


def _no_controller(error: np.ndarray):
    """The controller fields of a driver-2ws step: no demand, no sliding variables (zeros), the error v - v_r."""
    from .control import ControlOutput

    z = np.zeros(3)
    return ControlOutput(force=z, feedforward=z, delta_a=z, error=error, sigma=z, eta=z)


@dataclass(frozen=True)
class _NoAllocationStep:
    """The allocation fields of a driver-2ws step (no allocator runs: zero residual)."""

    residual: np.ndarray = field(default_factory=lambda: np.zeros(3))
    solve_time_s: float = 0.0
    status: str = "exact"
    friction_use: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    fx_n: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    fy_n: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    fz_n: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    commands: None = None


_NO_ALLOCATION = _NoAllocationStep()


def _assemble(sc, track, params, plant, rec, status_index, outcome, message, wall_s) -> Trajectory:
    """The run's Trajectory: the model's fields (:func:`core.samples.trajectory_samples`), the
    controller's extras (:data:`EXTRA_FIELDS`) and the summary (:func:`closed_loop_summary`)."""
    N = len(rec["t"])
    X = np.array(rec["x"])
    out = {k: np.array([o[k] for o in rec["out"]]) for k in rec["out"][0]}
    ref, ctl, alc = rec["ref"], rec["ctl"], rec["alloc"]
    u = np.array(rec["u"])
    col = {name: X[:, STATE.index(name)] for name in ("vx", "vy", "r", "x", "y", "psi")}
    from .plant import LAYOUT

    def rich_state(name: str) -> np.ndarray:
        """A state of the rich plant (zero on a plant without it)."""
        return X[:, LAYOUT.index(name)] if X.shape[1] == LAYOUT.size else np.zeros(N)

    samples = trajectory_samples(
        params, sc.mu_true, t_s=np.array(rec["t"]), s_m=np.array(rec["s"]), x_m=col["x"], y_m=col["y"],
        psi_rad=col["psi"], n_m=np.array(rec["n"]), vx_mps=col["vx"], vy_mps=col["vy"], yaw_rate_radps=col["r"],
        ax_mps2=out["a_cog"][:, 0], ay_mps2=out["a_cog"][:, 1], gen_n=out["gen"], steer_rad=out["delta"],
        torque_nm=out["torque"], fz_n=out["fz"], fl_n=out["f_l"], fc_n=out["f_c"], slip=out["kappa"],
        slip_angle_rad=out["alpha"], omega_radps=X[:, STATE["omega"]],
    )
    if track.name in ("dlc", "dlc-arcs"):
        cone = dlc_check(col["x"], col["y"], col["psi"], sc.body_front_m, sc.body_rear_m, sc.body_width_m,
                         vehicle_width_m=sc.body_width_m)
        margin = cone.pop("per_sample_margin_m")
        margin = np.where(np.isfinite(margin), margin, np.nan)
    else:
        cone = None
        margin = road_margin(track, col["x"], col["y"], col["psi"], sc.body_front_m, sc.body_rear_m, sc.body_width_m)
    # the controller's three channels (x, y, psi) of v_r, F*, F_r, z, sigma, eta (safety eqs 13-26)
    per_channel = {
        ("vx_ref_mps", "vy_ref_mps", "yaw_rate_ref_radps"): np.array([r.v_r for r in ref]),
        ("fx_demand_n", "fy_demand_n", "mz_demand_nm"): np.array([c.force for c in ctl]),
        ("fx_ff_n", "fy_ff_n", "mz_ff_nm"): np.array([c.feedforward for c in ctl]),
        ("residual_fx_n", "residual_fy_n", "residual_mz_nm"): np.array([a.residual for a in alc]),
        ("sigma_x", "sigma_y", "sigma_psi"): np.array([c.sigma for c in ctl]),
        ("eta_x", "eta_y", "eta_psi"): np.array([c.eta for c in ctl]),
    }
    extra_s = {name: arr[:, j] for names, arr in per_channel.items() for j, name in enumerate(names)}
    extra_s.update({
        "alloc_solve_s": np.array([a.solve_time_s for a in alc]),
        "alloc_status": np.array([status_index[a.status] for a in alc], float),
        "road_margin_m": margin,
        "roll_rad": rich_state("roll"), "pitch_rad": rich_state("pitch"),
        "torque_cmd_nm": u[:, INPUT["torque"]], "steer_cmd_rad": u[:, INPUT["steer"]],
        "friction_use_alloc": np.array([a.friction_use for a in alc]),
        "fx_alloc_n": np.array([a.fx_n for a in alc]), "fy_alloc_n": np.array([a.fy_n for a in alc]),
        "fz_alloc_n": np.array([a.fz_n for a in alc]),
        "kappa_cmd": np.array([a.commands.kappa if a.commands is not None else np.full(4, np.nan) for a in alc]),
    })
    samples = {**samples, **extra_s}
    energy_totals = {}
    if params.energy is not None:  # energy used (core.energy, regeneration first; not a limit of this plant)
        from .energy import trajectory_energy

        scale, held = _fault_energy_inputs(sc.fault_schedule, samples, params, sc.limits)
        energy_fields, energy_totals = trajectory_energy(samples, params.energy, scale, held)
        samples.update(energy_fields)
    extra = closed_loop_summary(samples, [a.status for a in alc], params, sc.control_dt_s, outcome)
    extra.update(energy_totals)
    if cone is not None:
        extra["cone_hits"] = cone["cone_hits"]
        extra["hit_cones"] = cone["hit_cones"]
        extra["min_cone_margin_m"] = cone["margin_m"]
    stats = SolverStats(status="simulated", message=f"{outcome}: {message}", iterations=N * sc.substeps,
                        wall_s=wall_s, extra=extra)
    return Trajectory(samples=samples, scenario=sc.to_dict(), stats=stats, label=sc.label())


def closed_loop_summary(samples: dict[str, np.ndarray], statuses: list[str], params: VehicleParams,
                        control_dt_s: float, outcome: str) -> dict[str, Any]:
    """Summary figures of a closed-loop run (``stats.extra``) from its samples.

    Tracking errors of v against v_r (max and RMS per channel), lateral offset, side slip, friction
    use sqrt(eta^2) (max, mean, time with a wheel above 0.95), road margin, allocator statuses and
    solve times, allocation residuals, and |eta| k_eta / eps per channel (<= 1 by the safety
    paper's Proposition 4.1, claim 1).
    """
    err = {
        "vx_mps": samples["vx_mps"] - samples["vx_ref_mps"],
        "vy_mps": samples["vy_mps"] - samples["vy_ref_mps"],
        "yaw_rate_radps": samples["yaw_rate_radps"] - samples["yaw_rate_ref_radps"],
    }
    util = np.sqrt(samples["friction_use"])
    margin = samples["road_margin_m"]
    n_m = samples["n_m"]
    res = np.column_stack([samples[k] for k in ("residual_fx_n", "residual_fy_n", "residual_mz_nm")])
    eta = np.column_stack([samples[k] for k in ("eta_x", "eta_y", "eta_psi")])
    return {
        "outcome": outcome,
        "completed": outcome == "completed",
        "final_s_m": float(samples["s_m"][-1]),
        "max_abs_n_m": float(np.max(np.abs(n_m))),
        "rms_n_m": float(np.sqrt(np.mean(n_m**2))),
        "max_abs_error": {k: float(np.max(np.abs(e))) for k, e in err.items()},
        "rms_error": {k: float(np.sqrt(np.mean(e**2))) for k, e in err.items()},
        "max_abs_beta_deg": float(np.degrees(np.max(np.abs(np.arctan2(samples["vy_mps"], samples["vx_mps"]))))),
        "max_friction_use": float(np.max(util)),
        "mean_friction_use": float(np.mean(util)),
        "time_at_friction_limit_s": float(np.sum(np.max(util, axis=1) > 0.95) * control_dt_s),
        "max_abs_ay_mps2": float(np.max(np.abs(samples["ay_mps2"]))),
        "min_road_margin_m": float(np.nanmin(margin)) if np.any(np.isfinite(margin)) else math.nan,
        "allocator_status_counts": {s: statuses.count(s) for s in sorted(set(statuses))},
        "mean_alloc_solve_s": float(np.mean(samples["alloc_solve_s"])),
        "max_abs_residual": [float(v) for v in np.max(np.abs(res), axis=0)],
        "max_abs_eta_ratio": [float(v) for v in np.max(np.abs(eta), axis=0) * controller_ratio(params)],
        "manoeuvre_time_s": float(samples["t_s"][-1]),
    }


def run_outcome(extra: dict) -> str:
    """How a closed-loop run ended, as `torquelab simulate`, the study table (``status``) and
    docs/closedloop.md give it: the simulator's ``stats.extra["outcome"]`` (``completed``, ``spun``,
    ``left_road``, ``diverged``, ``timeout``), except that a double lane change that reached its end
    with cones hit or passed on the wrong side is ``cones_hit`` (ISO 3888-1: no valid run)."""
    out = extra.get("outcome")
    hits = extra.get("cone_hits")
    return "cones_hit" if out == "completed" and isinstance(hits, int) and hits > 0 else out


def controller_ratio(params: VehicleParams) -> np.ndarray:
    """k_eta / eps per channel: |eta| times this is <= 1 by Proposition 4.1, claim 1."""
    g = params.controller
    return np.array(g.k_eta) / np.array(g.epsilon)


__all__ = [
    "ClosedLoopError", "ClosedLoopLimitError", "ClosedLoopScenario", "EXTRA_FIELDS", "EXTRA_WHEEL_FIELDS", "INPUT",
    "Plant", "STATE", "STATE_NAMES", "body_corners", "check_reference", "closed_loop_summary", "dlc_check", "dlc_cones",
    "road_margin", "run_outcome", "SPEED_MIN_KMH", "simulate", "top_speed_mps",
]
