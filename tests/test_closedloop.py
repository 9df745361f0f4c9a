"""Closed loop: plant sanity, the controller on the full plant, and the paper's manoeuvres (section 6).

The plant is checked against physics (coast-down against the resistance forces, the power
balance, the actuator limits, the slip limiter); the closed loop against the linear-regime
dynamics of eq (25) and the safety paper's claims for the double lane change at high and low
friction (sections 6.1-6.2) and the 90-degree corner (section 6.3).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from core.allocation import VehicleState, make_allocator
from core.closedloop import ClosedLoopError, ClosedLoopScenario, Plant, body_corners, dlc_check, dlc_cones, simulate
from core.control import ReferenceOptions, SlidingModeController, linear_regime
from core.params import load_vehicle
from core.trajectory import SCALAR_FIELDS, WHEEL_FIELDS, Trajectory
from core.vehicle import VehicleModel

SF = load_vehicle("safety2014")
R_FN = VehicleModel(SF).resistance


@pytest.fixture(scope="module")
def plant1():
    """A plant stepping one RK4 step (1 ms) per call, for the physics checks."""
    return Plant(SF, plant_dt_s=1e-3, substeps=1)


# ---------------------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------------------

def test_coast_down_matches_the_resistance():
    """Zero torque and steer from 30 m/s: the car slows as (m + 4 J / r^2) v' = -R_x(v) (Appendix 1;
    the wheels' inertia adds to the mass), and the kinetic energy lost equals the resistance work."""
    p = SF
    pl = Plant(SF, plant_dt_s=1e-3, substeps=10)
    x = pl.initial_state(30.0)
    u = np.zeros(8)
    T, h = 20.0, 1e-2
    n = int(round(T / h))
    vs, work = [x[0]], 0.0
    e0 = pl.energy(x)

    def rv(s):
        return float(R_FN(s[0], s[1])[0]) * s[0]

    for _ in range(n):
        xn = pl.step(x, u, 1.0)
        work += 0.5 * h * (rv(x) + rv(xn))
        x = xn
        vs.append(x[0])
    m_eff = p.mass_kg + 4 * p.wheel_inertia_kgm2 / p.wheel_radius_m ** 2
    sol = solve_ivp(lambda t, v: [-float(R_FN(v[0], 0.0)[0]) / m_eff], (0, T), [30.0], rtol=1e-10, atol=1e-10,
                    t_eval=np.linspace(0, T, n + 1))
    np.testing.assert_allclose(vs, sol.y[0], atol=2e-3)
    assert 30.0 - vs[-1] > 2.0  # the check is not vacuous: 20 s of coasting lose ~2.4 m/s
    # Without the wheel inertia the prediction is measurably off (the test can tell).
    sol_m = solve_ivp(lambda t, v: [-float(R_FN(v[0], 0.0)[0]) / p.mass_kg], (0, T), [30.0], rtol=1e-10)
    assert abs(sol_m.y[0][-1] - vs[-1]) > 10 * 2e-3
    # Energy: only the resistance (and a tiny slip loss) takes energy out.
    loss = e0 - pl.energy(x)
    assert loss == pytest.approx(work, rel=2e-3)
    assert abs(x[1]) < 1e-9 and abs(x[2]) < 1e-9


def test_power_balance_with_torque_and_steer(plant1, vm):
    """Driving, steering and braking: E(t) - E(0) = int (sum T omega - R . v) dt - tyre losses, and
    the tyre slip losses sum(F_L (omega r - v_L) - F_C v_C) are never negative."""
    x = plant1.initial_state(20.0)
    h = 1e-3
    e0 = plant1.energy(x)

    def rates(x, u):
        o = plant1.outputs(x, u, 1.0)
        res = np.asarray(R_FN(x[0], x[1])).ravel()
        pin = float(np.sum(o["torque"] * x[3:7])) - float(res[0] * x[0] + res[1] * x[1])
        v_l, v_c = (np.asarray(a).ravel() for a in vm.wheel_velocities(x[0], x[1], x[2], o["delta"]))
        loss = float(np.sum(o["f_l"] * (x[3:7] * SF.wheel_radius_m - v_l) - o["f_c"] * v_c))
        return pin, loss

    inflow, tyre_loss, min_loss = 0.0, 0.0, math.inf
    schedule = [(np.array([300, 300, 300, 300, 0.05, 0.05, 0.02, 0.02]), 800),
                (np.array([-500, -300, -400, -200, -0.08, -0.06, 0.0, 0.0]), 800),
                (np.array([700, -200, 500, -100, 0.1, 0.12, -0.05, -0.05]), 600)]
    for u, steps in schedule:
        pin, loss = rates(x, u)
        for _ in range(steps):
            x_next = plant1.step(x, u, 1.0)
            pin2, loss2 = rates(x_next, u)
            min_loss = min(min_loss, loss, loss2)
            inflow += 0.5 * h * (pin + pin2)
            tyre_loss += 0.5 * h * (loss + loss2)
            x, pin, loss = x_next, pin2, loss2
    assert min_loss >= -1e-6
    de = plant1.energy(x) - e0
    assert de == pytest.approx(inflow - tyre_loss, abs=2e-3 * max(abs(inflow), 1.0))
    assert tyre_loss > 100.0  # cornering costs energy: the balance term is not negligible
    assert de < inflow  # no energy from nowhere


