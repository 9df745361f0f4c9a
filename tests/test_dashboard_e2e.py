"""End to end: ``torquelab serve`` in a subprocess, driven by headless Chromium (Playwright).

Checks that the 3D canvas and the GUI render with no console errors, picks a powertrain, runs
a small real solve, waits for the result, scrubs the timeline, checks that a second browser's
playback is its own, and saves screenshots (``$TORQUELAB_SCREENSHOT_DIR`` if set, else pytest's
tmp dir). Uses Debian's ``/usr/bin/chromium`` (``.ci/run`` installs it); nothing is downloaded.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

import pytest
from helpers import CHROMIUM, CHROMIUM_ARGS, dashboard_server, dismiss_notifications, scene_canvas_box

ARGS = CHROMIUM_ARGS

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with dashboard_server(tmp_path_factory.mktemp("server")) as srv:
        yield srv


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    d = os.environ.get("TORQUELAB_SCREENSHOT_DIR")
    p = Path(d) if d else tmp_path_factory.mktemp("screenshots")
    p.mkdir(parents=True, exist_ok=True)
    return p


def _oval_csv() -> str:
    """A closed TUM-format track: a 120 m x 60 m ellipse, 8 m wide."""
    import math

    rows = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    for k in range(200):
        th = 2 * math.pi * k / 200
        rows.append(f"{60 * math.cos(th):.3f},{30 * math.sin(th):.3f},4.0,4.0")
    return "\n".join(rows) + "\n"


def _readout_time(page) -> float:
    text = page.get_by_text(re.compile(r"^t \d+\.\d\d s")).first.inner_text()
    return float(re.match(r"t (\d+\.\d\d) s", text).group(1))


def _pick(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()
    assert page.get_by_label(label, exact=True).input_value() == option


def test_dashboard_in_a_browser(server, shots):
    from playwright.sync_api import expect, sync_playwright

    url, proc, log = server
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1680, "height": 1000})
            page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            step = ["load"]
            page.on("pageerror", lambda e: errors.append(f"pageerror during {step[0]}: {e}\n{(e.stack or '')[:800]}"))
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            expect(page.get_by_text("minimum-time manoeuvres").first).to_be_visible(timeout=60_000)
            # the start-up example is a real solve: a run is selected and played back
            expect(page.get_by_text(re.compile(r"^t \d+\.\d\d s")).first).to_be_visible(timeout=120_000)
            page.wait_for_timeout(1000)
            dismiss_notifications(page)
            box = scene_canvas_box(page)  # the 3D scene's canvas, not the first canvas of the page
            assert box and box["width"] > 300 and box["height"] > 300
            dismiss_notifications(page)
            page.screenshot(path=str(shots / "dashboard-start.png"), timeout=180_000)

            step[0] = "upload"
            # a file over the 20 MB limit is refused by the page before a byte is sent: the tab says
            # so at once, the browser stays connected (no "dropped" line in the server log)
            big = shots / "big_track.csv"
            with open(big, "wb") as fh:
                fh.truncate(21_000_000)
            with page.expect_file_chooser() as fc:
                page.get_by_role("button", name="Upload track (CSV / GeoJSON)").click()
            t_big = time.monotonic()
            fc.value.set_files(str(big))
            expect(page.get_by_text(re.compile(r"big_track\.csv: not uploaded: file too large \(21\.0 MB")).first
                   ).to_be_visible(timeout=30_000)
            print(f"21 MB upload refused in the browser: message after {time.monotonic() - t_big:.2f} s")
            assert "dropped" not in log.read_text()
            # upload tracks: a malformed CSV gives a readable error, a valid one becomes selectable
            bad = shots / "bad_track.csv"
            bad.write_text("x_m,y_m\n1,2\n3,4\n")
            with page.expect_file_chooser() as fc:
                page.get_by_role("button", name="Upload track (CSV / GeoJSON)").click()
            fc.value.set_files(str(bad))
            expect(page.get_by_text(re.compile(r"⚠ .*bad_track\.csv")).first).to_be_visible(timeout=30_000)
            good = shots / "oval.csv"
            good.write_text(_oval_csv())
            with page.expect_file_chooser() as fc:
                page.get_by_role("button", name="Upload track (CSV / GeoJSON)").click()
            fc.value.set_files(str(good))
            expect(page.get_by_text(re.compile(r"oval\.csv: \d+ m, closed loop")).first).to_be_visible(timeout=30_000)
            assert page.get_by_label("Track", exact=True).input_value() == "upload: oval.csv"
            _pick(page, "Track", "hairpin")

            step[0] = "solve"
            # pick a powertrain and a coarse grid, and solve
            _pick(page, "Powertrain", "4wim-4ws")
            ds = page.get_by_label("Step ds [m]", exact=True)
            ds.fill("10")
            ds.press("Enter")
            page.get_by_role("button", name="Solve").click()
            expect(page.get_by_text(re.compile(r"(solved|acceptable) in .*4wim-4ws")).first).to_be_visible(timeout=180_000)
            # the new run is selected, with the previous one as its comparison
            page.get_by_role("tab", name="Runs").click()
            expect(page.get_by_label("Show run", exact=True)).to_have_value(re.compile(r"4wim-4ws"), timeout=10_000)
            expect(page.get_by_label("Compare with", exact=True)).to_have_value(re.compile(r"4wim-2ws"))

            step[0] = "second client"
            # a second browser has its own playback: playing here does not move it
            other = browser.new_page(viewport={"width": 1280, "height": 800})
            other.on("pageerror", lambda e: errors.append(f"pageerror (2nd client): {e}"))
            other.goto(url)
            expect(other.get_by_text(re.compile(r"^t \d+\.\d\d s")).first).to_be_visible(timeout=60_000)
            dismiss_notifications(other)
            t_other = _readout_time(other)

            step[0] = "scrub"
            # scrub the timeline: click at 60 % of the slider's track
            for_id = page.locator("label", has_text=re.compile(r"^Time \[s\]$")).first.get_attribute("for")
            slider = page.locator(f"[id='{for_id}']")
            sb = slider.bounding_box()
            page.mouse.click(sb["x"] + 0.6 * sb["width"], sb["y"] + sb["height"] / 2)
            t_max = float(slider.get_by_role("slider").get_attribute("aria-valuemax"))
            # the seek travels to the server and the readout back: up to seconds on a loaded machine
            # (a fixed 800 ms wait read 0.00 s in a CI run at load 8)
            end = time.monotonic() + 20.0
            while (t_scrub := _readout_time(page)) <= 0.4 * t_max and time.monotonic() < end:
                page.wait_for_timeout(200)
            assert 0.4 * t_max < t_scrub < 0.8 * t_max, (t_scrub, t_max)

            step[0] = "play"
            # play a little: time advances here, not in the other browser
            page.get_by_role("button", name="Play").click()
            page.wait_for_timeout(1500)
            page.get_by_role("button", name="Pause").click()
            t_played = _readout_time(page)
            assert t_played != pytest.approx(t_scrub, abs=0.05)
            assert _readout_time(other) == pytest.approx(t_other, abs=1e-9)

            # the plots panel shows figures with both runs
            expect(page.locator(".js-plotly-plot").first).to_be_visible(timeout=30_000)
            assert page.locator(".js-plotly-plot").count() >= 6
            page.wait_for_timeout(500)
            dismiss_notifications(page)
            page.screenshot(path=str(shots / "dashboard-solved.png"), timeout=180_000)
            dismiss_notifications(other)
            other.screenshot(path=str(shots / "dashboard-second-client.png"), timeout=180_000)
        finally:
            browser.close()
    assert proc.poll() is None, "the server died"
    assert not errors, "\n".join(errors) + "\n--- server log ---\n" + log.read_text()[-3000:]
