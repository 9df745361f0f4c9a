"""Physics of the minimum-time solutions: energy, limits, discretisation, the paper's ratios.

Paper numbers (de Castro et al. 2014) are pinned as ratios at a coarse grid, with tolerances
that cover the scenario details the paper does not give (docs/reproduction.md explains each):
hairpin causal vs optimal +0.8 % (Section 5.1), Monaco last 900 m +0.70 % (Section 5.2),
4WIM + 4WS vs 2WS about -0.5 % and axle differentials +3 to +4.5 % (Remark 5.1, Fig. 13).
"""
import numpy as np
import pytest

from core.mintime import MinTimeProblem, Scenario, SolveOptions
from core.params import load_vehicle

P = load_vehicle("mintime2014")


def solve(**kw):
    traj = MinTimeProblem(Scenario(**kw)).solve()
    assert traj.stats.status == "solved", (kw, traj.stats.message)
    return traj


def energy_terms(traj):
    """Kinetic energy change, work of the net generalised force, net motor work minus drag (J)."""
    s = traj.samples
    m, iz = P.mass_kg, P.yaw_inertia_kgm2
    vx, vy, r = s["vx_mps"], s["vy_mps"], s["yaw_rate_radps"]
    e = 0.5 * m * (vx**2 + vy**2) + 0.5 * iz * r**2
    res_x = P.rolling_resistance * m * P.gravity_mps2 + P.aero_x * np.abs(vx) * vx
    res_y = P.aero_y * np.abs(vy) * vy
    p_res = res_x * vx + res_y * vy
    p_gen = s["fx_n"] * vx + s["fy_n"] * vy + s["mz_nm"] * r - p_res
    p_mot = s["power_w"].sum(axis=1) - p_res
    dt = np.diff(s["t_s"])

    def work(pw):
        return np.concatenate([[0.0], np.cumsum(0.5 * (pw[1:] + pw[:-1]) * dt)])

    return e - e[0], work(p_gen), work(p_mot), e.max()


@pytest.fixture(scope="module")
def trap_friction():
    return solve(track="hairpin", v0_kmh=100.0, ds_m=2.5, scheme="trapezoidal")


@pytest.fixture(scope="module")
def trap_motors():
    return solve(track="hairpin", v0_kmh=100.0, ds_m=2.5, scheme="trapezoidal", limits="motors")


@pytest.mark.parametrize("which", ["trap_friction", "trap_motors"])
def test_energy_is_not_created(which, request):
    """Work-energy balance: dE = work of the net force (trapezoidal is consistent to 0.1 %),
    and no more kinetic energy is gained than the motors deliver net of drag (tyres only
    dissipate: slip losses F_L v_L kappa >= 0, F_C v_C <= 0)."""
    traj = request.getfixturevalue(which)
    de, w_gen, w_mot, e_max = energy_terms(traj)
    assert np.max(np.abs(de - w_gen)) < 1e-3 * e_max
    assert np.max(de - w_mot) < 1e-3 * e_max
    # the tyres do dissipate: the motors put in more than the kinetic energy and drag took
    assert w_mot[-1] - de[-1] > 0


def test_euler_energy_error_is_first_order():
    errs = []
    for ds in (5.0, 2.5):
        de, w_gen, _, e_max = energy_terms(solve(track="hairpin", v0_kmh=100.0, ds_m=ds))
        errs.append(np.max(np.abs(de - w_gen)) / e_max)
    assert errs[1] < 0.7 * errs[0]
    assert errs[0] < 0.15


def test_motor_limits_respected_and_cost_time(trap_friction, trap_motors):
    assert np.max(trap_motors["power_w"]) <= P.motor_power_max_w * (1 + 1e-6)
    assert np.max(trap_motors["torque_nm"]) <= P.motor_torque_max_nm * (1 + 1e-6)
    assert np.max(trap_friction["power_w"]) > 2 * P.motor_power_max_w  # unlimited motors do use more
    assert trap_motors.duration_s > trap_friction.duration_s


