"""Vehicle parameters: presets against both papers' Table A1, validation, TOML round trips."""
from __future__ import annotations

import math
import re

import pytest

from core.params import ParameterError, VehicleParams, load_vehicle, vehicle_from_dict, vehicle_presets

# mintime-4wim Table A1 (areas printed in m, m^2 meant; D is mu_max).
MINTIME_A1 = {
    "mass_kg": 1100.0,
    "yaw_inertia_kgm2": 1800.0,
    "cog_to_front_m": 1.2,
    "cog_to_rear_m": 1.3,
    "cog_height_m": 0.54,
    "track_width_m": 1.6,
    "rolling_resistance": 0.013,
    "drag_coeff_x": 0.35,
    "drag_coeff_y": 3.0,
    "frontal_area_m2": 1.8,
    "lateral_area_m2": 2.7,
    "air_density_kgm3": 1.206,
    "wheel_radius_m": 0.3,
    "tyre_b": 7.0,
    "tyre_c": 1.6,
    "mu_max": 1.0,
    "max_steer_rad": math.radians(35.0),
}

# safety-allocation Table A1 (CarSim B-class sports car), plus 36 kW / 777 Nm per motor.
SAFETY_A1 = {
    "mass_kg": 1100.0,
    "yaw_inertia_kgm2": 996.0,
    "cog_to_front_m": 1.2,
    "cog_to_rear_m": 1.3,
    "cog_height_m": 0.37,
    "track_width_m": 1.5,
    "rolling_resistance": 0.004,
    "drag_coeff_x": 0.35,
    "drag_coeff_y": 0.7,
    "frontal_area_m2": 1.6,
    "lateral_area_m2": 1.6,
    "air_density_kgm3": 1.206,
    "wheel_radius_m": 0.3,
    "tyre_b": 7.0,
    "tyre_c": 1.6,
    "mu_max": 1.0,
    "motor_power_max_w": 36_000.0,
    "motor_torque_max_nm": 777.0,
}


def test_presets_listed():
    assert {"mintime2014", "safety2014"} <= set(vehicle_presets())


@pytest.mark.parametrize("name, table", [("mintime2014", MINTIME_A1), ("safety2014", SAFETY_A1)])
def test_preset_matches_table_a1(name, table):
    p = load_vehicle(name)
    assert p.name == name
    for key, value in table.items():
        assert getattr(p, key) == pytest.approx(value, rel=1e-12), key


def test_safety_preset_controller_gains():
    g = load_vehicle("safety2014").controller
    assert g.k_a == (2.9, 4.9, 2.6)
    assert g.k_eta == (2.2, 0.7, 3.1)
    assert g.epsilon == (1.7, 1.1, 0.14)
    assert g.q_weights == (1.0, 1.0, 5.0)


def test_derived_quantities_mintime():
    p = load_vehicle("mintime2014")
    assert p.wheelbase_m == pytest.approx(2.5)
    # nu_x = rho/2 C_x A_x = 0.603 * 0.35 * 1.8 = 0.379890 kg/m; nu_y = 0.603 * 3 * 2.7 = 4.884300 kg/m
    assert p.aero_x == pytest.approx(0.37989, rel=1e-12)
    assert p.aero_y == pytest.approx(4.8843, rel=1e-12)
    # F_z^0 = m g / (2 (a + b)) [b b a a] = 10791 / 5 * [1.3 1.3 1.2 1.2]
    assert p.static_loads_n == pytest.approx((2805.66, 2805.66, 2589.84, 2589.84), rel=1e-12)


def test_params_are_frozen():
    p = load_vehicle("mintime2014")
    with pytest.raises(dataclasses_frozen_error()):
        p.mass_kg = 1.0  # type: ignore[misc]


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


# --- invalid values -------------------------------------------------------------------------
BAD_VALUES = [
    ("mass_kg", 0.0),
    ("mass_kg", -1100.0),
    ("yaw_inertia_kgm2", 0.0),
    ("yaw_inertia_kgm2", -5.0),
    ("cog_to_front_m", 0.0),
    ("cog_to_rear_m", -1.3),
    ("cog_height_m", -0.1),
    ("track_width_m", 0.0),
    ("wheel_radius_m", 0.0),
    ("wheel_radius_m", -0.3),
    ("wheel_inertia_kgm2", 0.0),
    ("mu_max", 0.0),
    ("mu_max", -0.5),
    ("mu_max", 2.0001),
    ("mu_max", float("nan")),
    ("mass_kg", float("inf")),
    ("mass_kg", "heavy"),
    ("mass_kg", True),
    ("rolling_resistance", -0.01),
    ("max_steer_rad", math.pi / 2),
]


