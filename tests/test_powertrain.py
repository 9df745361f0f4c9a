"""Powertrain configurations (mintime eq 12a, Remark 5.1; safety section 2.5) and limit sets."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from core.params import load_vehicle
from core.powertrain import LIMIT_SETS, POWERTRAINS, PowertrainError, get_powertrain, limit_set

MT = load_vehicle("mintime2014")
SF = load_vehicle("safety2014")


def _a(x):
    return np.asarray(x, dtype=float).ravel()


def test_all_four_configurations_exist():
    assert set(POWERTRAINS) == {"4wim-2ws", "4wim-4ws", "axle-diff", "4wim-4ws-indep"}
    assert set(LIMIT_SETS) == {"friction", "motors"}


@pytest.mark.parametrize(
    "name, n_torque, n_steer, steer_in, steer_out",
    [
        ("4wim-2ws", 4, 1, [0.1], [0.1, 0.1, 0.0, 0.0]),  # mintime eq (12a)
        ("4wim-4ws", 4, 2, [0.1, -0.05], [0.1, 0.1, -0.05, -0.05]),
        ("axle-diff", 2, 1, [0.2], [0.2, 0.2, 0.0, 0.0]),
        ("4wim-4ws-indep", 4, 4, [0.1, 0.2, -0.1, -0.3], [0.1, 0.2, -0.1, -0.3]),  # safety section 2
    ],
)
def test_maps(name, n_torque, n_steer, steer_in, steer_out):
    pt = get_powertrain(name)
    assert pt.name == name and pt.n_torque == n_torque and pt.n_steer == n_steer
    np.testing.assert_array_equal(_a(pt.wheel_steers(steer_in)), steer_out)
    np.testing.assert_array_equal(_a(pt.wheel_steers(np.array(steer_in))), steer_out)
    if n_torque == 4:
        t = [100.0, -200.0, 300.0, -400.0]
        np.testing.assert_array_equal(_a(pt.wheel_torques(t)), t)
        assert not pt.equal_axle_torques


def test_axle_diff_equal_torques_and_total():
    """An open differential splits each axle motor's torque equally: T_1l = T_1r, T_2l = T_2r."""
    pt = get_powertrain("axle-diff")
    assert pt.equal_axle_torques
    rng = np.random.default_rng(30)
    for _ in range(100):
        u = rng.uniform(-1500, 1500, 2)
        t = _a(pt.wheel_torques(u))
        assert t[0] == t[1] and t[2] == t[3]
        assert t[0] + t[1] == pytest.approx(u[0]) and t[2] + t[3] == pytest.approx(u[1])


def test_maps_on_symbols():
    """The maps work on CasADi symbols (the optimiser uses them) and agree with the numeric call."""
    for _name, pt in POWERTRAINS.items():
        ut, us = ca.SX.sym("ut", pt.n_torque), ca.SX.sym("us", pt.n_steer)
        f = ca.Function("f", [ut, us], [pt.wheel_torques(ut), pt.wheel_steers(us)])
        vt, vs = np.arange(1.0, pt.n_torque + 1) * 100, np.arange(1.0, pt.n_steer + 1) * 0.1
        t, s = f(vt, vs)
        np.testing.assert_array_equal(_a(t), _a(pt.wheel_torques(vt)))
        np.testing.assert_array_equal(_a(s), _a(pt.wheel_steers(vs)))
        assert t.shape == (4, 1) and s.shape == (4, 1)
        # The Jacobian shows the structure: d T / d u.
        jac = np.asarray(ca.evalf(ca.jacobian(pt.wheel_torques(ut), ut)), dtype=float)
        if pt.n_torque == 4:
            np.testing.assert_array_equal(jac, np.eye(4))
        else:
            np.testing.assert_array_equal(jac, [[0.5, 0], [0.5, 0], [0, 0.5], [0, 0.5]])


def test_unknown_powertrain():
    with pytest.raises(PowertrainError, match="4wd-magic") as exc:
        get_powertrain("4wd-magic")
    assert "4wim-2ws" in str(exc.value)
    assert issubclass(PowertrainError, ValueError)


def test_unknown_limit_set():
    with pytest.raises(PowertrainError, match="turbo"):
        limit_set("turbo", MT)


@pytest.mark.parametrize("params", [MT, SF], ids=["mintime2014", "safety2014"])
def test_limit_sets(params):
    fr = limit_set("friction", params)
    assert fr.name == "friction" and not fr.limited
    assert fr.torque_max_nm is None and fr.power_max_w is None
    mo = limit_set("motors", params)
    # safety Table A1: 777 N m and 36 kW per in-wheel motor.
    assert mo.limited and mo.torque_max_nm == 777.0 and mo.power_max_w == 36_000.0


def test_motor_limits_per_motor():
    mo = limit_set("motors", SF)
    for name in ("4wim-2ws", "4wim-4ws", "4wim-4ws-indep"):
        lim = get_powertrain(name).motor_limits(mo)
        assert lim.torque_max_nm == 777.0 and lim.power_max_w == 36_000.0
    axle = get_powertrain("axle-diff").motor_limits(mo)
    # An axle motor replaces two in-wheel motors: 1554 N m, 72 kW; the installed totals agree.
    assert axle.torque_max_nm == 2 * 777.0 and axle.power_max_w == 2 * 36_000.0
    for name, pt in POWERTRAINS.items():
        lim = pt.motor_limits(mo)
        assert pt.n_torque * lim.torque_max_nm == 4 * 777.0, name
        assert pt.n_torque * lim.power_max_w == 4 * 36_000.0, name
    # Friction-only stays unlimited for every configuration.
    for pt in POWERTRAINS.values():
        assert not pt.motor_limits(limit_set("friction", SF)).limited


def test_motor_limits_follow_params():
    p = SF.replace(motor_torque_max_nm=500.0, motor_power_max_w=20_000.0)
    lim = limit_set("motors", p)
    assert lim.torque_max_nm == 500.0 and lim.power_max_w == 20_000.0
    axle = get_powertrain("axle-diff").motor_limits(lim)
    assert axle.torque_max_nm == 1000.0 and axle.power_max_w == 40_000.0