def test_euler_power_rows_are_the_steps_and_the_last_node():
    """Under Euler the motor power is checked at each step's mean speed and at the last node of an
    open manoeuvre, nowhere else: no unbounded rows at the other nodes (docs/pitfalls.md
    "Unbounded rows"). The hairpin's exit ends at full power, so its last node binds."""
    prob = MinTimeProblem(Scenario(track="hairpin", v0_kmh=100.0, ds_m=5.0, limits="motors"))
    traj = prob.solve()
    assert traj.stats.status == "solved"
    tr = prob.transcription
    assert "motor_power" not in tr.path_rows and tr.step_rows.count("motor_power") == 4
    g = tr.st.grid
    assert tr.n_constraints == g.n_nodes * len(tr.path_rows) + g.n_steps * len(tr.step_rows) + 4
    assert np.all(np.isfinite(tr.ubg) | np.isfinite(tr.lbg))  # every row has a bound
    last = traj["power_w"][-1]
    assert np.max(last) <= P.motor_power_max_w * (1 + 1e-6)
    assert np.max(last) >= 0.999 * P.motor_power_max_w  # binding: without the row it goes over


def test_friction_circle_loads_and_road(trap_friction):
    t = trap_friction
    assert np.max(t["friction_use"]) <= 1 + 1e-9
    np.testing.assert_allclose(t["fz_n"].sum(axis=1), P.mass_kg * P.gravity_mps2, rtol=1e-9)
    assert np.all(t["fz_n"] > 0)
    assert np.all(np.abs(t["n_m"]) <= 5.0 + 1e-6)
    # the tyre forces add up to the generalised force (eq 5) and to m a (eq 1)
    np.testing.assert_allclose(t["fx_n_wheel"].sum(axis=1), t["fx_n"], rtol=1e-9, atol=1e-6)
    m_ay = P.mass_kg * t["ay_mps2"] + P.aero_y * np.abs(t["vy_mps"]) * t["vy_mps"]
    np.testing.assert_allclose(t["fy_n"], m_ay, atol=1e-3 * P.mass_kg * P.gravity_mps2)


@pytest.mark.parametrize("limits", ["friction", "motors"])  # motors: the last node's power block too
def test_blocks_and_flat_sx_give_the_same_solution(limits):
    a = solve(track="hairpin", v0_kmh=100.0, ds_m=10.0, limits=limits)
    b = solve(track="hairpin", v0_kmh=100.0, ds_m=10.0, limits=limits, options=SolveOptions(symbolics="sx"))
    assert a.duration_s == pytest.approx(b.duration_s, rel=1e-7)
    np.testing.assert_allclose(a["n_m"], b["n_m"], atol=1e-5)


@pytest.mark.slow
def test_discretisation_converges():
    """Trapezoidal: successive refinements change the time less and less; both schemes meet."""
    t = {ds: solve(track="hairpin", v0_kmh=100.0, ds_m=ds, scheme="trapezoidal").duration_s for ds in (5.0, 2.5, 1.25)}
    assert abs(t[2.5] - t[1.25]) < abs(t[5.0] - t[2.5])
    t_euler = solve(track="hairpin", v0_kmh=100.0, ds_m=1.25).duration_s
    assert t_euler == pytest.approx(t[1.25], rel=5e-4)


