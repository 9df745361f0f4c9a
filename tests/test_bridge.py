"""docs/bridge.md is fresh: its headline figures agree with bridge.json and with a re-run of the code.

The page and its JSON are written together by ``docs/bridge.py``; a re-run of the hairpin rows
(the cheapest case: the OCP in well under a second, each closed loop a few seconds) must give the
same optimum, the same headline margin for QP(12) and for the causal rule, and the same lap time.
"""
import json
from pathlib import Path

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
def test_rich_norisring_fails_by_its_steering_lag(tmp_path):
    """The page's explanation of the rich plant's Norisring result: with QP(12) at F = 0.90 the rich plant
    leaves the road at the hairpin with the runs' own 4WIM+2WS car (the table's run, whose outcome the page
    states) and with four free steers, and the same plant without the steering lag and rate limit completes
    the lap close to the optimum's line."""
    from core.closedloop import follow_scenario, simulate

    bridge = _bridge()
    kw = bridge.CASES["norisring"][1]
    opt = bridge.optimum(kw)
    rich = (ROOT / "assets" / "plants" / "rich.toml").read_text()
    fast = rich.replace("steer_time_constant_s = 0.030", "steer_time_constant_s = 0.001").replace(
        "steer_rate_radps = 1.0", "steer_rate_radps = 20.0")
    assert fast != rich
    (tmp_path / "rich-fast-steer.toml").write_text(fast)
    out = {}
    for name, plant, pt in (("rich", "rich", "4wim-4ws"), ("fast", str(tmp_path / "rich-fast-steer.toml"), None),
                            ("rich-2ws", "rich", None)):
        t = simulate(follow_scenario(opt, 0.90, allocator="qp12", follow="norisring-optimal", plant=plant,
                                     **({"powertrain": pt} if pt else {})), run=opt)
        out[name] = t.stats.extra
    assert out["rich"]["outcome"] != "completed"
    assert out["rich-2ws"]["outcome"] != "completed"
    assert out["fast"]["outcome"] == "completed"
    assert out["fast"]["follow"]["max_path_error_m"] < 1.0
    data = json.loads(DATA.read_text())
    if bridge.POWERTRAIN is None:     # the table's own run is the 2WS one
        assert data["results"]["norisring"][bridge.RICH]["runs"]["qp12@0.90"]["outcome"] == out["rich-2ws"]["outcome"]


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
