"""The energy model (core.energy) and the energy-aware minimum-time problem: physics and bad input.

Physics checked against physics: the discrete energy balance of the OCP (battery energy =
kinetic energy gained + resistance work + tyre slip losses + friction-brake dissipation + motor and
inverter losses), a loss-free model against today's result, monotone budgets, a budget above the
unconstrained use. Hairpin (open, 5 m) and a small oval (closed) keep it short.
"""
from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from core import energy as em
from core import mintime
from core.energy import EnergyError, EnergyParams, energy_from_dict
from core.mintime import MinTimeProblem, Scenario, SolveOptions
from core.params import ParameterError, load_vehicle, vehicle_from_dict
from core.track import Track
from core.trajectory import Trajectory, TrajectoryError
from core.vehicle import VehicleModel

HAIRPIN = dict(track="hairpin", limits="motors", ds_m=5.0)


def _oval() -> Track:
    """A closed stadium: 80 m straights, 25 m bends, 10 m wide."""
    r, ls = 25.0, 80.0
    a = np.linspace(0, math.pi, 40, endpoint=False)
    x = np.concatenate([np.linspace(0, ls, 30, endpoint=False), ls + r * np.sin(a),
                        np.linspace(ls, 0, 30, endpoint=False), -r * np.sin(a)])
    y = np.concatenate([np.zeros(30), r - r * np.cos(a), np.full(30, 2 * r), r + r * np.cos(a)])
    return Track.from_points(x, y, 5.0, 5.0, True, "oval", smoothing=2.0)


@pytest.fixture(scope="module")
def hairpin_runs():
    """Today's hairpin lap, the energy-accounted one, and the energy used."""
    base = MinTimeProblem(Scenario(**HAIRPIN)).solve()
    acct = MinTimeProblem(Scenario(**HAIRPIN, energy=True)).solve()
    assert base.stats.status in mintime.OK_STATUSES and acct.stats.status in mintime.OK_STATUSES
    return base, acct


def _stages_until_refused(seen: list[tuple[str, int]]) -> list[str]:
    """The stage labels a refused solve reported, in order; every stage before the bound check
    stopped within the check's cap of iterations, and the check was the last stage."""
    order = list(dict.fromkeys(stage for stage, _ in seen))
    checks = [i for i, st in enumerate(order) if st.startswith("checking the ")]
    assert checks and checks[0] == len(order) - 1, order
    assert max(it for stage, it in seen if not stage.startswith("checking the ")) <= MinTimeProblem.BOUND_CHECK_ITER
    return order


# -- parameters ----------------------------------------------------------------------------
def test_presets_have_an_energy_section_and_defaults_match():
    p = load_vehicle("mintime2014")
    assert p.energy is not None
    assert p.energy == EnergyParams()  # the TOML states the documented defaults
    assert "energy" not in p.replace(energy=None).to_dict()  # no section: described as before


@pytest.mark.parametrize("key,value,match", [
    ("inverter_efficiency", 1.2, "inverter_efficiency must lie in"),
    ("inverter_efficiency", 0.0, "inverter_efficiency must lie in"),
    ("inverter_efficiency", -0.2, "inverter_efficiency must lie in"),  # one rule per field, negative or zero
    ("regen_torque_max_nm", -5.0, "regen_torque_max_nm must be positive"),
    ("regen_torque_max_nm", 0.0, "regen_torque_max_nm must be positive"),
    ("copper_loss_w_per_nm2", -1.0, "copper_loss_w_per_nm2 must be >= 0"),
    ("regen_power_max_w", math.nan, "regen_power_max_w must be a finite number"),
    ("usable_energy_kwh", 0.0, "usable_energy_kwh must be positive"),
    ("efficiency", 0.9, "unknown energy parameter 'efficiency'"),
])
def test_bad_energy_parameters(key, value, match):
    with pytest.raises(EnergyError, match=match):
        energy_from_dict({key: value}, source="car.toml")
    with pytest.raises(ParameterError, match=match):
        vehicle_from_dict({"energy": {key: value}}, source="car.toml")


def test_energy_section_must_be_a_table():
    with pytest.raises(ParameterError, match=r"\[energy\] must be a table"):
        vehicle_from_dict({"energy": 3.0}, source="car.toml")


def test_loss_model_values():
    """The stated default: ~4 kW copper loss at 777 N m, efficiency 90-95 % at 100 km/h cruise torques."""
    e = EnergyParams()
    assert e.copper_loss_w_per_nm2 * 777.0**2 == pytest.approx(4000.0, rel=1e-3)
    omega = 100 / 3.6 / 0.3
    for t in (100.0, 300.0):
        eta = t * omega / em.electrical_power_w(t, omega, e)
        assert 0.90 < eta < 0.96
    # regeneration returns less than the shaft power; loss-free returns all of it
    assert -em.electrical_power_w(-300.0, omega, e) < 300 * omega
    free = EnergyParams(copper_loss_w_per_nm2=0, iron_loss_w_per_radps=0, windage_loss_w_per_radps2=0,
                        inverter_efficiency=1.0)
    assert free.loss_free and em.electrical_power_w(-300.0, omega, free) == pytest.approx(-300 * omega)
    # the same expressions evaluate over CasADi (the OCP) and numpy (the outputs)
    t, w = ca.SX.sym("t"), ca.SX.sym("w")
    f = ca.Function("p", [t, w], [em.electrical_power_w(t, w, e)])
    assert float(f(250.0, 40.0)) == pytest.approx(em.electrical_power_w(250.0, 40.0, e), rel=1e-12)


# -- bad input of the scenario ----------------------------------------------------------------
@pytest.mark.parametrize("kw,match", [
    ({"energy_kwh": 0.0}, "energy budget must be a positive"),
    ({"energy_kwh": -1.0}, "energy budget must be a positive"),
    ({"time_s": math.inf}, "time bound must be a positive"),
    ({"energy_kwh": 1.0, "time_s": 10.0}, "not both"),
])
def test_bad_energy_scenarios(kw, match):
    with pytest.raises(mintime.MinTimeError, match=match):
        Scenario(**HAIRPIN, **kw)


def test_vehicle_without_energy_section_is_refused_for_energy_solves():
    plain = load_vehicle("mintime2014").replace(energy=None, name="plain")
    with pytest.raises(EnergyError, match="'plain' has no \\[energy\\] section"):
        MinTimeProblem(Scenario(**{**HAIRPIN, "vehicle": plain}, energy_kwh=0.1))


