"""The dashboard's energy views: energy panels of a run of the energy model, the time-energy
front of a run family (pick a point, see that run), ``pareto --save-runs`` + ``serve --example DIR``.

The panels are checked against the run's own energy account (the battery trace ends at the
run's ``energy_kwh``, the battery power integrates back to it, the per-wheel bars add up to it);
the family and its front against the scenarios that were solved. Hairpin at 10 m: each solve
takes about a second.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port

from app import energy_plots, plots
from app.dashboard import DashboardError, resolve_example
from app.dashboard.browser import Bridge
from app.dashboard.front import family, family_key, front_points
from app.dashboard.runs import Run, run_key
from core.energy import J_PER_KWH
from core.mintime import OK_STATUSES, MinTimeProblem, Scenario
from core.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
HAIRPIN = dict(track="hairpin", limits="motors", ds_m=10.0)


def _run(traj: Trajectory, index: int) -> Run:
    return Run(key=run_key(traj), traj=traj, index=index)


@pytest.fixture(scope="module")
def fam():
    """A family (unconstrained, a binding budget, least energy within a time, axle motors with a
    budget), a run without the energy model and an energy run on another grid."""
    fast = MinTimeProblem(Scenario(**HAIRPIN, energy=True)).solve()
    e0 = fast.stats.extra["energy_kwh"]
    budget = MinTimeProblem(Scenario(**HAIRPIN, energy_kwh=0.6 * e0)).solve(warm_start=fast)
    least = MinTimeProblem(Scenario(**HAIRPIN, time_s=1.2 * fast.duration_s)).solve(warm_start=fast)
    axle = MinTimeProblem(Scenario(**HAIRPIN, powertrain="axle-diff", energy_kwh=0.6 * e0)).solve()
    plain = MinTimeProblem(Scenario(**HAIRPIN)).solve()
    other = MinTimeProblem(Scenario(**{**HAIRPIN, "ds_m": 8.0}, energy=True)).solve()
    trajs = [fast, budget, least, axle, plain, other]
    assert all(t.stats.status in OK_STATUSES for t in trajs)
    return [_run(t, k + 1) for k, t in enumerate(trajs)]


# -- panels ----------------------------------------------------------------------------------
def test_energy_panels_agree_with_the_runs_account(fam):
    r = fam[1].traj
    e_kwh = r.stats.extra["energy_kwh"]
    fig = energy_plots.energy_figure(r)
    batt = next(t for t in fig.data if t.meta["quantity"] == "battery_energy_j")
    assert float(np.asarray(batt.y)[-1]) == pytest.approx(e_kwh, rel=1e-9)
    assert fig.layout.meta["cursor"] == "x" and fig.layout.meta["panel"] == "energy"
    # battery power held over each step integrates back to the battery energy
    p_w = energy_plots.battery_power_w(r)
    assert float(np.sum(p_w * np.diff(r["t_s"]))) / J_PER_KWH == pytest.approx(e_kwh, rel=1e-9)
    en = r.vehicle().energy
    assert np.nanmax(p_w) <= en.battery_discharge_max_w * (1 + 1e-6)  # the OCP's battery-power rows
    assert np.nanmin(p_w) >= -en.battery_charge_max_w * (1 + 1e-6)
    pfig = energy_plots.battery_power_figure(r)
    lims = [t for t in pfig.data if t.meta.get("quantity") == "battery_limit_kw"]
    assert sorted(t.y[0] for t in lims) == pytest.approx([-en.battery_charge_max_w / 1000, en.battery_discharge_max_w / 1000])
    assert all(t.y[0] == t.y[1] and t.x[0] <= r["s_m"][0] and t.x[1] >= r["s_m"][-1] for t in lims)  # across the run
    assert sorted(t.name for t in lims) == [f"charge limit {en.battery_charge_max_w / 1000:.0f} kW",
                                            f"discharge limit {en.battery_discharge_max_w / 1000:.0f} kW"]
    # per wheel: traction - regenerated + losses = the net battery energy
    bars = {t.meta["quantity"]: np.asarray(t.y, float) for t in energy_plots.energy_split_figure(r).data}
    net = bars["traction_energy_j"].sum() - bars["regen_energy_j"].sum() + bars["loss_energy_j"].sum()
    assert net == pytest.approx(e_kwh, rel=1e-6)
    assert bars["brake_energy_j"].min() >= 0


def test_energy_panels_only_for_energy_runs(fam, tmp_path):
    energy_panels = [p for p in plots.PANEL_LIST if p.name in ("energy", "battery_power", "energy_split")]
    assert len(energy_panels) == 3
    plain, fast = fam[4].traj, fam[0].traj
    assert not any(p.applies([plain]) for p in energy_panels)
    assert all(p.applies([plain, fast]) for p in energy_panels)  # a compared energy run is drawn
    figs = plots.dashboard_figures(plain, fast, x="t")
    assert len([t for t in figs["energy"].data if t.meta.get("quantity") == "battery_energy_j"]) == 1
    # several energy runs: each in its own run colour, in the energy and the battery-power panels
    for fn in (energy_plots.energy_figure, energy_plots.battery_power_figure):
        four = fn([fam[0].traj, fam[1].traj, fam[2].traj, fam[3].traj])
        for k in range(4):
            mine = [t for t in four.data if (t.meta or {}).get("run") == k and t.meta.get("quantity") != "legend"]
            assert mine and all(t.line.color == plots.RUN_COLORS[k] for t in mine), (fn.__name__, k)
    # an HTML page of runs without the energy model has no empty energy panels
    text = plots.write_html([plain], tmp_path / "plain.html").read_text()
    assert "Energy along the road" not in text and "Battery power" not in text
    assert "Energy along the road" in plots.write_html([fast], tmp_path / "fast.html").read_text()


def test_a_shown_run_without_the_energy_model_is_not_passed_off_as_the_compared_runs_energy(fam):
    """Shown: a run without the energy model, compared: one with it. The energy panel drew the
    compared run's energy in the quantities' colours under names without a run ("battery (net)",
    ...), as if it were the shown run's: the panels name the run they show and the one they cannot."""
    plain, fast = fam[4].traj, fam[0].traj
    names = ["#5 optimal", "#1 optimal"]
    split = energy_plots.energy_split_figure([plain, fast], names=names).layout
    assert split.xaxis.title.text == "wheel (#1 optimal)" and split.title.text == "Energy per wheel over the run"
    for fn in (energy_plots.energy_figure, energy_plots.battery_power_figure):
        fig = fn([plain, fast], names=names)
        notes = [t.name for t in fig.data if (t.meta or {}).get("quantity") == "no_energy"]
        assert notes == ["#5 optimal: no energy model"], (fn.__name__, notes)
        assert not fig.layout.annotations  # (a note inside the plot hid the data under it)
    # the one run of the energy model in its run colour, named in the legend, as with several
    fig = energy_plots.energy_figure([plain, fast], names=names)
    drawn = [t for t in fig.data if (t.meta or {}).get("quantity") == "battery_energy_j"]
    assert [t.line.color for t in drawn] == [plots.RUN_COLORS[1]]
    assert [t.name for t in fig.data if (t.meta or {}).get("quantity") == "legend" and "run" in t.meta] == ["#1 optimal"]
    # one run, or several all of the energy model: no such entry
    for rs in ([fast], [fast, fam[1].traj]):
        fig = energy_plots.energy_figure(rs, names=names[1:] + ["#2 optimal"])
        assert not [t for t in fig.data if (t.meta or {}).get("quantity") == "no_energy"]


