"""From an NLP solution to the project's :class:`~core.trajectory.Trajectory`.

Every sample field is evaluated from the solution with the same CasADi model functions the NLP
uses (no second copy of the physics): the node model of :mod:`core.mintime.ocp`, mapped over
the nodes, its outputs picked by name and turned into the Trajectory's fields by
:func:`core.samples.trajectory_samples` (shared with the closed loop). Closed laps get the closing sample (node 0 again at s = L, t = T); a run-in is cut
off and s, t start at 0 at the segment start.
"""
from __future__ import annotations

import numpy as np

from core.energy import J_PER_KWH
from core.samples import trajectory_samples
from core.trajectory import SolverStats, Trajectory


def trajectory_from_solution(problem, z: np.ndarray, eps: float, stats: SolverStats, full: bool = False) -> Trajectory:
    """Evaluate every Trajectory field at the nodes of a (scaled) solution vector ``z``.

    ``full=True`` keeps a run-in (for internal warm starts); by default the result covers the
    timed segment only.
    """
    tr = problem.transcription
    g, p = problem.grid, problem.params
    v = tr.unpack(z)
    N = g.n_nodes
    row = v.__getitem__
    mu = p.mu_max
    veh = tr.parameters(p, eps, 0.0)[3:]  # the values of VEHICLE_NLP_PARAMETERS
    o = dict(zip(tr.node_p.name_out(), tr.node_p.map(N)(row("vx"), row("vy"), row("r"), v["steer"], v["kappa"],
                                                          row("ax"), row("ay"), mu, veh)))
    o = {k: np.asarray(a) for k, a in o.items()}
    dt = row("dt")
    t = np.concatenate([[0.0], np.cumsum(dt)])
    n = row("n")
    heading = g.heading_rad
    gamma = None
    if tr.causal:
        gam = tr.gamma(z, tr.parameters(p, eps, 0.0))
        gamma = (gam[0], gam[1], gam[2])
    samples = trajectory_samples(
        p, mu, t_s=t[:N], s_m=g.s_m.copy(), x_m=g.x_m - n * np.sin(heading), y_m=g.y_m + n * np.cos(heading),
        psi_rad=heading + row("xi"), n_m=n, vx_mps=row("vx"), vy_mps=row("vy"), yaw_rate_radps=row("r"),
        ax_mps2=row("ax"), ay_mps2=row("ay"), gen_n=o["gen"].T, steer_rad=o["delta"].T, torque_nm=o["torque"].T,
        fz_n=o["fz"].T, fl_n=o["f_l"].T, fc_n=o["f_c"].T, slip=v["kappa"].T, slip_angle_rad=o["alpha"].T,
        omega_radps=o["omega"].T, gamma=gamma,
    )
    if tr.energy is not None:  # energy model: the motor / friction-brake split
        samples["motor_torque_nm"] = v["motor"].T
        samples["brake_torque_nm"] = (o["torque"] - v["motor"]).T
    if g.closed:  # the closing sample: node 0 again, one lap later
        samples = {k: np.concatenate([a, a[:1]], axis=0) for k, a in samples.items()}
        samples["t_s"][-1] = t[-1]
        samples["s_m"][-1] = g.length_m
        samples["psi_rad"][-1] = samples["psi_rad"][0] + g.track.total_turn_rad
    if tr.energy is not None:
        samples.update(_energy_samples(tr, z, tr.parameters(p, eps, 0.0)))
    k0 = 0 if full else g.timed_from
    if k0:
        samples = {k: a[k0:] for k, a in samples.items()}
        samples["t_s"] = samples["t_s"] - samples["t_s"][0]
        samples["s_m"] = samples["s_m"] - samples["s_m"][0]
        for k in _CUMULATED:
            if k in samples:
                samples[k] = samples[k] - samples[k][0]
    extra = dict(stats.extra)
    if tr.energy is not None:
        usable_j = tr.energy.usable_energy_kwh * J_PER_KWH
        samples["state_of_energy_kwh"] = (usable_j - samples["battery_energy_j"]) / J_PER_KWH
        extra.update({
            "energy_kwh": float(samples["battery_energy_j"][-1] / J_PER_KWH),
            "regen_kwh": float(samples["regen_energy_j"][-1].sum() / J_PER_KWH),
            "losses_kwh": float(samples["loss_energy_j"][-1].sum() / J_PER_KWH),
            "traction_kwh": float(samples["traction_energy_j"][-1].sum() / J_PER_KWH),
            "brake_kwh": float(samples["brake_energy_j"][-1].sum() / J_PER_KWH),
        })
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


_CUMULATED = ("battery_energy_j", "traction_energy_j", "regen_energy_j", "loss_energy_j", "brake_energy_j")


def _energy_samples(tr, z: np.ndarray, pval: np.ndarray) -> dict[str, np.ndarray]:
    """Cumulated energies along s from the NLP's own step energy function (``Transcription.energy_step``):
    the battery energy (N,) and per wheel traction, regeneration, losses and friction braking (N, 4),
    0 at the first node (a closed lap: N + 1 samples with the closing one)."""
    blk = tr.blocks[1]
    U = np.asarray(z)[blk.index]
    wheels, batt = tr.energy_step.map(U.shape[1])(U, pval, blk.data)
    wheels = np.asarray(wheels).reshape(4, -1, 4)  # (wheel, step, kind): the map puts each step's 4 x 4 side by side
    out = {"battery_energy_j": np.concatenate([[0.0], np.cumsum(np.asarray(batt).ravel())])}
    for j, name in enumerate(("traction_energy_j", "regen_energy_j", "loss_energy_j", "brake_energy_j")):
        out[name] = np.vstack([np.zeros((1, 4)), np.cumsum(wheels[:, :, j].T, axis=0)])
    return out