def test_scenario_without_energy_hashes_as_before():
    assert "energy" not in Scenario(**HAIRPIN).to_dict()
    d = Scenario(**HAIRPIN, energy_kwh=0.1).to_dict()["energy"]
    assert d == {"objective": "time", "budget_kwh": 0.1, "time_s": None}


# -- the OCP ----------------------------------------------------------------------------------
def test_without_energy_options_the_result_is_todays(hairpin_runs):
    """A vehicle with an [energy] section solves exactly as one without (same NLP, same numbers)."""
    base, _ = hairpin_runs
    plain = load_vehicle("mintime2014").replace(energy=None)
    other = MinTimeProblem(Scenario(**{**HAIRPIN, "vehicle": plain})).solve()
    assert other.stats.n_variables == base.stats.n_variables
    assert other.stats.iterations == base.stats.iterations
    for k in ("t_s", "vx_mps", "torque_nm", "slip"):
        np.testing.assert_array_equal(other[k], base[k])
    assert "battery_energy_j" not in base.samples


def test_loss_free_model_without_budget_equals_todays_time(hairpin_runs):
    base, _ = hairpin_runs
    free = EnergyParams(copper_loss_w_per_nm2=0, iron_loss_w_per_radps=0, windage_loss_w_per_radps2=0,
                        inverter_efficiency=1.0)
    veh = load_vehicle("mintime2014").replace(energy=free)
    t = MinTimeProblem(Scenario(**{**HAIRPIN, "vehicle": veh}, energy=True)).solve()
    assert t.stats.status in mintime.OK_STATUSES
    # the brake split adds variables and a ~1e-4 s penalty, nothing else
    assert t.duration_s == pytest.approx(base.duration_s, rel=2e-5)
    np.testing.assert_allclose(t["vx_mps"], base["vx_mps"], atol=0.02)
    assert t.stats.extra["losses_kwh"] == pytest.approx(0.0, abs=1e-12)


def _mid_step(traj: Trajectory) -> dict:
    """Per step of an Euler solution: the step's mean velocity (node k+1's in node k's body frame
    averaged with node k's) and yaw rate, each wheel's longitudinal and lateral speed and spin rate
    there (the OCP's quadrature point), with the run's own vehicle."""
    p = traj.vehicle()
    vm = VehicleModel(p)
    s = traj.samples
    dt = np.diff(s["t_s"])
    vx, vy, r, psi = s["vx_mps"], s["vy_mps"], s["yaw_rate_radps"], s["psi_rad"]
    dpsi = np.diff(psi)
    vxj = np.cos(dpsi) * vx[1:] - np.sin(dpsi) * vy[1:]
    vyj = np.sin(dpsi) * vx[1:] + np.cos(dpsi) * vy[1:]
    vxm, vym, rm = 0.5 * (vx[:-1] + vxj), 0.5 * (vy[:-1] + vyj), 0.5 * (r[:-1] + r[1:])
    vl, vc = (np.asarray(a).T for a in vm.wheel_velocities.map(dt.size)(vxm, vym, rm, s["steer_rad"][:-1].T))
    kappa = s["slip"][:-1]
    return {"p": p, "vm": vm, "s": s, "dt": dt, "vxm": vxm, "vym": vym, "vl": vl, "vc": vc, "kappa": kappa,
            "omega": vl * (1 + kappa) / p.wheel_radius_m, "tm": s["motor_torque_nm"][:-1]}


def _balance(traj: Trajectory) -> dict[str, float]:
    """The discrete energy balance of an Euler solution from its states and tyre forces (J), with
    the run's own vehicle and loss model."""
    m = _mid_step(traj)
    p, s, dt, omega_mid, tm = m["p"], m["s"], m["dt"], m["omega"], m["tm"]
    vx, vy, r = s["vx_mps"], s["vy_mps"], s["yaw_rate_radps"]
    fl, fc = s["fl_n"][:-1], s["fc_n"][:-1]
    res = np.asarray(m["vm"].resistance.map(dt.size)(vx[:-1], vy[:-1]))
    tb = s["brake_torque_nm"][:-1]
    ke = 0.5 * p.mass_kg * (vx**2 + vy**2) + 0.5 * p.yaw_inertia_kgm2 * r**2
    out = {
        "kinetic": ke[-1] - ke[0],
        "resistance": float(np.sum(dt * (res[0] * m["vxm"] + res[1] * m["vym"]))),
        "tyre_slip": float(np.sum(dt[:, None] * (fl * m["vl"] * m["kappa"] - fc * m["vc"]))),
        "brake": float(np.sum(dt[:, None] * (-tb * omega_mid))),
        "losses": float(np.sum(dt[:, None] * em.losses_w(tm, omega_mid, p.energy))),
        "shaft": float(np.sum(dt[:, None] * tm * omega_mid)),
        "battery": float(s["battery_energy_j"][-1]),
    }
    return out


