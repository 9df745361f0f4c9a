"""The default DLC reference path (core/track/dlc.py): ISO 3888-1 cones, C2, about 0.6 g at 80 km/h."""
from __future__ import annotations

import numpy as np
import pytest

from core.closedloop import dlc_check
from core.track import TrackError, dlc_layout, load_track
from core.track.dlc import make_dlc_smooth


def test_smooth_dlc_is_c2_and_feasible_at_80_kmh():
    tr = load_track("dlc")
    assert tr.name == "dlc" and not tr.closed
    lay = dlc_layout(1.8)
    # lane centres inside the gates, the exit straight and level
    for x_mid, j in ((5.0, 0), (57.0, 2), (125.0, 5)):
        i = int(np.argmin(np.abs(tr.x_m - x_mid)))
        assert tr.y_m[i] == pytest.approx(lay["lane_centre_y_m"][j], abs=1e-9)
    assert tr.heading_rad[-1] == pytest.approx(0.0, abs=1e-12)
    # C2: curvature continuous, its slope bounded by the quintic's third derivative 60 d / L^3 (first change:
    # d = 3.59 m, L = 42 m); the arcs variant jumps by 2 / R at its S reversals. Heading integrates curvature.
    k = tr.curvature_1pm
    ds = np.diff(tr.s_m)
    assert np.max(np.abs(np.diff(k)) / ds) < 1.1 * 60 * 3.59 / 42.0 ** 3
    h_int = tr.heading_rad[0] + np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * ds)])
    assert np.max(np.abs(h_int - tr.heading_rad)) < 1e-3     # trapezoid error at the 1 m grid
    # positions consistent with the heading (arc length parametrisation)
    assert np.allclose(np.hypot(np.diff(tr.x_m), np.diff(tr.y_m)), ds, rtol=1e-4)
    v = 80 / 3.6
    ay = np.max(np.abs(k)) * v * v
    assert 5.0 < ay < 6.5                      # about 0.6 g (docs/closedloop.md states the figure)
    arcs = load_track("dlc-arcs")
    assert np.max(np.abs(arcs.curvature_1pm)) * v * v > 10.0
    assert np.max(np.abs(np.diff(arcs.curvature_1pm))) > 0.015
    # a car on the path, yawed with it, clears every cone line by more than 0.1 m
    chk = dlc_check(tr.x_m, tr.y_m, tr.heading_rad, 2.0, 2.0, 1.8)
    assert chk["cone_hits"] == 0 and chk["margin_m"] > 0.1


def test_bad_transitions_are_refused():
    with pytest.raises(TrackError, match="transitions"):
        make_dlc_smooth(transition_1_m=(50.0, 20.0))
    with pytest.raises(TrackError, match="transitions"):
        make_dlc_smooth(transition_2_m=(40.0, 150.0))
