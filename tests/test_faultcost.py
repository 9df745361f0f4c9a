"""The Norisring fault-cost section of docs/closedloop.md is fresh (docs/faultcost.py, docs/faultcost.json).

The page section must be exactly what the generator renders from the JSON; the figures must obey
what losing a motor means (a smaller feasible set cannot give a faster lap; rear steer cannot
make the healthy lap slower), and a cold re-solve of the headline cases must give the same laps.
"""
from pathlib import Path

import pytest
from helpers import load_script

ROOT = Path(__file__).resolve().parents[1]
TOL_S = 0.01
"""Lap-time tolerance: IPOPT's optimality tolerance on a 63 s lap, and a local optimum of a fault
case a hair above its healthy one."""


def _faultcost():
    return load_script(ROOT / "docs" / "faultcost.py")


@pytest.fixture(scope="module")
def fc():
    return _faultcost()


@pytest.fixture(scope="module")
def data(fc):
    return fc.load_data()


def test_page_section_is_the_json_rendered(fc, data):
    page = fc.MD.read_text()
    assert page.count(fc.BEGIN) == 1 and page.count(fc.END) == 1
    assert fc.render(data) in page
    # every case of the table was run and solved (a failed lap is never shown as a cost)
    assert sorted(data["runs"]) == sorted(fc.case_key(p, f) for p in fc.POWERTRAINS for f in fc.FAULTS)
    for key, r in data["runs"].items():
        assert r["ok"] and r["status"] in ("solved", "acceptable"), key
        assert r["command"] == fc.command(r["powertrain"], r["fault"] or ""), key


def test_costs_are_what_losing_a_motor_can_cost(fc, data):
    cost = fc.costs(data)
    runs = data["runs"]
    for p in fc.POWERTRAINS:
        for f in fc.FAULTS[1:]:
            assert cost[fc.case_key(p, f)] > -TOL_S, f"{p} {f}: a lost motor cannot make the lap faster"
        healthy = runs[fc.case_key(p, "")]
        # an upper bound: three motors give 3/4 of the drive torque and power (the brakes are intact). Over a
        # fixed distance a torque-limited run takes time ~ T^(-1/2), a power-limited one ~ P^(-1/3); if
        # every metre of the lap were motor-limited it would take at most (3/4)^(-1/2) times as long
        bound = (0.75 ** -0.5 - 1.0) * healthy["lap_s"]
        for f in fc.FAULTS[1:]:
            assert cost[fc.case_key(p, f)] < bound, f"{p} {f}"
    # rear steer adds a free input (zero rear steer is one choice of it): never slower, with or without a fault
    for f in fc.FAULTS:
        assert runs[fc.case_key("4wim-4ws", f)]["lap_s"] <= runs[fc.case_key("4wim-2ws", f)]["lap_s"] + TOL_S, f


def test_kept_lap_is_the_fastest_solved_attempt(fc, data):
    for key, r in data["runs"].items():
        solved = [a for a in r["attempts"] if a["ok"]]
        assert r["attempts"][0]["start"] == "cold", key
        assert r["lap_s"] <= min(a["lap_s"] for a in solved) + fc.SAME_S, key
        first = next(a for a in solved if a["lap_s"] <= min(b["lap_s"] for b in solved) + fc.SAME_S)
        assert (r["start"], r["lap_s"]) == (first["start"], first["lap_s"]), key


@pytest.mark.slow
def test_headline_cases_reproduce(fc, data):
    """Re-solves (no result cache) of the 4WIM 2WS healthy lap and of its costliest lost motor, from
    the start the page names (a warm start from its source case's cold solution), give the page's laps."""
    cost = fc.costs(data)
    worst = max(fc.FAULTS[1:], key=lambda f: cost[fc.case_key("4wim-2ws", f)])
    cold: dict = {}

    def cold_of(p, f):
        if (p, f) not in cold:
            cold[(p, f)] = fc.solve_start(p, f, cache=False)
        return cold[(p, f)]

    for f in ("", worst):
        want = data["runs"][fc.case_key("4wim-2ws", f)]
        if want["start"] == "cold":
            r, _ = cold_of("4wim-2ws", f)
        else:
            _, sp, sf = next(s for s in fc.starts_of("4wim-2ws", f) if s[0] == want["start"])
            r, _ = fc.solve_start("4wim-2ws", f, warm=cold_of(sp, sf)[1], start=want["start"])
        assert r["ok"], r
        assert r["lap_s"] == pytest.approx(want["lap_s"], abs=TOL_S), f or "healthy"