def _mid_step_power(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Per step of an Euler solution: each motor's shaft power T_m omega and the battery power
    (sum of the electrical powers), both at the step's quadrature point (:func:`_mid_step`), W."""
    m = _mid_step(traj)
    return m["tm"] * m["omega"], np.sum(em.electrical_power_w(m["tm"], m["omega"], m["p"].energy), axis=1)


def test_regeneration_and_battery_power_limits_hold_and_are_reached(hairpin_runs):
    """The hairpin brakes from 100 km/h with regeneration first: each motor regenerates at most
    36 kW and the battery takes at most 100 kW (charge) or gives 160 kW, at the step's quadrature
    point (where the battery energy is integrated); both regeneration limits are reached to 1 %
    (without them the motors' 777 N m at 93 rad/s would regenerate 72 kW each)."""
    _, acct = hairpin_runs
    e = acct.vehicle().energy
    shaft, batt = _mid_step_power(acct)
    tol = 1e-6 * e.battery_discharge_max_w  # IPOPT's constraint tolerance on the scaled rows
    assert shaft.min() >= -e.regen_power_max_w - tol
    assert batt.min() >= -e.battery_charge_max_w - tol and batt.max() <= e.battery_discharge_max_w + tol
    assert shaft.min() < -0.99 * e.regen_power_max_w  # the motors' regeneration power (35.8 kW)
    assert batt.min() < -0.99 * e.battery_charge_max_w  # the battery's charge power (99.0 kW)


def _assert_balance(traj: Trajectory) -> dict[str, float]:
    b = _balance(traj)
    assert b["tyre_slip"] > 0 and b["brake"] >= -1e-6 and b["losses"] > 0 and b["resistance"] > 0
    mech = b["kinetic"] + b["resistance"] + b["tyre_slip"] + b["brake"]
    assert b["shaft"] == pytest.approx(mech, rel=1e-4, abs=50.0)
    assert b["battery"] == pytest.approx(mech + b["losses"], rel=1e-4, abs=50.0)
    return b


def test_energy_balance_closes(hairpin_runs):
    """battery = dKE + resistance work + tyre slip losses + friction braking + motor losses (Euler, to IPOPT's tolerance)."""
    _, acct = hairpin_runs
    _assert_balance(acct)
    # the stats agree with the samples: net = traction - regeneration + losses
    x = acct.stats.extra
    assert x["energy_kwh"] == pytest.approx(x["traction_kwh"] - x["regen_kwh"] + x["losses_kwh"], rel=1e-9)
    assert x["regen_kwh"] > 0.2 * x["traction_kwh"]  # the hairpin brakes hard from 100 km/h: regeneration matters
    s = acct.samples
    assert s["state_of_energy_kwh"][0] == pytest.approx(20.0)
    assert np.all(s["brake_torque_nm"] <= 1e-6)
    assert np.all(s["motor_torque_nm"] >= -777.0 - 1e-3)  # the regeneration torque limit
    np.testing.assert_allclose(s["motor_torque_nm"] + s["brake_torque_nm"], s["torque_nm"], atol=1e-9)


def test_budgets_are_monotone_and_met(hairpin_runs):
    base, acct = hairpin_runs
    e0 = acct.stats.extra["energy_kwh"]
    above = MinTimeProblem(Scenario(**HAIRPIN, energy_kwh=1.2 * e0)).solve()
    assert above.duration_s == pytest.approx(acct.duration_s, rel=1e-5)  # a loose budget changes nothing
    times = [acct.duration_s]
    for frac in (0.85, 0.6):
        t = MinTimeProblem(Scenario(**HAIRPIN, energy_kwh=frac * e0)).solve(warm_start=acct)
        assert t.stats.status in mintime.OK_STATUSES
        assert t.stats.extra["energy_kwh"] <= frac * e0 * (1 + 1e-6)
        times.append(t.duration_s)
    assert times[0] <= times[1] + 1e-6 <= times[2] + 2e-6
    assert times[2] > times[0] + 1e-3  # the budget binds


def test_minimum_energy_for_a_time(hairpin_runs):
    """--time-s: the least energy within T; a longer T needs no more energy, and it meets T."""
    _, acct = hairpin_runs
    t1 = 1.05 * acct.duration_s
    a = MinTimeProblem(Scenario(**HAIRPIN, time_s=t1)).solve(warm_start=acct)
    assert a.stats.status in mintime.OK_STATUSES
    assert a.duration_s <= t1 * (1 + 1e-6)
    assert a.stats.extra["energy_kwh"] < acct.stats.extra["energy_kwh"]


def test_a_time_bound_run_reports_energy_sensitivities_in_kwh(hairpin_runs):
    """A time bound minimises energy: its lam_p is of the energy, reported in kWh per SI unit
    (it was the NLP's energy/1e5 J, read as seconds by the sensitivity command), and equal to a
    central finite difference of the least energy in the mass; ``sensitivities`` refuses it."""
    from dataclasses import replace

    from core.study.sensitivity import sensitivities
    from core.study.spec import StudyError

    _, acct = hairpin_runs
    sc = Scenario(**HAIRPIN, time_s=1.05 * acct.duration_s)
    a = MinTimeProblem(sc).solve(warm_start=acct)
    assert a.stats.extra["objective"] == "energy" and acct.stats.extra["objective"] == "time"
    d_kwh_per_kg = a.stats.extra["d_objective_d_param"]["mass_kg"]
    veh = load_vehicle("mintime2014")
    e = {dm: MinTimeProblem(replace(sc, vehicle=veh.replace(mass_kg=veh.mass_kg + dm))).solve(warm_start=a)
         .stats.extra["energy_kwh"] for dm in (-5.0, 5.0)}
    assert d_kwh_per_kg == pytest.approx((e[5.0] - e[-5.0]) / 10.0, rel=0.05)
    with pytest.raises(StudyError, match="sensitivities are of the minimum time"):
        sensitivities(sc, ["mass"])
    from core.study.run import _mintime_fields  # a study's d_time_* columns: empty for it, not energy read as time

    assert _mintime_fields(a)["d_time_d_mass_kg"] is None and _mintime_fields(acct)["d_time_d_mass_kg"] is not None


@pytest.mark.slow
def test_closed_lap_budget_and_refusal():
    """A closed lap: the lap energy meets a binding budget; a budget below the least found is refused with the figure."""
    oval = _oval()
    acct = MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy=True)).solve()
    assert acct.stats.status in mintime.OK_STATUSES
    e0 = acct.stats.extra["energy_kwh"]
    assert e0 > 0 and acct.samples["battery_energy_j"][-1] == pytest.approx(e0 * em.J_PER_KWH)
    b = MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy_kwh=0.8 * e0)).solve(warm_start=acct)
    assert b.stats.status in mintime.OK_STATUSES
    assert b.stats.extra["energy_kwh"] <= 0.8 * e0 * (1 + 1e-6) and b.duration_s > acct.duration_s
    # the shipped options: the first start is stopped at the bound check's cap, not at max_iter per
    # start, and no other start runs before the refusal
    seen: list[tuple[str, int]] = []
    with pytest.raises(EnergyError, match=r"below the least energy found .*: 0\.0\d{3} kWh"):
        MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy_kwh=1e-4)).solve(
            progress=lambda p: seen.append((p.stage, p.iteration)))
    assert _stages_until_refused(seen) == [MinTimeProblem.BUDGET_GUESS_LABEL, "checking the energy budget: least energy"]


