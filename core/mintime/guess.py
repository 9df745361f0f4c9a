"""Initial guesses: a quasi-steady point-mass speed profile on the centre line, and warm starts.

The point mass (mass m, friction circle mu g, the drag and rolling resistance of Appendix 2
and, with the ``motors`` limits, the installed drive power) runs along the centre line at the
highest speed its friction circle allows: v^2 |kappa| <= mu g in the corners, forward
integration of the available traction, backward integration of the available braking
(the classic "GGV" sweep). Its states and inputs seed every node of the two-track problem.
"""
from __future__ import annotations

import math

import numpy as np

from core import energy as energy_model
from core.energy import EnergyParams
from core.params import VehicleParams
from core.powertrain import MotorLimits
from core.trajectory import Trajectory

from .grid import Grid


def point_mass_speed(grid: Grid, p: VehicleParams, limits: MotorLimits, mu_scale: float = 1.0,
                     v0_mps: float | None = None, v_max_mps: float = 90.0) -> np.ndarray:
    """Speed at each node of the quasi-steady point mass, m/s.

    Open manoeuvres start at ``v0_mps`` (when given; a start faster than the braking limit is
    kept, the guess then violates the dynamics at the start and the solver sorts it out);
    closed laps are periodic (three sweeps around the loop).
    """
    mu_g = mu_scale * p.mu_max * p.gravity_mps2
    m = p.mass_kg
    kap = np.abs(grid.curvature_1pm)
    n = grid.n_nodes
    # smooth the curvature over about one car length so a single sharp sample does not dominate
    w = max(int(round(3.0 / grid.ds_m)), 0)
    if w:
        ker = np.ones(2 * w + 1) / (2 * w + 1)
        kap = np.convolve(np.pad(kap, w, mode="wrap" if grid.closed else "edge"), ker, mode="valid")
    v_lim = np.minimum(np.sqrt(mu_g / np.maximum(kap, 1e-6)), v_max_mps)
    ds = grid.ds_m
    p_drive = math.inf if limits.power_max_w is None else 4.0 * limits.power_max_w
    f_drive = math.inf if limits.torque_max_nm is None else 4.0 * limits.torque_max_nm / p.wheel_radius_m

    def lateral_left(v, k):
        return max(mu_g**2 - (v * v * k) ** 2, 0.0) ** 0.5

    def drag(v):
        return (p.rolling_resistance * m * p.gravity_mps2 + p.aero_x * v * v) / m

    def forward(v, vstart=None):
        out = v.copy()
        if vstart is not None:
            out[0] = vstart
        for i in range(len(out) - 1):
            vi = out[i]
            a = min(lateral_left(vi, kap[i % n]), p_drive / (m * max(vi, 1.0)), f_drive / m) - drag(vi)
            out[i + 1] = min(out[i + 1], math.sqrt(max(vi * vi + 2 * a * ds, 1.0)))
        return out

    def backward(v):
        out = v.copy()
        for i in range(len(out) - 1, 0, -1):
            vi = out[i]
            a = lateral_left(vi, kap[i % n]) + drag(vi)
            out[i - 1] = min(out[i - 1], math.sqrt(vi * vi + 2 * a * ds))
        return out

    if grid.closed:
        v3 = np.tile(v_lim, 3)
        v3 = backward(forward(v3))
        return v3[n:2 * n]
    v = v_lim.copy()
    if v0_mps is not None:
        v[0] = v0_mps
    v = forward(v, v0_mps)
    v = backward(v)
    if v0_mps is not None:
        v[0] = v0_mps
    return v


