"""The safety paper's closed-loop claims on the rich plant (section 6), and docs/closedloop.md's headline table.

* Fig. 7: on a plant richer than the controller's model, feedforward alone leaves the cones of the
  high-friction DLC and feedforward + feedback stays inside (both side-slip policies);
* Figs 10-11: at mu = 0.35 with an estimate of 1.0 and 80 km/h the front-steer-only car with a
  path-following driver spins, the 4WIM + 4WS sliding-mode car completes with side slip under 10 deg;
* a lost rear motor mid-DLC, the allocator told 0.05 s later: the sliding-mode car completes;
* the committed page shows the same figures as fresh runs (to its rounding).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from core.closedloop import simulate
from core.study.closedloop_paper import HEADLINE, RUNS, fault_runs, parse_headline, summary

PAGE = Path(__file__).resolve().parents[1] / "docs" / "closedloop.md"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def headline():
    runs = {**RUNS, **fault_runs()}
    return {k: summary(simulate(runs[k][1])) for k in HEADLINE}


def test_feedforward_only_leaves_the_cones_feedback_does_not(headline):
    for fb, ff in (("dlc-fb", "dlc-ff"), ("dlc-fb-zy", "dlc-ff-zy")):
        assert headline[fb]["outcome"] == "completed" and headline[fb]["cone_hits"] == 0, fb
        assert headline[fb]["min_margin_m"] > 0.0, fb
        assert headline[ff]["cone_hits"] > 0 and headline[ff]["min_margin_m"] < -0.2, ff
        assert headline[ff]["outcome"] == "cones_hit", ff


def test_low_mu_front_steer_driver_spins_and_4ws_completes(headline):
    assert headline["low-2ws"]["outcome"] == "spun"
    s = headline["low-4ws"]
    # it reaches the end without spinning, running wide through the cones: "cones_hit", as torquelab
    # simulate and the study table say (the page said "completed" beside 27 cones hit)
    assert s["outcome"] == "cones_hit" and s["cone_hits"] > 0
    assert s["max_beta_deg"] < 10.0


def test_lost_rear_motor_mid_dlc_is_completed(headline):
    s = headline["dlc-rl-lost-told"]
    assert s["outcome"] == "completed" and s["cone_hits"] == 0


def test_the_page_shows_these_runs(headline):
    page = parse_headline(PAGE.read_text())
    assert set(page) == set(HEADLINE)
    for k, s in headline.items():
        p = page[k]
        assert p["outcome"] == s["outcome"], k
        assert p["cone_hits"] == s["cone_hits"], k
        for f in ("min_margin_m", "max_abs_n_m"):
            assert p[f] == pytest.approx(s[f], abs=0.0051), (k, f)
        for f in ("max_beta_deg", "max_yaw_rate_error_degps"):
            assert p[f] == pytest.approx(s[f], abs=0.051), (k, f)
