"""Closed-loop outcomes are honest (issue #15, Deliver 2): impossible references are refused,
cone hits and the cone margin agree, and ``ok`` agrees with the exit status."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.closedloop import ClosedLoopLimitError, ClosedLoopScenario, check_reference, dlc_check, top_speed_mps
from core.params import load_vehicle

ROOT = Path(__file__).resolve().parent.parent


def test_top_speed_balances_power_and_drag():
    p = load_vehicle("safety2014")
    v = top_speed_mps(p, "motors", 1.0)
    mg = p.mass_kg * p.gravity_mps2
    # at the top speed the four motors' power is used up by rolling resistance and drag
    assert 4 * p.motor_power_max_w == pytest.approx(v * (p.rolling_resistance * mg + p.aero_x * v * v), rel=1e-6)
    # friction limits only: the tyres' mu m g against the same resistance
    vf = top_speed_mps(p, "friction", 0.35)
    assert 0.35 * mg == pytest.approx(p.rolling_resistance * mg + p.aero_x * vf * vf, rel=1e-6)


@pytest.mark.parametrize("kw, needle", [
    ({"speed_kmh": 2000.0}, "top speed"),
    ({"speed_kmh": 1e6}, "top speed"),
    ({"speed_kmh": 400.0, "limits": "friction", "mu_true": 0.35}, "top speed"),
    ({"track": "l90", "speed_profile": "point-mass", "accel_max_g": 1e9, "speed_kmh": 100.0}, "mu_estimate"),
    ({"initial_speed_kmh": 900.0}, "top speed"),
    # the dlc at 0.5 km/h ran at 0.7 km/h and crossed 71 cones (found by a user walkthrough)
    ({"speed_kmh": 0.5}, r"reference speed 0\.5 km/h is below the closed loop's lowest, 5 km/h"),
    ({"speed_kmh": 4.9}, "below the closed loop's lowest"),
    ({"initial_speed_kmh": 1.0}, "1 km/h is below"),
])
def test_impossible_references_are_refused(kw, needle):
    with pytest.raises(ClosedLoopLimitError, match=needle):
        check_reference(ClosedLoopScenario(**kw))


def test_the_lowest_reference_speed_is_accepted():
    check_reference(ClosedLoopScenario(speed_kmh=5.0))


def test_the_papers_wrong_estimate_run_is_not_refused():
    """60 km/h on mu 0.35 with the estimate 1.0 is a real experiment (it fails by its outcome)."""
    check_reference(ClosedLoopScenario(speed_kmh=60.0, mu_true=0.35, mu_estimate=1.0))


def test_a_fast_car_cannot_jump_over_cones():
    """At 2000 km/h a 10 ms sample is 5.6 m apart, longer than the car: straight through the side
    lane still hits its cones, at the same count as finely sampled."""
    fine = np.linspace(0.0, 140.0, 2801)
    coarse = fine[::112]
    for x in (fine, coarse):
        chk = dlc_check(x, np.full_like(x, 3.0), np.zeros_like(x), 2.0, 2.0, 1.8)
        assert chk["cone_hits"] > 0 and chk["margin_m"] < 0
    a = dlc_check(fine, np.full_like(fine, 3.0), 0 * fine, 2.0, 2.0, 1.8)
    b = dlc_check(coarse, np.full_like(coarse, 3.0), 0 * coarse, 2.0, 2.0, 1.8)
    assert a["cone_hits"] == b["cone_hits"] and a["margin_m"] == pytest.approx(b["margin_m"], abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-4.0, 6.0), st.floats(-0.6, 0.6)), min_size=2, max_size=8),
       st.integers(5, 400))
def test_cone_hits_and_margin_always_agree(knots, n):
    """Any path, any sampling: hits > 0 exactly when the margin is negative."""
    xk = np.linspace(-5.0, 145.0, len(knots))
    x = np.linspace(-5.0, 145.0, n)
    y = np.interp(x, xk, [k[0] for k in knots])
    psi = np.interp(x, xk, [k[1] for k in knots])
    chk = dlc_check(x, y, psi, 2.0, 2.0, 1.8)
    assert (chk["cone_hits"] > 0) == (chk["margin_m"] < 0), chk["margin_m"]
    assert math.isfinite(chk["margin_m"])


def _simulate(*argv):
    r = subprocess.run([sys.executable, "-m", "app.cli", "simulate", *argv, "--json"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    return r, json.loads(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else None


@pytest.mark.parametrize("argv", [
    ("--speed-kmh", "2000"),
    ("--track", "l90", "--speed-profile", "point-mass", "--accel-max-g", "1e9"),
])
def test_cli_refuses_impossible_references_with_exit_2(argv):
    r, _doc = _simulate(*argv)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("torquelab simulate: error:")


@pytest.mark.slow
def test_cli_run_with_cone_hits_is_not_ok():
    r, doc = _simulate("--speed-kmh", "250", "--limits", "friction")
    assert r.returncode == 1 and doc["ok"] is False and doc["cone_hits"] > 0 and doc["min_cone_margin_m"] < 0
    assert "cones hit" in doc["error"] and "torquelab: error:" in r.stderr
