"""The rich plant (core.plant), motor faults (core.faults) and the driver-2ws baseline, against physics.

* every extra off: the rich plant's trajectory is the design plant's (same equations, round-off);
* steady cornering on the suspension settles at the quasi-static load transfer of the roll model;
* a roll step decays with the damping ratio and frequency the springs, bars and dampers imply,
  and the roll energy only falls, by exactly the damper work;
* tyre relaxation keeps a start from 1 m/s finite (the kinematic slip is stiff there);
* actuator lag: a torque step reaches 1 - 1/e at one time constant;
* faults act in the plant and, once told, in the allocator; bad plant files and fault strings
  give one-line errors naming the field.
"""
from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from core.allocation import VehicleState, make_allocator
from core.closedloop import ClosedLoopError, ClosedLoopScenario, Plant
from core.control.driver import PathFollowingDriver
from core.control.reference import SpeedProfile
from core.faults import FaultError, FaultSchedule, parse_fault
from core.params import load_vehicle
from core.plant import (
    LAYOUT,
    NO_FAULT,
    PLANTS_DIR,
    PlantError,
    PlantSpec,
    RichPlant,
    Sensor,
    load_plant,
    plant_from_dict,
)
from core.track import load_track

SF = load_vehicle("safety2014")
RICH = load_plant("rich")


def only(**groups) -> PlantSpec:
    """A plant with only the named extras of the bundled rich plant."""
    return PlantSpec(name="test", **{k: getattr(RICH, k) for k in groups if groups[k]})


def test_every_extra_off_reproduces_the_design_plant():
    design, rich = Plant(SF), RichPlant(SF, PlantSpec())
    x, xr = design.initial_state(22.0), rich.initial_state(22.0)
    for k in range(150):
        t = 0.01 * k
        u = np.array([300 * math.sin(t), 200, -150 * math.cos(2 * t), 400, 0.05 * math.sin(3 * t), 0.05 * math.sin(3 * t),
                      0.01, 0.01])
        x, xr = design.step(x, u, 0.9), rich.step(xr, u, 0.9)
    assert np.max(np.abs(x - xr[:10]) / (1 + np.abs(x))) < 1e-12
    assert np.all(xr[10:] == 0)


def test_steady_cornering_settles_at_the_quasi_static_load_transfer():
    """Roll model at rest in a steady turn: phi = m e a_y / (k_phi - m g e), loads from stiffness and roll centres."""
    pl = RichPlant(SF, only(suspension=True))
    p, s, sp = pl.params, pl.susp, RICH.suspension
    x = pl.initial_state(18.0)
    u = np.array([60, 60, 60, 60, 0.04, 0.04, 0.0, 0.0])
    for _ in range(400):
        x = pl.step(x, u, 1.0)
    o = pl.outputs(x, u, 1.0)
    ax, ay = o["a_cog"]
    assert ay > 4.0
    phi = p.mass_kg * s["e_roll_m"] * ay / s["k_roll_eff"]
    assert x[LAYOUT.index("roll")] == pytest.approx(phi, rel=2e-3)
    assert abs(x[LAYOUT.index("roll_rate")]) < 1e-3      # the speed still drifts slowly
    m, a, b, lw, c = p.mass_kg, p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m, p.track_width_m
    d_f = (s["k_roll_front"] * phi + m * ay * b / lw * sp.roll_centre_front_m) / c
    d_r = (s["k_roll_rear"] * phi + m * ay * a / lw * sp.roll_centre_rear_m) / c
    th = m * s["e_pitch_m"] * ax / s["k_pitch_eff"]
    d_p = (s["k_pitch"] * th + m * ax * sp.pitch_centre_m) / lw
    fz0 = np.array(p.static_loads_n)
    want = fz0 + np.array([-d_p / 2 - d_f, -d_p / 2 + d_f, d_p / 2 - d_r, d_p / 2 + d_r])
    assert np.allclose(o["fz"], want, rtol=2e-3)
    assert o["fz"].sum() == pytest.approx(m * p.gravity_mps2, rel=1e-9)
    # The roll moment the tyres carry: m a_y h plus the CoG shift m g e phi (quasi-static roll model).
    moment = c * (d_f + d_r)
    assert moment == pytest.approx(m * ay * p.cog_height_m + m * p.gravity_mps2 * s["e_roll_m"] * phi, rel=1e-9)


