"""Defects a user walkthrough found (2026-12-24), checked in a browser: ``torquelab serve
--example DIR`` in a subprocess, headless Chromium through Playwright.

The runs in DIR: a constant-speed run on the dlc (synthetic, 80 km/h), a hairpin run of the
energy model and one with a budget of 0.8 times its energy (10 m steps, a few seconds to solve).

* the speed plot fits a varying run shown after a constant one (plotly.js kept the constant
  run's explicit 10 km/h window: the hairpin's 40-140 km/h line was off the plot);
* with two energy runs compared, the energy plot's line-style key (battery, traction, ...) is
  drawn inside the plot's box in its own legend (in one legend with the runs it scrolled away);
* number boxes keep typed decimals: a budget of 0.001 kWh (the documented minimum) is accepted
  as typed (it was rounded to 0 and refused), an entry speed of 87.3 km/h stays 87.3;
* a refused budget's "not solved" status line goes once the budget is valid;
* an emptied number box is refused when it loses the focus (viser sends nothing for it: Solve
  ran with the last value while the box was empty), and the refusal goes when the value kept is
  typed back.
"""
from __future__ import annotations

import re
import subprocess
import sys

import pytest
from helpers import CHROMIUM, CHROMIUM_ARGS, ROOT, dashboard_server, first_screen, open_tab, pick, set_number

pytestmark = [pytest.mark.browser, pytest.mark.slow]

T = 240_000

_MAKE_RUNS = r"""
import sys
from pathlib import Path
sys.path.insert(0, "tests")
from helpers import track_run
from core.track import load_track
from core.mintime import MinTimeProblem, Scenario
out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
track_run(load_track("dlc"), speed_mps=22.22, label="dlc constant").save(out / "dlc-constant.npz")
a = MinTimeProblem(Scenario(track="hairpin", ds_m=10.0, limits="motors", energy=True)).solve()
assert a.stats.status == "solved", a.stats.message
a.save(out / "hairpin-energy.npz")
b = MinTimeProblem(Scenario(track="hairpin", ds_m=10.0, limits="motors",
                            energy_kwh=0.8 * a.stats.extra["energy_kwh"])).solve(warm_start=a)
assert b.stats.status == "solved", b.stats.message
b.save(out / "hairpin-budget.npz")
"""

