"""The exact friction circle by cutting planes on DAQP against the Clarabel SOCP (issue 13 item 3).

On the stored Norisring limit and unfeasible inputs (tests/data/allocation_norisring.npz, every
third sample): per-wheel forces within 1 N of Clarabel's (measured: 0.11 N), the same statuses,
every wheel inside its circle to the tolerance, and the SOCP's own optimality conditions small at
the answer.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.allocation import AllocationError, VehicleState, make_allocator
from core.params import load_vehicle
from core.study.allocation_norisring import PAPER_DRIVE_BOUND

REF = np.load(Path(__file__).parent / "data" / "allocation_norisring.npz")
P = load_vehicle("safety2014")


def _states(case):
    return [VehicleState(float(vx), float(vy), float(r), float(mu)) for vx, vy, r, mu in REF[f"{case}/state"]]


@pytest.mark.parametrize("case", ["limit", "unfeasible"])
def test_cuts_agree_with_clarabel(case):
    # the paper's drive bound (eq A4) on the paper's inputs; with the wheel-frame bound's cuts a few
    # saturated demands leave Clarabel's polish a degenerate active set (then 'inaccurate', the cuts 'ok')
    cuts = make_allocator("socp", P, backend="cuts", drive_bound=PAPER_DRIVE_BOUND)
    clar = make_allocator("socp", P, drive_bound=PAPER_DRIVE_BOUND)
    fstar, states = REF[f"{case}/fstar"], _states(case)
    worst, n_ref = 0.0, 0
    for i, st in enumerate(states):
        a, b = cuts.allocate(fstar[i], st, invert=False), clar.allocate(fstar[i], st, invert=False)
        assert a.status == b.status, (i, a.message, b.message)
        worst = max(worst, float(np.max(np.abs(a.f_xy - b.f_xy))))
        assert np.all(a.friction_use <= 1 + 2 * cuts.tol), (i, a.friction_use)
        n_ref += bool(a.extra.get("reference_solve"))
    assert worst <= 1.0, worst
    assert n_ref < len(states) / 2          # cutting planes answer most calls themselves
    if case == "limit":
        assert n_ref == 0


def test_kkt_residual_at_the_answer():
    # the paper's drive bound: with the wheel-frame one the answer meets the exact bound to the cuts'
    # tolerance (.model.DRIVE_TOL_N), not to these residuals
    cuts = make_allocator("socp", P, backend="cuts", drive_bound=PAPER_DRIVE_BOUND)
    fstar, states = REF["limit/fstar"], _states("limit")
    for i in range(0, len(states), 20):
        k = cuts.kkt(fstar[i], states[i])
        assert k["circle_violation"] <= 2 * cuts.tol
        assert k["stationarity"] <= 1e-3 and k["min_multiplier"] >= -1e-6, k


def test_mu_change_rebuilds_the_tangents():
    """The kept tangents are rows of mu G: after a change of mu the answer equals a fresh allocator's."""
    cuts = make_allocator("socp", P, backend="cuts")
    fstar, states = REF["limit/fstar"], _states("limit")
    for k, i in enumerate(range(0, len(states), 40)):
        st = states[i]
        st = VehicleState(st.vx_mps, st.vy_mps, st.yaw_rate_radps, (1.0, 0.7)[k % 2])
        a = cuts.allocate(fstar[i], st, invert=False)
        b = make_allocator("socp", P, backend="cuts").allocate(fstar[i], st, invert=False)
        assert a.status == b.status
        np.testing.assert_allclose(a.f_xy, b.f_xy, rtol=0, atol=0.5)


def test_bad_options():
    with pytest.raises(AllocationError, match="SOCP backend"):
        make_allocator("socp", P, backend="nope")
    with pytest.raises(AllocationError, match="cutting planes"):
        make_allocator("socp", P, backend="cuts", tol=0.0)
