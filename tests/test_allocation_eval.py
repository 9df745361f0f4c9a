"""The Norisring evaluation pipeline (safety paper section 5.6) and the allocation-bench command.

Fast tests on the quasi-steady point-mass reference; one slow test on the minimum-time lap pins the
paper's numbers with stated tolerances.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.allocation import make_allocator
from core.params import load_vehicle
from core.study.allocation_norisring import PAPER_DRIVE_BOUND, evaluate, lap_reference, make_case, summarize
from core.vehicle import VehicleModel

P = load_vehicle("safety2014")
MG = P.mass_kg * P.gravity_mps2


@pytest.fixture(scope="module")
def pm_ref():
    return lap_reference(P, source="pointmass")


def test_pointmass_reference_is_consistent(pm_ref):
    """F* - R(v) = m a with a = (v dv/ds, v^2 kappa); the tyre force never exceeds mu m g by more than
    the discretisation, and the lap closes (periodic speed)."""
    r = pm_ref
    assert r.n_samples > 500 and r.case == "limit"
    vm = VehicleModel(P)
    res = np.asarray(vm.resistance.map(r.n_samples)(r.vx_mps.reshape(1, -1), r.vy_mps.reshape(1, -1))).T
    inertial = r.fstar[:, :2] - res[:, :2]
    np.testing.assert_allclose(inertial[:, 1], P.mass_kg * r.vx_mps * r.yaw_rate_radps, rtol=1e-12)
    assert np.max(np.hypot(r.fstar[:, 0], r.fstar[:, 1])) < 1.1 * MG
    assert np.max(np.hypot(r.fstar[:, 0], r.fstar[:, 1])) > 0.95 * MG       # it is a limit lap


def test_cases(pm_ref):
    """normal: same path at speed k v with accelerations k^2 a, peak exactly 0.5 g; unfeasible: 1.5 F*."""
    nrm = make_case(pm_ref, "normal", P)
    vm = VehicleModel(P)
    res = np.asarray(vm.resistance.map(nrm.n_samples)(nrm.vx_mps.reshape(1, -1), nrm.vy_mps.reshape(1, -1))).T
    a = (nrm.fstar[:, :2] - res[:, :2]) / P.mass_kg
    assert np.max(np.hypot(a[:, 0], a[:, 1])) == pytest.approx(0.5 * P.gravity_mps2, rel=1e-9)
    k = nrm.info["speed_scale"]
    np.testing.assert_allclose(nrm.vx_mps, k * pm_ref.vx_mps)
    np.testing.assert_allclose(nrm.yaw_rate_radps, k * pm_ref.yaw_rate_radps)
    unf = make_case(pm_ref, "unfeasible", P)
    np.testing.assert_allclose(unf.fstar, 1.5 * pm_ref.fstar)
    assert make_case(pm_ref, "limit", P) is pm_ref
    with pytest.raises(ValueError):
        make_case(pm_ref, "wet", P)


def test_summary_normalisation():
    fstar = np.array([[1000.0, -2000.0, 100.0], [500.0, 4000.0, -300.0]])
    residual = np.array([[10.0, 0.0, 3.0], [-20.0, 40.0, 0.0]])
    s = summarize(fstar, residual, np.array([1e-5, 3e-5]), ["exact", "saturated"], P)
    assert s["max_error"] == pytest.approx({"fx": 2.0, "fy": 1.0, "mz": 1.0})
    assert s["mean_error"]["fx"] == pytest.approx(1.5)
    assert s["max_error_mg"]["fy"] == pytest.approx(100 * 40.0 / MG)
    assert s["solve_us_median"] == pytest.approx(20.0)


def test_normal_driving_has_zero_error(pm_ref):
    """Below 0.5 g every allocator meets every sampled demand (paper: zero error in normal driving)."""
    nrm = make_case(pm_ref, "normal", P)
    idx = np.arange(0, nrm.n_samples, 7)
    for name in ("pinv-qp", "qp6", "qp12", "socp", "causal"):
        alloc = make_allocator(name, P)
        worst = max(np.abs(alloc.allocate(nrm.fstar[i], nrm.state(i), invert=False).residual).max() for i in idx)
        assert worst < 1e-3, (name, worst)


def test_cli_json(capsys):
    """``torquelab allocation-bench ... --json``: the last stdout line is one JSON object with the fields."""
    from app.cli import main

    rc = main(["allocation-bench", "--track", "norisring", "--case", "limit", "--allocator", "qp12",
               "--reference", "pointmass", "--json"])
    assert rc == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    d = json.loads(last)
    for key in ("mean_error", "max_error"):
        assert set(d[key]) == {"fx", "fy", "mz"}
    assert d["n_samples"] > 500 and d["solve_us_median"] > 0 and d["solve_us_p99"] >= d["solve_us_median"]
    # QP(12) loses at most 1 - cos(pi/12) of a cornering force (plus the point-mass lap's own slips)
    assert d["max_error"]["fy"] < 100 * (1 - math.cos(math.pi / 12)) + 1.5


@pytest.mark.parametrize("argv", [
    ["--allocator", "lp"],                       # unknown name
    ["--allocator", "magic"],
    ["--allocator", "qp2"],                      # a polygon needs N >= 3
    # and N <= 1000: qp100000 ran 50 s in 1.5 GB, qp99999999999999999999 ended in numpy's traceback
    # 'ValueError: Maximum allowed size exceeded' with no JSON line (found by a user walkthrough)
    ["--allocator", "qp1001"],
    ["--allocator", "qp99999999999999999999"],
    ["--allocator", "socp", "--backend", "osqp"],  # option of another allocator
    ["--allocator", "causal", "--polygon", "circumscribed"],
    ["--case", "extreme"],
])
def test_cli_usage_errors_exit_2(argv, capsys):
    """Bad allocator names and misplaced options are usage errors: exit 2, one line, no solve."""
    from app.cli import main

    rc = main(["allocation-bench", "--reference", "pointmass", "--json", *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "usage:" in err
    (line,) = [l for l in err.splitlines() if ": error:" in l]
    assert line.startswith("torquelab allocation-bench: error:")


def test_cli_allocator_names_match_the_library():
    from app.cmd_allocation_bench import ALLOCATORS, MAX_POLYGON_SIDES, allocator_name
    from core.allocation import ALLOCATOR_NAMES, AllocationError
    from core.allocation.model import MAX_POLYGON_SIDES as CORE_MAX

    assert ALLOCATORS == ALLOCATOR_NAMES
    assert allocator_name("qp7") == "qp7" and allocator_name("qp1000") == "qp1000"
    assert MAX_POLYGON_SIDES == CORE_MAX
    with pytest.raises(AllocationError, match=r"polygon needs 3 <= N <= 1000 half-spaces .*got 1001"):
        make_allocator("qp1001", P)


@pytest.mark.slow
def test_norisring_minimum_time_lap_reproduces_the_paper():
    """On the closed Norisring minimum-time lap (core.mintime, cached): the exact circle meets every
    limit demand; the peak lateral errors are the polygon's analytic loss (paper: 14 %, 14 %, 4 %);
    normal driving has zero error; in unfeasible driving QP(12) beats QP(6) beats PINV+QP on F_y. The
    allocators as the paper poses them (PAPER_DRIVE_BOUND: the drive limit on F_x,i, its eq A4)."""
    ref = lap_reference(P, source="mintime")
    lim, nrm, unf = (make_case(ref, c, P) for c in ("limit", "normal", "unfeasible"))
    r = {n: evaluate(make_allocator(n, P, drive_bound=PAPER_DRIVE_BOUND), lim, invert=False).summary for n in ("pinv-qp", "qp6", "qp12", "socp")}
    # The lap was solved with the plant's loads (a = (F - R) / m); under the allocators' default, the paper's
    # load model (a = F / m, eq 40d), a few limit samples are infeasible by a hair; with the resistance term
    # the exact circle meets every one of them.
    assert max(r["socp"]["max_error"].values()) < 0.05
    exact = evaluate(make_allocator("socp", P, include_resistance=True, drive_bound=PAPER_DRIVE_BOUND), lim, invert=False).summary
    assert max(exact["max_error"].values()) < 1e-3
    assert 100 * (1 - math.cos(math.pi / 12)) - 0.5 < r["qp12"]["max_error"]["fy"] <= 100 * (1 - math.cos(math.pi / 12)) + 1e-6
    assert 100 * (1 - math.cos(math.pi / 6)) - 1.0 < r["qp6"]["max_error"]["fy"] <= 100 * (1 - math.cos(math.pi / 6)) + 1e-6
    assert 12.0 < r["pinv-qp"]["max_error"]["fy"] < 16.0
    for n in ("pinv-qp", "qp6", "qp12", "socp"):
        s = evaluate(make_allocator(n, P, drive_bound=PAPER_DRIVE_BOUND), nrm, invert=False).summary
        assert max(s["max_error"].values()) < 1e-3, n
    u = {n: evaluate(make_allocator(n, P, drive_bound=PAPER_DRIVE_BOUND), unf, invert=False).summary["mean_error"]["fy"] for n in ("pinv-qp", "qp6", "qp12")}
    assert u["qp12"] < u["qp6"] < u["pinv-qp"]
