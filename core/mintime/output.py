"""From an NLP solution to the project's :class:`~core.trajectory.Trajectory`.

Every sample field is evaluated from the solution with the same CasADi model functions the NLP
uses (no second copy of the physics): the node model of :mod:`core.mintime.ocp`, mapped over
the nodes. Closed laps get the closing sample (node 0 again at s = L, t = T); a run-in is cut
off and s, t start at 0 at the segment start.
"""
from __future__ import annotations

import numpy as np

from core.causal import ratios_from_torques
from core.trajectory import SolverStats, Trajectory


def trajectory_from_solution(problem, z: np.ndarray, eps: float, stats: SolverStats, full: bool = False) -> Trajectory:
    """Evaluate every Trajectory field at the nodes of a (scaled) solution vector ``z``.

    ``full=True`` keeps a run-in (for internal warm starts); by default the result covers the
    timed segment only.
    """
    tr = problem.transcription
    g, p, _pt = problem.grid, problem.params, problem.powertrain
    v = tr.unpack(z)
    N = g.n_nodes
    row = v.__getitem__
    mu = p.mu_max
    out = tr.node.map(N)(row("vx"), row("vy"), row("r"), v["steer"], v["kappa"], row("ax"), row("ay"), mu)
    gen, fz, f_l, f_c, fx, fy, torque, omega, power, alpha, delta = (np.asarray(out[i]) for i in (0, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11))
    dt = row("dt")
    t = np.concatenate([[0.0], np.cumsum(dt)])
    n = row("n")
    heading = g.heading_rad
    psi = heading + row("xi")
    cx, cy = g.x_m, g.y_m
    x = cx - n * np.sin(heading)
    y = cy + n * np.cos(heading)
    u_t = torque.sum(axis=0)
    c2 = p.track_width_m / 2
    delta_mz = c2 * (np.cos(delta[0]) * (f_l[1] - f_l[0]) + np.cos(delta[2]) * (f_l[3] - f_l[2]))
    if tr.causal:
        gam = tr.gamma(z, tr.parameters(p, eps, 0.0))
        g0, g1, g2 = gam[0], gam[1], gam[2]
    else:
        g0, g1, g2 = ratios_from_torques(torque.T)
    scal = {
        "t_s": t[:N], "s_m": g.s_m.copy(), "x_m": x, "y_m": y, "psi_rad": psi, "n_m": n,
        "vx_mps": row("vx"), "vy_mps": row("vy"), "yaw_rate_radps": row("r"), "ax_mps2": row("ax"),
        "ay_mps2": row("ay"), "speed_mps": np.hypot(row("vx"), row("vy")), "fx_n": gen[0], "fy_n": gen[1],
        "mz_nm": gen[2], "delta_mz_nm": delta_mz, "u_t_nm": u_t, "gamma0": g0, "gamma1": g1, "gamma2": g2,
    }
    wheel = {
        "steer_rad": delta.T, "torque_nm": torque.T, "fz_n": fz.T, "fl_n": f_l.T, "fc_n": f_c.T,
        "fx_n_wheel": fx.T, "fy_n_wheel": fy.T, "slip": v["kappa"].T, "slip_angle_rad": alpha.T,
        "friction_use": ((f_l**2 + f_c**2) / (mu * fz) ** 2).T, "omega_radps": omega.T, "power_w": power.T,
    }
    samples = {**scal, **wheel}
    if g.closed:  # the closing sample: node 0 again, one lap later
        samples = {k: np.concatenate([a, a[:1]], axis=0) for k, a in samples.items()}
        samples["t_s"][-1] = t[-1]
        samples["s_m"][-1] = g.length_m
        samples["psi_rad"][-1] = samples["psi_rad"][0] + g.track.total_turn_rad
    k0 = 0 if full else g.timed_from
    if k0:
        samples = {k: a[k0:] for k, a in samples.items()}
        samples["t_s"] = samples["t_s"] - samples["t_s"][0]
        samples["s_m"] = samples["s_m"] - samples["s_m"][0]
    extra = dict(stats.extra)
    if samples["friction_use"].size:
        extra["max_friction_use"] = float(np.max(samples["friction_use"]))
    extra["manoeuvre_time_s"] = float(samples["t_s"][-1] - samples["t_s"][0])
    changes = {"extra": extra}
    if k0:
        extra["run_in_time_s"] = float(t[k0])
        extra["nlp_time_s"] = float(t[-1])
        extra["entry_speed_kmh"] = float(samples["speed_mps"][0] * 3.6)
        changes["objective"] = extra["manoeuvre_time_s"]  # the timed segment (the NLP also times the run-in)
    stats = SolverStats(**{**stats.__dict__, **changes})
    return Trajectory(samples=samples, scenario=problem.scenario.to_dict(), stats=stats, label=problem.scenario.label())
