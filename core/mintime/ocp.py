"""The minimum-time optimal control problem (mintime Section 3, eq 20) as an NLP.

Independent variable: the distance s along the centre line (eqs 15-17). The NLP reads top to
bottom in :meth:`Transcription.__init__`: variables, model at the nodes, objective, dynamics,
path constraints, boundary conditions; the initial guess and the solve are in
:class:`~core.mintime.problem.MinTimeProblem`.

Formulation (see ``docs/reproduction.md`` for the reasoning and the checks):

* **Nodes on waylines** (eq 19): node k has the lateral offset n_k of the CoG on the normal
  line through c(s_k), bounded by the road edges. States per node: n, the heading relative to
  the road xi = psi - theta(s_k), the body-frame velocities v_x, v_y and the yaw rate r.
* **Time per step** dt_k is a decision variable; the objective is sum_k dt_k, the manoeuvre
  time of eq (21) (the spatial coordinate enters only through the waylines, as in the paper).
* **Dynamics in the earth frame** (eqs 1, 14, 16): the CoG position and the earth-frame
  velocity are integrated over dt_k, written in the frame of node k so that only relative
  angles appear (periodic laps need no unwrapping):
  c_{k+1} + n_{k+1} N_{k+1} - c_k - n_k N_k = dt_k R(psi_k) v_k (Euler) and
  R(psi_{k+1}) v_{k+1} - R(psi_k) v_k = dt_k R(psi_k) a_k, psi_{k+1} - psi_k = dt_k r_k,
  r_{k+1} - r_k = dt_k M_z,k / I_z; the trapezoidal scheme averages the right-hand sides of
  both ends. Integrating earth-frame (not body-frame) velocities avoids the energy that body
  frame Euler creates in the spatial coordinate (docs/pitfalls.md "Curvilinear coordinates").
* **Accelerations as variables** (docs/pitfalls.md "Load-transfer loop"): a_x, a_y per node, tied to
  the tyre forces by m a = F - Delta (eqs 1, 4, Appendix 2).
* **Steady-state wheels** (eq 11 read as T = r F_L, docs/pitfalls.md "The steady-state wheel"): the slip kappa_i of each wheel
  is the decision variable; F_L, F_C follow from the magic formula (eqs 6-9, so the friction
  circle eq 10 holds by construction), torque T_i = r F_Li, wheel speed and power follow.
* **Causal allocation**: u_T is a variable and T_i = u_T share_i(gamma(a_x, a_y, delta)) are
  equality constraints (eqs 22, 25; ``core.causal``), so only the steer and u_T
  are free (Section 5).
* **Motor limits** (``motors``): T_i <= T_bar, T_i omega_i <= P_bar per motor. Under Euler the
  power is checked at the mean speed of the step, which makes the kinetic energy gained over a
  step at most P_bar dt (docs/pitfalls.md "Power limit under Euler"); trapezoidal checks the nodes.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from core import causal
from core import energy as energy_model
from core.energy import EnergyParams
from core.params import VehicleParams
from core.powertrain import MotorLimits, Powertrain
from core.vehicle import resistance, steady_wheel_forces, wheel_velocities

from .blocks import Block, BlockNLP, flat_nlp
from .grid import Grid
from .layout import Variables
from .scenario import SolveOptions

V_MIN_MPS = 1.0
"""Lower bound of v_x (the paper assumes v_x > 0, Appendix 2)."""
V_MAX_MPS = 120.0
WHEEL_V_MIN_MPS = 0.5
"""Lower bound of every wheel's longitudinal speed v_L (keeps tan(alpha) = -v_C / v_L finite)."""
FZ_MIN_N = 50.0
"""Lower bound of every vertical load (eq 4 is linear and could go negative)."""
ENERGY_OBJECTIVE_SCALE_J = 1.0e5
"""Objective ``energy``: the battery energy is minimised in units of 0.1 MJ (1 kWh = 36)."""

VEHICLE_NLP_PARAMETERS = (
    "mass_kg", "yaw_inertia_kgm2", "cog_height_m", "tyre_b", "tyre_c", "rolling_resistance", "drag_coeff_x",
    "drag_coeff_y", "motor_torque_max_nm", "motor_power_max_w",
)
"""Vehicle parameters that enter the NLP as CasADi parameters ``p`` (not as constants), so that
IPOPT's ``lam_p`` gives the derivative of the optimal objective with respect to each of them
(``lam_p`` = minus d(objective)/dp) without re-solving."""
NLP_PARAMETERS = ("mu", "gamma0_eps", "smoothing_weight", *VEHICLE_NLP_PARAMETERS)
"""The NLP parameter vector ``p``, in order: the peak friction, the gamma0 regularisation of the
causal rule, the smoothing weight, then :data:`VEHICLE_NLP_PARAMETERS` (SI units)."""