@pytest.mark.parametrize("field, value", BAD_VALUES)
def test_invalid_value_names_field(field, value):
    with pytest.raises(ParameterError, match=field):
        VehicleParams(**{field: value})
    with pytest.raises(ParameterError, match=field):
        vehicle_from_dict({field: value}, source="user.toml")


def test_mu_upper_bound_inclusive():
    assert VehicleParams(mu_max=2.0).mu_max == 2.0


def test_parameter_error_is_value_error():
    assert issubclass(ParameterError, ValueError)


def test_unknown_key_named():
    with pytest.raises(ParameterError, match="mass_lb"):
        vehicle_from_dict({"mass_lb": 2400.0})


def test_unknown_controller_key_named():
    with pytest.raises(ParameterError, match="k_zeta"):
        vehicle_from_dict({"controller": {"k_zeta": [1, 2, 3]}})


@pytest.mark.parametrize("value", [3.0, "123", [1.0, 2.0], [1.0, -2.0, 3.0], ["a", "b", "c"], [True, 1.0, 1.0]])
def test_bad_controller_gain_names_field(value):
    with pytest.raises(ParameterError, match="k_a"):
        vehicle_from_dict({"controller": {"k_a": value}})


def test_max_steer_deg_converted():
    assert vehicle_from_dict({"max_steer_deg": 30.0}).max_steer_rad == pytest.approx(math.pi / 6)


@pytest.mark.parametrize("deg", [179.0, 90.0, -5.0, 0.0])
def test_a_bad_max_steer_deg_is_named_in_degrees(deg):
    """max_steer_deg = 179 read 'max_steer_rad must be below pi/2, got 3.12413936106985': a field the
    file does not have, in units it did not use (found by a user walkthrough)."""
    with pytest.raises(ParameterError, match=rf"car.toml: max_steer_deg must be positive and below 90 \(degrees\), "
                                             rf"got {deg!r}"):
        vehicle_from_dict({"base": "safety2014", "max_steer_deg": deg}, source="car.toml")


def test_roll_split_balance():
    # Safety eq (9): (l2 k_f + l1 k_r) / (l1 + l2) = 1 is required; with l1 = 1.2, l2 = 1.3:
    # k_f = 1.2 gives k_r = (2.5 - 1.3 * 1.2) / 1.2 = 0.94 / 1.2 = 0.78333...
    ok = VehicleParams(roll_split_front=1.2, roll_split_rear=0.94 / 1.2)
    assert ok.roll_split_rear == pytest.approx(0.783333333333)
    for kf, kr in [(1.2, 1.0), (1.0, 0.9), (0.5, 0.5), (2.0, 2.0)]:
        with pytest.raises(ParameterError, match="roll_split"):
            VehicleParams(roll_split_front=kf, roll_split_rear=kr)
    with pytest.raises(ParameterError, match="roll_split"):
        VehicleParams(roll_split_front=-1.0, roll_split_rear=1.0)


def test_replace_revalidates():
    p = load_vehicle("mintime2014")
    assert p.replace(mass_kg=1200.0).mass_kg == 1200.0
    with pytest.raises(ParameterError, match="mass_kg"):
        p.replace(mass_kg=-1.0)