@pytest.fixture(scope="module")
def vm():
    return VehicleModel(SF)


def test_motor_torque_and_power_limits():
    """eq (10): T <= T_bar = 777 N m and T omega <= P_bar = 36 kW per wheel; the brake floor."""
    pl = Plant(SF, slip_limiter=False)
    for v in (5.0, 15.0, 40.0):
        x = pl.initial_state(v)
        o = pl.outputs(x, np.array([2000, 2000, 2000, 2000, 0, 0, 0, 0.0]), 1.0)
        omega = v / SF.wheel_radius_m
        want = min(777.0, 36000.0 / omega)
        np.testing.assert_allclose(o["torque"], want, rtol=1e-12)
        o = pl.outputs(x, np.array([-9000, -100, 100, 0, 0, 0, 0, 0.0]), 1.0)
        assert o["torque"][0] == pytest.approx(-2500.0 * math.tanh(omega / 1.0))
        np.testing.assert_allclose(o["torque"][1:], [-100 * math.tanh(omega), 100, 0])
    free = Plant(SF, limits="friction", slip_limiter=False)
    o = free.outputs(free.initial_state(40.0), np.array([2000, 2000, 2000, 2000, 0, 0, 0, 0.0]), 1.0)
    np.testing.assert_allclose(o["torque"], 2000.0)
    o = pl.outputs(pl.initial_state(20.0), np.array([0, 0, 0, 0, 1.0, -1.0, 0.2, 0.0]), 1.0)
    np.testing.assert_allclose(o["delta"], [SF.max_steer_rad, -SF.max_steer_rad, 0.2, 0.0])


@pytest.mark.parametrize("torque", [700.0, -1500.0])
def test_slip_limiter_holds_the_peak_slip(torque):
    """On ice-like friction (mu 0.2) a torque far beyond r mu F_z spins or locks the wheels
    without the limiter; with it the longitudinal slip settles at the tyre's peak."""
    x0 = Plant(SF).initial_state(20.0)
    u = np.array([torque] * 4 + [0.0] * 4)
    out = {}
    for lim in (True, False):
        pl = Plant(SF, substeps=10, slip_limiter=lim)
        x = x0.copy()
        kap = []
        for _ in range(100):  # 1 s
            x = pl.step(x, u, 0.2)
            kap.append(pl.outputs(x, u, 0.2)["kappa"])
        out[lim] = np.array(kap)
    k_lim = out[True][-20:]
    assert np.all(k_lim <= Plant(SF).kappa_max + 1e-3) and np.all(k_lim >= Plant(SF).kappa_min - 1e-3)
    edge = Plant(SF).kappa_max if torque > 0 else Plant(SF).kappa_min
    np.testing.assert_allclose(k_lim[-1], edge, atol=5e-3)
    assert np.max(np.abs(out[False][-1])) > 0.5  # without it the wheels run away


# ---------------------------------------------------------------------------------------------
# Controller on the full plant: the linear regime
# ---------------------------------------------------------------------------------------------

def _speed_loop(v_r, t_end, v0=20.0, dt=0.01):
    """Constant speed reference, no path following: plant + controller + qp12 allocator."""
    pl = Plant(SF, substeps=10)
    ctl = SlidingModeController(SF)
    alloc = make_allocator("qp12", SF)
    x = pl.initial_state(v0)
    err = []
    for _ in range(int(round(t_end / dt)) + 1):
        c = ctl.update(x[0:3], v_r, np.zeros(3), dt)
        err.append(c.error)
        a = alloc.allocate(c.force, VehicleState(float(x[0]), float(x[1]), float(x[2]), 1.0))
        x = pl.step(x, np.concatenate([a.torque_nm, a.steer_rad]), 1.0)
    return np.arange(len(err)) * dt, np.array(err)