def test_a_far_budget_on_a_lap_starts_from_a_speed_guess_within_it():
    """A closed lap with a budget its point-mass guess exceeds starts from that guess capped at the
    speed whose estimated lap energy meets the budget; the lap solves and meets the budget. An open
    manoeuvre, or a budget the guess meets, keeps the point-mass start."""
    oval = _oval()
    free = MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy=True))
    e_guess = float(free.point_mass_guess()["e_lap"][0, 0]) / em.J_PER_KWH
    prob = MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy_kwh=0.4 * e_guess))
    g = prob.budget_guess()
    assert g is not None and float(g["e_lap"][0, 0]) <= 0.4 * e_guess * em.J_PER_KWH
    assert float(g["e_lap"][0, 0]) > 0.39 * e_guess * em.J_PER_KWH  # the fastest cap that meets it
    assert np.max(g["vx"]) < np.max(free.point_mass_guess()["vx"])
    r = prob.solve()
    assert r.stats.status in mintime.OK_STATUSES and r.stats.extra["energy_kwh"] <= 0.4 * e_guess * (1 + 1e-6)
    assert r.stats.extra["attempts"][0]["label"] == MinTimeProblem.BUDGET_GUESS_LABEL
    assert MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, energy_kwh=2 * e_guess)).budget_guess() is None
    assert MinTimeProblem(Scenario(**HAIRPIN, energy_kwh=0.01)).budget_guess() is None


def test_a_time_bound_below_the_minimum_time_is_refused_with_it(hairpin_runs):
    """--time-s below any run's time: one line with the minimum time found (not IPOPT's
    Infeasible_Problem_Detected), after at most the check's cap of iterations on the first start."""
    _, acct = hairpin_runs
    for t in (1.0, 0.98 * acct.duration_s):
        with pytest.raises(EnergyError, match=r"^time bound .* s is below the minimum time found for hairpin "
                                              r"4wim-2ws optimal motors: (\d+\.\d{3}) s$") as info:
            MinTimeProblem(Scenario(**HAIRPIN, time_s=t)).solve()
        found = float(str(info.value).rsplit(": ", 1)[1].rstrip(" s"))
        assert found == pytest.approx(acct.duration_s, rel=1e-4)


def test_a_causal_time_bound_only_the_optimal_allocation_meets_is_refused_soon(hairpin_runs):
    """Between the optimal and the causal minimum time: the optimal reference solves, the causal
    start is stopped at the check's cap and the causal minimum time is the figure (it took 233 s
    to the same refusal with every causal start and retry iterating to max_iter)."""
    _, acct = hairpin_runs
    t = 1.008 * acct.duration_s  # the optimal lap meets it, no causal lap does (about 2 % slower)
    seen: list[tuple[str, int]] = []
    with pytest.raises(EnergyError, match=r"^time bound .* s is below the minimum time found for hairpin "
                                          r"4wim-2ws causal motors: (\d+\.\d{3}) s$") as info:
        MinTimeProblem(Scenario(**HAIRPIN, allocation="causal", time_s=t)).solve(
            progress=lambda p: seen.append((p.stage, p.iteration)))
    # the optimal reference solved, the first causal start was stopped: no retry, no other start
    assert _stages_until_refused(seen) == ["point mass 1.00 mu", "from optimal, eps 0.25",
                                           "checking the time bound: minimum time"]
    assert float(str(info.value).rsplit(": ", 1)[1].rstrip(" s")) > t


def test_a_causal_budget_the_optimal_reference_meets_runs_the_causal_starts_uncapped(monkeypatch):
    """A causal run with a budget: once the optimal-allocation reference (same budget) has solved,
    the causal starts are not stopped at the check's cap and no causal least-energy lap is solved
    (on the Norisring at 3 m still running after 6 minutes; the causal rule only constrains the optimal
    problem further, so the optimal run has passed the only check there is)."""
    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 1)
    budget = 0.08  # binding: the causal minimum-time run uses 0.13 kWh
    r = MinTimeProblem(Scenario(**HAIRPIN, allocation="causal", energy_kwh=budget)).solve()
    assert r.stats.status in mintime.OK_STATUSES and r.stats.extra["energy_kwh"] <= budget * (1 + 1e-6)
    att = [(a["label"], a["status"], a["iterations"]) for a in r.stats.extra["attempts"]]
    # the reference's own first start is capped (1 iteration) and checked against the optimal least energy
    assert [a[0] for a in att] == ["optimal: point mass 1.00 mu", "optimal: from the least energy run",
                                   "from optimal, eps 0.25", "from point mass, eps 0.25"]
    assert att[0][2] <= 1 and att[1][1] in mintime.OK_STATUSES
    assert all(st in mintime.OK_STATUSES and its > 1 for _, st, its in att[2:])  # uncapped, both solved
    assert r.stats.extra["bound_check"]["kind"] == "least energy"


def test_a_causal_warm_start_stopped_at_the_cap_goes_on_once_the_optimal_reference_meets_the_budget(monkeypatch):
    """A causal budget run warm-started from a run that uses more (a Pareto front's neighbour): its
    start stopped at the cap is continued, uncapped, once the optimal reference has met the budget;
    no causal start begins again from a least-energy run (on the Norisring at 8 m a front's budget
    point took over 8 minutes that way)."""
    acct = MinTimeProblem(Scenario(**HAIRPIN, allocation="causal", energy=True)).solve()
    assert acct.stats.status in mintime.OK_STATUSES and acct.stats.extra["energy_kwh"] > 0.1
    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 3)
    budget = 0.08
    r = MinTimeProblem(Scenario(**HAIRPIN, allocation="causal", energy_kwh=budget)).solve(warm_start=acct)
    assert r.stats.status in mintime.OK_STATUSES and r.stats.extra["energy_kwh"] <= budget * (1 + 1e-6)
    att = [(a["label"], a["status"], a["iterations"]) for a in r.stats.extra["attempts"]]
    labels = [a[0] for a in att]
    assert labels[0] == "warm start, eps 0.25" and att[0][2] <= 3 and att[0][1] not in mintime.OK_STATUSES
    assert labels[-1] == "warm start (continued), eps 0.25" and att[-1][1] in mintime.OK_STATUSES and att[-1][2] > 3
    # between them only the optimal reference (its own first start capped and checked, 3 iterations being
    # too few for it too); no causal start from a least-energy run
    assert all(lb.startswith("optimal: ") for lb in labels[1:-1]) and len(labels) > 2


