"""The allocators' per-call fast path changes no allocation (issue 13).

tests/data/allocation_norisring.npz holds the per-wheel forces and statuses that QP(12), QP(6)
and PINV+QP gave on every third sample of the Norisring ``limit`` and ``unfeasible`` cases before
the per-call work was cut down (written by tests/allocation_reference.py, which names the
commit). The same inputs must give the same forces to 1e-5 N and the same statuses, in lap order
(warm starts), after a reset, and with a change of mu in between (the constraint data that depend
only on mu are evaluated again then).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.allocation import VehicleState, make_allocator
from core.params import load_vehicle

REF = np.load(Path(__file__).parent / "data" / "allocation_norisring.npz")
P = load_vehicle("safety2014")
CASES = ("limit", "unfeasible")
NAMES = ("qp12", "qp6", "pinv-qp")


def _states(case):
    return [VehicleState(float(vx), float(vy), float(r), float(mu)) for vx, vy, r, mu in REF[f"{case}/state"]]


@pytest.mark.parametrize("name", NAMES)
def test_same_allocations_as_before(name):
    # the reference was written with the loads from (F - R(v)) / m, the default then, and the drive limit on
    # the body-frame F_x,i (the paper's eq A4, drive_bound="body"; the default is now the wheel-frame F_L,i)
    alloc = make_allocator(name, P, include_resistance=True, drive_bound="body")
    for case in CASES:
        fstar, states = REF[f"{case}/fstar"], _states(case)
        ref_f, ref_s = REF[f"{case}/{name}/f_xy"], REF[f"{case}/{name}/status"]
        alloc.reset()
        got = [alloc.allocate(fstar[i], states[i], invert=False) for i in range(len(states))]
        dev = np.max(np.abs(np.array([a.f_xy for a in got]) - ref_f))
        # 1e-5 N: the drive limit is a row of the QP now, not a bound on x (DAQP's round-off: ~1e-6 N)
        assert dev <= 1e-5, (name, case, dev)
        assert [a.status for a in got] == list(ref_s), (name, case)


@pytest.mark.parametrize("name", NAMES)
def test_mu_changes_and_data_calls_between_allocations(name):
    """Alternating mu (the mu-only data are evaluated again), a data() call in between and a
    no-friction call must not leave the solver with stale constraint data: every answer equals the
    one of a fresh allocator."""
    alloc, fresh = make_allocator(name, P), make_allocator(name, P)
    fstar, states = REF["limit/fstar"], _states("limit")
    for k, i in enumerate(range(0, len(states), 25)):
        st = states[i]
        mu = (0.6, 1.0, 1.0, 0.8)[k % 4]
        st = VehicleState(st.vx_mps, st.vy_mps, st.yaw_rate_radps, mu)
        if k % 3 == 0:
            alloc.data(fstar[i], VehicleState(st.vx_mps, st.vy_mps, st.yaw_rate_radps, 0.7))
        if k % 5 == 0:
            alloc.allocate(fstar[i], VehicleState(st.vx_mps, st.vy_mps, st.yaw_rate_radps, 0.0), invert=False)
        a = alloc.allocate(fstar[i], st, invert=False)
        fresh.reset()                      # a new solver workspace and all data evaluated again
        fresh._data.invalidate()
        b = fresh.allocate(fstar[i], st, invert=False)
        assert a.status == b.status
        np.testing.assert_allclose(a.f_xy, b.f_xy, rtol=0, atol=1e-6)


def test_results_are_read_only_and_independent():
    """The fast path hands out views of one read-only copy per call: later calls cannot change them."""
    alloc = make_allocator("qp12", P)
    st = VehicleState(30.0, 0.1, 0.2, 1.0)
    demand = np.array([2000.0, 5000.0, 300.0])
    a = alloc.allocate(demand, st, invert=False)
    keep = a.fx_n.copy(), a.demand.copy()
    demand[0] = -9000.0
    alloc.allocate(demand, st, invert=False)
    np.testing.assert_array_equal(a.fx_n, keep[0])
    np.testing.assert_array_equal(a.demand, keep[1])
    for arr in (a.fx_n, a.fy_n, a.achieved, a.residual, a.fz_n, a.friction_use, a.demand):
        with pytest.raises(ValueError):
            arr[0] = 1.0


@pytest.mark.parametrize("limits", ["motors", "friction"])
def test_wheel_limit_changes_reach_the_solver(limits):
    """Drive bounds changed between calls (motor faults) are used at once, also where they are the
    only thing that changes (friction limits: the bound is then no function of the speed)."""
    alloc = make_allocator("qp12", P, limits=limits)
    st = VehicleState(20.0, 0.0, 0.1, 1.0)
    demand = np.array([6000.0, 1000.0, 200.0])
    for scale in ([1, 1, 1, 1], [1, 1, 0.0, 1], [0.2, 1, 1, 1], [1, 1, 1, 1]):
        fresh = make_allocator("qp12", P, limits=limits)
        for a in (alloc, fresh):
            a.set_wheel_limits(scale=scale, offset_n=[0, 0, 0, 0 if limits == "motors" else 500.0])
        got, want = alloc.allocate(demand, st, invert=False), fresh.allocate(demand, st, invert=False)
        np.testing.assert_allclose(got.f_xy, want.f_xy, rtol=0, atol=1e-6)
        assert got.status == want.status
    for scale in ([1, 1, 0.0, 1], [0.2, 1, 1, 1]):      # every datum, also those only OSQP reads (ub)
        fresh = make_allocator("qp12", P, limits=limits)
        for a in (alloc, fresh):
            a.set_wheel_limits(scale=scale, offset_n=[0, 0, 0, 0 if limits == "motors" else 500.0])
        d_got, d_want = alloc.data(demand, st), fresh.data(demand, st)
        for k in d_want:
            np.testing.assert_array_equal(d_got[k], d_want[k], err_msg=k)