def test_roll_step_decays_with_the_implied_damping_and_never_gains_energy():
    pl = RichPlant(SF, only(suspension=True))
    pl = RichPlant(SF, only(suspension=True), plant_dt_s=1e-3, substeps=2)
    s = pl.susp
    x = pl.initial_state(20.0)
    x[LAYOUT.index("roll")] = 0.03
    u = np.zeros(8)
    h = 2e-3
    rolls, energies, diss = [], [], [0.0]
    c_roll = s["c_roll_front"] + s["c_roll_rear"]

    def e_roll(z):
        return 0.5 * (s["i_roll"] * z[LAYOUT.index("roll_rate")] ** 2 + s["k_roll_eff"] * z[LAYOUT.index("roll")] ** 2)

    for _ in range(600):
        rolls.append(x[LAYOUT.index("roll")])
        energies.append(e_roll(x))
        xn = pl.step(x, u, 1.0)
        diss.append(diss[-1] + 0.5 * h * c_roll * (x[LAYOUT.index("roll_rate")] ** 2 + xn[LAYOUT.index("roll_rate")] ** 2))
        x = xn
    rolls, energies = np.array(rolls), np.array(energies)
    assert np.all(np.diff(energies) <= 1e-9 * energies[0])
    assert energies[0] - energies[-1] == pytest.approx(diss[-2], rel=1e-2)
    # Damping ratio and damped frequency from successive maxima (logarithmic decrement).
    pk = [i for i in range(1, len(rolls) - 1) if rolls[i] > rolls[i - 1] and rolls[i] >= rolls[i + 1]]
    assert len(pk) >= 2
    dlt = math.log(rolls[0] / rolls[pk[0]]) if rolls[pk[0]] > 0 else math.inf
    zeta = dlt / math.sqrt(4 * math.pi ** 2 + dlt ** 2)
    assert zeta == pytest.approx(s["roll_damping_ratio"], rel=0.05)
    wd = 2 * math.pi / (pk[0] * h)
    wn = 2 * math.pi * s["roll_frequency_hz"]
    assert wd == pytest.approx(wn * math.sqrt(1 - s["roll_damping_ratio"] ** 2), rel=0.03)


def test_tyre_relaxation_keeps_a_start_from_low_speed_finite():
    """From 1 m/s with 300 N m per wheel: the rich plant (1 ms RK4) accelerates smoothly, slips bounded."""
    pl = RichPlant(SF, RICH)
    x = pl.initial_state(1.0)
    u = np.array([300.0, 300.0, 300.0, 300.0, 0.0, 0.0, 0.0, 0.0])
    vs = []
    for _ in range(300):
        x = pl.step(x, u, 1.0)
        vs.append(x[0])
        assert np.all(np.isfinite(x))
    assert vs[-1] > 5.0 and np.all(np.diff(vs) > -1e-6)
    assert np.all(np.abs(x[LAYOUT["kappa"]]) < 0.5)


def test_motor_lag_reaches_one_minus_one_over_e_at_its_time_constant():
    act = replace(RICH.actuators, motor_rate_nmps=1e7)
    pl = RichPlant(SF, PlantSpec(actuators=act), plant_dt_s=1e-3, substeps=1, slip_limiter=False)
    x = pl.initial_state(20.0)
    u = np.array([200.0, 200.0, 200.0, 200.0, 0, 0, 0, 0])
    n = int(round(act.motor_time_constant_s / 1e-3))
    for _ in range(n):
        x = pl.step(x, u, 1.0)
    assert x[LAYOUT["motor_torque"]] == pytest.approx(np.full(4, 200 * (1 - math.exp(-1))), rel=2e-3)


