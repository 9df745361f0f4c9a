"""The one validation helper (core.validation) and the places that use it: bool is never a number."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from core.closedloop import ClosedLoopError, ClosedLoopScenario
from core.control import ReferenceOptions
from core.control.sliding import ControlError
from core.mintime import MinTimeError, Scenario
from core.params import ParameterError, VehicleParams
from core.track import TrackError, load_track, make_corner
from core.validation import check_nonnegative, check_number, check_positive, is_number, is_positive


def test_numbers_and_not_numbers():
    for v in (1, 2.5, -3, np.float64(0.5), np.int64(4), np.float32(1.0)):
        assert is_number(v)
    for v in (True, False, np.bool_(True), math.nan, math.inf, -math.inf, "1", None, [1.0], 1 + 0j):
        assert not is_number(v)
    assert is_positive(1e-12) and not is_positive(0.0) and not is_positive(True)


def test_checks_raise_the_callers_error_with_the_field_name():
    assert check_positive(np.int64(3), "ds_m", MinTimeError) == 3.0
    with pytest.raises(MinTimeError, match=r"^ds_m must be a positive number, got True$"):
        check_positive(True, "ds_m", MinTimeError)
    with pytest.raises(TrackError, match=r"^x: width_m must be a positive number of metres, got 0$"):
        check_positive(0, "x: width_m", TrackError, unit="metres")
    assert check_nonnegative(0.0, "straight_m") == 0.0
    with pytest.raises(ValueError, match="straight_m must be a number >= 0, got nan"):
        check_nonnegative(math.nan, "straight_m")
    with pytest.raises(ValueError, match="mu must be a number in"):
        check_number(2.5, "mu", hi=2.0, what="a number in (0, 2]")


def test_an_integer_beyond_the_float_range_is_not_a_number(tmp_path):
    """float(10**400) raises OverflowError: is_number raised it (a traceback from a vehicle file with a
    400-digit mass) instead of saying no; the message shows the value cut short, on one line."""
    from core.params import load_vehicle

    huge = 10**400
    assert not is_number(huge) and not is_number(-huge) and is_number(10**300)
    cut = re.escape(f"got 1{'0' * 23}...0000 (401 characters)")
    with pytest.raises(ParameterError, match=rf"^mass_kg must be a finite number, {cut}$"):
        VehicleParams(mass_kg=huge)
    f = tmp_path / "big.toml"
    f.write_text(f'base = "mintime2014"\nmass_kg = {huge}\n')
    with pytest.raises(ParameterError, match=rf"^big\.toml: mass_kg must be a finite number, {cut}$"):
        load_vehicle(f)


@pytest.mark.parametrize("make, error", [
    (lambda: ReferenceOptions(lookahead_time_s=True), ControlError),     # accepted True as 1 s before
    (lambda: load_track("hairpin", ds_m=True), TrackError),               # accepted True as 1 m before
    (lambda: make_corner(90.0, straight_m=True), TrackError),
    (lambda: Scenario(track="hairpin", ds_m=True), MinTimeError),
    (lambda: ClosedLoopScenario(speed_kmh=True), ClosedLoopError),
    (lambda: VehicleParams(mass_kg=True), ParameterError),
])
def test_a_bool_is_refused_where_a_quantity_belongs(make, error):
    with pytest.raises(error, match="True"):
        make()
