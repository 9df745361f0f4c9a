"""The two-track vehicle model, written once over CasADi symbols.

Sources: mintime eqs (1)-(13) and Appendix 2; safety eqs (1)-(12) and Appendices 1 and 3.
Each building block is a plain function of CasADi expressions (so the optimiser can call it
on SX/MX symbols) and :class:`VehicleModel` wraps them as ``casadi.Function`` objects for
numeric use (simulation, allocation, tests); evaluate many samples with ``.map(n)``. There is
no second, hand-written numpy copy of the physics.

Conventions: body frame x forward, y left, yaw counter-clockwise; wheel order
(1l, 1r, 2l, 2r); vectors of wheel quantities are CasADi column vectors of length 4.
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from . import tyre
from .params import VehicleParams

ABS_EPS = 1e-3
"""Smoothing of |v| in the drag terms, m/s (|v| ~ sqrt(v^2 + eps^2))."""


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------
def wheel_offsets(p: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """(chi_L, chi_C) of mintime eq (3) / safety eq (6): [-c/2, c/2, -c/2, c/2], [a, a, -b, -b]."""
    c2 = p.track_width_m / 2
    return (np.array([-c2, c2, -c2, c2]), np.array([p.cog_to_front_m, p.cog_to_front_m, -p.cog_to_rear_m, -p.cog_to_rear_m]))


def b_matrix(p: VehicleParams) -> np.ndarray:
    """B of mintime eq (5) / safety eq (2): F = B F_xy with F_xy = [Fx1l Fy1l Fx1r Fy1r ...].

    The safety paper's printed y row misses an entry (docs/pitfalls.md "Slips in the papers' text"); the intended row is
    [0 1 0 1 0 1 0 1].
    """
    chi_l, chi_c = wheel_offsets(p)
    b = np.zeros((3, 8))
    b[0, 0::2] = 1.0
    b[1, 1::2] = 1.0
    b[2, 0::2] = chi_l          # Mz from Fx_i: -y_i Fx_i, left wheel at y = +c/2 gives -c/2
    b[2, 1::2] = chi_c          # Mz from Fy_i: x_i Fy_i
    return b


def wheel_velocities(vx, vy, yaw_rate, delta, p: VehicleParams):
    """Wheel longitudinal and cornering speeds (mintime eq 3, safety eq 6).

    [v_L; v_C] = W^{-1}(delta_i) [[1, 0, chi_Li], [0, 1, chi_Ci]] [vx, vy, r].
    """
    chi_l, chi_c = wheel_offsets(p)
    ux = vx + ca.DM(chi_l) * yaw_rate
    uy = vy + ca.DM(chi_c) * yaw_rate
    cd, sd = ca.cos(delta), ca.sin(delta)
    v_l = cd * ux + sd * uy
    v_c = -sd * ux + cd * uy
    return v_l, v_c


def rotate_to_body(f_l, f_c, delta):
    """F_xy,i = W(delta_i) [F_Li, F_Ci] (mintime eq 5, safety eq 3): returns (Fx, Fy) per wheel."""
    cd, sd = ca.cos(delta), ca.sin(delta)
    return cd * f_l - sd * f_c, sd * f_l + cd * f_c


def rotate_to_wheel(fx, fy, delta):
    """Inverse of :func:`rotate_to_body`: (F_L, F_C) = W^{-1}(delta) (Fx, Fy)."""
    cd, sd = ca.cos(delta), ca.sin(delta)
    return cd * fx + sd * fy, -sd * fx + cd * fy


def generalised_forces(fx, fy, p: VehicleParams):
    """[F_x, F_y, M_z] = B F_xy (mintime eq 5, safety eq 2) from per-wheel body-frame forces."""
    chi_l, chi_c = wheel_offsets(p)
    return ca.vertcat(ca.sum1(fx), ca.sum1(fy), ca.dot(ca.DM(chi_l), fx) + ca.dot(ca.DM(chi_c), fy))


def vertical_loads(ax, ay, p: VehicleParams):
    """Quasi-static loads F_z = F_z^0 + A_x a_x + A_y a_y (mintime eq 4; safety eq 9 with k_f, k_r).

    Sums to m g for any (a_x, a_y); a_y > 0 (left turn) loads the right wheels.
    """
    l = p.wheelbase_m
    m, _g, h, c = p.mass_kg, p.gravity_mps2, p.cog_height_m, p.track_width_m
    a, b = p.cog_to_front_m, p.cog_to_rear_m
    fz0 = ca.vertcat(*p.static_loads_n)  # numbers or (in the parametric NLP) symbols
    a_x = ca.DM([-1, -1, 1, 1]) * (m * h / (2 * l))
    a_y = ca.DM([-b * p.roll_split_front, b * p.roll_split_front, -a * p.roll_split_rear, a * p.roll_split_rear]) * (m * h / (c * l))
    return fz0 + a_x * ax + a_y * ay


def smooth_abs(v):
    """sqrt(v^2 + eps^2), a differentiable |v|."""
    return ca.sqrt(v * v + ABS_EPS**2)


def resistance(vx, vy, p: VehicleParams):
    """Resistance forces [R_x, R_y, 0] (mintime Appendix 2 with the nu_x, nu_y reading; safety A1).

    R_x = f_r m g + nu_x |v_x| v_x,  R_y = nu_y |v_y| v_y,  nu_k = rho/2 C_k A_k. The rolling term is
    multiplied by a smooth sign of v_x so the model stays odd in v_x near standstill.
    """
    roll = p.rolling_resistance * p.mass_kg * p.gravity_mps2 * vx / smooth_abs(vx)
    return ca.vertcat(roll + p.aero_x * smooth_abs(vx) * vx, p.aero_y * smooth_abs(vy) * vy, 0)


def body_accelerations(vx, vy, yaw_rate, gen_force, p: VehicleParams, disturbance=0):
    """Body-frame equations of motion (safety eqs 4 / 12a): M (v' + g(v)) = F - R(v) + D.

    Returns [v_x', v_y', r'], with g(v) = [-v_y r, v_x r, 0].
    """
    res = resistance(vx, vy, p)
    net = gen_force - res + disturbance
    return ca.vertcat(net[0] / p.mass_kg + vy * yaw_rate, net[1] / p.mass_kg - vx * yaw_rate, net[2] / p.yaw_inertia_kgm2)


def earth_accelerations(psi, vx, vy, gen_force, p: VehicleParams):
    """Earth-frame equations of motion (mintime eq 1): M p'' = T(psi) (F - Delta)."""
    net = gen_force - resistance(vx, vy, p)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat((cp * net[0] - sp * net[1]) / p.mass_kg, (sp * net[0] + cp * net[1]) / p.mass_kg, net[2] / p.yaw_inertia_kgm2)


def cog_accelerations(gen_force, vx, vy, p: VehicleParams):
    """CoG accelerations in the body frame that drive load transfer: a = (F - R) / m (x and y).

    These are the inertial accelerations (v' - v_y r, v_y' + v_x r) of the CoG.
    """
    net = gen_force - resistance(vx, vy, p)
    return net[0] / p.mass_kg, net[1] / p.mass_kg


def solve_load_loop(gx, gy, loads, res, mass_kg: float):
    """Close the load-transfer loop exactly (safety eq 12e): (a_x, a_y, F_z).

    At given slips every tyre force is proportional to its load (eq 7): the body-frame forces
    are F_x,i = g_x,i F_z,i and F_y,i = g_y,i F_z,i. With loads affine in the CoG accelerations,
    F_z = loads(a_x, a_y), and m a = sum F - R, the accelerations solve a 2 x 2 linear system,
    solved here in closed form (determinant guarded where the tyres alone could tip the car);
    the loads are then floored at 1 N (a lifted wheel).

    Parameters
    ----------
    gx, gy : 4-vectors
        Body-frame tyre forces per newton of load.
    loads : callable (a_x, a_y) -> F_z (4)
        Affine load model: :func:`vertical_loads` for the quasi-static model, or a plant's
        suspension loads plus their geometric (roll- and pitch-centre) part.
    res : 3-vector
        Resistance forces R(v) (Appendix 1).
    mass_kg : float
    """
    fz0 = loads(0.0, 0.0)
    dfz_dax = loads(1.0, 0.0) - fz0
    dfz_day = loads(0.0, 1.0) - fz0
    m = mass_kg
    a11, a12 = m - ca.dot(gx, dfz_dax), -ca.dot(gx, dfz_day)
    a21, a22 = -ca.dot(gy, dfz_dax), m - ca.dot(gy, dfz_day)
    b1, b2 = ca.dot(gx, fz0) - res[0], ca.dot(gy, fz0) - res[1]
    det = ca.fmax(a11 * a22 - a12 * a21, 1e-2 * m * m)
    ax = (a22 * b1 - a12 * b2) / det
    ay = (a11 * b2 - a21 * b1) / det
    return ax, ay, ca.fmax(loads(ax, ay), 1.0)


def wheel_acceleration(torque, f_l, p: VehicleParams):
    """Wheel rotational dynamics J w' = T - r F_L (mintime before eq 11, safety eq 12f)."""
    return (torque - p.wheel_radius_m * f_l) / p.wheel_inertia_kgm2


def slips(vx, vy, yaw_rate, delta, omega, p: VehicleParams):
    """Longitudinal slip kappa and slip angle alpha per wheel (mintime eq 6, safety eq 5)."""
    v_l, v_c = wheel_velocities(vx, vy, yaw_rate, delta, p)
    v_ls = smooth_abs(v_l)
    kappa = (omega * p.wheel_radius_m - v_l) / v_ls
    alpha = ca.atan(-v_c / v_ls)
    return kappa, alpha


def steady_wheel_forces(vx, vy, yaw_rate, delta, kappa, ax, ay, mu, p: VehicleParams):
    """Tyre forces with the wheel in steady state, slip given (docs/pitfalls.md "The steady-state wheel").

    With eq (11) read as T = r F_L, each wheel's slip kappa is the free variable; the torque,
    wheel speed and power follow. Loads use the CoG accelerations (a_x, a_y) (eq 4).

    Returns a dict of 4-vectors: fz, f_l, f_c, fx, fy, alpha, torque, omega, power, and the
    generalised force ``gen`` (3-vector).
    """
    v_l, v_c = wheel_velocities(vx, vy, yaw_rate, delta, p)
    tan_alpha = -v_c / v_l
    fz = vertical_loads(ax, ay, p)
    sl, sc = tyre.theoretical_slips(kappa, tan_alpha)
    f_l, f_c = tyre.forces_from_theoretical(sl, sc, fz, mu, p.tyre_b, p.tyre_c)
    fx, fy = rotate_to_body(f_l, f_c, delta)
    torque = p.wheel_radius_m * f_l
    omega = v_l * (1 + kappa) / p.wheel_radius_m
    return {
        "fz": fz, "f_l": f_l, "f_c": f_c, "fx": fx, "fy": fy, "alpha": ca.atan(tan_alpha),
        "torque": torque, "omega": omega, "power": torque * omega, "gen": generalised_forces(fx, fy, p),
    }


# --------------------------------------------------------------------------------------
# Numeric wrappers
# --------------------------------------------------------------------------------------
class VehicleModel:
    """The model's equations as ``casadi.Function`` objects for one parameter set.

    Every function takes and returns CasADi column vectors (``DM`` when called with numbers);
    use ``fn.map(n)`` for many samples at once. Examples::

        vm = VehicleModel(load_vehicle("mintime2014"))
        fz = vm.loads(2.0, -3.0)                  # DM(4, 1)
        fz_many = vm.loads.map(100)(ax, ay)       # DM(4, 100)
    """

    def __init__(self, params: VehicleParams):
        self.params = params

    @cached_property
    def b_matrix(self) -> np.ndarray:
        """B of eq (5) as a numpy array (3 x 8)."""
        return b_matrix(self.params)

    @cached_property
    def loads(self) -> ca.Function:
        """(a_x, a_y) -> F_z (4) (mintime eq 4 / safety eq 9)."""
        ax, ay = ca.SX.sym("ax"), ca.SX.sym("ay")
        return ca.Function("loads", [ax, ay], [vertical_loads(ax, ay, self.params)], ["ax", "ay"], ["fz"])

    @cached_property
    def tyre(self) -> ca.Function:
        """(kappa, alpha, F_z, mu) -> (F_L, F_C), elementwise on 4-vectors (mintime eqs 6-9)."""
        k, a, fz, mu = ca.SX.sym("kappa", 4), ca.SX.sym("alpha", 4), ca.SX.sym("fz", 4), ca.SX.sym("mu")
        f_l, f_c = tyre.forces(k, a, fz, mu, self.params.tyre_b, self.params.tyre_c)
        return ca.Function("tyre4", [k, a, fz, mu], [f_l, f_c], ["kappa", "alpha", "fz", "mu"], ["f_l", "f_c"])

    @cached_property
    def wheel_velocities(self) -> ca.Function:
        """(v_x, v_y, r, delta(4)) -> (v_L(4), v_C(4)) (mintime eq 3)."""
        vx, vy, r = ca.SX.sym("vx"), ca.SX.sym("vy"), ca.SX.sym("r")
        d = ca.SX.sym("delta", 4)
        vl, vc = wheel_velocities(vx, vy, r, d, self.params)
        return ca.Function("wheel_velocities", [vx, vy, r, d], [vl, vc], ["vx", "vy", "r", "delta"], ["v_l", "v_c"])

    @cached_property
    def resistance(self) -> ca.Function:
        """(v_x, v_y) -> [R_x, R_y, 0] (mintime Appendix 2)."""
        vx, vy = ca.SX.sym("vx"), ca.SX.sym("vy")
        return ca.Function("resistance", [vx, vy], [resistance(vx, vy, self.params)], ["vx", "vy"], ["r"])

    @cached_property
    def generalised(self) -> ca.Function:
        """(F_x(4), F_y(4)) -> [F_x, F_y, M_z] (eq 5)."""
        fx, fy = ca.SX.sym("fx", 4), ca.SX.sym("fy", 4)
        return ca.Function("generalised", [fx, fy], [generalised_forces(fx, fy, self.params)], ["fx", "fy"], ["gen"])

    @cached_property
    def body_ode(self) -> ca.Function:
        """Full body-frame plant with wheel dynamics (safety eqs 4-12).

        x = [v_x, v_y, r, omega(4)], u = [T(4), delta(4)], mu -> x'. The loads solve the
        algebraic loop of eq (12e) exactly: at given slips every tyre force is proportional to
        its load (eq 7), so F_z = F_z^0 + A_x a_x + A_y a_y with m a = F(F_z) - R is a 2 x 2
        linear system in (a_x, a_y), solved in closed form. Loads are then floored at 1 N (a
        lifted wheel); only then, and in states where the tyres alone could tip the car (loop
        gain near 1, determinant guarded), do the loads and accelerations disagree.
        """
        p = self.params
        x = ca.SX.sym("x", 7)
        u = ca.SX.sym("u", 8)
        mu = ca.SX.sym("mu")
        vx, vy, r, om = x[0], x[1], x[2], x[3:7]
        torque, delta = u[0:4], u[4:8]
        kappa, alpha = slips(vx, vy, r, delta, om, p)
        sl, sc = tyre.theoretical_slips(kappa, ca.tan(alpha))
        # Tyre forces per newton of load, in the wheel and the body frames.
        ul, uc = tyre.forces_from_theoretical(sl, sc, 1.0, mu, p.tyre_b, p.tyre_c)
        gx, gy = rotate_to_body(ul, uc, delta)
        res = resistance(vx, vy, p)
        _ax, _ay, fz = solve_load_loop(gx, gy, lambda ax, ay: vertical_loads(ax, ay, p), res, p.mass_kg)
        f_l, f_c = ul * fz, uc * fz
        fx, fy = rotate_to_body(f_l, f_c, delta)
        gen = generalised_forces(fx, fy, p)
        acc = body_accelerations(vx, vy, r, gen, p)
        wdot = wheel_acceleration(torque, f_l, p)
        return ca.Function("body_ode", [x, u, mu], [ca.vertcat(acc, wdot), fz, f_l, f_c, gen], ["x", "u", "mu"], ["xdot", "fz", "f_l", "f_c", "gen"])

    @cached_property
    def steady_forces(self) -> ca.Function:
        """Steady-state-wheel forces (see :func:`steady_wheel_forces`).

        (v_x, v_y, r, delta(4), kappa(4), a_x, a_y, mu) -> (F_z, F_L, F_C, F_x, F_y, T, omega, P, gen).
        """
        p = self.params
        vx, vy, r, ax, ay, mu = (ca.SX.sym(n) for n in ("vx", "vy", "r", "ax", "ay", "mu"))
        d, k = ca.SX.sym("delta", 4), ca.SX.sym("kappa", 4)
        o = steady_wheel_forces(vx, vy, r, d, k, ax, ay, mu, p)
        names = ["fz", "f_l", "f_c", "fx", "fy", "torque", "omega", "power", "gen"]
        return ca.Function("steady_forces", [vx, vy, r, d, k, ax, ay, mu], [o[n] for n in names],
                           ["vx", "vy", "r", "delta", "kappa", "ax", "ay", "mu"], names)