def test_sensor_delays_by_whole_control_periods():
    sen = Sensor(replace(RICH.sensors, noise_vx_mps=0.0, noise_vy_mps=0.0, noise_yaw_rate_radps=0.0), 0.01)
    reads = [sen.read(np.full(LAYOUT.size, float(k)))[0] for k in range(6)]
    assert reads == [0, 0, 0, 1, 2, 3]


# ---------------------------------------------------------------------------------------------
# Faults
# ---------------------------------------------------------------------------------------------

def test_fault_parsing_and_errors():
    f = parse_fault("RL:lost@1.5")
    assert (f.wheel, f.kind, f.value, f.time_s) == ("rl", "lost", None, 1.5)
    assert parse_fault("fr:derated:0.5@0").drive_scale == 0.5
    assert parse_fault("rr:stuck:-200@2").value == -200
    assert parse_fault("rl:lost", need_time=False).time_s == 0.0
    for bad, word in [("xx:lost@1", "wheel"), ("rl:broken@1", "kind"), ("rl:derated:1.5@1", "[0, 1]"),
                      ("rl:derated@1", "value"), ("rl:lost@-1", "time"), ("rl:lost", "missing fault time"),
                      ("rl:lost@x", "not a number"), ("rl:stuck:abc@1", "not a number")]:
        with pytest.raises(FaultError, match=word):
            parse_fault(bad)
    with pytest.raises(FaultError, match="whole run"):
        parse_fault("rl:lost@1", need_time=False)
    with pytest.raises(FaultError, match="one fault per wheel"):
        FaultSchedule.parse(["rl:lost@1", "rl:derated:0.5@2"])
    with pytest.raises(ClosedLoopError, match="after the end"):
        from core.closedloop import simulate

        simulate(ClosedLoopScenario(faults=("rl:lost@100",)))
    with pytest.raises(ClosedLoopError, match="causal"):
        ClosedLoopScenario(allocator="causal", faults=("rl:lost@1",))
    # 'derated:0.3' with friction limits scaled an unlimited motor: no effect (found by a user walkthrough)
    with pytest.raises(ClosedLoopError, match=r"fault rr:derated:0.3@1: a derating scales the motor limits, and limits "
                                              r"'friction' has none"):
        ClosedLoopScenario(limits="friction", faults=("rl:lost@1", "rr:derated:0.3@1"))
    ClosedLoopScenario(limits="friction", faults=("rl:lost@1", "rr:stuck:100@1"))


def test_a_fault_after_the_manoeuvre_ends_is_refused_not_ignored():
    """The dlc at 80 km/h ends at 6.30 s: a fault at 9 s (inside the 11.48 s time limit) never acted,
    yet the run was reported completed with the fault in its label (found by a user walkthrough)."""
    from core.closedloop import FaultTimeError, simulate

    with pytest.raises(FaultTimeError, match=r"rl:lost@9 .*reached at 6\.30 s at the reference speed.*never act"):
        simulate(ClosedLoopScenario(faults=("rl:lost@9",)))
    traj = simulate(ClosedLoopScenario(faults=("rl:lost@6.2",), fault_detect_s=0.0))
    assert traj.stats.extra["outcome"] == "completed" and traj.samples["t_s"][-1] >= 6.2
    assert traj.samples["torque_nm"][traj.samples["t_s"] >= 6.2, 2].max() == 0.0


