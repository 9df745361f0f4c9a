"""A minimum-time solve with a lost motor from the dashboard's Scenario tab, in headless Chromium.

``torquelab serve`` in a subprocess (its own empty cache) opens on the bundled hairpin runs. The
Motor fault field refuses a closed-loop fault (a time) next to it in a minimum-time solve; with
Limits motors, ``rl:lost`` is solved in the worker (the hairpin at the default 5 m step, about a
second), the run is listed with the fault in its label, and it is compared with the healthy optimum
shown before (same road): the healthy run is quicker. Waits on conditions, generous timeouts.
"""
from __future__ import annotations

import re

import pytest
from helpers import dashboard_page, open_tab, pick, text_box

pytestmark = [pytest.mark.browser, pytest.mark.slow]

T = 240_000


def test_a_lost_motor_is_solved_and_listed_with_its_fault(tmp_path):
    from playwright.sync_api import expect

    with dashboard_page(tmp_path, timeout_ms=T) as page:
        open_tab(page, "Scenario")
        fault = text_box(page, "Motor fault")
        fault.fill("rl:lost@2")   # the closed-loop syntax: refused next to the field, with what it takes
        fault.press("Enter")
        expect(page.get_by_text("Motor fault: 'rl:lost@2': a minimum-time fault holds for the whole run; "
                                "write WHEEL:KIND without @T")).to_be_visible()
        page.get_by_role("button", name="Solve").click()
        expect(page.get_by_text(re.compile(r"not solved: Motor fault: 'rl:lost@2'"))).to_be_visible()
        pick(page, "Limits", "motors")
        fault.fill("rl:lost")
        fault.press("Enter")
        expect(page.get_by_text(re.compile(r"^⚠ Motor fault"))).to_have_count(0)
        page.get_by_role("button", name="Solve").click()
        label = "hairpin · 4wim-2ws · optimal · 100 km/h · μ 1 · motors limits · fault rl:lost"
        expect(page.get_by_text(re.compile(r"^✔ completed .*" + re.escape(label)))).to_be_visible(timeout=600_000)

        open_tab(page, "Runs")
        shown = page.get_by_label("Show run", exact=True)
        expect(shown).to_have_value(re.compile(r"^#\d+ " + re.escape(label) + r" · ds 5 m · \d+\.\d\d s$"))
        n = re.match(r"#(\d+)", shown.input_value()).group(1)
        # compared with the healthy optimum shown before, on the same road: quicker, and said so
        expect(page.get_by_label("Compare with", exact=True)).to_have_value(re.compile(r"^#1 hairpin · 4wim-2ws · optimal"))
        expect(page.get_by_text(re.compile(rf"#1 optimal is \d+\.\d+ s quicker than #{n} optimal \(fault rl:lost\)")))\
            .to_be_visible()