def guess_from_speed(grid: Grid, p: VehicleParams, v: np.ndarray) -> dict[str, np.ndarray]:
    """Node values of every state and input, from a speed profile on the centre line.

    Returns a dict of arrays over nodes: ``n, xi, vx, vy, r, delta_f, delta_r, kappa (N x 4),
    ax, ay, mz, u_t`` and ``dt`` over steps.
    """
    kap = grid.curvature_1pm
    nxt = grid.next_index()
    dv2 = v[nxt] ** 2 - v[: grid.n_steps] ** 2
    ax_steps = dv2 / (2 * grid.ds_m)
    ax = np.empty(grid.n_nodes)
    ax[: grid.n_steps] = ax_steps
    if not grid.closed:
        ax[-1] = ax_steps[-1]
    ay = v * v * kap
    m, g = p.mass_kg, p.gravity_mps2
    res = p.rolling_resistance * m * g + p.aero_x * v * v
    fx_total = m * ax + res
    fz_axle = np.stack([m * (g * p.cog_to_rear_m - p.cog_height_m * ax), m * (g * p.cog_to_front_m + p.cog_height_m * ax)], 1) / p.wheelbase_m
    stiff = p.mu_max * p.tyre_b * p.tyre_c
    # even split of the longitudinal force by load; linear tyre for the slip
    fz = np.repeat(np.maximum(fz_axle, 100.0) / 2, 2, axis=1)
    kappa = np.clip(fx_total[:, None] * fz / fz.sum(1, keepdims=True) / (stiff * fz), -0.12, 0.12)
    dt = grid.ds_m / (0.5 * (v[: grid.n_steps] + v[nxt]))
    r = v * kap
    mz = np.zeros(grid.n_nodes)
    mz[: grid.n_steps] = p.yaw_inertia_kgm2 * (r[nxt] - r[: grid.n_steps]) / dt
    return {
        "n": np.zeros(grid.n_nodes), "xi": np.zeros(grid.n_nodes), "vx": v.copy(), "vy": np.zeros(grid.n_nodes),
        "r": r, "delta_f": np.arctan(p.wheelbase_m * kap), "delta_r": np.zeros(grid.n_nodes),
        "kappa": kappa, "ax": ax, "ay": ay, "mz": mz, "u_t": p.wheel_radius_m * fx_total, "dt": dt,
        "torque": p.wheel_radius_m * fx_total[:, None] * fz / fz.sum(1, keepdims=True),
    }


def energy_guess(grid: Grid, p: VehicleParams, en: EnergyParams, guess: dict[str, np.ndarray],
                 drive_scale=(1.0, 1.0, 1.0, 1.0)) -> dict[str, np.ndarray]:
    """The energy model's node values (motor torques ``motor`` (N, 4), battery energy ``e_batt``)
    from a guess with wheel torques (``torque``, (N, 4)).

    Without a brake split of its own (``brake`` in ``guess``) the motors regenerate first and the
    friction brakes take the rest (:func:`core.energy.regen_first_split`, then less regeneration
    where the four motors would charge the battery beyond its limit), so the guess meets the
    regeneration limits; the battery energy ``e_batt`` is the sum of each step's electrical power
    at node k times dt_k from the start of the timed part (node ``grid.timed_from``), and
    ``e_lap`` (closed laps) the whole lap's. Without these rows the NLP starts with every motor
    torque at zero (the friction brakes then take all the braking and drive) and a flat battery state.
    ``drive_scale`` (fl, fr, rl, rr) are the motor faults (:attr:`core.mintime.Scenario.wheel_drive_scale`):
    a lost motor's torque is 0 and it draws nothing; a derated one regenerates within F of its limits.
    """
    n, m = grid.n_nodes, grid.n_steps
    tq = np.asarray(guess["torque"], float)
    omega = np.maximum(np.asarray(guess["vx"], float), 0.0)[:, None] * np.ones((1, 4)) / p.wheel_radius_m
    conn = energy_model.motor_connected(drive_scale)[None, :]
    if "brake" in guess:
        tb = np.minimum(np.asarray(guess["brake"], float), 0.0)
        tm = tq - tb
    else:
        scale = np.asarray(drive_scale, float)[None, :]
        tm, tb = energy_model.regen_first_split(tq, omega, en, scale)
        tm = np.where(scale > 0, tm, 0.0)  # a lost motor: the guess's drive on that wheel is not feasible anyway
        tb = np.minimum(tq - tm, 0.0)
        for _ in range(3):  # the battery's charge limit: regenerate less, brake the rest
            p_batt = np.sum(conn * energy_model.electrical_power_w(tm, omega, en), axis=1)
            over = p_batt < -en.battery_charge_max_w
            if not np.any(over):
                break
            f = np.where(over, en.battery_charge_max_w / np.maximum(-p_batt, 1.0), 1.0)[:, None]
            tm_new = np.where(tm < 0, tm * f, tm)
            tb, tm = tb + (tm - tm_new), tm_new
    p_batt = np.sum(conn * energy_model.electrical_power_w(tm, omega, en), axis=1)
    e_step = np.asarray(guess["dt"], float)[:m] * p_batt[:m]
    e = np.concatenate([[0.0], np.cumsum(e_step)])[:n]
    out = {"motor": tm, "e_batt": e - e[grid.timed_from]}
    if grid.closed:
        out["e_lap"] = np.array([[float(np.sum(e_step))]])
    return out


