"""Issue 12 in a browser: ``torquelab serve`` in a subprocess, headless Chromium through Playwright.

One server for the module (its own empty cache; the bundled hairpin runs are the first screen),
a fresh browser context per test:

* the plots' playback cursor moves during playback (the overlay read twice) and a click in a
  plot seeks playback there, on the distance and on the time axis;
* every refused input of issue 12 item 5: a step of 0 and an entry speed of -20 km/h refused
  next to the field with the valid range (the box keeps what was typed, Solve refuses), a friction
  of 5 still refused once its box loses the focus (never clamped to 1.5), a time
  past the run's end, a bad upload with one message and no success toast, the TUM header with
  and without "# ", the error cleared by a good track, closed-loop runs not offered on a closed
  track with the reason (and offered again on an open one);
* two browsers solving at once: each ends with its own result, neither status line ever shows
  the other's job, the second (asking while the first's job runs) waited in the queue
  ("waiting: 1 job ahead");
* four runs compared: a legend entry (drawn inside the figure) and a colour per run, the time-difference plot against
  the reference, "B is x s slower than A" consistent with the two times and with the plot;
* a closed-loop run that spins (a rear-left motor stuck at -700 N m at t = 1 s on the hairpin
  at mu = 0.6: a real simulation in the worker) shows its badge in the status line and the run
  list, is not ranked and is not compared as a time.

Everything waits on conditions in the page (no fixed sleeps) with generous timeouts: on a loaded
2-core machine software WebGL draws about one frame a second.
"""
from __future__ import annotations

import math
import re
import time