def test_hairpin_causal_is_slower_by_about_the_papers_margin():
    """Section 5.1: 9.67 s optimal vs 9.75 s causal, +0.8 %. Pinned at the paper's 5 m Euler grid,
    friction limits: +0.4 % to +1.2 % (we get +0.73 %)."""
    opt = solve(track="hairpin", v0_kmh=100.0, ds_m=5.0)
    cau = solve(track="hairpin", v0_kmh=100.0, ds_m=5.0, allocation="causal")
    ratio = cau.duration_s / opt.duration_s - 1
    assert 0.004 < ratio < 0.012
    # the causal run obeys its rule: torques follow eq (22) with its ratios
    g0, g1, g2, ut = cau["gamma0"], cau["gamma1"], cau["gamma2"], cau["u_t_nm"]
    np.testing.assert_allclose(cau["torque_nm"][:, 1], ut * g0 * g1, atol=0.5)
    np.testing.assert_allclose(cau["torque_nm"][:, 2], ut * (1 - g0) * (1 - g2), atol=0.5)


@pytest.mark.slow
def test_powertrains_on_a_corner_follow_fig13():
    """Remark 5.1 / Fig. 13 at 5 m: axle differentials +3 to +4.5 % (90-degree corner, pinned +2.5 %
    to +6 %; we get +3.8 %); 4WS about -0.5 % (180-degree corner with the lateral drag switched off,
    pinned -1.0 % to -0.1 %; we get -0.45 %; with the drag the 4WS car drives sideways and brakes on
    it, docs/pitfalls.md "Lateral drag")."""
    t2 = solve(track="corner-90", v0_kmh=100.0, ds_m=5.0).duration_s
    ta = solve(track="corner-90", v0_kmh=100.0, ds_m=5.0, powertrain="axle-diff").duration_s
    assert 0.025 < ta / t2 - 1 < 0.06
    veh = P.replace(drag_coeff_y=0.0)
    t2n = solve(track="corner-180", vehicle=veh, v0_kmh=100.0, ds_m=5.0).duration_s
    t4n = solve(track="corner-180", vehicle=veh, v0_kmh=100.0, ds_m=5.0, powertrain="4wim-4ws").duration_s
    assert -0.010 < t4n / t2n - 1 < -0.001
    t4 = solve(track="corner-90", v0_kmh=100.0, ds_m=5.0, powertrain="4wim-4ws")
    assert t4.duration_s < t2
    assert np.max(np.abs(np.arctan2(t4["vy_mps"], t4["vx_mps"]))) > np.radians(30)  # the sideways brake


@pytest.mark.slow
def test_norisring_lap_is_periodic_and_on_the_road():
    traj = solve(track="norisring", ds_m=6.0)
    assert traj.stats.extra["closed"]
    for k in ("vx_mps", "vy_mps", "yaw_rate_radps", "n_m", "speed_mps"):
        assert traj[k][0] == pytest.approx(traj[k][-1], abs=1e-12)
    assert traj["s_m"][-1] == pytest.approx(2295.1, abs=1.0)
    assert np.max(traj["friction_use"]) <= 1 + 1e-9
    from core.track import load_track

    trk = load_track("norisring")
    w = trk.at(traj["s_m"])
    assert np.all(traj["n_m"] <= w["width_left_m"] + 1e-6) and np.all(-traj["n_m"] <= w["width_right_m"] + 1e-6)
    assert np.all(1 - traj["n_m"] * w["curvature_1pm"] >= 0.1 - 1e-6)


@pytest.mark.slow
def test_monaco_causal_is_slower_by_about_the_papers_margin():
    """Section 5.2: 30.43 s vs 30.64 s, +0.70 %. Pinned at 5 m Euler with a 350 m run-in and a free
    entry speed, friction limits: +0.3 % to +2.0 % (we get about +1.2 %; docs/reproduction.md)."""
    kw = dict(track="monaco-last900", ds_m=5.0, v0_kmh=None, run_in_m=350.0)
    opt = solve(**kw)
    cau = solve(**kw, allocation="causal")
    assert 0.003 < cau.duration_s / opt.duration_s - 1 < 0.02
    assert opt["s_m"][-1] == pytest.approx(900.0, abs=1e-6) and opt["t_s"][0] == 0.0
    assert 80 < 3.6 * opt["speed_mps"][0] < 160  # the run-in gives a consistent entry speed