@pytest.mark.slow
def test_a_causal_budget_no_run_can_meet_is_refused_for_the_causal_scenario(monkeypatch):
    """A causal lap's budget below the optimal allocation's least energy is refused by the optimal
    reference's check, worded for the causal scenario; with only causal starts (no reference), the
    check is the optimal allocation's least energy too (not the causal one's)."""
    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 20)  # (250 causal iterations here take a minute)
    oval = _oval()
    pat = (r"^energy budget 0\.0001 kWh is below the least energy found for \S+ 4wim-2ws causal motors: "
           r"(0\.0\d{3}) kWh \(minimum energy with optimal allocation, which no causal run undercuts, within")
    figures = []
    for opts in (SolveOptions(), SolveOptions(causal_starts=("from-guess",))):
        seen: list[tuple[str, int]] = []
        with pytest.raises(EnergyError, match=pat) as info:
            MinTimeProblem(Scenario(track=oval, limits="motors", ds_m=5.0, allocation="causal", energy_kwh=1e-4,
                                    options=opts)).solve(progress=lambda p, seen=seen: seen.append((p.stage, p.iteration)))
        figures.append(float(str(info.value).split(": ")[1].split(" ")[0]))
        assert _stages_until_refused(seen)[-1] == "checking the energy budget: least energy"
    assert figures[0] == pytest.approx(figures[1], rel=1e-3)  # the same optimal least energy both ways


def test_a_start_that_cannot_reach_the_bound_goes_on_from_the_check_run(hairpin_runs, monkeypatch):
    """A feasible bound the first start does not reach within the cap: the check's run (here the
    minimum time, which meets the time bound) is the next start, and the result meets the bound."""
    _, acct = hairpin_runs
    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 5)
    t1 = 1.01 * acct.duration_s
    seen, objective = [], []
    r = MinTimeProblem(Scenario(**HAIRPIN, time_s=t1)).solve(
        progress=lambda p: (seen.append((p.stage, p.stage_number, p.n_stages)), objective.append((p.objective, p.objective_unit))))
    assert r.stats.status in mintime.OK_STATUSES and r.duration_s <= t1 * (1 + 1e-6)
    # the progress reports the objective in its unit: kWh of battery energy for the bounded run, s
    # of manoeuvre time for the minimum-time check (the dashboard words the two apart)
    units = [u for (s, _, _), (_, u) in zip(seen, objective)]
    assert units == ["s" if s == "checking the time bound: minimum time" else "kWh" for s, _, _ in seen]
    assert objective[-1][0] == pytest.approx(r.stats.extra["energy_kwh"], rel=0.02)  # (plus the smoothing penalty)
    t_check = [o for (s, _, _), (o, _) in zip(seen, objective) if s.startswith("checking")][-1]
    assert t_check == pytest.approx(acct.duration_s, rel=0.01)
    att = r.stats.extra["attempts"]
    assert [a["label"] for a in att] == ["point mass 1.00 mu", "from the minimum time run"]
    assert att[0]["status"] == "failed" and "not converged in 5 iterations" in att[0]["message"]
    check = r.stats.extra["bound_check"]
    assert check["kind"] == "minimum time" and check["status"] in mintime.OK_STATUSES
    assert check["time_s"] == pytest.approx(acct.duration_s, rel=1e-4)
    assert r.stats.iterations == sum(a["iterations"] for a in att) + check["iterations"]
    stages = [s for s, _, _ in seen]
    assert "checking the time bound: minimum time" in stages
    assert [n for _, n, _ in seen] == sorted(n for _, n, _ in seen)  # stage numbers never go back
    assert seen[-1][1] == seen[-1][2] == 3


def test_a_cancel_during_the_bound_check_ends_cancelled(hairpin_runs, monkeypatch):
    """Cancelled while the check's sub-solve runs: the result is ``cancelled`` (no refusal, no
    further start), at the check's next iteration."""
    import threading

    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 3)
    cancel = threading.Event()
    stages = []

    def progress(p):
        stages.append(p.stage)
        if p.stage.startswith("checking the time bound") and p.iteration >= 2:
            cancel.set()

    r = MinTimeProblem(Scenario(**HAIRPIN, time_s=1.0)).solve(progress=progress, cancel=cancel)
    assert r.stats.status == "cancelled"
    assert "checking the time bound: minimum time" in stages
    assert [a["label"] for a in r.stats.extra["attempts"]] == ["point mass 1.00 mu"]
    assert r.stats.extra["bound_check"]["status"] == "cancelled"


def test_no_bound_check_when_the_bound_is_known_to_be_met(hairpin_runs, monkeypatch):
    """A warm start that meets the bound proves it feasible, and the least-energy problem's
    generous time is feasible by construction: neither is stopped at the check's cap."""
    _, acct = hairpin_runs
    monkeypatch.setattr(MinTimeProblem, "BOUND_CHECK_ITER", 1)
    r = MinTimeProblem(Scenario(**HAIRPIN, time_s=1.05 * acct.duration_s)).solve(warm_start=acct)
    assert r.stats.status in mintime.OK_STATUSES and "bound_check" not in r.stats.extra
    assert [a["label"] for a in r.stats.extra["attempts"]] == ["warm start"]
    low = MinTimeProblem(Scenario(**HAIRPIN, energy_kwh=0.05)).minimum_energy_problem()
    assert low.bound_known_feasible
    assert low.solve().stats.extra.get("bound_check") is None


# -- outputs ---------------------------------------------------------------------------------
def test_energy_fields_round_trip(hairpin_runs, tmp_path):
    _, acct = hairpin_runs
    path = acct.save(tmp_path / "run.npz")
    back = Trajectory.load(path)
    for k in ("battery_energy_j", "traction_energy_j", "regen_energy_j", "loss_energy_j", "brake_torque_nm"):
        np.testing.assert_array_equal(back[k], acct[k])
    bad = dict(acct.samples)
    bad["regen_energy_j"] = bad["regen_energy_j"][:, :2]
    with pytest.raises(TrajectoryError, match="regen_energy_j"):
        Trajectory(samples=bad)


@pytest.mark.slow
def test_closed_loop_energy_account():
    """The closed loop's energy (regeneration first): net = traction - regen + losses, the split within the limits."""
    from core.closedloop import ClosedLoopScenario, simulate

    tr = simulate(ClosedLoopScenario(track="dlc"))
    x, s = tr.stats.extra, tr.samples
    assert x["traction_kwh"] > 0
    assert x["energy_kwh"] == pytest.approx(x["traction_kwh"] - x["regen_kwh"] + x["losses_kwh"], rel=1e-9)
    np.testing.assert_allclose(s["motor_torque_nm"] + s["brake_torque_nm"], s["torque_nm"], atol=1e-9)
    assert np.all(s["brake_torque_nm"] <= 0) and np.all(s["motor_torque_nm"] >= -777.0 - 1e-9)
    # the same loss model as the OCP: losses at each sample's torque and speed
    dt = np.diff(s["t_s"])[:, None]
    lost = np.sum(dt * em.losses_w(s["motor_torque_nm"][:-1], s["omega_radps"][:-1], EnergyParams()))
    assert s["loss_energy_j"][-1].sum() == pytest.approx(lost, rel=1e-9)