# -- the family and its front ----------------------------------------------------------------------
def test_family_is_same_road_vehicle_grid_any_budget(fam):
    fast, budget, least, axle, plain, other = fam
    assert family_key(plain) is None  # no energy model: no front
    members = family(fam, budget)
    assert members == [fast, budget, least, axle]
    assert family(fam, other) == [other]
    pts = {p["key"]: p for p in front_points(members)}
    # the least-energy run takes the time it was given (its bound binds): a point of the front
    assert least.traj.duration_s == pytest.approx(least.traj.scenario["energy"]["time_s"], rel=1e-6)
    assert not pts[least.key]["min_energy"] and not pts[budget.key]["min_energy"]
    # the same run read as one whose bound did not bind (a bound twice its time): a marker of its own
    from dataclasses import replace

    loose_sc = {**least.traj.scenario, "energy": {**least.traj.scenario["energy"], "time_s": 2 * least.traj.duration_s}}
    loose = _run(replace(least.traj, scenario=loose_sc), 9)
    assert front_points([loose])[0]["min_energy"]
    pts[least.key] = {**front_points([loose])[0], "key": least.key}
    assert pts[budget.key]["energy_kwh"] <= 0.6 * fast.traj.stats.extra["energy_kwh"] * (1 + 1e-4)
    assert pts[budget.key]["time_s"] > pts[fast.key]["time_s"]  # a binding budget costs time
    fig = energy_plots.family_front_figure(list(pts.values()), current=budget.key)
    assert fig.layout.meta["cursor"] == "pick"
    lines = {t.name: t for t in fig.data if t.customdata is not None}
    assert set(lines) == {"4wim-2ws · optimal", "4wim-2ws · optimal: least energy within a time", "axle-diff · optimal"}
    assert list(lines["4wim-2ws · optimal"].customdata) == [budget.key, fast.key]  # by energy
    ring = next(t for t in fig.data if (t.meta or {}).get("quantity") == "current")
    assert ring.x[0] == pytest.approx(pts[budget.key]["energy_kwh"])