@pytest.mark.parametrize("channel, step", [(0, 0.6), (1, 0.3), (2, 0.05)])
def test_plant_step_response_follows_eq25(channel, step):
    """A small step of the reference (inside the boundary layer) on the full plant with wheel
    dynamics and allocation: the error follows the PI dynamics of eq (25) to a few percent of the
    step; the polynomial as printed in eq (26) misses it by several times more."""
    k_a, k_eta, eps = (SF.controller.k_a[channel], SF.controller.k_eta[channel], SF.controller.epsilon[channel])
    assert step < 0.5 * eps
    v_r = np.array([20.0, 0.0, 0.0])
    v_r[channel] += step
    t, err = _speed_loop(v_r, 4.0)
    e = err[:, channel]
    lin = linear_regime(k_a, k_eta, eps)
    pred = np.array([(expm(lin["A"] * tk) @ [0.0, -step])[1] for tk in t])
    a_printed = np.array([[0.0, 1.0], [-k_a / eps, -k_a / eps]])
    printed = np.array([(expm(a_printed * tk) @ [0.0, -step])[1] for tk in t])
    dev = np.max(np.abs(e - pred))
    assert dev < 0.06 * step
    assert np.max(np.abs(e - printed)) > 2.0 * dev
    others = [j for j in range(3) if j != channel]
    assert np.max(np.abs(err[:, others])) < 0.1 * np.array(SF.controller.epsilon)[others].min()


# ---------------------------------------------------------------------------------------------
# The paper's manoeuvres
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dlc_high():
    return simulate(ClosedLoopScenario(track="dlc-arcs", speed_kmh=80.0, mu_true=1.0, mu_estimate=1.0))


def test_trajectory_is_complete_and_round_trips(dlc_high, tmp_path):
    tr = dlc_high
    for k in SCALAR_FIELDS + WHEEL_FIELDS:
        assert np.all(np.isfinite(tr[k][:, ...])) or k.startswith("gamma"), k
    assert tr.stats.status == "simulated"
    assert tr.scenario["kind"] == "closedloop"
    assert tr.samples["t_s"][1] - tr.samples["t_s"][0] == pytest.approx(0.01)
    back = Trajectory.load(tr.save(tmp_path / "dlc.npz"))
    np.testing.assert_array_equal(back["vx_ref_mps"], tr["vx_ref_mps"])
    assert back.stats.extra["cone_hits"] == tr.stats.extra["cone_hits"]
    # Recorded forces are the plant's: B F_xy of the wheel forces.
    gen = tr["fx_n_wheel"].sum(axis=1)
    np.testing.assert_allclose(gen, tr["fx_n"], atol=1e-6)


def test_dlc_high_mu_stays_within_the_cones(dlc_high):
    """Section 6.1: DLC at 80 km/h on mu = 1 with the zero side-slip policy. The car clears every
    cone with tight tracking while the tyres work at their limit (the centre line's second
    lane change needs 10.6 m/s^2 > mu g, so the run is near the edge of what is possible)."""
    e = dlc_high.stats.extra
    assert e["completed"]
    assert e["cone_hits"] == 0
    assert e["min_cone_margin_m"] > 0.1
    assert e["max_abs_n_m"] < 0.3
    assert e["max_abs_error"]["yaw_rate_radps"] < 0.1
    assert e["max_abs_beta_deg"] < 2.0
    assert e["max_friction_use"] > 0.95  # at the limit of adhesion, as in the paper
    assert max(e["max_abs_eta_ratio"]) <= 1.0 + 1e-9  # claim 1 in closed loop


def test_dlc_feedback_beats_feedforward(dlc_high):
    """Fig. 7: without the speed feedback the car tracks the path worse (here it still scrapes
    through: our plant is closer to the controller's model than CarSim is)."""
    ff = simulate(ClosedLoopScenario(track="dlc-arcs", speed_kmh=80.0, feedback=False)).stats.extra
    fb = dlc_high.stats.extra
    assert ff["max_abs_n_m"] > 1.5 * fb["max_abs_n_m"]
    assert ff["min_cone_margin_m"] < fb["min_cone_margin_m"] - 0.1


