"""Issue 16 in a browser: the Drive tab's "Drive this run" on the shown optimum, in headless Chromium.

``torquelab serve`` in a subprocess (its own empty cache) opens on the bundled hairpin optimum;
the Drive tab's button runs the closed loop (sliding-mode controller + QP(12)) following that
run's racing line at 0.95 of its speed in the worker process. The test checks what the page
shows: the driven run's outcome, lap time and gap to the optimum (consistent with the optimum's
own time, and within issue 16's 12 % of the optimum divided by the scale), the run shown with the
optimum as its comparison, and the "Against the optimum" figure (its time gap at the end equals
the gap quoted). Waits on conditions, with generous timeouts (a loaded 2-core machine).
"""
from __future__ import annotations

import re

import pytest
from helpers import dashboard_page, open_tab, plot, slider_box

pytestmark = [pytest.mark.browser, pytest.mark.slow]

T = 240_000
FOLLOW = re.compile(r"completed · time (\d+\.\d\d) s, gap to the optimum ([+-]\d+\.\d\d) s \(([+-]\d+\.\d) %; the "
                    r"optimum (\d+\.\d\d) s over the same distance, to 0\.5 m before the road's end\) · "
                    r"peak path error (\d+\.\d\d) m")


def test_drive_this_run_follows_the_shown_optimum(tmp_path):
    from playwright.sync_api import expect

    with dashboard_page(tmp_path, timeout_ms=T) as page:
        open_tab(page, "Runs")
        optimum = page.get_by_label("Show run", exact=True)
        expect(optimum).to_have_value(re.compile(r"^#1 hairpin · 4wim-2ws · optimal .*· (\d+\.\d\d) s$"), timeout=T)
        t_opt = float(re.search(r"(\d+\.\d\d) s$", optimum.input_value()).group(1))

        open_tab(page, "Drive")
        assert page.get_by_label("Allocator", exact=True).input_value() == "qp12"
        scale = slider_box(page, "Speed scale")
        scale.fill("0.95")
        scale.press("Enter")
        expect(scale).to_have_value("0.95")
        page.get_by_role("button", name="Drive this run").click()
        expect(page.get_by_text(re.compile(r"driving hairpin · 4wim-2ws · optimal .* with qp12 in the worker"))
               .or_(page.get_by_text(FOLLOW))).to_be_visible(timeout=T)
        # the result: outcome, time, gap to the optimum, path error
        info = page.get_by_text(FOLLOW)
        expect(info).to_be_visible(timeout=600_000)
        time_s, gap_s, gap_pct, t_same, err_m = (float(g) for g in FOLLOW.search(info.inner_text()).groups())
        assert time_s - gap_s == pytest.approx(t_same, abs=0.011)       # the gap is to the optimum's time quoted
        assert t_same == pytest.approx(t_opt, abs=0.016) and t_same <= t_opt + 0.005  # the shown optimum, 0.5 m short
        assert gap_pct == pytest.approx(100 * gap_s / t_opt, abs=0.06)
        assert gap_s > 0                                                 # 0.95 of its speed is slower
        assert time_s == pytest.approx(t_opt / 0.95, rel=0.12)          # issue 16: within 12 % of t*/F
        assert 0 <= err_m < 2.0                                          # it stays near the racing line

        # the driven run is shown with the optimum as its comparison
        open_tab(page, "Runs")
        expect(page.get_by_label("Show run", exact=True)).to_have_value(
            re.compile(r"hairpin · 4wim-2ws · optimal .*driven by qp12 at 0\.95 × its speed .*· \d+\.\d\d s$"))
        expect(page.get_by_label("Compare with", exact=True)).to_have_value(re.compile(r"^#1 hairpin · 4wim-2ws · optimal"))
        # and the "Against the optimum" figure ends at the gap quoted
        fig = None

        def against():
            return page.evaluate("""() => {
              const gd = [...document.querySelectorAll('.js-plotly-plot')].find((g) =>
                g._fullLayout && g._fullLayout.title && (g._fullLayout.title.text || '') === 'Against the optimum');
              if (!gd) return null;
              const t = (gd._fullData || []).find((d) => (d.meta || {}).quantity === 'time_gap_s');
              return t ? { y_last: t.y[t.y.length - 1], n: t.y.length } : null;
            }""")

        import time

        end = time.monotonic() + T / 1000
        while time.monotonic() < end and not (fig := against()):
            time.sleep(0.3)
        assert fig and fig["n"] > 10, fig
        assert fig["y_last"] == pytest.approx(gap_s, abs=0.011)
        # the difference plot compares the driven run with the optimum as a time
        dt = plot(page, "delta_t")
        assert [t for t in dt["traces"] if t["meta"].get("quantity") == "delta_t"]
