"""End to end, the Study tab (issue 10 items 5 and 7): ``torquelab serve`` in a subprocess driven
by headless Chromium (Playwright, Debian's ``/usr/bin/chromium``; nothing is downloaded).

A small real sweep (hairpin, three friction values, ds 10 m) runs in the dashboard's worker; its
three points arrive in the plot; a click on the μ = 0.6 point shows that run in the 3D view (the
time slider now spans its manoeuvre time) and the run lists; "Where is the time won?" computes
the per-node sensitivity of the shown run in the worker and plots it; a directory written by
``torquelab study run --out`` (with the energy model) opens, its points load their runs, and its
battery energy is listed in kWh and plotted when chosen (the sweep without energy offers no such
choice); a sweep of Norisring laps is cancelled in its first case. Screenshots go to ``$TORQUELAB_SCREENSHOT_DIR`` if set, else
pytest's tmp dir.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import CHROMIUM, CHROMIUM_ARGS, ROOT, dashboard_server, dismiss_notifications, scene_canvas_box

ARGS = CHROMIUM_ARGS

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# the study plot's points in page coordinates: [{case, x, y, px, py, timed}] (timed: on the time axis)
POINTS_JS = """() => {
  const gd = [...document.querySelectorAll(".js-plotly-plot")].find((g) => ((g._fullLayout || {}).meta || {}).study);
  if (!gd) return null;
  gd.scrollIntoView({ block: "center" });
  const fl = gd._fullLayout, r = gd.getBoundingClientRect(), out = [];
  (gd._fullData || []).forEach((tr) => {
    if (!tr.customdata) return;
    const xa = fl["xaxis" + (tr.xaxis || "x").slice(1)], ya = fl["yaxis" + (tr.yaxis || "y").slice(1)];
    for (let i = 0; i < tr.x.length; i++) {
      out.push({ case: tr.customdata[i], x: tr.x[i], y: tr.y[i], timed: (tr.yaxis || "y") === "y",
                 px: r.left + xa._offset + xa.l2p(tr.x[i]), py: r.top + ya._offset + ya.l2p(tr.y[i]) });
    }
  });
  return out;
}"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with dashboard_server(tmp_path_factory.mktemp("server")) as srv:
        yield srv


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    """A finished study written by the command line: two friction values on the hairpin at ds 10 m,
    with the energy model (no budget)."""
    d = tmp_path_factory.mktemp("cli-study")
    toml = d / "grip.toml"
    toml.write_text('name = "grip"\ncontinuation = "cold"\n[base]\ntrack = "hairpin"\nds_m = 10.0\nenergy = true\n'
                    '[axes]\nmu = [0.7, 0.9]\n')
    env = dict(os.environ, TORQUELAB_CACHE=str(d / "cache"))
    r = subprocess.run([sys.executable, "-m", "app.cli", "study", "run", str(toml), "--executor", "serial",
                        "--out", str(d / "out")], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return d / "out"


def _pick(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()
    assert page.get_by_label(label, exact=True).input_value() == option


def _timed_points(page, n: int) -> list[dict]:
    page.wait_for_function(f"() => {{ const p = ({POINTS_JS})(); return p && p.filter((q) => q.timed).length === {n}; }}",
                           timeout=30_000)
    return sorted((p for p in page.evaluate(POINTS_JS) if p["timed"]), key=lambda p: p["x"])


def _open_tab(page, name: str) -> None:
    """Click a controls tab (waiting for it: on a loaded machine the panel may still be laying out)."""
    tab = page.get_by_role("tab", name=name, exact=True)
    tab.wait_for(state="visible", timeout=120_000)
    tab.click(timeout=120_000)


def _fill(page, label: str, value: str) -> None:
    box = page.get_by_label(label, exact=True)
    box.fill(value)
    box.press("Enter")


def test_study_sweep_in_a_browser(server, study_dir, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    shots = Path(os.environ.get("TORQUELAB_SCREENSHOT_DIR") or tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    url, proc, log = server
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1680, "height": 1000})
            page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}\n{(e.stack or '')[:800]}"))
            page.goto(url)
            expect(page.get_by_text(re.compile(r"^t \d+\.\d\d s")).first).to_be_visible(timeout=120_000)
            box = scene_canvas_box(page)  # the 3D view is there with the Study tab's plots in the page
            assert box["width"] > 300 and box["height"] > 300
            dismiss_notifications(page)
            _fill(page, "Step ds [m]", "10")  # the Scenario tab's settings are the sweep's base

            _open_tab(page, "Study")
            _fill(page, "From", "0.6")
            _fill(page, "To", "1.0")
            _fill(page, "Cases", "3")
            # a bad field is refused next to it and the sweep does not start
            _fill(page, "To", "3")
            expect(page.get_by_text("To: 3 refused, valid range 0 (excluded) to 2").first).to_be_visible(timeout=10_000)
            page.get_by_role("button", name="Run sweep").click()
            expect(page.get_by_text(re.compile(r"not run: To: 3 refused")).first).to_be_visible(timeout=10_000)
            _fill(page, "To", "1.0")
            page.get_by_role("button", name="Run sweep").click()
            expect(page.get_by_text(re.compile(r"3 of 3 cases solved")).first).to_be_visible(timeout=300_000)

            # the three points arrived in the plot, on the time axis, faster with more grip
            pts = _timed_points(page, 3)
            assert [p["x"] for p in pts] == pytest.approx([0.6, 0.8, 1.0])
            assert pts[0]["y"] > pts[1]["y"] > pts[2]["y"]
            expect(page.get_by_label("Plot", exact=True)).to_be_hidden()  # no energy model: the times alone
            page.wait_for_timeout(500)
            dismiss_notifications(page)
            page.screenshot(path=str(shots / "dashboard-study-sweep.png"), timeout=180_000)

            # a click on the mu = 0.6 point shows that run in the 3D view and the run lists
            pts = sorted((p for p in page.evaluate(POINTS_JS) if p["timed"]), key=lambda p: p["x"])
            page.mouse.click(pts[0]["px"], pts[0]["py"])
            msg = page.get_by_text(re.compile(r"showing case \d+ \(Friction μ 0\.6\): \d+\.\d{3} s")).first
            expect(msg).to_be_visible(timeout=30_000)
            t_run = float(re.search(r": (\d+\.\d{3}) s", msg.inner_text()).group(1))
            assert t_run == pytest.approx(pts[0]["y"], abs=1e-3)
            for_id = page.locator("label", has_text=re.compile(r"^Time \[s\]$")).first.get_attribute("for")
            slider = page.locator(f"[id='{for_id}']").get_by_role("slider")
            expect(slider).to_have_attribute("aria-valuemax", str(math.ceil(t_run * 100) / 100).rstrip("0").rstrip("."),
                                             timeout=30_000)

            # where on the road the time is won or lost, computed in the worker for the shown run
            page.get_by_role("button", name="Where is the time won? (shown run)").click()
            expect(page.get_by_text(re.compile(r"d T / d mu: \*?\*?[+-]?\d")).first).to_be_visible(timeout=300_000)
            page.wait_for_function("() => [...document.querySelectorAll('.js-plotly-plot')]"
                                   ".some((g) => ((g._fullLayout || {}).meta || {}).sensitivity)", timeout=30_000)
            _open_tab(page, "Runs")
            expect(page.get_by_label("Show run", exact=True)).to_have_value(re.compile(r"Friction μ 0\.6"), timeout=10_000)
            _open_tab(page, "Study")
            page.evaluate("() => [...document.querySelectorAll('.js-plotly-plot')].find((g) => "
                          "((g._fullLayout || {}).meta || {}).sensitivity).scrollIntoView({ block: 'end' })")
            page.wait_for_timeout(500)
            dismiss_notifications(page)
            page.screenshot(path=str(shots / "dashboard-study-sensitivity.png"), timeout=180_000)

            # a directory written by `torquelab study run --out` opens the same way, and its points load their runs
            # (viser's text inputs are not tied to their labels: the input next to the label)
            lab = page.locator("label", has_text=re.compile(r"^Study directory$")).first
            box = lab.locator("xpath=ancestor::*[.//input][1]").locator("input").first
            box.fill(str(study_dir))
            box.press("Enter")
            page.get_by_role("button", name="Open study").click()
            expect(page.get_by_text(re.compile(r"opened .*: 2 cases, 2 solved")).first).to_be_visible(timeout=30_000)
            pts = _timed_points(page, 2)
            assert [p["x"] for p in pts] == pytest.approx([0.7, 0.9]) and pts[0]["y"] > pts[1]["y"]
            page.mouse.click(pts[1]["px"], pts[1]["py"])
            expect(page.get_by_text(re.compile(r"showing case 1 \(Friction μ 0\.9\): \d+\.\d{3} s · "
                                               r"battery energy \d+\.\d{4} kWh")).first).to_be_visible(timeout=30_000)
            # its battery energy: listed in kWh, and plotted when chosen (each point the table's figure)
            from core.study.table import read_table

            energy = [r["energy_kwh"] for r in read_table(study_dir / "results.csv")[1]]
            assert all(0 < e < 1 for e in energy)
            expect(page.get_by_text("energy [kWh]", exact=True).first).to_be_visible(timeout=10_000)
            expect(page.get_by_text(f"{energy[1]:.4f}", exact=True).first).to_be_visible(timeout=10_000)
            _pick(page, "Plot", "battery energy")
            page.wait_for_function(f"() => {{ const p = ({POINTS_JS})(); return p && p.filter((q) => q.timed)"
                                   ".every((q) => q.y < 1); }", timeout=30_000)
            pts = _timed_points(page, 2)
            assert [p["x"] for p in pts] == pytest.approx([0.7, 0.9])
            assert [p["y"] for p in pts] == pytest.approx(energy, abs=1e-9)
            dismiss_notifications(page)
            page.screenshot(path=str(shots / "dashboard-study-energy.png"), timeout=180_000)

            # Cancel: a sweep of Norisring laps stopped while its first case solves
            _open_tab(page, "Scenario")
            _pick(page, "Track", "norisring")
            _open_tab(page, "Study")
            page.get_by_role("button", name="Run sweep").click()
            expect(page.get_by_text(re.compile(r"case 1 of 3 · iteration \d+")).first).to_be_visible(timeout=120_000)
            page.get_by_role("button", name="Cancel sweep").click()
            expect(page.get_by_text(re.compile(r"⏹ cancelled: norisring")).first).to_be_visible(timeout=60_000)
            assert page.get_by_role("button", name="Cancel sweep").is_disabled()
            expect(page.get_by_label("Plot", exact=True)).to_be_hidden()  # the sweep has no energy case
        finally:
            browser.close()
    assert proc.poll() is None, "the server died"
    assert not errors, "\n".join(errors) + "\n--- server log ---\n" + log.read_text()[-3000:]