def test_dlc_steering_pattern_of_the_two_policies(dlc_high):
    """Section 6.1: with zero yaw rate the front and rear steers point the same way with about the
    same value (the heading stays put); with zero side-slip they point the same way and the rear
    ones are smaller (the car must also yaw)."""
    zy = simulate(ClosedLoopScenario(track="dlc-arcs", speed_kmh=80.0, reference=ReferenceOptions(policy="zero-yaw")))
    assert zy.stats.extra["cone_hits"] == 0
    assert np.max(np.abs(zy["psi_rad"])) < math.radians(0.5)
    assert np.max(np.abs(dlc_high["psi_rad"])) > math.radians(10.0)
    for tr, lo, hi in ((zy, 0.9, 1.1), (dlc_high, 0.3, 0.8)):
        d = tr["steer_rad"]
        front, rear = d[:, :2].mean(axis=1), d[:, 2:].mean(axis=1)
        big = np.abs(front) > math.radians(2.0)
        assert big.sum() > 50
        assert np.mean(np.sign(rear[big]) == np.sign(front[big])) > 0.98
        assert lo < np.median(rear[big] / front[big]) < hi


def test_cone_check_detects_hits():
    """Negative control of the cone check: straight lines through the layout (the side lane's
    centre is 3.59 m to the left)."""
    x = np.linspace(0.0, 140.0, 1401)
    # Straight on at y = 0 misses the side lane entirely: its right-hand cones are passed on the
    # wrong side, which counts as hits (issue #15: hits and margin agree), the margin says by how much.
    chk = dlc_check(x, np.zeros_like(x), np.zeros_like(x), 2.0, 2.0, 1.8)
    # (the far corner is 0.9 m right of the CoG; the side lane's right cone line is at 3.59 - 2.41/2 m)
    assert chk["margin_m"] == pytest.approx(-0.9 - (3.59 - 2.41 / 2), abs=0.01)
    assert chk["cone_hits"] == len({c[0] for c in chk["hit_cones"]}) > 0
    assert all(45.0 <= c[0] <= 70.0 for c in chk["hit_cones"])  # the side lane's (25 m, 11 cones)
    # Straight on at y = 2 m runs over the left cones of the entry lane and the right ones of the side lane.
    chk = dlc_check(x, np.full_like(x, 2.0), np.zeros_like(x), 2.0, 2.0, 1.8)
    hit_x = np.array([c[0] for c in chk["hit_cones"]])
    assert chk["cone_hits"] > 5
    assert np.any(hit_x <= 15.0) and np.any((hit_x >= 45.0) & (hit_x <= 70.0))
    assert len(dlc_cones()) > 20
    X, Y = body_corners(0.0, 0.0, math.pi / 2, 2.0, 1.0, 1.8)
    np.testing.assert_allclose(X, [[-0.9, 0.9, -0.9, 0.9]], atol=1e-12)
    np.testing.assert_allclose(Y, [[2.0, 2.0, -1.0, -1.0]], atol=1e-12)


@pytest.fixture(scope="module")
def dlc_low():
    return simulate(ClosedLoopScenario(track="dlc-arcs", speed_kmh=60.0, mu_true=0.35, mu_estimate=1.0))


def test_dlc_low_mu_degrades_gracefully(dlc_low):
    """Section 6.2: mu = 0.35 with the controller assuming 1.0. The demand is infeasible (the lane
    changes need 6 m/s^2 at 60 km/h): the car leaves the lanes (cone hits, about 1 m off the line)
    but completes the manoeuvre stably: no spin, side-slip below 10 degrees, speed held, and all
    four tyres reach saturation at about the same time (the paper's Fig. 11b)."""
    e = dlc_low.stats.extra
    S = dlc_low.samples
    assert e["completed"]
    assert e["cone_hits"] > 0
    assert e["max_abs_n_m"] < 2.0
    assert e["max_abs_beta_deg"] < 10.0
    assert np.max(np.abs(np.degrees(S["psi_rad"]))) < 25.0
    assert np.min(S["vx_mps"]) > 0.97 * 60 / 3.6
    fu = np.sqrt(S["friction_use"])
    first = [S["t_s"][np.argmax(fu[:, i] > 0.9)] for i in range(4)]
    assert np.all(np.max(fu, axis=0) > 0.9)
    assert max(first) - min(first) < 0.25
    assert e["max_friction_use"] <= 1.0 + 1e-9