def test_a_lost_motor_gives_no_drive_and_the_told_allocator_avoids_it():
    sched = FaultSchedule.parse(["rl:lost@1.0"], detect_s=0.05)
    pl = RichPlant(SF, PlantSpec())
    x = pl.initial_state(20.0)
    u = np.array([300.0, 300.0, 300.0, 300.0, 0, 0, 0, 0])
    assert np.all(pl.outputs(x, u, 1.0, sched.plant_input(0.99))["torque"] == 300)
    tq = pl.outputs(x, u, 1.0, sched.plant_input(1.0))["torque"]
    assert tq[2] == 0 and np.all(tq[[0, 1, 3]] == 300)
    assert pl.outputs(x, -u, 1.0, sched.plant_input(1.0))["torque"][2] == -300    # the friction brake still works
    alloc = make_allocator("qp12", SF)
    demand = np.array([3000.0, 2000.0, 500.0])
    st = VehicleState(vx_mps=20.0, mu=1.0)
    assert alloc.allocate(demand, st).fx_n[2] > 100
    assert np.array_equal(sched.allocator_limits(1.04, 0.3)[0], np.ones(4))
    alloc.set_wheel_limits(*sched.allocator_limits(1.05, SF.wheel_radius_m))
    a = alloc.allocate(demand, st)
    assert a.fx_n[2] <= 1e-6 and a.status == "exact"
    assert np.allclose(a.achieved, demand, rtol=1e-6)
    stuck = FaultSchedule.parse(["fr:stuck:100@0"])
    assert pl.outputs(x, u, 1.0, stuck.plant_input(0.0))["torque"][1] == pytest.approx(100)
    assert np.all(NO_FAULT == FaultSchedule().plant_input(5.0))



@pytest.mark.parametrize("plant", ["design", "rich"])
def test_a_stuck_motor_holds_its_torque_only_within_the_motors_limits(plant):
    """Four motors 'stuck' at 2000 N m (777 N m / 36 kW motors) drove the dlc at 80 km/h as if healthy,
    the plant giving 2000 N m (148 kW) per wheel and the allocator planning 6667 N of drive per wheel
    (found by a user walkthrough)."""
    v = 80 / 3.6
    pl = RichPlant(SF, load_plant(plant))
    x = pl.initial_state(v)
    omega = v / SF.wheel_radius_m
    t_cap = min(SF.motor_torque_max_nm, SF.motor_power_max_w / omega)     # 486 N m at 80 km/h
    sched = FaultSchedule.parse(["fl:stuck:2000@0", "fr:stuck:-2000@0", "rl:stuck:300@0"])
    u = np.array([2000.0, 2000.0, 300.0, 0.0, 0, 0, 0, 0])
    tq = pl.outputs(x, u, 1.0, sched.plant_input(0.0))["torque"]   # the rich plant's brakes start released
    assert tq[0] == pytest.approx(t_cap) and tq[1] == pytest.approx(-t_cap) and tq[2] == pytest.approx(300.0)
    assert tq[0] * omega <= SF.motor_power_max_w * (1 + 1e-9)
    alloc = make_allocator("qp12", SF)
    alloc.set_wheel_limits(*sched.allocator_limits(0.1, SF.wheel_radius_m))
    a = alloc.allocate(np.array([8000.0, 0.0, 0.0]), VehicleState(vx_mps=v, mu=1.0))
    assert a.fx_n[0] <= t_cap / SF.wheel_radius_m * (1 + 1e-6)
    assert a.fx_n[1] <= -t_cap / SF.wheel_radius_m * (1 - 1e-6)   # held braking, at most the motor's


# ---------------------------------------------------------------------------------------------
# Plant files
# ---------------------------------------------------------------------------------------------

def _rich_dict():
    import tomllib

    from core.plant import PLANTS_DIR

    return tomllib.loads((PLANTS_DIR / "rich.toml").read_text())


@pytest.mark.parametrize("group,key,value,word", [
    ("suspension", "wheel_rate_front_npm", -1.0, "suspension.wheel_rate_front_npm"),
    ("suspension", "damper_rear_nspm", 0.0, "suspension.damper_rear_nspm"),
    ("relaxation", "lateral_m", "x", "relaxation.lateral_m"),
    ("actuators", "steer_rate_radps", math.inf, "actuators.steer_rate_radps"),
    ("sensors", "delay_s", -0.1, "sensors.delay_s"),
    ("vehicle", "mass_kg", -5.0, "vehicle.mass_kg"),
    ("vehicle", "drag_coeff_x", 0.3, "vehicle.drag_coeff_x"),
])
def test_bad_plant_values_name_the_field(group, key, value, word):
    d = _rich_dict()
    d[group][key] = value
    with pytest.raises(PlantError, match=word.replace(".", r"\.")):
        plant_from_dict(d, source="bad.toml")