import pytest
from helpers import (
    CHROMIUM,
    CHROMIUM_ARGS,
    block_text,
    dashboard_server,
    first_screen,
    open_tab,
    pick,
    plot,
    readout,
    recorded,
    set_number,
    slider_box,
    status_recorder,
    text_box,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

T = 240_000
"""Timeout of one wait in the page, ms (a solve plus a redraw of eight plots on a loaded machine)."""
STATUS = r"^(waiting: |starting: |solving |simulating |cached: |not solved|✔|⟲|⤫|✖|⏹|⚠)"
"""What a Scenario tab status line starts with."""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with dashboard_server(tmp_path_factory.mktemp("issue12")) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser(server):
    from playwright.sync_api import expect, sync_playwright

    expect.set_options(timeout=T)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


class Pages:
    """Fresh pages (each its own context, so its own dashboard session) and their page errors."""

    def __init__(self, browser, server) -> None:
        self.browser, (self.url, self.proc, self.log) = browser, server
        self.contexts: list = []
        self.errors: list[str] = []

    def open(self, width: int = 1680, height: int = 1000):
        ctx = self.browser.new_context(viewport={"width": width, "height": height})
        self.contexts.append(ctx)
        page = ctx.new_page()
        page.set_default_timeout(T)
        n = len(self.contexts)
        page.on("pageerror", lambda e: self.errors.append(f"page {n}: {e}"))
        first_screen(page, self.url)
        return page

    def close(self, shots=None) -> None:
        for k, c in enumerate(self.contexts):
            if shots is not None:  # the test failed: what each page showed
                for page in c.pages:
                    try:
                        page.screenshot(path=str(shots / f"page{k + 1}.png"), timeout=120_000)
                    except Exception:
                        pass
            c.close()
        assert self.proc.poll() is None, "the server died:\n" + self.log.read_text()[-3000:]
        assert not self.errors, "\n".join(self.errors) + "\n--- server log ---\n" + self.log.read_text()[-3000:]


@pytest.fixture
def pages(browser, server, request, tmp_path):
    p = Pages(browser, server)
    failed = request.session.testsfailed
    yield p
    p.close(tmp_path if request.session.testsfailed > failed else None)


def wait_until(fn, timeout_s: float = T / 1000, what: str = "condition"):
    """Poll ``fn()`` until it returns a truthy value (returned), else fail naming ``what``."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        try:
            last = fn()
        except Exception as exc:  # a page still redrawing: try again
            last = exc
        else:
            if last:
                return last
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


def cursor_px(p: dict, x: float) -> float:
    """Where on the plot (px from its left) the value x lies on its x axis."""
    r0, r1 = p["range"]
    return p["x0"] + (x - r0) / (r1 - r0) * p["xlen"]


# -- 1. linked cursor ------------------------------------------------------------------------------------
def test_playback_moves_the_plot_cursor_and_a_click_in_a_plot_seeks(pages):
    page = pages.open()
    p0 = plot(page, "speed")
    assert p0 and p0["cursor_shown"] and p0["cursor_x"] == pytest.approx(0.0, abs=1e-6)
    length_m = p0["range"][1]
    page.get_by_role("button", name="Play").click()
    # the overlay read twice while playing: it moved, and it is drawn where its x lies on the axis
    p1 = wait_until(lambda: (q := plot(page, "speed")) and q["cursor_x"] > 2.0 and q, what="the cursor to leave 0")
    p2 = wait_until(lambda: (q := plot(page, "speed")) and q["cursor_x"] != p1["cursor_x"] and q,
                    what="the cursor to move again")
    for q in (p1, p2):
        assert q["cursor_shown"] and 0 < q["cursor_x"] <= length_m
        assert q["cursor_left"] == pytest.approx(cursor_px(q, q["cursor_x"]), abs=1.5)
    assert p2["cursor_left"] != pytest.approx(p1["cursor_left"], abs=0.1)
    # one cursor for every plot against s (the gg diagram and the map have a dot instead)
    xs = page.evaluate("() => [...document.querySelectorAll('.tl-cursor')].map((e) => parseFloat(e.dataset.x))")
    assert len(xs) >= 6
    page.get_by_role("button", name="Pause").click()
    page.get_by_role("button", name="Play").wait_for()
    xs = wait_until(lambda: (v := page.evaluate(
        "() => [...document.querySelectorAll('.tl-cursor')].map((e) => parseFloat(e.dataset.x))")) and
        max(v) - min(v) < 1e-6 and v, what="all cursors at one x")

    # a click at 30 % then 80 % of the speed plot's axis moves playback (readout and cursor) there
    for frac in (0.3, 0.8):
        p = plot(page, "speed")
        r0, r1 = p["range"]
        want_s = r0 + frac * (r1 - r0)
        page.mouse.click(p["left"] + p["x0"] + frac * p["xlen"], p["top"] + p["y0"] + 0.5 * p["ylen"])
        wait_until(lambda w=want_s: abs(readout(page)[1] - w) <= 1.5, what=f"the readout at s = {want_s:.0f} m")
        q = wait_until(lambda w=want_s: (q := plot(page, "speed")) and abs(q["cursor_x"] - w) < 1.0 and q,
                       what="the cursor at the clicked distance")
        assert q["cursor_left"] == pytest.approx(p["left"] - q["left"] + p["x0"] + frac * p["xlen"], abs=2.0)

    # plots against time: the cursor is a time, a click seeks to that time
    pick(page, "Plots against", "time")
    p = wait_until(lambda: (q := plot(page, "speed")) and q["range"][1] < 60 and q, what="the time axis")
    t_end = p["range"][1]
    assert t_end == pytest.approx(8.71, abs=0.5)  # the bundled optimal run lasts 8.71 s
    frac = 0.5
    want_t = p["range"][0] + frac * (t_end - p["range"][0])
    page.mouse.click(p["left"] + p["x0"] + frac * p["xlen"], p["top"] + p["y0"] + 0.5 * p["ylen"])
    wait_until(lambda: abs(readout(page)[0] - want_t) <= 0.03, what=f"the readout at t = {want_t:.2f} s")
    wait_until(lambda: abs(plot(page, "speed")["cursor_x"] - want_t) < 0.02, what="the cursor at the clicked time")


# -- 5. refused inputs ----------------------------------------------------------------------------------
def _oval_csv(header: str) -> str:
    """A closed TUM-format track: a 120 m x 60 m ellipse, 8 m wide."""
    rows = [header]
    for k in range(200):
        th = 2 * math.pi * k / 200
        rows.append(f"{60 * math.cos(th):.3f},{30 * math.sin(th):.3f},4.0,4.0")
    return "\n".join(rows) + "\n"


def _upload(page, path) -> None:
    with page.expect_file_chooser() as fc:
        page.get_by_role("button", name="Upload track (CSV / GeoJSON)").click()
    fc.value.set_files(str(path))


def _visible_success_toasts(page) -> int:
    return page.locator(".mantine-Notification-root:visible", has_text="uploaded successfully").count()


def _allocation_options(page) -> list[str]:
    page.get_by_label("Allocation", exact=True).click()
    opts = [o.inner_text() for o in page.get_by_role("option").all()]
    page.keyboard.press("Escape")
    return opts


def test_refused_inputs_are_shown_next_to_the_field(pages, tmp_path):
    from playwright.sync_api import expect

    page = pages.open()
    ds = page.get_by_label("Step ds [m]", exact=True)
    v0 = page.get_by_label("Entry speed [km/h]", exact=True)
    # step 0 and entry speed -20 km/h: refused with the range, the boxes keep what was typed
    set_number(page, "Step ds [m]", "0")
    expect(page.get_by_text("Step ds [m]: 0 m refused, valid range 0.5 to 20 m")).to_be_visible()
    set_number(page, "Entry speed [km/h]", "-20")
    expect(page.get_by_text("Entry speed [km/h]: -20 km/h refused, valid range 3.6 to 500 km/h")).to_be_visible()
    assert ds.input_value() == "0" and v0.input_value() == "-20"
    page.get_by_role("button", name="Solve").click()
    expect(page.get_by_text(re.compile(r"not solved: Entry speed \[km/h\]: -20 km/h refused"))).to_be_visible()
    # a friction of 5 stays refused once its box loses the focus (the box beside viser's slider
    # clamped it to 1.5 then and sent that: the refusal went and Solve ran with μ 1.5)
    set_number(page, "Friction μ", "5")
    mu_refused = page.get_by_text("⚠ Friction μ: 5 refused, valid range 0 (excluded) to 2", exact=True)
    expect(mu_refused).to_be_visible()
    page.get_by_label("Friction μ", exact=True).press("Tab")
    page.wait_for_timeout(1500)
    expect(mu_refused).to_be_visible()
    assert page.get_by_label("Friction μ", exact=True).input_value() == "5"
    # valid values clear the refusals
    set_number(page, "Friction μ", "1")
    set_number(page, "Step ds [m]", "10")
    set_number(page, "Entry speed [km/h]", "100")
    expect(page.get_by_text(re.compile(r"refused, valid range"))).to_have_count(0, timeout=60_000)  # status line too

    # a time past the end of the run: refused with the run's span, playback stays where it was
    t_before = readout(page)[0]
    box = slider_box(page, "Time [s]")
    box.fill("99")
    refused_t = page.get_by_text(re.compile(r"time 99 s refused: this run lasts 0\.00 to 8\.7\d s"))
    expect(refused_t).to_be_visible()
    assert readout(page)[0] == pytest.approx(t_before, abs=1e-9)
    # it stays refused once the box loses the focus (a walkthrough reported viser's box clamping
    # 99 to the run's end then, playback jumping to 8.72 s; not reproduced with Tab, Enter or a click)
    box.press("Tab")
    page.wait_for_timeout(1500)
    expect(refused_t).to_be_visible()
    assert readout(page)[0] == pytest.approx(t_before, abs=1e-9)
    # the line goes once playback moves (here: a click in the speed plot)
    p = plot(page, "speed")
    page.mouse.click(p["left"] + p["x0"] + 0.5 * p["xlen"], p["top"] + p["y0"] + 0.5 * p["ylen"])
    expect(refused_t).to_have_count(0)
    # (the line is hidden at the seek, the readout follows with the next playback frame)
    wait_until(lambda: readout(page)[0] > t_before, what="the readout past the time before the click")

    # a bad upload: one red line naming the file, viser's success toast hidden
    bad = tmp_path / "bad_track.csv"
    bad.write_text("x_m,y_m\n1,2\n3,4\n")
    _upload(page, bad)
    msg = page.get_by_text(re.compile(r"⚠ not uploaded: .*bad_track\.csv"))
    expect(msg).to_have_count(1)
    expect(msg).to_be_visible()
    assert _visible_success_toasts(page) == 0

    # the TUM header without "# " (pandas, spreadsheets): a closed oval is accepted, the error goes
    oval = tmp_path / "oval.csv"
    oval.write_text(_oval_csv("x_m,y_m,w_tr_right_m,w_tr_left_m"))
    _upload(page, oval)
    expect(page.get_by_text(re.compile(r"oval\.csv: \d+ m, closed loop"))).to_be_visible()
    expect(page.get_by_text(re.compile(r"not uploaded"))).to_have_count(0)
    assert page.get_by_label("Track", exact=True).input_value() == "upload: oval.csv"
    assert _visible_success_toasts(page) == 0
    # closed-loop runs are not offered on a closed track, and a line says why
    expect(page.get_by_text(re.compile(r"Closed-loop runs \(online allocators\) need an open track"))).to_be_visible()
    opts = _allocation_options(page)
    assert "optimal" in opts and "causal" in opts and not any(o.startswith("online") for o in opts), opts

    # the header with "# " (the TUM database's own files): accepted as well
    oval2 = tmp_path / "oval2.csv"
    oval2.write_text(_oval_csv("# x_m,y_m,w_tr_right_m,w_tr_left_m"))
    _upload(page, oval2)
    expect(page.get_by_text(re.compile(r"oval2\.csv: \d+ m, closed loop"))).to_be_visible()
    expect(page.get_by_text(re.compile(r"^uploaded oval2\.csv$"))).to_be_visible()
    # back on an open track: the upload line is gone, closed-loop runs are offered again
    pick(page, "Track", "hairpin")
    expect(page.get_by_text(re.compile(r"need an open track"))).to_have_count(0)
    expect(page.get_by_text(re.compile(r"^uploaded oval2\.csv$"))).to_have_count(0)
    assert "online qp12" in _allocation_options(page)


# -- 4. two browsers solving at once ------------------------------------------------------------------------
def _prepare(page, powertrain: str, allocation: str, ds_m: str) -> None:
    pick(page, "Powertrain", powertrain)
    pick(page, "Allocation", allocation)
    set_number(page, "Step ds [m]", ds_m)
    status_recorder(page, STATUS)


def test_two_browsers_solving_at_once_each_see_their_own_job(pages):
    from playwright.sync_api import expect

    a, b = pages.open(), pages.open(1280, 860)
    # a's job takes seconds (the causal rule on a 1.5 m grid, in stages: 4.4 s on an idle machine),
    # b's a fraction of one
    _prepare(a, "4wim-4ws", "causal", "1.5")
    _prepare(b, "axle-diff", "optimal", "10")
    # b asks once a's job runs (its first stage shown in a), so b's job is queued behind it for the
    # rest of a's solve, seconds: clicked together, either click could reach the server first and a
    # 0.4 s queue state could pass between two of a loaded page's renders, unseen (a fresh-clone CI run)
    a.get_by_role("button", name="Solve").click()
    expect(a.get_by_text(re.compile(r"^solving hairpin · 4wim-4ws · causal · 100 km/h"))).to_be_visible(timeout=600_000)
    b.get_by_role("button", name="Solve").click()
    done_a = re.compile(r"^✔ completed (solved|acceptable) in [\d.]+ s: hairpin · 4wim-4ws · causal · 100 km/h")
    done_b = re.compile(r"^✔ completed (solved|acceptable) in [\d.]+ s: hairpin · axle-diff · optimal · 100 km/h")
    expect(a.get_by_text(done_a)).to_be_visible(timeout=600_000)
    expect(b.get_by_text(done_b)).to_be_visible(timeout=600_000)
    log_a, log_b = recorded(a), recorded(b)
    # each status line only ever showed its own job (issue 12: the second browser showed the first's
    # iterations and froze there), and ends in that job's final state
    assert log_a and all("4wim-4ws · causal" in t for t in log_a), log_a
    assert log_b and all("axle-diff · optimal" in t for t in log_b), log_b
    assert done_a.match(log_a[-1]) and done_b.match(log_b[-1]), (log_a[-1], log_b[-1])
    # b, second, waited behind a's job, shown as a queue position only (never a's label), then ran;
    # a, first, never waited
    waited = [k for k, t in enumerate(log_b) if t.startswith("waiting: 1 job ahead · hairpin · axle-diff · optimal")]
    assert waited and waited[0] < len(log_b) - 1, log_b
    assert not any(t.startswith("waiting: ") for t in log_a), log_a
    # progress in the user's words (a stage of the causal solve), never solver jargon
    assert any(re.search(r"causal allocation|optimal allocation", t) for t in log_a), log_a
    assert not any("eps" in t or " mu" in t for t in log_a + log_b)
    # each browser shows its own new run
    for page, pat in ((a, r"4wim-4ws · causal .*ds 1\.5 m"), (b, r"axle-diff · optimal .*ds 10 m")):
        open_tab(page, "Runs")
        expect(page.get_by_label("Show run", exact=True)).to_have_value(re.compile(pat))


# -- 2. four runs compared -------------------------------------------------------------------------------
def _solve(page, powertrain: str, ds_m: str) -> None:
    from playwright.sync_api import expect

    pick(page, "Powertrain", powertrain)
    set_number(page, "Step ds [m]", ds_m)
    page.get_by_role("button", name="Solve").click()
    expect(page.get_by_text(re.compile(rf"^(✔ completed (solved|acceptable) in [\d.]+ s|cached): .*{powertrain} · optimal")))\
        .to_be_visible(timeout=600_000)


SENTENCE = re.compile(r"(#\d+ [\w -]+?) is (\d+\.\d{3}) s (slower|quicker) than #1 optimal "
                      r"\((\d+\.\d{3}) s against (\d+\.\d{3}) s")


LEGEND_OUTSIDE_JS = r"""
() => [...document.querySelectorAll('.js-plotly-plot')].filter((g) => g._fullLayout && g._fullLayout.meta)
  .map((g) => {
    const b = g.getBoundingClientRect();
    const ents = [...g.querySelectorAll('.legendtext, .legend2text')].filter((e) => {
      const r = e.getBoundingClientRect();
      return !(r.width > 0 && r.top >= b.top - 1 && r.bottom <= b.bottom + 1 && r.left >= b.left - 1 && r.right <= b.right + 1);
    }).map((e) => e.textContent);
    return [g._fullLayout.meta.panel, ents];
  }).filter(([p, ents]) => p)
"""
"""(panel, legend texts drawn outside the figure's box) of every plot."""
TITLE_UNDER_MODEBAR_JS = r"""
() => [...document.querySelectorAll('.js-plotly-plot')].filter((g) => g.querySelector('.gtitle') && g.querySelector('.modebar'))
  .map((g) => [g.querySelector('.gtitle').textContent,
               g.querySelector('.gtitle').getBoundingClientRect().right - g.querySelector('.modebar').getBoundingClientRect().left])
"""
"""(title, px by which it reaches under the plot's tool bar) of every plot."""


def test_four_runs_compared_with_legend_difference_plot_and_sentence(pages):
    page = pages.open()
    _solve(page, "4wim-4ws", "10")
    _solve(page, "axle-diff", "8")
    open_tab(page, "Runs")
    pick(page, "Show run", re.compile(r"^#1 hairpin · 4wim-2ws · optimal"))
    pick(page, "Compare with", re.compile(r"^#2 hairpin · 4wim-2ws · causal"))
    t3 = pick(page, "… and run 2", re.compile(r"hairpin · 4wim-4ws · optimal · 100 km\/h · μ 1 · ds 10 m · friction limits"))
    t4 = pick(page, "… and run 3", re.compile(r"hairpin · axle-diff · optimal · 100 km\/h · μ 1 · ds 8 m · friction limits"))
    # the step and the limit set are in the labels, the time at the end of a completed run's entry
    assert re.search(r"· \d+\.\d\d s$", t3) and re.search(r"· \d+\.\d\d s$", t4)

    # the run info spells out each difference; its figures agree with the two times it quotes
    info = wait_until(lambda: (t := block_text(page, "■", "ghost cars in the scene")) and len(SENTENCE.findall(t)) == 3 and t,
                      what="three comparison sentences")
    diffs = {}
    for who, d, word, tb, ta in SENTENCE.findall(info):
        assert float(ta) == pytest.approx(8.71, abs=0.005)  # the bundled optimal run
        assert float(d) == pytest.approx(abs(float(tb) - float(ta)), abs=0.0015)
        assert word == ("slower" if float(tb) > float(ta) else "quicker")
        diffs[who] = float(tb) - float(ta)
    causal_diff = next(v for k, v in diffs.items() if k.endswith(" causal"))
    assert causal_diff > 0  # the causal rule costs time (mintime Section 5.1)

    # every plot against s has the four runs, each with a legend entry and its own colour
    sp = wait_until(lambda: (p := plot(page, "speed")) and
                    len([t for t in p["traces"] if t["meta"].get("quantity") == "speed_kmh"]) == 4 and p,
                    what="four runs in the speed plot")
    runs = [t for t in sp["traces"] if t["meta"].get("quantity") == "speed_kmh"]
    assert len({t["color"] for t in runs}) == 4
    assert len([x for x in sp["legend"] if re.match(r"#\d+ ", x)]) >= 4, sp["legend"]
    for panel in ("torque", "friction_use"):
        p = plot(page, panel)
        assert {t["meta"].get("run") for t in p["traces"]} - {None} == {0, 1, 2, 3}, panel
        assert len([x for x in p["legend"] if re.match(r"#\d+ ", x)]) >= 4, (panel, p["legend"])
    # ... and every legend entry of every plot is drawn inside its figure (the gg diagram's legend and
    # the per-wheel plots' third and fourth runs were cut off under the plot)
    outside = wait_until(lambda: (o := page.evaluate(LEGEND_OUTSIDE_JS)) is not None and
                         {p for p, _ in o} >= {"gg", "torque", "friction_use", "shares", "steering"} and o,
                         what="the legends drawn")
    assert not [(p, e) for p, ents in outside for e in ents], outside
    # no plot's title runs under its tool bar ("Time difference against the reference (positive:
    # slower)" did, by 90 px; so did "Energy per wheel over the run (#4 online qp12)")
    assert not [t for t in page.evaluate(TITLE_UNDER_MODEBAR_JS) if t[1] > 0], page.evaluate(TITLE_UNDER_MODEBAR_JS)
    # the time-difference plot: one line per compared run against #1, ending at the time difference
    dt = plot(page, "delta_t")
    lines = [t for t in dt["traces"] if t["meta"].get("quantity") == "delta_t"]
    assert len(lines) == 3 and all(t["name"].endswith("− #1 optimal") for t in lines), [t["name"] for t in lines]
    assert {t["color"] for t in lines} == {t["color"] for t in runs[1:]}
    causal = next(t for t in lines if "causal" in t["name"])
    assert causal["y_last"] == pytest.approx(causal_diff, abs=0.02)


# -- 3. a spun run ----------------------------------------------------------------------------------------
def test_a_spun_run_shows_its_badge_and_is_never_ranked_or_timed(pages):
    from playwright.sync_api import expect

    page = pages.open()
    pick(page, "Allocation", "online qp12")
    set_number(page, "Friction μ", "0.6")
    fault = text_box(page, "Motor fault")
    fault.fill("rl:stuck:-700@1")
    fault.press("Enter")
    page.get_by_role("button", name="Solve").click()
    # the status line: the badge and where, the simulation's own words, no time
    status = page.get_by_text(re.compile(r"^⟲ spun at s = \d+ m hairpin · online qp12 · closed loop · 100 km/h · μ 0\.6"))
    expect(status).to_be_visible(timeout=600_000)
    assert "heading" in status.inner_text()
    open_tab(page, "Runs")
    shown = page.get_by_label("Show run", exact=True)
    expect(shown).to_have_value(re.compile(r"online qp12 · closed loop .*⟲ spun at s = \d+ m$"))
    spun_title = shown.input_value()
    # the run info has no manoeuvre time; the ranking leaves it out and says so
    expect(page.get_by_text("no manoeuvre time (did not complete)")).to_be_visible()
    ranking = wait_until(lambda: (t := block_text(page, "Fastest on hairpin")) and "not ranked" in t and t,
                         what="the ranking")
    assert re.search(r"\d+ runs? on this road did not complete: not ranked", ranking) and "closed loop" not in ranking
    # the spun run's plots mark where it spun
    wait_until(lambda: "spun" in plot(page, "speed")["shapes"], what="the spun mark in the speed plot")

    # compared with the optimal run: listed, marked, never compared as a time
    pick(page, "Show run", re.compile(r"^#1 hairpin · 4wim-2ws · optimal"))
    pick(page, "Compare with", spun_title)
    expect(page.get_by_text(re.compile(r"online qp12 ⟲ spun at s = \d+ m: not compared as a time"))).to_be_visible()
    dt = wait_until(lambda: (p := plot(page, "delta_t")) and any("not compared as a time" in a for a in p["annotations"]) and p,
                    what="the difference plot's note")
    assert not [t for t in dt["traces"] if t["meta"].get("quantity") == "delta_t"]
    assert "spun" in plot(page, "speed")["shapes"]
    ranking = block_text(page, "Fastest on hairpin")
    assert "closed loop" not in ranking and "did not complete: not ranked" in ranking
    times = [float(t) for t in re.findall(r"(\d+\.\d{3}) s · #\d+ ", ranking)]
    assert any(abs(t - 8.71) < 0.005 for t in times) and times == sorted(times), ranking  # completed only, fastest first