# --- files ----------------------------------------------------------------------------------
def _to_toml(d: dict) -> str:
    """A minimal TOML writer for the flat parameter mapping (no tomli_w dependency)."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, (list, tuple)):
            lines.append(f"{k} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            lines.append(f"{k} = {float(v)!r}")
    for name, t in tables:
        lines.append(f"\n[{name}]")
        lines.extend(f"{k} = [{', '.join(repr(float(x)) for x in v)}]" if isinstance(v, (list, tuple))
                     else f"{k} = {float(v)!r}" for k, v in t.items())
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("preset", ["mintime2014", "safety2014"])
def test_user_toml_round_trip(tmp_path, preset):
    p = load_vehicle(preset).replace(name="mine", mass_kg=1234.5, mu_max=0.6)
    f = tmp_path / "mine.toml"
    f.write_text(_to_toml(p.to_dict()))
    q = load_vehicle(f)
    assert q == p
    assert load_vehicle(str(f)) == p


def test_user_toml_with_degrees(tmp_path):
    f = tmp_path / "car.toml"
    f.write_text('base = "mintime2014"\nname = "car"\nmass_kg = 900\nmax_steer_deg = 30\n')
    p = load_vehicle(f)
    assert p.mass_kg == 900.0 and p.max_steer_rad == pytest.approx(math.radians(30))


def test_bad_toml(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("mass_kg = = 3\n[unterminated\n")
    with pytest.raises(ParameterError, match="TOML"):
        load_vehicle(f)


def test_bad_value_in_file_names_file_and_field(tmp_path):
    f = tmp_path / "neg.toml"
    f.write_text("wheel_radius_m = -0.3\n")
    with pytest.raises(ParameterError, match=r"neg\.toml.*wheel_radius_m"):
        load_vehicle(f)


def test_unknown_key_in_file(tmp_path):
    f = tmp_path / "typo.toml"
    f.write_text("mass_kgs = 1100\n")
    with pytest.raises(ParameterError, match="mass_kgs"):
        load_vehicle(f)


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_vehicle(tmp_path / "nowhere.toml")


def test_unknown_preset():
    with pytest.raises(ParameterError, match="no-such-car") as exc:
        load_vehicle("no-such-car")
    assert "mintime2014" in str(exc.value)


def test_steer_given_twice_rejected():
    with pytest.raises(ParameterError, match="max_steer_deg"):
        vehicle_from_dict({"max_steer_deg": 30.0, "max_steer_rad": 0.5})


def test_incomplete_vehicle_file_lists_what_is_missing(tmp_path):
    """An empty file, or one with only mass_kg, used to run on defaults for everything else (#15)."""
    for text in ("", "mass_kg = 900\n"):
        f = tmp_path / "part.toml"
        f.write_text(text)
        with pytest.raises(ParameterError, match=r"part\.toml: incomplete vehicle, missing .*yaw_inertia_kgm2") as ei:
            load_vehicle(f)
        assert "base = " in str(ei.value) and ("mass_kg," in str(ei.value)) == (text == "")


def test_vehicle_file_with_a_base_changes_only_what_it_gives(tmp_path):
    f = tmp_path / "heavy.toml"
    f.write_text('base = "safety2014"\nmass_kg = 1500\n')
    p, base = load_vehicle(f), load_vehicle("safety2014")
    assert p.mass_kg == 1500.0 and p.name == "heavy"
    assert p.replace(mass_kg=base.mass_kg, name=base.name) == base
    for bad in ('base = "nowhere"\n', "base = 3\n", 'base = "safety2014.toml"\n'):
        f.write_text(bad)
        with pytest.raises(ParameterError, match="base must name a preset"):
            load_vehicle(f)


def test_directory_as_vehicle_file(tmp_path):
    (tmp_path / "car.toml").mkdir()
    with pytest.raises(ParameterError, match="is a directory"):
        load_vehicle(tmp_path / "car.toml")


def test_an_unknown_preset_with_no_presets_names_the_folder(monkeypatch, tmp_path):
    """TORQUELAB_ASSETS naming a folder without vehicles/ said "unknown vehicle 'mintime2014'; presets:"
    and nothing more (found by a user walkthrough)."""
    import core.params as params

    monkeypatch.setattr(params, "VEHICLES_DIR", tmp_path / "vehicles")
    with pytest.raises(ParameterError, match=rf"unknown vehicle 'mintime2014'; presets: none in {tmp_path}/vehicles$"):
        params.load_vehicle("mintime2014")


@pytest.mark.parametrize("name", [5, 1.5, True, ["a"]])
def test_a_vehicle_name_that_is_not_a_string_is_refused(name):
    """`name = 5` in a vehicle file was accepted as the vehicle's name (found by a user walkthrough)."""
    with pytest.raises(ParameterError, match=rf"car.toml: name must be a string, got {re.escape(repr(name))}"):
        vehicle_from_dict({"base": "safety2014", "name": name}, source="car.toml")