def test_missing_and_unknown_plant_fields(tmp_path):
    d = _rich_dict()
    del d["suspension"]["roll_inertia_kgm2"]
    with pytest.raises(PlantError, match=r"missing suspension\.roll_inertia_kgm2"):
        plant_from_dict(d)
    d = _rich_dict()
    d["actuators"]["gearbox"] = 3
    with pytest.raises(PlantError, match=r"actuators\.gearbox"):
        plant_from_dict(d)
    bad = tmp_path / "bad.toml"
    bad.write_text("[suspension\n")
    with pytest.raises(PlantError, match="not valid TOML"):
        load_plant(bad)
    with pytest.raises(PlantError, match="unknown plant"):
        load_plant("nosuch")
    with pytest.raises(ClosedLoopError, match="unknown plant"):
        ClosedLoopScenario(plant="nosuch")
    soft = _rich_dict()
    soft["suspension"].update(wheel_rate_front_npm=100.0, wheel_rate_rear_npm=100.0, antiroll_front_nmprad=0.0,
                              antiroll_rear_nmprad=0.0)
    with pytest.raises(PlantError, match="too soft"):
        RichPlant(SF, plant_from_dict(soft))


def test_a_plant_files_name_labels_its_runs_and_must_be_a_string(tmp_path):
    """A plant file's `name` named the plant in the JSON 'plant' field and in its vehicle, but a run's
    label showed the file's stem ('plant p' for p.toml with name = "my car"); `name = 3` was taken
    as the name "3". The name labels the runs now, must be a non-empty string, and the stem is
    the name of a file without one; an unknown key is refused with the allowed ones listed."""
    text = (PLANTS_DIR / "rich.toml").read_text()
    assert '\nname = "rich"\n' in text
    named = tmp_path / "p.toml"
    named.write_text(text.replace('\nname = "rich"\n', '\nname = "my car"\n'))
    assert load_plant(named).name == "my car"
    sc = ClosedLoopScenario(plant=str(named))
    assert sc.label().endswith(" plant my car") and "plant p" not in sc.label()
    assert sc.to_dict()["plant_spec"]["name"] == "my car"
    assert load_plant(named).vehicle_params(SF).name == f"{SF.name}+my car"
    unnamed = tmp_path / "stiff.toml"
    unnamed.write_text(text.replace('\nname = "rich"\n', "\n"))
    assert load_plant(unnamed).name == "stiff" and ClosedLoopScenario(plant=str(unnamed)).label().endswith(" plant stiff")
    assert ClosedLoopScenario(plant="rich").label().endswith(" plant rich")
    for value in ("3", "true", '""', '"  "', "[1]"):
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace('\nname = "rich"\n', f"\nname = {value}\n"))
        with pytest.raises(PlantError, match=r"^bad\.toml: name must be a non-empty string, got "):
            load_plant(bad)
    bad.write_text(re.sub(r"\ndescription = .*\n", "\ndescription = 7\n", text))
    with pytest.raises(PlantError, match=r"^bad\.toml: description must be a string, got 7$"):
        load_plant(bad)
    bad.write_text(text.replace('\nname = "rich"\n', '\nname = "rich"\ncolour = "red"\n'))
    with pytest.raises(PlantError, match=r"^bad\.toml: unknown plant table or key 'colour' \(allowed: name, description, "
                                         r"suspension, relaxation, actuators, sensors, vehicle\)$"):
        load_plant(bad)
    with pytest.raises(PlantError, match="name must be a non-empty string"):
        PlantSpec(name="")


def test_switching_a_table_off():
    d = _rich_dict()
    for g in ("suspension", "relaxation", "actuators", "sensors"):
        d[g]["enabled"] = False
    d["vehicle"] = {}
    assert plant_from_dict(d).is_design
    assert not RICH.is_design and RICH.vehicle_params(SF).mass_kg == 1160.0


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------