@pytest.mark.parametrize("mu", [0.35, 0.5])
def test_low_mu_failure_is_the_estimate(mu):
    """At the speed the road allows (the second lane change at mu g), a correct friction estimate
    clears every cone; the estimate 1.0 hits cones: the degradation comes from the friction
    mismatch (the tyre inversion plans slips for mu = 1), not from the controller's structure."""
    v = math.sqrt(mu * 9.81 * 46.7) * 3.6 * 0.95
    good = simulate(ClosedLoopScenario(speed_kmh=v, mu_true=mu, mu_estimate=mu)).stats.extra
    bad = simulate(ClosedLoopScenario(speed_kmh=v, mu_true=mu, mu_estimate=1.0)).stats.extra
    assert good["completed"] and bad["completed"]
    assert good["cone_hits"] == 0 and good["min_cone_margin_m"] > 0.1
    assert bad["cone_hits"] > 0
    assert bad["max_abs_beta_deg"] < 10.0


@pytest.fixture(scope="module")
def l90_runs():
    base = dict(track="l90", speed_profile="point-mass", speed_kmh=90.0, accel_max_g=0.6)
    zero = simulate(ClosedLoopScenario(**base))
    beta = simulate(ClosedLoopScenario(**base, reference=ReferenceOptions(sideslip_rad=math.radians(-10.0),
                                                                           sideslip_window_m=(70.0, 132.8))))
    return zero, beta


def test_l90_zero_slip(l90_runs):
    """Section 6.3: the 40 m left corner with > 0.5 g combined. Tracking is tight; braking loads the
    front torques, accelerating the rear ones, and in the corner the outer (right) wheels get more
    torque than the inner ones (the paper's Fig. 13b)."""
    tr, _ = l90_runs
    e, S = tr.stats.extra, tr.samples
    assert e["completed"] and e["min_road_margin_m"] > 1.0
    assert e["max_abs_n_m"] < 0.1
    assert e["max_abs_error"]["yaw_rate_radps"] < 0.02
    acc = np.hypot(S["ax_mps2"], S["ay_mps2"])
    assert np.max(acc) > 0.55 * 9.81
    T = S["torque_nm"]
    brake = S["ax_mps2"] < -4.0
    drive = S["ax_mps2"] > 2.0
    yaw_acc = np.gradient(S["yaw_rate_radps"], S["t_s"])
    corner = (S["ay_mps2"] > 5.0) & (np.abs(S["ax_mps2"]) < 0.5) & (np.abs(yaw_acc) < 0.1)
    assert brake.sum() > 50 and drive.sum() > 50 and corner.sum() > 50
    assert np.all(T[brake, :2].sum(axis=1) < T[brake, 2:].sum(axis=1))  # front brakes harder
    assert np.all(T[drive, 2:].sum(axis=1) > T[drive, :2].sum(axis=1))  # rear drives harder
    assert np.all(T[corner][:, [1, 3]].sum(axis=1) > T[corner][:, [0, 2]].sum(axis=1))  # outer > inner


def test_l90_high_sideslip(l90_runs):
    """Section 6.3, high beta: the controller injects the requested side-slip mid-corner and the
    front and rear steers point outside the corner (right, for this left turn)."""
    zero, tr = l90_runs
    S = tr.samples
    beta = np.degrees(np.arctan2(S["vy_mps"], S["vx_mps"]))
    assert np.min(beta) == pytest.approx(-10.0, abs=0.5)
    assert tr.stats.extra["max_abs_n_m"] < 0.1
    mid = np.argmin(beta)
    assert np.all(S["steer_rad"][mid] < 0)
    assert np.all(zero.samples["steer_rad"][mid] > 0)


def test_scenario_validation():
    with pytest.raises(ClosedLoopError, match="multiple"):
        ClosedLoopScenario(control_dt_s=0.015, plant_dt_s=0.01)
    with pytest.raises(ClosedLoopError, match="mu_true"):
        ClosedLoopScenario(mu_true=0.0)
    with pytest.raises(ClosedLoopError, match="speed_profile"):
        ClosedLoopScenario(speed_profile="fast")
    with pytest.raises(ClosedLoopError, match="open track"):
        simulate(ClosedLoopScenario(track="norisring"))
