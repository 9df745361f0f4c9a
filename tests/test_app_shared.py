"""One copy each: the run's vehicle (Trajectory.vehicle), the speed colour map and yaw quaternion
shared by the dashboard and the recording (app.visual)."""
from __future__ import annotations

import dataclasses

import numpy as np
from helpers import circle_run

from app import recording, scene, visual
from core.params import VehicleParams, load_vehicle


def _with_vehicle(traj, vehicle):
    return dataclasses.replace(traj, scenario={**traj.scenario, "vehicle": vehicle})


def test_trajectory_vehicle_from_a_preset_a_dict_or_nothing():
    base = circle_run()
    assert _with_vehicle(base, "safety2014").vehicle() == load_vehicle("safety2014")
    heavy = load_vehicle("mintime2014").replace(mass_kg=1500.0)
    d = heavy.to_dict()
    assert _with_vehicle(base, d).vehicle() == heavy  # the dict a scenario stores round-trips
    assert _with_vehicle(base, {**d, "from_a_future_version": 1.0}).vehicle() == heavy
    fallback = VehicleParams().replace(mass_kg=999.0)
    assert _with_vehicle(base, {"mass_kg": -5.0}).vehicle(default=fallback) == fallback  # invalid: the default
    assert _with_vehicle(base, "no-such-preset").vehicle() == VehicleParams()
    assert _with_vehicle(base, None).vehicle() == VehicleParams()


def test_dashboard_and_recording_share_the_colour_map_and_quaternion():
    assert recording.speed_colors is scene.speed_colors is visual.speed_colors
    c = visual.speed_colors(np.array([0.0, 5.0, 10.0, np.nan]))
    np.testing.assert_array_equal(c[0], visual.TURBO[0])
    np.testing.assert_array_equal(c[2], visual.TURBO[-1])
    np.testing.assert_array_equal(c[3], visual.TURBO[0])  # not finite: the slowest colour
    a = np.array([0.0, 0.4, -2.0])
    wxyz, xyzw = visual.quat_z(a), visual.quat_z(a, order="xyzw")
    np.testing.assert_allclose(np.roll(wxyz, -1, axis=-1), xyzw)
    np.testing.assert_allclose(wxyz[:, 0], np.cos(a / 2))
    np.testing.assert_allclose(wxyz[:, 3], np.sin(a / 2))