@dataclass(frozen=True)
class Structure:
    """What fixes the NLP's structure (everything else is a parameter or a bound)."""

    grid: Grid
    """Waylines and step geometry (eq 19)."""
    params: VehicleParams
    """The vehicle (mintime Table A1 or a user's TOML)."""
    powertrain: Powertrain
    """Map from the free inputs to wheel torques and steers (eq 12, Remark 5.1)."""
    limits: MotorLimits
    """Per motor (an axle motor carries twice a wheel motor's rating)."""
    allocation: str
    """``optimal`` (torques free) or ``causal`` (torques by eq 22 with the ratios of eqs 25-26)."""
    scheme: str
    """Transcription of the dynamics: ``euler`` (the paper) or ``trapezoidal``."""
    options: SolveOptions
    """Solver and formulation settings (IPOPT tolerances, road margin, slip bound, smoothing weight, starts)."""
    end: str = "free"
    """End condition of an open manoeuvre: ``free`` on the last wayline, or ``centre`` (on the centre
    line, heading along the road, eq 20's fixed final point)."""
    energy: EnergyParams | None = None
    """The energy model (``core.energy``): friction-brake torques, the battery energy state and
    its limits join the NLP (section "energy" of :class:`Transcription`); ``None``: as without."""
    wheel_drive_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    """Motor faults: factor on each wheel motor's torque and power limits (fl, fr, rl, rr; :mod:`core.faults`)."""
    objective: str = "time"
    """``time`` (minimum time, eq 21; an energy budget is a bound) or ``energy`` (minimum battery
    energy; a manoeuvre-time bound is a constraint row). ``energy`` needs :attr:`energy`."""


def symbolic_vehicle(p: VehicleParams) -> tuple[VehicleParams, ca.SX]:
    """``p`` with the fields of :data:`VEHICLE_NLP_PARAMETERS` replaced by SX symbols, and the symbols.

    The model functions of ``core.vehicle`` read parameters as attributes and work on CasADi
    expressions, so they build the parametric model unchanged. The copy bypasses the numeric
    validation of ``VehicleParams`` (its values are symbols); it never leaves the transcription.
    """
    sym = ca.SX.sym("vehicle", len(VEHICLE_NLP_PARAMETERS))
    sp = object.__new__(VehicleParams)
    for f in dataclasses.fields(p):
        object.__setattr__(sp, f.name, getattr(p, f.name))
    for i, name in enumerate(VEHICLE_NLP_PARAMETERS):
        object.__setattr__(sp, name, sym[i])
    return sp, sym


def node_function(p: VehicleParams, pt: Powertrain, parametric: bool = False) -> ca.Function:
    """The model at one node (eqs 3-11, Appendix 2) as an SX Function, steady-state wheels.

    ``parametric=True`` adds an input ``vehicle``: the values of :data:`VEHICLE_NLP_PARAMETERS`
    (``p``'s are then ignored for those fields).
    """
    vx, vy, r, ax, ay, mu = (ca.SX.sym(n) for n in ("vx", "vy", "r", "ax", "ay", "mu"))
    veh = ca.SX.sym("vehicle", 0)
    if parametric:
        p, veh = symbolic_vehicle(p)
    steer = ca.SX.sym("steer", pt.n_steer)
    kappa = ca.SX.sym("kappa", 4)
    delta = pt.wheel_steers(steer)
    o = steady_wheel_forces(vx, vy, r, delta, kappa, ax, ay, mu, p)
    res = resistance(vx, vy, p)
    v_l, _ = wheel_velocities(vx, vy, r, delta, p)
    names = ["gen", "res", "fz", "f_l", "f_c", "fx", "fy", "torque", "omega", "power", "alpha", "delta", "v_l"]
    outs = [o["gen"], res[:2], o["fz"], o["f_l"], o["f_c"], o["fx"], o["fy"], o["torque"], o["omega"], o["power"],
            o["alpha"], delta, v_l]
    if parametric:
        return ca.Function("node_p", [vx, vy, r, steer, kappa, ax, ay, mu, veh], outs,
                           ["vx", "vy", "r", "steer", "kappa", "ax", "ay", "mu", "vehicle"], names)
    return ca.Function("node", [vx, vy, r, steer, kappa, ax, ay, mu], outs,
                       ["vx", "vy", "r", "steer", "kappa", "ax", "ay", "mu"], names)


MOTOR_ROWS = ("tm_fl", "tm_fr", "tm_rl", "tm_rr")
"""Motor torque T_m per wheel, N m: node rows of the energy model. The friction brake takes the
rest of the wheel torque, T_b = T - T_m <= 0 (a path row). With T_m as the variable (not T_b) the
regeneration torque limit is a bound, the motor-torque rows read one variable each, and the motor,
regeneration and battery power rows of a step do not contain the tyre model."""
ENERGY_ROWS = (*MOTOR_ROWS, "e_batt")
"""Node rows the energy model adds: the motor torques and the battery energy drawn since the
start of the timed part, J (the state of energy along s)."""
E_SCALE_J = 1.0e5
"""Scale of the battery-energy variables (1 kWh = 36 scaled units)."""
BRAKE_PENALTY_S = 1.0e-3
"""Weight of the friction-brake penalty added to the objective, s: BRAKE_PENALTY_S / L sum_k ds
sum_i (T_b,i / T_ref)^2 (about 1e-4 s on a lap). It makes regeneration come first when energy
is free (no binding budget), which otherwise leaves the regen / friction split a flat direction
(docs/pitfalls.md "Energy")."""


