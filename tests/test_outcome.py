"""app.outcome on real closed-loop runs: a double lane change with cones hit is no completed run."""
from __future__ import annotations

from app.outcome import COMPLETED, FAILED, outcome_of
from core.closedloop import ClosedLoopScenario, simulate


def test_a_dlc_that_hits_cones_is_failed_not_completed():
    # the online causal rule at 120 km/h reaches the end of the dlc but knocks cones down
    hit = simulate(ClosedLoopScenario(track="dlc", allocator="causal", speed_kmh=120.0, limits="friction"))
    assert hit.stats.extra["outcome"] == "completed" and hit.stats.extra["cone_hits"] > 0
    o = outcome_of(hit)
    assert o.kind == FAILED and not o.completed
    assert f"{hit.stats.extra['cone_hits']} cones hit" in o.message and "\n" not in o.message
    # at 80 km/h the same car passes every gate: completed, with a time
    clean = simulate(ClosedLoopScenario(track="dlc", allocator="causal", speed_kmh=80.0, limits="friction"))
    assert clean.stats.extra["cone_hits"] == 0
    assert outcome_of(clean).kind == COMPLETED