def test_driver_steers_towards_the_path_and_holds_speed():
    track = load_track("l90")
    drv = PathFollowingDriver(track, SpeedProfile.constant(20.0), SF)
    p0 = track.at(0.0)
    x0, y0, h0 = float(p0["x_m"]), float(p0["y_m"]), float(p0["heading_rad"])
    on = drv.update(x0, y0, h0, 20.0, 0.0, 0.01)
    assert abs(on.steer_rad[0]) < 1e-6 and np.all(on.steer_rad[2:] == 0)
    left = drv.update(x0 - math.sin(h0), y0 + math.cos(h0), h0, 20.0, 0.0, 0.01)   # 1 m left of the line
    assert left.steer_rad[0] < 0 and left.steer_rad[0] == left.steer_rad[1]
    slow = drv.update(x0, y0, h0, 15.0, 0.0, 0.01)
    assert np.all(slow.torque_nm > 0) and slow.torque_nm[0] == slow.torque_nm[2]


def test_the_plant_files_roll_gradient_comment_matches_the_derived_values():
    """rich.toml said 'the roll gradient is about 1.9 deg/g' while docs/closedloop.md derives 2.27 deg/g
    from the file: 1.9 is Table A1's car, the plant's own car (+60 kg, CoG 30 mm higher) gives 2.27
    (found by a user walkthrough)."""
    import math
    import re

    from core.plant import PLANTS_DIR, load_plant

    def gradient(car, derived):
        return math.degrees(car.mass_kg * derived["e_roll_m"] * car.gravity_mps2 / derived["k_roll_eff"])

    rich = RichPlant(SF, load_plant("rich"))
    table_a1 = gradient(SF, load_plant("rich").suspension.derived(SF))
    text = (PLANTS_DIR / "rich.toml").read_text()
    m = re.search(r"roll gradient is about ([\d.]+) deg/g on Table A1's car and ([\d.]+) deg/g", text)
    assert m, "rich.toml no longer quotes both roll gradients"
    assert float(m.group(1)) == pytest.approx(table_a1, abs=0.05)
    assert float(m.group(2)) == pytest.approx(gradient(rich.params, rich.susp), abs=0.05)


def test_the_rich_plant_changes_any_controller_vehicle_as_it_changes_safety2014():
    """The rich plant's [vehicle] values are safety2014's changed (+60 kg, ...). Taken as they
    were, a followed mintime2014 run's plant had I_z 1046 kg m^2 against the controller's 1800 and
    the CoG at 0.40 m against 0.54 m (found by a user walkthrough); they are now scaled by their
    ratio to safety2014's, and on safety2014 itself exactly the file's values."""
    spec = load_plant("rich")
    assert spec.vehicle_written_for == "safety2014"
    safety, mintime = load_vehicle("safety2014"), load_vehicle("mintime2014")
    on_safety = spec.vehicle_params(safety)
    for k, v in spec.vehicle:
        assert getattr(on_safety, k) == v, k  # as written
    on_mintime = spec.vehicle_params(mintime)
    for k, v in spec.vehicle:
        ratio = v / getattr(safety, k)
        assert getattr(on_mintime, k) == pytest.approx(ratio * getattr(mintime, k), rel=1e-12), k
    assert on_mintime.mass_kg > mintime.mass_kg and on_mintime.yaw_inertia_kgm2 > mintime.yaw_inertia_kgm2
    assert on_mintime.cog_height_m > mintime.cog_height_m
    # a plant file without written_for takes its values as they are, on any vehicle
    plain = plant_from_dict({"vehicle": {"mass_kg": 1160.0}})
    assert plain.vehicle_written_for is None and plain.vehicle_params(mintime).mass_kg == 1160.0
    assert "vehicle_written_for" not in plain.to_dict()  # (its runs' hashes unchanged)
    with pytest.raises(PlantError, match="vehicle.written_for must name a vehicle preset .* got 'warp'"):
        plant_from_dict({"vehicle": {"written_for": "warp", "mass_kg": 1160.0}}, source="p.toml")