def _rot(angle, v):
    """R(angle) v for a 2-vector v."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1])


class NodeLayout:
    """Names of the rows of the node variable matrix W (one column per node)."""

    def __init__(self, pt: Powertrain, causal_mode: bool, energy: bool = False):
        steer = ["delta_f"] + (["delta_r"] if pt.n_steer == 2 else [])
        self.rows = ("n", "xi", "vx", "vy", "r", *steer, "kappa_fl", "kappa_fr", "kappa_rl", "kappa_rr", "ax", "ay",
                     "mz", *(("u_t",) if causal_mode else ()), *(ENERGY_ROWS if energy else ()))
        self.index = {name: i for i, name in enumerate(self.rows)}
        self.steer = [self.index[n] for n in steer]
        self.kappa = [self.index[n] for n in ("kappa_fl", "kappa_fr", "kappa_rl", "kappa_rr")]
        self.motor = [self.index[n] for n in MOTOR_ROWS] if energy else []

    def __len__(self) -> int:
        return len(self.rows)

    def split(self, w) -> dict:
        """Named parts of one column ``w`` (CasADi): scalars, plus ``steer`` and ``kappa`` vectors."""
        d = {name: w[i] for name, i in self.index.items()}
        d["steer"] = ca.vertcat(*[w[i] for i in self.steer])
        d["kappa"] = ca.vertcat(*[w[i] for i in self.kappa])
        if self.motor:
            d["motor"] = ca.vertcat(*[w[i] for i in self.motor])
        return d


class _Rows:
    """Rows of a constraint function with their bounds and scales (for one node or one step)."""

    def __init__(self) -> None:
        self.exprs, self.lb, self.ub, self.names = [], [], [], []

    def add(self, name: str, expr, lb=0.0, ub=0.0, scale: float = 1.0) -> None:
        e = ca.vec(expr)
        n = e.numel()
        self.exprs.append(e / scale)
        self.lb.append(np.broadcast_to(np.asarray(lb, float), (n,)) / scale)
        self.ub.append(np.broadcast_to(np.asarray(ub, float), (n,)) / scale)
        self.names += [name] * n

    def expr(self):
        return ca.vertcat(*self.exprs)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.lb), np.concatenate(self.ub)


class Transcription:
    """The NLP of one :class:`Structure`: blocks, bounds and the IPOPT solver (built once).

    The NLP is the sum of two pieces written once as SX functions: ``path`` (the model and the
    path constraints at one node) and ``step`` (the dynamics of one step and its share of the
    objective). :class:`~core.mintime.blocks.BlockNLP` maps them over the grid and assembles
    their derivatives, so the build time does not grow with the number of nodes.
    """

    def __init__(self, st: Structure):
        self.st = st
        g, p, pt, opt = st.grid, st.params, st.powertrain, st.options
        N, M = g.n_nodes, g.n_steps
        ds = g.ds_m
        self.causal = st.allocation == "causal"
        en = st.energy
        self.energy = en
        if st.objective not in ("time", "energy") or (st.objective == "energy" and en is None):
            raise ValueError(f"objective {st.objective!r} needs the energy model (objective time or energy)")
        L = self.layout = NodeLayout(pt, self.causal, en is not None)
        nw = len(L)
        t_ref = p.wheel_radius_m * p.mass_kg * p.gravity_mps2 / 4  # scales only (numeric)
        dt_ref = ds / 20.0
        lim = st.limits
        # the NLP's node model, vehicle parameters from p (also the result's samples, ``output.py``,
        # with the parameters' values: one node function to build, not two)
        node_p = self.node_p = node_function(p, pt, parametric=True)

        # ---- variables ------------------------------------------------------------------
        # one column of W per node (states n, xi, vx, vy, r; inputs steer, slips, accelerations,
        # u_T for causal) and the time of each step; the NLP sees them divided by `scale`
        smax = p.max_steer_rad
        box = {"n": (1.0, -np.inf, np.inf), "xi": (0.1, -math.pi / 2, math.pi / 2),
               "vx": (10.0, V_MIN_MPS, V_MAX_MPS), "vy": (1.0, -40.0, 40.0), "r": (0.5, -5.0, 5.0),
               "delta_f": (0.1, -smax, smax), "delta_r": (0.1, -smax, smax), "ax": (5.0, -40.0, 40.0),
               "ay": (5.0, -40.0, 40.0), "mz": (1000.0, -5e4, 5e4), "u_t": (1000.0, -3e4, 3e4)}
        for k in ("kappa_fl", "kappa_fr", "kappa_rl", "kappa_rr"):
            box[k] = (0.05, -opt.slip_bound, opt.slip_bound)
        if en is not None:  # energy: motor torques above the regeneration limit, battery energy within the usable energy
            e_use = en.usable_energy_kwh * energy_model.J_PER_KWH
            box.update({k: (500.0, -en.regen_torque_max_nm, 2.0e4) for k in MOTOR_ROWS})
            box["e_batt"] = (E_SCALE_J, -e_use, e_use)
        scale = np.array([box[r][0] for r in L.rows])
        lbw = np.repeat(np.array([[box[r][1]] for r in L.rows]), N, axis=1)
        ubw = np.repeat(np.array([[box[r][2]] for r in L.rows]), N, axis=1)
        lbw[L.index["n"]], ubw[L.index["n"]] = g.n_lo_m, g.n_hi_m  # the waylines (eq 19)
        # motor faults (core.faults): the factor on each wheel motor's limits, its regeneration included;
        # a lost motor (0) is disconnected: no torque, no regeneration, nothing drawn (energy_model.motor_connected)
        drive_scale = np.asarray(st.wheel_drive_scale, float) if not pt.equal_axle_torques else np.ones(4)
        connected = ca.DM(energy_model.motor_connected(drive_scale))
        if en is not None:
            for i, k in enumerate(MOTOR_ROWS):
                lbw[L.index[k]] = -drive_scale[i] * en.regen_torque_max_nm
        V = self.vars = Variables()
        V.add("w", nw, N, scale, lbw, ubw)
        V.add("dt", 1, M, dt_ref, ds / V_MAX_MPS, ds / 0.5)
        if en is not None and g.closed:  # energy of the whole lap (the battery state is not periodic)
            V.add("e_lap", 1, 1, E_SCALE_J, -e_use, e_use)
        w_scale, dt_scale = ca.DM(scale), dt_ref
        pp = ca.SX.sym("p", len(NLP_PARAMETERS))  # NLP parameters (NLP_PARAMETERS): mu, eps, weight, vehicle
        mu, eps, w_smooth, veh = pp[0], pp[1], pp[2], pp[3:]
        par = dict(zip(VEHICLE_NLP_PARAMETERS, ca.vertsplit(veh)))
        m, iz = par["mass_kg"], par["yaw_inertia_kgm2"]
        # motor limits as parameters: per wheel motor, twice that for an axle motor (st.limits)
        k_torque = None if lim.torque_max_nm is None else lim.torque_max_nm / p.motor_torque_max_nm
        k_power = None if lim.power_max_w is None else lim.power_max_w / p.motor_power_max_w
        ws = ca.DM(st.wheel_drive_scale) if not pt.equal_axle_torques else 1.0    # motor faults, per wheel

        # ---- the model and the path constraints at one node (eqs 1, 3-11, 22-25) ----------------
        wz = ca.SX.sym("w", nw)  # scaled
        x = L.split(w_scale * wz)
        o = dict(zip(node_p.name_out(), node_p(x["vx"], x["vy"], x["r"], x["steer"], x["kappa"], x["ax"], x["ay"], mu, veh)))
        rows = _Rows()
        rows.add("force_x", (o["gen"][0] - o["res"][0]) / m - x["ax"], scale=p.gravity_mps2)  # m a = F - Delta
        rows.add("force_y", (o["gen"][1] - o["res"][1]) / m - x["ay"], scale=p.gravity_mps2)
        rows.add("yaw_moment", o["gen"][2] - x["mz"], scale=1000.0)  # M_z as a variable keeps the tyres out of the steps
        rows.add("load", o["fz"], lb=FZ_MIN_N, ub=np.inf, scale=1000.0)
        rows.add("wheel_speed", o["v_l"], lb=WHEEL_V_MIN_MPS, ub=np.inf, scale=10.0)
        torque, delta = o["torque"], o["delta"]
        gamma = ca.SX.zeros(3)
        if self.causal:
            d_rear = delta[2] if pt.steer_mode != "front" else 0
            g0, g1, g2 = causal.gamma_ratios(x["ax"], x["ay"], o["fz"], delta[0], d_rear, eps)
            if pt.equal_axle_torques:  # open differentials split each axle's torque equally
                g1 = g2 = 0.5
            gamma = ca.vertcat(g0, g1, g2)
            rows.add("causal", torque - x["u_t"] * causal.shares(g0, g1, g2), scale=t_ref)
        elif pt.equal_axle_torques:
            rows.add("differential", ca.vertcat(torque[0] - torque[1], torque[2] - torque[3]), scale=t_ref)
        axle = (lambda v: ca.vertcat(v[0] + v[1], v[2] + v[3])) if pt.equal_axle_torques else (lambda v: v)
        # the motors deliver T_m (a variable of the energy model, T - T_m the friction brake; the whole
        # wheel torque without the energy model)
        motor_tq = x["motor"] if en is not None else torque
        if lim.torque_max_nm is not None:
            rows.add("motor_torque", axle(motor_tq) - ws * k_torque * par["motor_torque_max_nm"], lb=-np.inf, ub=0.0,
                     scale=t_ref)
        motor_power = None
        if lim.power_max_w is not None:
            # trapezoidal: checked at every node; Euler: at the mean speed of each step (below),
            # and at the last node of an open manoeuvre (the block "last_power" below)
            motor_power = axle(o["power"] if en is None else motor_tq * o["omega"]) - ws * k_power * par["motor_power_max_w"]
        if motor_power is not None and (st.scheme == "trapezoidal" or en is not None):
            # (Euler with the energy model: the rows stay at every node, unbounded but the last node's
            # of an open manoeuvre: with them IPOPT's Hessian regularisation acts along their gradients
            # too, and the binding-budget Norisring lap takes 57 iterations, 74 without; without the
            # energy model the same unbounded rows cost 54 instead of 49 iterations and a fifth of the
            # wall time: docs/pitfalls.md "Unbounded rows")
            rows.add("motor_power", motor_power, lb=-np.inf, ub=0.0, scale=lim.power_max_w)
        f_path = 0
        if en is not None:
            # ---- energy at one node: regeneration limits, battery power, brake split ----------
            # (the regeneration torque limit T_m >= -T_regen is the bound of T_m; an axle motor's,
            # 2 T_regen on equal wheel torques, is the same bound on each wheel)
            n_axle = 2 if pt.equal_axle_torques else 1  # an axle motor carries two wheel motors' rating
            brake = torque - motor_tq
            rows.add("brake", brake, lb=-np.inf, ub=0.0, scale=t_ref)
            if pt.equal_axle_torques:  # an open differential: equal torques, so equal motor torques and brakes
                rows.add("motor_differential", ca.vertcat(motor_tq[0] - motor_tq[1], motor_tq[2] - motor_tq[3]),
                         scale=t_ref)
            regen_lb = -n_axle * en.regen_power_max_w * (drive_scale if not pt.equal_axle_torques else 1.0)
            if st.scheme == "trapezoidal":  # the power checks at the nodes, like the motor power
                p_batt = ca.dot(connected, energy_model.electrical_power_w(motor_tq, o["omega"], en))
                rows.add("regen_power", axle(motor_tq * o["omega"]), lb=regen_lb, ub=np.inf,
                         scale=en.regen_power_max_w)
                rows.add("battery_power", p_batt, lb=-en.battery_charge_max_w, ub=en.battery_discharge_max_w,
                         scale=en.battery_discharge_max_w)
            f_path = BRAKE_PENALTY_S * ds / g.length_m * ca.sumsqr(brake / t_ref)
        self.path = ca.Function("path", [wz, pp, ca.SX.sym("d", 0)], [rows.expr(), f_path])
        self.gamma_node = ca.Function("gamma", [wz, pp], [gamma])
        lbp, ubp = (np.repeat(b[:, None], N, 1) for b in rows.bounds())
        if lim.power_max_w is not None and st.scheme == "euler" and en is not None:
            prow = [i for i, n in enumerate(rows.names) if n == "motor_power"]
            cols = slice(None) if g.closed else slice(0, N - 1)
            ubp[np.ix_(prow, range(N)[cols])] = np.inf
        self.path_rows = rows.names
        # Euler without the energy model: the motor power at the last node of an open manoeuvre (no
        # step after it checks it), one row per motor of one node only
        self.last_power = None
        if motor_power is not None and st.scheme == "euler" and en is None and not g.closed:
            last = _Rows()
            last.add("motor_power", motor_power, lb=-np.inf, ub=0.0, scale=lim.power_max_w)
            self.last_power = ca.Function("last_power", [wz, pp, ca.SX.sym("d", 0)], [last.expr(), ca.SX(0)])
            self.last_power_bounds = last.bounds()

        # ---- the dynamics of one step (eqs 1, 14-16, earth frame, written in node k's frame) ----
        uz = ca.SX.sym("u", 2 * nw + 1)  # scaled [w_k; w_j; dt_k]
        geo = ca.SX.sym("geometry", 3)  # centre-line step along T_k and N_k, heading change
        a, b = L.split(w_scale * uz[:nw]), L.split(w_scale * uz[nw:2 * nw])
        h = dt_scale * uz[2 * nw]
        mzk, mzj = a["mz"], b["mz"]
        d_t, d_n, dth = geo[0], geo[1], geo[2]
        vk, vj = ca.vertcat(a["vx"], a["vy"]), ca.vertcat(b["vx"], b["vy"])
        ak, aj = ca.vertcat(a["ax"], a["ay"]), ca.vertcat(b["ax"], b["ay"])
        dpsi = dth + b["xi"] - a["xi"]
        chord = ca.vertcat(d_t - b["n"] * ca.sin(dth), d_n + b["n"] * ca.cos(dth) - a["n"])
        if st.scheme == "euler":
            move, dvel = h * _rot(a["xi"], vk), h * ak
            turn, dyaw = h * a["r"], h * mzk / iz
        else:  # trapezoidal
            move = 0.5 * h * (_rot(a["xi"], vk) + _rot(dth + b["xi"], vj))
            dvel = 0.5 * h * (ak + _rot(dpsi, aj))
            turn, dyaw = 0.5 * h * (a["r"] + b["r"]), 0.5 * h * (mzk + mzj) / iz
        srows = _Rows()
        srows.add("position", chord - move, scale=ds)
        srows.add("velocity", _rot(dpsi, vj) - vk - dvel, scale=p.gravity_mps2 * dt_ref)
        srows.add("heading", dpsi - turn, scale=dt_ref)
        srows.add("yaw_rate", b["r"] - a["r"] - dyaw, scale=2.0 * dt_ref)
        def node_out(c):
            return dict(zip(node_p.name_out(), node_p(c["vx"], c["vy"], c["r"], c["steer"], c["kappa"], c["ax"],
                                                      c["ay"], mu, veh)))

        node_k: list = []

        def node_out_k():
            """The node model at node k, built once per step function (two copies of the tyre model in one
            SX graph are evaluated and differentiated twice: CasADi does not merge them)."""
            if not node_k:
                node_k.append(node_out(a))
            return node_k[0]

        if lim.power_max_w is not None and st.scheme == "euler":
            # wheel speed at the mean velocity of the step (docs/pitfalls.md "Power limit under Euler")
            dk = pt.wheel_steers(a["steer"])
            vl_mid, _ = wheel_velocities(0.5 * (a["vx"] + b["vx"]), 0.5 * (a["vy"] + b["vy"]), 0.5 * (a["r"] + b["r"]), dk, p)
            o_k = node_out_k()
            tqk = p.wheel_radius_m * o_k["f_l"] if en is None else a["motor"]
            srows.add("motor_power", axle(tqk * vl_mid * (1 + a["kappa"]) / p.wheel_radius_m)
                      - ws * k_power * par["motor_power_max_w"], lb=-np.inf, ub=0.0, scale=lim.power_max_w)
        e_step = None
        if en is not None:
            # ---- energy over one step: the battery state (docs/pitfalls.md "Energy") -----------------
            # Euler: the step's power at its mean velocity, node k's velocity and node k+1's written
            # in node k's body frame (the kinetic energy gained over a step is then exactly
            # h (m a_k + resistance) . v_mid, so the balance closes); trapezoidal: the mean of the nodes.
            def battery_power(tm, omega):
                return ca.dot(connected, energy_model.electrical_power_w(tm, omega, en)), tm * omega

            def wheel_energies(tq_wheel, tm, omega):
                """Per wheel: traction, regenerated, lost and friction-braked power (outputs only)."""
                brake = tq_wheel - tm
                pm = tm * omega
                return ca.horzcat(ca.fmax(pm, 0), ca.fmax(-pm, 0), connected * energy_model.losses_w(tm, omega, en),
                                  -brake * omega)

            ok_ = node_out_k()
            if st.scheme == "euler":
                # the mean velocity 0.5 (v_k + R v_k+1) and yaw rate 0.5 (r_k + r_k+1) of the step, written
                # through the step's own dynamics rows (R v_k+1 = v_k + h a_k, r_k+1 = r_k + h M_z,k / I_z):
                # equal on the feasible set, but the energy rows then read node k and dt only, which keeps
                # node k+1 out of their Jacobian and Hessian (fewer nonzeros, a cheaper factorisation)
                v_mid = vk + 0.5 * h * ak
                r_mid = a["r"] + 0.5 * h * mzk / iz
                vl_e, _ = wheel_velocities(v_mid[0], v_mid[1], r_mid, pt.wheel_steers(a["steer"]), p)
                om_mid = vl_e * (1 + a["kappa"]) / p.wheel_radius_m
                # the wheels roll forwards at the quadrature point too (or a friction brake could drive)
                srows.add("wheel_speed_mid", vl_e, lb=WHEEL_V_MIN_MPS, ub=np.inf, scale=10.0)
                p_step, pm_step = battery_power(a["motor"], om_mid)
                srows.add("regen_power", axle(pm_step), lb=regen_lb, ub=np.inf, scale=en.regen_power_max_w)
                srows.add("battery_power", p_step, lb=-en.battery_charge_max_w, ub=en.battery_discharge_max_w,
                          scale=en.battery_discharge_max_w)
                e_step = h * p_step
                e_wheels = h * wheel_energies(ok_["torque"], a["motor"], om_mid)
                shaft = h * ca.dot(ok_["torque"], om_mid)
                res_work = h * ca.dot(ok_["res"], v_mid)
            else:
                oj = node_out(b)
                pk_, _ = battery_power(a["motor"], ok_["omega"])
                pj_, _ = battery_power(b["motor"], oj["omega"])
                e_step = 0.5 * h * (pk_ + pj_)
                e_wheels = 0.5 * h * (wheel_energies(ok_["torque"], a["motor"], ok_["omega"])
                                      + wheel_energies(oj["torque"], b["motor"], oj["omega"]))
                shaft = 0.5 * h * (ca.dot(ok_["torque"], ok_["omega"]) + ca.dot(oj["torque"], oj["omega"]))
                res_work = 0.5 * h * (ca.dot(ok_["res"], vk) + ca.dot(oj["res"], vj))
            # the tyres never give energy back: the wheels' shaft work over a step pays for the kinetic
            # energy the discrete dynamics gain and the resistance work (docs/pitfalls.md "Energy"; without this
            # row a slow run can harvest the O(h^2 a^2) energy error of the scheme through long steps)
            d_ke = 0.5 * m * (ca.sumsqr(vj) - ca.sumsqr(vk)) + 0.5 * iz * (b["r"] ** 2 - a["r"] ** 2)
            srows.add("tyre_dissipation", shaft - d_ke - res_work, lb=0.0, ub=np.inf, scale=1000.0)
            self.energy_step = ca.Function("energy_step", [uz, pp, geo], [e_wheels, e_step], ["u", "p", "geometry"],
                                           ["wheels", "battery"])
            # (the step that closes a lap reads the lap's energy e_lap in place of node 0's state: see
            # "the NLP" below, so e_lap is a column of that one step's row, not of every step's)
            srows.add("battery_energy", b["e_batt"] - a["e_batt"] - e_step, scale=1000.0)
        self.step_rows = srows.names
        lbs, ubs = (np.repeat(b_[:, None], M, 1) for b_ in srows.bounds())

        # ---- objective: manoeuvre time (eqs 17, 21) plus a small smoothing penalty -------
        # (objective "energy": the battery energy, in the block "energy_objective" below)
        rate = ca.sumsqr((b["steer"] - a["steer"]) / (ds * 0.02)) + 0.25 * ca.sumsqr((b["kappa"] - a["kappa"]) / (ds * 0.01))
        f_step = (h if st.objective == "time" else 0) + w_smooth * ds / g.length_m * rate
        self.step = ca.Function("step", [uz, pp, geo], [srows.expr(), f_step])

        # ---- boundary conditions ------------------------------------------------------------
        # open: the start state is fixed through the bounds of node 0 (v0 is set per solve, so it
        # is not part of the structure); the end is free on the last wayline, or on the centre
        # line heading along the road (``end="centre"``, a fixed final point as in eq 20).
        # closed: node N is node 0 (the wrap-around of ``next_index``): the lap is periodic.
        if not g.closed:
            for name in ("n", "xi", "vy", "r"):
                V.bound("w", True)[L.index[name], 0] = 0.0
                V.bound("w", False)[L.index[name], 0] = 0.0
            if st.end == "centre":
                for name in ("n", "xi"):
                    V.bound("w", True)[L.index[name], N - 1] = 0.0
                    V.bound("w", False)[L.index[name], N - 1] = 0.0

        # ---- the NLP -------------------------------------------------------------------------
        # decision vector z = [vec(W); dt], W column-major: W[i, k] is z[k nw + i]
        idx_w = V.block("w").indices()
        idx_step = np.vstack([idx_w[:, :M], idx_w[:, g.next_index()], V.block("dt").indices()])
        geom = np.vstack([g.step_dt_m, g.step_dn_m, g.step_dtheta_rad])
        if en is not None and g.closed:
            # the battery state is not periodic: the step closing the lap ends on e_lap, the energy of
            # the whole lap, instead of on node 0's state (which is 0)
            idx_step[nw + L.index["e_batt"], M - 1] = V.block("e_lap").indices()[0, 0]
        self.blocks = [Block("path", self.path, idx_w, np.zeros((0, N))), Block("step", self.step, idx_step, geom)]
        self.lbg = np.concatenate([lbp.ravel(order="F"), lbs.ravel(order="F")])
        self.ubg = np.concatenate([ubp.ravel(order="F"), ubs.ravel(order="F")])
        self.last_power_row = None
        if self.last_power is not None:  # after the path and step rows
            self.last_power_row = self.lbg.size
            self.blocks.append(Block("last_power", self.last_power, idx_w[:, N - 1:N], np.zeros((0, 1))))
            self.lbg = np.concatenate([self.lbg, self.last_power_bounds[0]])
            self.ubg = np.concatenate([self.ubg, self.last_power_bounds[1]])
        self.energy_index = self.time_row = None
        if en is not None:
            # ---- energy: where the budget sits, the energy objective and the time bound ------------
            # the battery state is 0 at the start of the timed part; the energy of the run is e_lap
            # (closed) or the state at the last node (open); a budget is its upper bound (per solve)
            k0 = g.timed_from
            e_row = L.index["e_batt"]
            V.bound("w", True)[e_row, k0] = V.bound("w", False)[e_row, k0] = 0.0
            self.lbx, self.ubx = V.bounds()
            self.energy_index = int(V.block("e_lap").indices()[0, 0] if g.closed else idx_w[e_row, N - 1])
            if st.objective == "energy":
                # min battery energy subject to sum of the timed dt <= T (the bound is set per solve)
                te = ca.SX.sym("te", M - k0 + 1)
                t_sum = ca.sum1(te[:-1]) * dt_ref
                f_e = te[-1] * E_SCALE_J / ENERGY_OBJECTIVE_SCALE_J
                fn = ca.Function("energy_objective", [te, pp, ca.SX.sym("d", 0)], [t_sum / 10.0, f_e])
                idx = np.concatenate([V.block("dt").indices()[0, k0:], [self.energy_index]])[:, None]
                self.blocks.append(Block("energy_objective", fn, idx, np.zeros((0, 1))))
                self.time_row = self.lbg.size
                self.lbg = np.concatenate([self.lbg, [0.0]])
                self.ubg = np.concatenate([self.ubg, [np.inf]])
        self.lbx, self.ubx = V.bounds()
        self.n_variables = V.size
        self.n_constraints = self.lbg.size
        self.nlp_p_size = len(NLP_PARAMETERS)
        self._nlp: BlockNLP | dict | None = None
        self._solvers: dict[tuple, ca.Function] = {}
        self.build_s = 0.0
        self.callback = IterationCallback(V.size, self.n_constraints)

    # -- parameters ---------------------------------------------------------------------------
    @staticmethod
    def parameters(params: VehicleParams, eps: float, weight: float) -> np.ndarray:
        """The NLP parameter vector (:data:`NLP_PARAMETERS`) for a vehicle (its ``mu_max`` is mu)."""
        return np.array([params.mu_max, eps, weight, *(float(getattr(params, n)) for n in VEHICLE_NLP_PARAMETERS)])

    # -- packing ----------------------------------------------------------------------------
    def pack(self, guess: dict[str, np.ndarray]) -> np.ndarray:
        """Scaled decision vector from named node arrays (see ``guess.guess_from_speed``)."""
        L, N = self.layout, self.st.grid.n_nodes
        W = np.zeros((len(L), N))
        kap = np.asarray(guess["kappa"])
        for name, i in L.index.items():
            if name.startswith("kappa_"):
                W[i] = kap[:, ("kappa_fl", "kappa_fr", "kappa_rl", "kappa_rr").index(name)]
            elif name in MOTOR_ROWS and "motor" in guess:
                W[i] = np.asarray(guess["motor"])[:, MOTOR_ROWS.index(name)]
            elif name in guess:
                W[i] = guess[name]
        blocks = {"w": W, "dt": guess["dt"]}
        if "e_lap" in guess:
            blocks["e_lap"] = guess["e_lap"]
        z = self.vars.pack(blocks)
        return np.clip(z, self.lbx, self.ubx)

    def unpack(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """Named physical arrays over the nodes (``steer`` (n_steer, N), ``kappa`` (4, N), ``dt`` (M,))."""
        v = self.vars.unpack(z)
        W, L = v["w"], self.layout
        out = {name: W[i] for name, i in L.index.items()}
        out["steer"] = W[L.steer]
        out["kappa"] = W[L.kappa]
        out["dt"] = v["dt"][0]
        if L.motor:
            out["motor"] = W[L.motor]
        if "e_lap" in v:
            out["e_lap"] = float(v["e_lap"][0, 0])
        return out

    def energy_bounds(self, lbx: np.ndarray, ubx: np.ndarray, budget_j: float | None) -> None:
        """Energy model: put an energy budget (J, net from the battery over the timed part) on
        the run's energy variable, in place on scaled bounds."""
        if self.energy_index is not None and budget_j is not None:
            ubx[self.energy_index] = min(ubx[self.energy_index], budget_j / E_SCALE_J)

    def time_bounds(self, lbg: np.ndarray, ubg: np.ndarray, time_s: float | None) -> None:
        """Objective ``energy``: the manoeuvre-time bound (s) on the time row, in place."""
        if self.time_row is not None:
            ubg[self.time_row] = (np.inf if time_s is None else time_s) / 10.0

    def vx_index(self) -> int:
        """Position of v_x at node 0 in the decision vector (for the initial-speed bound)."""
        return self.layout.index["vx"]

    def gamma(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Allocation ratios of the causal rule at every node, (3, N)."""
        W = self.vars.unpack(z)["w"] / self.vars.block("w").scale
        return np.asarray(self.gamma_node.map(W.shape[1])(W, p))

    def time_and_penalty(self, z: np.ndarray, p: np.ndarray) -> tuple[float, float]:
        """(manoeuvre time, smoothing penalty) of a scaled solution."""
        v = self.vars.unpack(z)
        t = float(np.sum(v["dt"]))
        U = np.asarray(z)[self.blocks[1].index]
        f = float(np.sum(np.asarray(self.step.map(U.shape[1])(U, p, self.blocks[1].data)[1])))
        return t, f - t

    # -- solver -----------------------------------------------------------------------------
    def mu_strategy(self, warm: bool) -> str:
        """IPOPT's barrier update: ``adaptive`` for cold starts of open manoeuvres with optimal
        allocation and no energy state, else ``monotone``.

        Measured (benchmarks/mintime.py, issue 13): the adaptive update cuts the cold iterations on
        the hairpin at 5 m from 18 to 12, at 1 m from 26 to 17, on the last 900 m of Monaco from 44
        to 30, with the same manoeuvre times (to 1e-4 s, the solver tolerance). The monotone update
        stays for warm starts (mu starts at 1e-4), for the causal rule's open manoeuvres (many local
        optima; not re-measured) and where adaptive was measured and lost on balance. Cold closed
        laps with motor limits (2026-12-24, iterations monotone -> adaptive): Norisring 3 m
        49 -> 37, but 5 m 51 -> 94 (T +9 ms), 10 m 47 -> 55 (T +167 ms), 4WS 5 m 93 -> 121
        (T -104 ms), axle-diff 3 m 138 -> 135, causal 5 m 976 -> 1238 (T -469 ms), Budapest 10 m
        68 -> 57, Zandvoort 10 m 49 -> 57, Monaco 10 m 51 -> 76 (T +184 ms). The energy state: the
        Norisring budget lap at 3 m 57 -> 66 (142-149 with the probing or LOQO oracles).
        """
        g = self.st.grid
        if warm or g.closed or self.st.allocation != "optimal" or self.st.energy is not None:
            return "monotone"
        return "adaptive"

    def solver(self, warm: bool, max_iter: int | None = None, print_level: int | None = None) -> ca.Function:
        """The IPOPT solver (built on first use; a second one for warm starts with multipliers).

        ``max_iter`` and ``print_level`` default to the structure's options; they are not part of
        the structure (problems differing only in them share this transcription), so each value
        gets its own solver instead of silently reusing the first problem's limit.
        """
        opt = self.st.options
        max_iter = opt.max_iter if max_iter is None else int(max_iter)
        print_level = opt.print_level if print_level is None else int(print_level)
        key = ("warm" if warm else "cold", max_iter, print_level)
        if key not in self._solvers:
            t0 = time.perf_counter()
            ipopt = {
                "linear_solver": "mumps", "tol": opt.tol, "acceptable_tol": opt.acceptable_tol,
                "acceptable_iter": 10, "max_iter": max_iter, "print_level": print_level,
                "sb": "yes", "mu_strategy": self.mu_strategy(warm), "nlp_scaling_method": "gradient-based",
                "print_timing_statistics": "no",
            }
            if warm:
                ipopt.update({"warm_start_init_point": "yes", "mu_init": 1e-4, "warm_start_bound_push": 1e-6,
                              "warm_start_mult_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6})
            ipopt.update(dict(opt.ipopt))
            extra: dict = {}
            if self._nlp is None:
                if opt.symbolics == "blocks":
                    self._nlp = BlockNLP(self.n_variables, self.blocks, self.nlp_p_size)
                else:
                    self._nlp = flat_nlp(self.n_variables, self.blocks, self.nlp_p_size)
            if isinstance(self._nlp, BlockNLP):
                nlp, extra = self._nlp.nlp, self._nlp.options
            else:
                nlp = self._nlp
            self._solvers[key] = ca.nlpsol(f"mintime_{key[0]}", "ipopt", nlp, {
                "ipopt": ipopt, "print_time": False, "iteration_callback": self.callback,
                "error_on_fail": False, **extra,
            })
            self.build_s += time.perf_counter() - t0
        return self._solvers[key]


class IterationCallback(ca.Callback):
    """IPOPT's per-iteration hook: progress report, cancellation and the wall-time limit.

    ``hook`` is set before each solve; it receives (iteration, objective, infeasibility) and
    returns True to stop the solver (IPOPT then returns ``User_Requested_Stop``). Only the
    objective and the constraint values are passed in (the other inputs are declared empty),
    which keeps the per-iteration cost of the hook small.
    """

    def __init__(self, nx: int, ng: int):
        ca.Callback.__init__(self)
        self.nx, self.ng = nx, ng
        self.hook = None
        self.lbg = self.ubg = None
        self.iteration = 0
        self.construct("mintime_iteration", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n == "g":
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.iteration += 1
        if self.hook is None:
            return [0]
        g = np.asarray(arg[2]).ravel()
        infeas = float(np.max(np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0))) if g.size else 0.0
        stop = self.hook(self.iteration, float(arg[1]), infeas)
        return [1 if stop else 0]
