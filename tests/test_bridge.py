"""docs/bridge.md is fresh: its headline figures agree with bridge.json and with a re-run of the code.

The page and its JSON are written together by ``docs/bridge.py``; a re-run of the hairpin rows
(the cheapest case: the OCP in well under a second, each closed loop a few seconds) must give the
same optimum, the same headline margin for QP(12) and for the causal rule, and the same lap time.
"""
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script

ROOT = Path(__file__).resolve().parents[1]
MD = ROOT / "docs" / "bridge.md"
DATA = ROOT / "docs" / "bridge.json"


def _bridge():
    return load_script(ROOT / "docs" / "bridge.py")


def _pt(bridge) -> dict:
    """The page's powertrain override (none: the followed run's own)."""
    return {} if bridge.POWERTRAIN is None else {"powertrain": bridge.POWERTRAIN}


@pytest.fixture(scope="module")
def data():
    return json.loads(DATA.read_text())


def test_page_states_the_json_headline(data):
    bridge = _bridge()
    page = MD.read_text()
    names = list(data["results"])
    assert set(names) == set(bridge.CASES), "the page covers every case"
    for alloc in bridge.ALLOCATORS:
        cells = " | ".join(bridge.margin_text(data["results"][n]["headline"][alloc],
                                              not any(m.startswith(alloc + "@") for m in bridge.missing(data["results"][n])))
                           for n in names)
        assert f"| {alloc} | {cells} |" in page
    assert not bridge.missing(data["results"]["hairpin"]), "the hairpin rows are complete"
    for n in names:
        r = data["results"][n]
        assert f"OCP optimum **{r['optimum_s']:.3f} s**" in page
        # a headline scale is one at which the run completed, and no larger scale completed
        assert r["headline"] == bridge.headline(r)
        for key, x in r["runs"].items():
            if x["outcome"] == "completed":
                assert x["time_s"] > 0 and x["gap_s"] == pytest.approx(x["time_s"] - r["optimum_s"], abs=0.05)
            else:
                assert x["time_s"] is None and x["where"], key
        for key in bridge.missing(r):
            assert key in page, "runs not made are named on the page"
    assert f"{data['meta']['total_wall_s'] / 60:.1f} min" in page


def test_page_states_the_rich_plant_headline(data):
    """Every case has its rich-plant runs; their headline row per allocator is on the page."""
    bridge = _bridge()
    page = MD.read_text()
    names = list(data["results"])
    for n in names:
        rr = data["results"][n].get(bridge.RICH)
        assert rr is not None, f"{n}: no rich-plant runs"
        assert rr["headline"] == bridge.headline(rr)
        for key, x in rr["runs"].items():
            assert (x["time_s"] is None) == (x["outcome"] != "completed"), key
    rich_table = page.split("On the rich plant (`assets/plants/", 1)[1].split("Margin 1 - F", 1)[0]
    for alloc in bridge.ALLOCATORS:
        cells = " | ".join(bridge.margin_text(data["results"][n][bridge.RICH]["headline"][alloc],
                                              not any(m.startswith(alloc + "@")
                                                      for m in bridge.missing(data["results"][n][bridge.RICH])))
                           for n in names)
        assert f"| {alloc} | {cells} |" in rich_table


@pytest.mark.slow
def test_hairpin_headline_reproduces(data):
    from core.closedloop import follow_scenario, simulate

    bridge = _bridge()
    r = data["results"]["hairpin"]
    kw = bridge.CASES["hairpin"][1]
    opt = bridge.optimum(kw)
    assert opt.duration_s == pytest.approx(r["optimum_s"], rel=1e-6)
    for alloc in ("qp12", "causal"):
        F = r["headline"][alloc]
        higher = [s for s in bridge.SCALES if F is None or s > F]
        if F is not None:
            t = simulate(follow_scenario(opt, F, allocator=alloc, follow="hairpin-optimal", **_pt(bridge)), run=opt)
            assert t.stats.extra["outcome"] == "completed"
            assert t.stats.extra["follow"]["time_s"] == pytest.approx(r["runs"][f"{alloc}@{F:.2f}"]["time_s"], rel=1e-3)
        if higher:
            G = min(higher)
            t = simulate(follow_scenario(opt, G, allocator=alloc, follow="hairpin-optimal", **_pt(bridge)), run=opt)
            assert t.stats.extra["outcome"] == r["runs"][f"{alloc}@{G:.2f}"]["outcome"] != "completed"