def test_regen_first_split_with_motor_faults():
    """A lost motor (drive scale 0) regenerates nothing: the brake takes all of a negative wheel
    torque; a derated one regenerates at most F of the limit; a stuck one gives its held torque and
    the brake the rest; healthy wheels are unchanged. A lost motor draws nothing from the battery."""
    e = EnergyParams()
    t = np.array([[-500.0, -500.0, -500.0, 50.0]])
    om = np.full((1, 4), 50.0)
    tm0, tb0 = em.regen_first_split(t, om, e)
    tm, tb = em.regen_first_split(t, om, e, drive_scale=np.array([1.0, 0.0, 0.5, 0.0]),
                                  held_nm=np.array([np.nan, np.nan, np.nan, 100.0]))
    lim = min(e.regen_torque_max_nm, e.regen_power_max_w / 50.0)
    np.testing.assert_allclose(tm[0], [tm0[0, 0], 0.0, max(-500.0, -0.5 * lim), 100.0])
    np.testing.assert_allclose(tm + tb, t)
    assert np.all(tb <= 0) and tb[0, 1] == -500.0 and tb[0, 3] == -50.0  # the brake holds the stuck motor back
    acc = em.account([1.0], tm, tb, om, e, connected=em.motor_connected([1.0, 0.0, 0.5, 0.0]))
    assert acc.loss_energy_j[-1, 1] == 0.0 and acc.loss_energy_j[-1, 0] > 0 and acc.loss_energy_j[-1, 2] > 0


@pytest.mark.slow
def test_closed_loop_energy_with_a_lost_and_a_stuck_motor():
    """On the dlc with the rear-left motor lost and the front-right stuck at 100 N m from 1 s: after the
    fault the lost wheel neither regenerates nor loses energy, the stuck one's motor torque is its
    held torque; the account still closes."""
    from core.closedloop import ClosedLoopScenario, simulate

    tr = simulate(ClosedLoopScenario(track="dlc", faults=("rl:lost@1", "fr:stuck:100@1")))
    s, x = tr.samples, tr.stats.extra
    after = s["t_s"] >= 1.0 + 1e-9
    assert np.abs(s["motor_torque_nm"][after, 2]).max() < 1e-9
    np.testing.assert_allclose(s["motor_torque_nm"][after, 1], 100.0, atol=1e-6)
    assert np.all(s["brake_torque_nm"] <= 1e-12)
    np.testing.assert_allclose(s["motor_torque_nm"] + s["brake_torque_nm"], s["torque_nm"], atol=1e-9)
    lost_loss = np.diff(s["loss_energy_j"][:, 2])
    assert np.all(lost_loss[after[:-1]] == 0.0) and s["loss_energy_j"][-1, 2] > 0   # losses before the fault only
    assert x["energy_kwh"] == pytest.approx(x["traction_kwh"] - x["regen_kwh"] + x["losses_kwh"], rel=1e-9)


def test_the_front_starts_at_the_least_energy_at_the_minimum_time():
    """The minimum time fixes the time, not the energy (equal-time runs brake by friction more or
    less): the front's fast end is the least energy within (1 + FAST_END_TIME_REL) x the minimum
    time, so no point of the front is dominated by another run of equal time. On the hairpin at
    5 m the minimum-time run itself uses about a fifth more (0.150 against 0.123 kWh)."""
    from core.study.pareto import FAST_END_TIME_REL, pareto_front

    f = pareto_front(Scenario(**HAIRPIN), n_points=3, name="optimal")
    m = f.extra["minimum_time_run"]
    a = f.points[0]
    assert a.budget_kwh is None and a.ok and m["fast_end_status"] in mintime.OK_STATUSES
    assert m["time_s"] <= a.time_s <= m["time_s"] * (1 + FAST_END_TIME_REL) + 1e-6  # (IPOPT's constraint tolerance)
    assert a.energy_kwh < 0.9 * m["energy_kwh"]  # the minimum-time run's own energy: a dominated point
    assert a.iterations == m["iterations"] + m["fast_end_iterations"]
    assert f.monotone and all(p.time_s > a.time_s and p.energy_kwh < a.energy_kwh for p in f.solved[1:])
    assert f.extra["check"] == {"enabled": False} and not any(p.checked for p in f.points)  # optimal: unchecked
    assert a.start == "minimum time" and all(p.start == "neighbour" for p in f.points[1:])


def test_the_causal_front_is_checked_against_plain_solves():
    """The warm-started chain finds local optima, and the causal NLP has many: on the hairpin at
    5 m with 4 points the unchecked chain ended at 9.696 s with 0.0020 kWh where a plain solve of
    that budget (``torquelab solve --energy-kwh``) gets 9.656 s. A causal front is checked by
    default: each budget is also solved from the default starts and the faster run kept, so no
    point is slower than a plain solve at its budget, and the record says which points the check
    improved."""
    from core.study.pareto import CHECK_TIME_REL, pareto_front

    sc = Scenario(**HAIRPIN, allocation="causal")
    f = pareto_front(sc, n_points=4, name="causal")
    assert len(f.solved) == 4 and f.monotone
    budgets = f.points[1:]
    plain = [MinTimeProblem(sc.replace(energy_kwh=p.budget_kwh)).solve() for p in budgets]
    assert all(r.stats.status in mintime.OK_STATUSES for r in plain)
    for p, r in zip(budgets, plain):  # (unchecked: 9.489 s against 9.480 s at 0.0351 kWh, 9.696 against 9.656)
        assert p.time_s <= r.duration_s + 1e-3, (p.budget_kwh, p.time_s, r.duration_s)
    assert f.extra["check"]["enabled"] and f.extra["check"]["checked"] == len(budgets)
    for p, r in zip(budgets, plain):
        assert p.checked and p.ok
        assert p.default_time_s == pytest.approx(r.duration_s, abs=1e-6)  # the check's run is that plain solve
        assert p.time_s == (p.default_time_s if p.start == "default" else p.neighbour_time_s)
        assert (p.start == "default") == (p.neighbour_time_s > p.default_time_s * (1 + CHECK_TIME_REL))
    better = [p for p in budgets if p.start == "default"]
    assert better  # this front has points where the chain's branch was slower (0.0351 and 0.0020 kWh)
    rec = f.extra["check"]
    assert rec["improved"] == len(better)
    assert [q["budget_kwh"] for q in rec["improved_points"]] == [p.budget_kwh for p in better]
    for q, p in zip(rec["improved_points"], better):
        assert q["gain_s"] == pytest.approx(p.neighbour_time_s - p.time_s) and q["gain_s"] > 0
    assert rec["max_gain_s"] == max(q["gain_s"] for q in rec["improved_points"])