def test_a_failed_run_is_no_point_of_the_front(fam):
    fast, budget = fam[0], fam[1]
    bad = dataclasses.replace(budget.traj, stats=dataclasses.replace(budget.traj.stats, status="failed"))
    pts = front_points([fast, _run(bad, 9)])
    assert [p["ok"] for p in pts] == [True, False]
    fig = energy_plots.family_front_figure(pts)
    assert [len(t.x) for t in fig.data if t.customdata is not None] == [1]
    assert "did not solve" in fig.layout.annotations[0].text


def test_bridge_turns_a_pick_into_a_run_key():
    got: dict[str, list] = {"seek": [], "pick": []}
    b = object.__new__(Bridge)
    b.on_seek, b.on_pick = got["seek"].append, got["pick"].append

    class Field:
        value = ""

    b.w_seek = Field()
    ev = type("Ev", (), {"client": object()})()
    for v in ("12.5|3", "pick:0ff87555530f440f|4", "pick:|5", "nonsense|6"):
        b.w_seek.value = v
        b._on_update(ev)
    assert got == {"seek": [12.5], "pick": ["0ff87555530f440f"]}


def test_example_directory(tmp_path, fam):
    with pytest.raises(DashboardError, match="holds no readable run"):
        resolve_example(str(tmp_path))
    for r in fam[:2]:
        r.traj.save(tmp_path / f"optimal-{r.index:02d}.npz")
    (tmp_path / "broken.npz").write_bytes(b"not a run")
    trajs, solve = resolve_example(str(tmp_path))
    assert solve is None and [run_key(t) for t in trajs] == [fam[0].key, fam[1].key]


# -- in a browser ------------------------------------------------------------------------------------
TITLE_CLEARANCE_PX = 20.0
"""Least room between a plot's title and its tool bar at the 450 px the title rule is made for
(tests/test_plots.py): the line plots have 22.8 px and more."""


@pytest.mark.browser
def test_every_panels_title_clears_the_plot_tool_bar_in_a_browser(fam):
    """The per-wheel energy bars' title ended 0.8 px from the tool bar in Chromium at 450 px (plotly's
    select and lasso buttons, shown for bars, widened the bar by 48 px): every panel, one run and four,
    is drawn with the dashboard's plotly.js and config, and its title ends at least
    TITLE_CLEARANCE_PX left of the bar, each bar of the same buttons."""
    from playwright.sync_api import sync_playwright

    from app.dashboard.plotlyjs import basic_bundle
    from app.dashboard.runs import PLOT_CONFIG

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is absent")
    one, four = [fam[0].traj], [r.traj for r in fam[:4]]
    figs = [(len(rs), p.name, p.build(rs)) for rs in (one, four) for p in plots.PANEL_LIST if p.applies(rs)]
    assert {"energy", "battery_power", "energy_split"} <= {name for _, name, _ in figs}
    measure = """([fig, cfg]) => { const el = document.getElementById('plot'); Plotly.purge(el);
        return Plotly.newPlot(el, fig.data, fig.layout, cfg).then(() => {
            const t = el.querySelector('.gtitle').getBoundingClientRect(), bar = el.querySelector('.modebar');
            return {gap: bar.getBoundingClientRect().left - t.right, buttons: bar.querySelectorAll('.modebar-btn').length};
        }); }"""
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--headless", "--disable-gpu"])
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 800})
            page.set_content(f"<html><body style='margin:0'><div id='plot' style='width:450px'></div>"
                             f"<script>{basic_bundle()}</script></body></html>")
            got = {(n, name): page.evaluate(measure, [json.loads(fig.to_json()), PLOT_CONFIG]) for n, name, fig in figs}
        finally:
            browser.close()
    tight = {k: round(v["gap"], 1) for k, v in got.items() if v["gap"] < TITLE_CLEARANCE_PX}
    assert not tight, tight
    assert len({v["buttons"] for v in got.values()}) == 1, got


