"""core.numeric.BufferedFunction gives what calling the casadi.Function gives, without DM conversions."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from core.control.sliding import SlidingModeController
from core.numeric import BufferedFunction
from core.params import load_vehicle
from core.vehicle import VehicleModel


def test_same_as_direct_call_incl_structural_zeros():
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    # second output has structural zeros, the third is a matrix
    f = ca.Function("f", [x, y], [ca.sin(x) * y, ca.vertcat(x[0], 0, y), ca.horzcat(x, 2 * x)])
    bf = BufferedFunction(f)
    for xv, yv in ((np.array([0.1, -2.0, 3.0]), 0.5), (np.array([1.0, 2.0, -1.0]), -4.0)):
        got = bf(xv, yv)
        want = [np.asarray(r).ravel(order="F") for r in f(xv, yv)]
        assert len(got) == 3
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
    a = bf(np.ones(3), 1.0)[0]
    bf(np.zeros(3), 1.0)
    np.testing.assert_array_equal(a, np.sin(np.ones(3)))   # results are copies, not the buffers


def test_bad_calls():
    x = ca.SX.sym("x", 2)
    bf = BufferedFunction(ca.Function("g", [x], [2 * x]))
    with pytest.raises(TypeError, match="takes 1 arguments"):
        bf(np.ones(2), 1.0)
    s = ca.SX.sym("s", ca.Sparsity.lower(2))
    with pytest.raises(ValueError, match="sparse"):
        BufferedFunction(ca.Function("h", [s], [s]))


def test_controller_resistance_unchanged():
    """The sliding-mode controller's R(v) through the buffer equals core.vehicle's function called directly."""
    p = load_vehicle("safety2014")
    ctl = SlidingModeController(p)
    res = VehicleModel(p).resistance
    for v in ((30.0, 0.5, 0.1), (5.0, -2.0, 0.3), (0.0, 0.0, 0.0)):
        np.testing.assert_array_equal(ctl.resistance(np.array(v)), np.asarray(res(v[0], v[1])).ravel())