@pytest.mark.slow
def test_rich_norisring_needs_the_tyre_curve_side_slip_reference():
    """The page's explanation of the rich plant's Norisring result: with QP(12) at F = 0.90 the rich plant
    completes the lap (the table's run, whose outcome the page states) with the 2WS side-slip reference that
    puts each rear tyre where it gives F^2 times the optimum's force; with a linear tyre's F^2 alpha_r* in its
    place it leaves the road at the hairpin (s = 480-520 m), its rear wheels braking while the controller asks
    for traction (the rear overloaded laterally sheds force by braking)."""
    from core.closedloop import follow_scenario, simulate
    from core.control import ReferenceOptions

    bridge = _bridge()
    opt = bridge.optimum(bridge.CASES["norisring"][1])

    def run(rule):
        return simulate(follow_scenario(opt, 0.90, allocator="qp12", follow="norisring-optimal", plant="rich",
                                        reference=ReferenceOptions(policy="follow-beta", rear_slip_rule=rule),
                                        **_pt(bridge)), run=opt)

    tyre_rule, linear = run("tyre"), run("linear")
    assert tyre_rule.stats.extra["outcome"] == "completed", tyre_rule.stats.message
    assert tyre_rule.stats.extra["follow"]["max_path_error_m"] < 1.0
    assert linear.stats.extra["outcome"] == "left_road", linear.stats.message
    end = float(linear["s_m"][-1])
    assert 480.0 < end < 520.0
    late = (linear["s_m"] > end - 15.0)
    assert np.median(linear["fx_demand_n"][late]) > 3000.0            # the controller asks for traction
    assert np.all(np.median(linear["slip"][late][:, 2:], axis=0) < -0.05)   # the rear wheels brake
    data = json.loads(DATA.read_text())
    if bridge.POWERTRAIN is None:     # the table's own run is the 2WS one
        assert data["results"]["norisring"][bridge.RICH]["runs"]["qp12@0.90"]["outcome"] == "completed"


def test_the_pages_prose_on_the_side_slip_rule_is_the_json_s(data):
    """The page's text on the 2WS side-slip rule (written by docs/bridge.py, not computed) states
    margins and places of runs: each is checked against the runs it describes, so a regeneration
    that moves them fails here instead of leaving the prose behind."""
    page = MD.read_text()
    r = data["results"]
    assert r["norisring"]["rich"]["headline"]["pinv-qp"] is None
    assert "all of those laps complete at F = 0.90 but PINV+QP's on the rich plant" in page
    for alloc in ("qp6", "qp12", "causal"):
        assert r["norisring"]["rich"]["headline"][alloc] == 0.90
    for alloc in ("pinv-qp", "causal"):
        assert r["norisring"]["headline"][alloc] == 0.90
    assert "the design plant complete at F = 0.90 instead of 0.95" in page
    assert r["monaco"]["headline"]["qp6"] == r["monaco"]["headline"]["socp"] == 0.90
    assert r["monaco"]["rich"]["headline"]["socp"] is None and r["monaco"]["rich"]["headline"]["qp6"] is None
    run = r["monaco"]["rich"]["runs"]["qp6@0.90"]
    assert run["outcome"] == "left_road" and "at s = 338." in run["where"] and "leaves the road at s = 338 m" in page


@pytest.mark.parametrize("argv, msg", [
    (["--plants", "design,richh"], "--plants: unknown 'richh' (choose from design, rich)"),
    (["--plants", ","], "--plants: empty"),
    (["--cases", "hairpin,monza"], "--cases: unknown 'monza'"),
    (["--allocators", "qp13"], "--allocators: unknown 'qp13'"),
])
def test_bad_options_are_one_line_usage_errors_before_anything_runs(argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        _bridge().main([*argv, "--save", "/nonexistent/dir/part.json"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert msg in err[-1]