def test_the_causal_and_axle_fronts_are_checked_by_default():
    """(The optimal chain never missed a plain solve by more than 1e-7 s on the hairpin; the causal
    one by up to 40 ms, the axle-diff one by up to 8 ms.)"""
    from core.study.pareto import FRONTS, check_by_default

    sc = Scenario(**HAIRPIN)
    assert {n: check_by_default(sc.replace(powertrain=pt, allocation=a)) for n, (pt, a) in FRONTS.items()} == \
        {"optimal": False, "causal": True, "axle-diff": True}


def test_a_front_cut_short_by_its_wall_time_limit_says_so(monkeypatch):
    """``max_wall_s`` stops a front before its last budgets: those are no points of it, and the
    front records how many of the ``n_points`` asked for were not solved and why (a front cut
    short covers only its fast part; `torquelab pareto` printed "4/4 points solved" for 8 asked).
    The clock is pareto's own, moved past the deadline once the first budget is solved."""
    from core.study import pareto

    now = [0.0]
    monkeypatch.setattr(pareto, "time", type("Clock", (), {"monotonic": staticmethod(lambda: now[0])}))

    def on_run(name, index, traj):
        if index == 2:  # the first budget: the wall-time limit is passed after it
            now[0] += 1e7

    f = pareto.pareto_front(Scenario(track="hairpin", limits="motors", ds_m=10.0), n_points=5, name="optimal",
                            max_wall_s=1e6, on_run=on_run)
    assert len(f.points) == 2 and len(f.solved) == 2  # the fast end and the first budget
    assert f.extra["points_requested"] == 5
    assert f.extra["not_solved"] == {"budgets": 3, "reason": "wall-time limit"}
    whole = pareto.pareto_front(Scenario(track="hairpin", limits="motors", ds_m=10.0), n_points=2, name="optimal")
    assert len(whole.solved) == 2 and "not_solved" not in whole.extra and whole.extra["points_requested"] == 2


def test_pareto_arguments_are_checked_before_solving():
    from core.study.pareto import pareto_front, pareto_fronts

    sc = Scenario(**HAIRPIN)
    with pytest.raises(EnergyError, match="at least 2 points"):
        pareto_front(sc, n_points=1)
    with pytest.raises(EnergyError, match="slow_factor must be > 1"):
        pareto_front(sc, slow_factor=1.0)
    with pytest.raises(EnergyError, match="fractions must lie in"):
        pareto_front(sc, fractions=(0.9, 1.2))
    with pytest.raises(EnergyError, match="unknown front 'warp'"):
        pareto_fronts(sc, names=("warp",))


# -- all powertrains: 4WIM with four-wheel steering ---------------------------------------------------
def test_four_wheel_steering_with_energy_balance_and_budget():
    """4wim-4ws (rear steer free): the balance closes with every wheel's own steer, a binding budget
    is met and costs time, and the steering does not make it slower than 4wim-2ws at equal energy."""
    sc = dict(track="hairpin", limits="motors", ds_m=10.0, powertrain="4wim-4ws")
    acct = MinTimeProblem(Scenario(**sc, energy=True)).solve()
    assert acct.stats.status in mintime.OK_STATUSES
    assert np.ptp(acct["steer_rad"][:, 2]) > 1e-3  # the rear wheels do steer
    _assert_balance(acct)
    e0 = acct.stats.extra["energy_kwh"]
    b = MinTimeProblem(Scenario(**sc, energy_kwh=0.7 * e0)).solve(warm_start=acct)
    assert b.stats.status in mintime.OK_STATUSES
    assert b.stats.extra["energy_kwh"] <= 0.7 * e0 * (1 + 1e-6) and b.duration_s > acct.duration_s + 1e-3
    _assert_balance(b)
    two = MinTimeProblem(Scenario(**{**sc, "powertrain": "4wim-2ws"}, energy_kwh=0.7 * e0)).solve()
    assert two.stats.status in mintime.OK_STATUSES
    assert b.duration_s <= two.duration_s * (1 + 1e-4)  # 4ws has 2ws as a special case (rear steer 0)


@pytest.mark.parametrize("powertrain,allocation", [("4wim-2ws", "causal"), ("axle-diff", "optimal")])
def test_energy_balance_closes_for_causal_and_axle_motors(powertrain, allocation):
    """The balance with the causal rule's torques and with axle motors (equal brakes per axle)."""
    t = MinTimeProblem(Scenario(track="hairpin", limits="motors", ds_m=10.0, powertrain=powertrain,
                                allocation=allocation, energy=True)).solve()
    assert t.stats.status in mintime.OK_STATUSES
    _assert_balance(t)
    if powertrain == "axle-diff":
        b = t["brake_torque_nm"]
        np.testing.assert_allclose(b[:, 0], b[:, 1], atol=1e-6)
        np.testing.assert_allclose(b[:, 2], b[:, 3], atol=1e-6)


# -- the efficiency map ------------------------------------------------------------------------
MAP_T = np.linspace(20.0, 800.0, 12)
MAP_W = np.linspace(2.0, 250.0, 14)


def _coefficient_map() -> em.EfficiencyMap:
    """The default coefficient model's motor losses as an efficiency map."""
    T, W = np.meshgrid(MAP_T, MAP_W, indexing="ij")
    return em.EfficiencyMap.from_losses(MAP_T, MAP_W, em.motor_loss_w(T, W, EnergyParams()))


def _map_toml(tmp_path, m: em.EfficiencyMap) -> Path:
    rows = ",\n  ".join("[" + ", ".join(f"{v:.17g}" for v in r) + "]" for r in m.efficiency)
    text = (f'base = "mintime2014"\n\n[energy]\ninverter_efficiency = 0.98\n\n[energy.efficiency_map]\n'
            f'torque_nm = [{", ".join(f"{v:.17g}" for v in m.torque_nm)}]\n'
            f'speed_radps = [{", ".join(f"{v:.17g}" for v in m.speed_radps)}]\nefficiency = [\n  {rows}\n]\n')
    f = tmp_path / "map_car.toml"
    f.write_text(text)
    return f