def guess_from_trajectory(grid: Grid, traj: Trajectory, offset_m: float = 0.0,
                          fallback: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Node values interpolated (in s) from an earlier solution, for a warm start.

    The earlier run may use another step, scheme, allocation or powertrain; only states,
    inputs and times are taken. For a closed lap the trajectory's s is taken modulo the length.
    ``offset_m`` is the grid's arc length at the trajectory's s = 0 (a run-in before a
    segment); nodes before it keep the values of ``fallback`` (the point-mass guess).
    """
    smp = traj.samples
    s_old = np.asarray(smp["s_m"], float) + offset_m
    s_new = grid.s_m
    if grid.closed:
        period = grid.length_m
        s_new = np.mod(s_new, period)

    def interp(a):
        a = np.asarray(a, float)
        if grid.closed:
            return np.interp(s_new, s_old, a, period=grid.length_m)
        return np.interp(s_new, s_old, a)

    heading = grid.heading_rad
    psi = np.unwrap(np.asarray(smp["psi_rad"], float))
    track_heading_old = np.interp(s_old, grid.s_m, heading) if not grid.closed else None
    xi_old = psi - (track_heading_old if track_heading_old is not None else _closed_heading(grid, s_old))
    xi_old = np.mod(xi_old + math.pi, 2 * math.pi) - math.pi
    steer = np.asarray(smp["steer_rad"], float)
    t = np.asarray(smp["t_s"], float)
    g = {
        "n": interp(smp["n_m"]), "xi": interp(xi_old), "vx": interp(smp["vx_mps"]), "vy": interp(smp["vy_mps"]),
        "r": interp(smp["yaw_rate_radps"]), "delta_f": interp(steer[:, 0]), "delta_r": interp(steer[:, 2]),
        "kappa": np.stack([interp(smp["slip"][:, i]) for i in range(4)], 1), "ax": interp(smp["ax_mps2"]),
        "ay": interp(smp["ay_mps2"]), "mz": interp(smp["mz_nm"]), "u_t": interp(smp["u_t_nm"]),
        "torque": np.stack([interp(smp["torque_nm"][:, i]) for i in range(4)], 1),
    }
    if "brake_torque_nm" in smp:  # an energy run: its own regeneration / friction-brake split
        g["brake"] = np.stack([interp(smp["brake_torque_nm"][:, i]) for i in range(4)], 1)
    # step times from the interpolated time stamps (monotone)
    if grid.closed:
        s_ext = np.append(grid.s_m, grid.length_m)
        t_new = np.interp(s_ext, s_old, t)
    else:
        t_new = np.interp(grid.s_m, s_old, t)
    dt = np.diff(t_new)
    v_mean = 0.5 * (g["vx"][: grid.n_steps] + g["vx"][grid.next_index()])
    bad = ~(dt > 0)
    dt[bad] = grid.ds_m / np.maximum(v_mean[bad], 1.0)
    g["dt"] = dt
    g["n"] = np.clip(g["n"], grid.n_lo_m, grid.n_hi_m)
    if offset_m > 0 and fallback is not None:
        before = grid.s_m < offset_m - 1e-9
        for k, v in g.items():
            mask = before[: v.shape[0]] if k == "dt" else before
            v[mask] = fallback[k][mask]
    return g


def _closed_heading(grid: Grid, s: np.ndarray) -> np.ndarray:
    s_ext = np.append(grid.s_m, grid.length_m)
    h_ext = np.append(grid.heading_rad, grid.heading_rad[0] + grid.track.total_turn_rad)
    return np.interp(np.mod(s, grid.length_m), s_ext, h_ext)