# -- in a browser: pareto --save-runs, serve --example DIR, click a point ------------------------------
@pytest.mark.slow
@pytest.mark.browser
def test_front_in_the_browser_click_shows_that_run(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is absent")
    runs = tmp_path / "runs"
    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    out = subprocess.run([sys.executable, "-m", "app.cli", "pareto", "--track", "hairpin", "--ds", "10", "--points", "3",
                          "--fronts", "optimal", "--save-runs", str(runs), "--json"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["runs_dir"] == str(runs) and len(list(runs.glob("optimal-*.npz"))) == 4
    port = free_port()
    log = open(tmp_path / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--example", str(runs)],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    front_js = "Array.from(document.querySelectorAll('.js-plotly-plot')).find(g => (g._fullLayout.meta||{}).cursor === 'pick')"
    try:
        end = time.time() + 120
        while time.time() < end:
            try:
                urllib.request.urlopen(url, timeout=2)
                break
            except OSError:
                time.sleep(0.2)
        errors: list[str] = []
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--headless", "--disable-gpu"])
            try:
                page = browser.new_page(viewport={"width": 1680, "height": 1000})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(url)
                expect(page.get_by_text(re.compile(r"^t \d+\.\d\d s")).first).to_be_visible(timeout=120_000)
                page.wait_for_function(f"() => {{ const g = {front_js}; return g && g._fullData.length > 0; }}",
                                       timeout=120_000)
                panels = page.evaluate("Array.from(document.querySelectorAll('.js-plotly-plot')).map(g => g._fullLayout.meta.panel)")
                assert {"energy", "battery_power", "energy_split", "front"} <= set(panels)
                # the minimum-time run is shown first: the ring sits on the front's fastest point
                pt = page.evaluate(f"""() => {{ const gd = {front_js}; gd.scrollIntoView(); const fl = gd._fullLayout;
                    const t = gd._fullData.find(t => t.name === '4wim-2ws · optimal'), r = gd.getBoundingClientRect();
                    const ring = gd._fullData.find(t => (t.meta || {{}}).quantity === 'current');
                    return {{ring: [ring.x[0], ring.y[0]], x: Array.from(t.x), y: Array.from(t.y)}}; }}""")
                assert pt["ring"][1] == pytest.approx(min(pt["y"]))
                # playback moves the cursor, never re-sends a figure
                page.evaluate("() => { window.__figs = Array.from(document.querySelectorAll('.js-plotly-plot')).map(g => g.data); }")
                page.get_by_role("button", name="Play").click()
                page.wait_for_timeout(2500)
                page.get_by_role("button", name="Pause").click()
                same = page.evaluate("() => Array.from(document.querySelectorAll('.js-plotly-plot')).every((g, i) => g.data === window.__figs[i])")
                assert same, "a figure was re-sent during playback"
                assert page.evaluate("document.querySelector('.tl-cursor').dataset.x") not in (None, "0")
                # click the slowest point of the minimum-time line: that run is shown, ringed
                k = int(np.argmax(pt["y"]))
                xy = page.evaluate(f"""() => {{ const gd = {front_js}; const fl = gd._fullLayout, r = gd.getBoundingClientRect();
                    const t = gd._fullData.find(t => t.name === '4wim-2ws · optimal');
                    return [r.left + fl.xaxis._offset + fl.xaxis.l2p(t.x[{k}]), r.top + fl.yaxis._offset + fl.yaxis.l2p(t.y[{k}])]; }}""")
                page.mouse.click(xy[0], xy[1])
                page.wait_for_function(f"""() => {{ const gd = {front_js}; const ring = gd && gd._fullData.find(t => (t.meta || {{}}).quantity === 'current');
                    return ring && Math.abs(ring.y[0] - {pt['y'][k]}) < 1e-9; }}""", timeout=60_000)
                speed = page.evaluate("Array.from(document.querySelectorAll('.js-plotly-plot')).find(g => g._fullLayout.meta.panel === 'speed')._fullData.map(t => t.name)")
                assert f"({pt['y'][k]:.2f} s)" in speed[0]  # the reference of every plot is now the picked run
                # the Scenario tab: a budget solved here joins the family (one more point on the line)
                budget = 0.5 * (min(pt["x"]) + max(pt["x"]))
                for label, option in (("Limits", "motors"), ("Energy", "budget")):
                    page.get_by_label(label, exact=True).click()
                    page.get_by_role("option", name=option, exact=True).click()
                for label, value in (("Step ds [m]", "10"), ("Energy budget [kWh]", f"{budget:.4f}")):
                    box = page.get_by_label(label, exact=True)
                    box.fill(value)
                    box.press("Enter")
                page.wait_for_timeout(500)
                page.get_by_role("button", name="Solve").click()
                n = len(pt["x"])
                page.wait_for_function(f"""() => {{ const gd = {front_js}; const t = gd && gd._fullData.find(t => t.name === '4wim-2ws · optimal');
                    return t && t.x.length === {n + 1}; }}""", timeout=300_000)
                ring = page.evaluate(f"() => {{ const gd = {front_js}; const r = gd._fullData.find(t => (t.meta || {{}}).quantity === 'current'); return r.x[0]; }}")
                typed = float(f"{budget:.4f}")  # the box keeps what was typed (tests/test_dashboard_walkthrough_e2e.py)
                assert ring <= typed * (1 + 1e-6)  # the new run is shown, within its budget
                assert not errors, errors
            finally:
                browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        log.close()


# -- the Scenario tab's energy options (SolveRequest) ------------------------------------------------
def test_energy_requests():
    from app.dashboard.solvejob import RequestError, SolveRequest, scenario_for
    from core.trajectory import scenario_hash

    plain = SolveRequest(track="hairpin", limits="motors")
    d = {k: v for k, v in plain.to_dict().items() if k not in ("track_label", "follow_label", "energy", "energy_kwh")}
    assert plain.key == scenario_hash({"dashboard-request": d})  # requests without energy keep their keys
    assert "energy" not in scenario_for(plain).to_dict()
    acc = SolveRequest(track="hairpin", limits="motors", energy="account")
    bud = SolveRequest(track="hairpin", limits="motors", energy="budget", energy_kwh=0.05)
    assert len({plain.key, acc.key, bud.key, SolveRequest(track="hairpin", limits="motors", energy="budget",
                                                          energy_kwh=0.06).key}) == 4
    assert acc.key == SolveRequest(track="hairpin", limits="motors", energy="account", energy_kwh=3.0).key
    assert scenario_for(acc).energy_active and scenario_for(acc).energy_kwh is None
    assert scenario_for(bud).energy_kwh == 0.05 and "≤ 0.05 kWh" in bud.label
    for kw, match in (({"energy": "maybe"}, "unknown energy mode 'maybe'"),
                      ({"energy": "budget", "energy_kwh": 0.0}, r"energy_kwh must lie in \[0.001, 100\], got 0.0"),
                      ({"energy": "budget", "energy_kwh": float("nan")}, "energy_kwh must lie in"),
                      ({"energy": "account", "allocation": "online qp12"}, "apply to minimum-time solves")):
        with pytest.raises(RequestError, match=match):
            SolveRequest(track="hairpin", **kw)


def test_a_dashboard_budget_run_joins_the_pareto_family(fam):
    """A run solved from the Scenario tab (mu stated) and runs of `torquelab pareto` (mu of the
    vehicle) on the same road are one family."""
    from app.dashboard.solvejob import SolveRequest, scenario_for

    sc = scenario_for(SolveRequest(track="hairpin", limits="motors", ds_m=10.0, energy="budget", energy_kwh=0.08))
    d = {**fam[1].traj.scenario, "mu": sc.to_dict()["mu"]}
    twin = _run(dataclasses.replace(fam[1].traj, scenario=d), 9)
    assert family_key(twin) == family_key(fam[1]) and sc.to_dict()["mu"] == 1.0


def test_runs_from_a_user_directory_are_not_called_bundled_examples(tmp_path, fam):
    """``serve --example DIR`` (or a .npz): the run info says where the run came from; only the
    bundled examples are labelled as solved by assets/examples/make_examples.py."""
    from app.dashboard import _is_user_file
    from app.dashboard.tabs.runs import run_info

    fam[0].traj.save(tmp_path / "optimal-00.npz")
    assert _is_user_file(str(tmp_path)) and _is_user_file(str(tmp_path / "optimal-00.npz"))
    assert not _is_user_file("hairpin") and not _is_user_file(None) and not _is_user_file(True)
    loaded = dataclasses.replace(fam[0], origin="loaded")
    bundled = dataclasses.replace(fam[0], origin="example")
    assert "bundled example" not in run_info(loaded, []) and "torquelab serve --example" in run_info(loaded, [])
    assert "bundled example" in run_info(bundled, [])


def test_a_check_gain_reads_apart_from_zero():
    """The front check's gains: milliseconds below 10 ms (a 9 us gain printed as '0.000 s' read as none)."""
    from app.energy_plots import gain_text

    assert gain_text(9e-6) == "0.009 ms" and gain_text(0.0052) == "5.2 ms" and gain_text(0.040) == "0.040 s"