_AXES_JS = r"""
(panel) => {
  const gd = [...document.querySelectorAll('.js-plotly-plot')].find(
    (g) => g._fullLayout && g._fullLayout.meta && g._fullLayout.meta.panel === panel);
  if (!gd) return null;
  const ys = (gd._fullData || []).filter((t) => t.y && t.y.length && (t.meta || {}).run !== undefined)
    .flatMap((t) => Array.from(t.y)).filter((v) => Number.isFinite(v));
  const box = gd.getBoundingClientRect();
  const key = [...gd.querySelectorAll('g.legend2 text.legend2text')].map((e) => {
    const r = e.getBoundingClientRect();
    return {text: e.textContent, inside: r.width > 0 && r.left >= box.left && r.right <= box.right + 1
                                         && r.top >= box.top && r.bottom <= box.bottom + 1};
  });
  return {range: gd._fullLayout.yaxis.range, lo: Math.min(...ys), hi: Math.max(...ys),
          names: (gd._fullData || []).map((t) => t.name), key};
}
"""


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from playwright.sync_api import expect, sync_playwright

    tmp = tmp_path_factory.mktemp("walkthrough")
    runs = tmp / "runs"
    out = subprocess.run([sys.executable, "-c", _MAKE_RUNS, str(runs)], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    expect.set_options(timeout=T)
    with dashboard_server(tmp, "--example", str(runs)) as (url, proc, log), sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            pg = b.new_context(viewport={"width": 1680, "height": 1000}).new_page()
            pg.set_default_timeout(T)
            errors: list[str] = []
            pg.on("pageerror", lambda e: errors.append(str(e)))
            first_screen(pg, url)
            yield pg
            assert not errors, errors
            assert proc.poll() is None, log.read_text()[-3000:]
        finally:
            b.close()


def _axes(page, panel: str):
    return page.evaluate(_AXES_JS, panel)


def _wait(page, fn, what: str):
    end = page.evaluate("Date.now()") + T
    last = None
    while page.evaluate("Date.now()") < end:
        try:
            last = fn()
        except Exception as exc:  # a plot being replaced
            last = exc
        else:
            if last:
                return last
        page.wait_for_timeout(200)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


def test_the_speed_axis_fits_a_varying_run_shown_after_a_constant_one(page):
    open_tab(page, "Runs")
    pick(page, "Show run", re.compile(r"dlc"))
    const = _wait(page, lambda: (a := _axes(page, "speed")) and abs(a["hi"] - 80.0) < 0.5 and a, "the dlc run")
    assert const["range"][1] - const["range"][0] == pytest.approx(10.0, abs=1e-6)  # the constant run's window
    pick(page, "Show run", re.compile(r"hairpin 4wim-2ws optimal motors, energy ·"))
    a = _wait(page, lambda: (a := _axes(page, "speed")) and a["hi"] > 100.0 and a, "the hairpin run")
    assert a["range"][0] <= a["lo"] and a["range"][1] >= a["hi"], a  # the whole line is on the plot


def test_line_styles_of_compared_energy_runs_are_drawn_inside_the_plot(page):
    open_tab(page, "Runs")
    pick(page, "Show run", re.compile(r"hairpin 4wim-2ws optimal motors, energy ·"))
    pick(page, "Compare with", re.compile(r"<= 0\.1"))
    a = _wait(page, lambda: (a := _axes(page, "energy")) and len(a["key"]) >= 5 and a, "the line-style key")
    assert [k["text"].replace(" ", "") for k in a["key"]] == ["battery(net)", "traction", "regenerated",
                                                               "motor+inverterlosses", "frictionbrakes"]
    assert all(k["inside"] for k in a["key"]), a["key"]


def test_number_boxes_keep_typed_decimals_and_a_fixed_budget_clears_the_refusal(page):
    from playwright.sync_api import expect

    open_tab(page, "Scenario")
    pick(page, "Energy", "budget")
    budget = page.get_by_label("Energy budget [kWh]", exact=True)
    set_number(page, "Energy budget [kWh]", "0.001")  # the documented minimum
    page.wait_for_timeout(500)
    assert budget.input_value() == "0.001"
    expect(page.get_by_text(re.compile(r"Energy budget \[kWh\]: .* refused"))).to_have_count(0)
    set_number(page, "Entry speed [km/h]", "87.3")
    page.wait_for_timeout(500)
    assert page.get_by_label("Entry speed [km/h]", exact=True).input_value() == "87.3"
    set_number(page, "Energy budget [kWh]", "0")
    expect(page.get_by_text("Energy budget [kWh]: 0 kWh refused, valid range 0.001 to 100 kWh")).to_be_visible()
    page.get_by_role("button", name="Solve").click()
    refused = page.get_by_text(re.compile(r"not solved: Energy budget \[kWh\]: 0 kWh refused"))
    expect(refused).to_be_visible()
    set_number(page, "Energy budget [kWh]", "0.015")
    expect(refused).to_have_count(0)
    assert budget.input_value() == "0.015"


def test_an_emptied_number_box_is_refused_not_solved_with_the_last_value(page):
    from playwright.sync_api import expect

    open_tab(page, "Scenario")
    pick(page, "Energy", "budget")
    set_number(page, "Energy budget [kWh]", "0.02")
    box = page.get_by_label("Energy budget [kWh]", exact=True)
    box.fill("")
    box.press("Tab")  # the focus leaves the box
    empty = page.get_by_text("Energy budget [kWh]: the box is empty: type a number from 0.001 to 100 kWh")
    expect(empty).to_be_visible()
    page.get_by_role("button", name="Solve").click()
    expect(page.get_by_text(re.compile(r"not solved: Energy budget \[kWh\]: the box is empty"))).to_be_visible()
    box.fill("0.02")  # the value the server kept: viser sends no update for it
    box.press("Tab")
    expect(empty).to_have_count(0)
    speed = page.get_by_label("Entry speed [km/h]", exact=True)
    speed.fill("")
    speed.press("Tab")
    expect(page.get_by_text(re.compile(r"Entry speed \[km/h\]: the box is empty: type a number from"))).to_be_visible()