def test_efficiency_map_agrees_with_the_coefficients_it_was_made_from(tmp_path):
    m = _coefficient_map()
    coef = EnergyParams()
    p = load_vehicle(_map_toml(tmp_path, m))
    e = p.energy
    assert e.efficiency_map == m and e.copper_loss_w_per_nm2 == e.iron_loss_w_per_radps == 0.0  # a map alone
    rng = np.random.default_rng(1)
    t = rng.uniform(MAP_T[0], MAP_T[-1], 2000) * rng.choice([-1.0, 1.0], 2000)  # both quadrants
    w = rng.uniform(MAP_W[0], MAP_W[-1], 2000)
    a, b = em.losses_w(t, w, coef), em.losses_w(t, w, e)
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=0.05)  # the spline reproduces the quadratic model
    # the same numbers over CasADi (the OCP) and numpy (the outputs)
    ts, ws = ca.SX.sym("t", 4), ca.SX.sym("w", 4)
    f = ca.Function("p", [ts, ws], [em.electrical_power_w(ts, ws, e)])
    np.testing.assert_allclose(np.asarray(f(t[:4], w[:4])).ravel(), em.electrical_power_w(t[:4], w[:4], e), rtol=1e-12)
    # outside the grid: the edge's loss (clamped), never the spline's zero
    assert em.motor_loss_w(5.0, 100.0, e) == pytest.approx(em.motor_loss_w(MAP_T[0], 100.0, e), rel=1e-4)
    assert em.motor_loss_w(900.0, 100.0, e) == pytest.approx(em.motor_loss_w(MAP_T[-1], 100.0, e), rel=1e-9)
    # the map's own efficiency where it was given
    eta = MAP_T[5] * MAP_W[7] / (MAP_T[5] * MAP_W[7] + em.motor_loss_w(MAP_T[5], MAP_W[7], e))
    assert eta == pytest.approx(m.efficiency[5][7], abs=1e-6)
    # the vehicle describes itself with its map and comes back equal (scenario hash, run files)
    assert p.replace(energy=None).to_dict().get("energy") is None
    assert vehicle_from_dict(p.to_dict()).energy == e
    assert "efficiency_map" not in load_vehicle("mintime2014").to_dict()["energy"]  # no map: as before


def test_efficiency_map_in_the_ocp_energy_balance_and_agreement(tmp_path):
    """The OCP with the map: the balance closes with the map's losses; the map made from the
    coefficients gives the coefficient model's lap (time, energy, losses)."""
    path = _map_toml(tmp_path, _coefficient_map())
    sc = dict(track="hairpin", limits="motors", ds_m=10.0)
    coef = MinTimeProblem(Scenario(**sc, energy=True)).solve()
    mapped = MinTimeProblem(Scenario(**sc, vehicle=str(path), energy=True)).solve()
    assert mapped.stats.status in mintime.OK_STATUSES and coef.stats.status in mintime.OK_STATUSES
    assert mapped.vehicle().energy.efficiency_map is not None
    _assert_balance(mapped)
    assert mapped.duration_s == pytest.approx(coef.duration_s, rel=1e-5)
    for k in ("energy_kwh", "losses_kwh", "regen_kwh"):
        assert mapped.stats.extra[k] == pytest.approx(coef.stats.extra[k], rel=2e-3), k
    e0 = coef.stats.extra["energy_kwh"]
    b = MinTimeProblem(Scenario(**sc, vehicle=str(path), energy_kwh=0.7 * e0)).solve(warm_start=mapped)
    assert b.stats.status in mintime.OK_STATUSES and b.stats.extra["energy_kwh"] <= 0.7 * e0 * (1 + 1e-6)
    _assert_balance(b)


@pytest.mark.parametrize("change,match", [
    ({"torque_nm": [0, 100, 90, 300]}, r"torque_nm must be strictly increasing: torque_nm\[2\] = 90"),
    ({"speed_radps": [0, 10, float("nan"), 30, 40]}, r"speed_radps\[2\] must be a finite number"),
    ({"speed_radps": [-1, 10, 20, 30, 40]}, r"speed_radps\[0\] must be >= 0"),
    ({"torque_nm": [0, 100, 200]}, "at least 4 numbers"),
    ({"efficiency": [[0.9] * 5] * 3 + [[0.9, 0.9, 1.2, 0.9, 0.9]]}, r"efficiency\[3\]\[2\] must lie in \(0, 1\], got 1.2"),
    ({"efficiency": [[0.9] * 5] * 3 + [[0.9, 0.9, float("nan"), 0.9, 0.9]]}, r"efficiency\[3\]\[2\] must be a finite"),
    ({"efficiency": [[0.9] * 5] * 3}, "one row per torque"),
    ({"efficiency": [[0.9] * 5] * 3 + [[0.9] * 4]}, r"efficiency\[3\] must have one value per speed"),
    ({"losses": 1}, "unknown key 'losses'"),
    # an efficiency so small, or a grid so large, that a loss is not finite: IPOPT got
    # Invalid_Number_Detected at iteration 0 (exit 1 as a failed solve, nothing named the map)
    ({"efficiency": [[5e-324] + [0.9] * 4] + [[0.9] * 5] * 3},
     r"loss at torque_nm\[0\] = 50.0, speed_radps\[0\] = 10.0 and efficiency 5e-324 must be a finite number"),
    ({"torque_nm": [50, 100, 200, 1e308], "speed_radps": [10, 20, 50, 100, 1e308]},
     r"loss at torque_nm\[0\] = 50.0, speed_radps\[4\] = 1e\+308 .* must be a finite number of watts, got inf"),
])
def test_bad_efficiency_maps(change, match):
    good = {"torque_nm": [50, 100, 200, 400], "speed_radps": [10, 20, 50, 100, 200], "efficiency": [[0.9] * 5] * 4}
    table = {"efficiency_map": {**good, **change}}
    with pytest.raises(EnergyError, match=match):
        energy_from_dict(table, source="car.toml")
    with pytest.raises(ParameterError, match=match):
        vehicle_from_dict({"energy": table}, source="car.toml")
    energy_from_dict({"efficiency_map": good})  # the good one loads
    with pytest.raises(EnergyError, match="missing 'efficiency'"):
        energy_from_dict({"efficiency_map": {"torque_nm": good["torque_nm"], "speed_radps": good["speed_radps"]}})
