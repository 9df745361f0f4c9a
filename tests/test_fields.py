"""app/dashboard/fields.py: a number box that refuses instead of clamping, and the browser's report
of a box left empty (viser's box sends nothing for it)."""
from __future__ import annotations

from urllib.parse import quote

import pytest
from helpers import free_port


@pytest.fixture
def gui():
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv.gui
    srv.stop()


def test_a_box_left_empty_or_with_text_is_refused_and_cleared_by_a_number(gui):
    from app.dashboard.fields import CheckedNumber, number_left

    seen = []
    f = CheckedNumber(gui, "Entry speed [km/h]", 100.0, 5.0, 300.0, 1.0, "km/h", on_change=seen.append)
    uuid = f.handle._impl.uuid
    assert number_left(uuid, "") is True
    assert f.error == "Entry speed [km/h]: the box is empty: type a number from 5 to 300 km/h"
    assert f.msg.visible and "the box is empty" in f.msg.content and f.value == 100.0
    number_left(uuid, "abc")
    assert f.error == "Entry speed [km/h]: 'abc' is not a number: type a number from 5 to 300 km/h"
    number_left(uuid, "nan")
    assert "'nan' is not a number" in f.error
    number_left(uuid, "100")  # the value kept: the refusal goes (viser sends no update for it)
    assert f.error is None and not f.msg.visible and seen == [100.0]
    number_left(uuid, "100")  # nothing new: no second on_change
    assert seen == [100.0]
    number_left(uuid, "400")
    assert f.error == "Entry speed [km/h]: 400 km/h refused, valid range 5 to 300 km/h" and f.value == 100.0
    number_left(uuid, " 87.5 ")
    assert f.error is None and f.value == 87.5 and seen == [100.0, 87.5]
    assert number_left("no-such-element", "") is False


def test_the_bridge_passes_the_report_to_the_field(gui, monkeypatch):
    from types import SimpleNamespace

    from app.dashboard import browser
    from app.dashboard.fields import CheckedNumber

    f = CheckedNumber(gui, "Energy budget [kWh]", 0.5, 0.001, 100.0, 0.01, "kWh")
    bridge = browser.Bridge.__new__(browser.Bridge)
    bridge.on_painted = bridge.on_upload_refused = bridge.on_pick = None
    bridge.on_seek = lambda x: pytest.fail("a number box's report is no seek")
    bridge.w_seek = SimpleNamespace(value=f"number-left|{f.handle._impl.uuid}|{quote('')}|7")
    bridge._on_update(SimpleNamespace(client=object()))
    assert f.error == "Energy budget [kWh]: the box is empty: type a number from 0.001 to 100 kWh"


def test_the_entry_speed_and_friction_refuse_what_the_scenario_refuses_and_nothing_else(gui):
    """The Scenario tab and its request took their own ranges (entry speed from 1 km/h in the
    request, 5 to 300 in the field; mu from 0.05, 0.2 in the field) while the scenario takes
    [3.6, 500] km/h and (0, 2]: 2 km/h passed the request and failed as a solve, 400 km/h or mu 1.8
    were refused though the solver takes them. Now both use core's constants (core.params)."""
    from types import SimpleNamespace

    import numpy as np

    from app.dashboard.solvejob import RequestError, SolveRequest
    from app.dashboard.tabs.scenario import ScenarioTab
    from core.mintime.scenario import MinTimeError, Scenario

    tab = ScenarioTab(SimpleNamespace(client=SimpleNamespace(gui=gui)))
    tab.build()

    def takes(make, **kw) -> bool:
        try:
            make(**kw)
        except (MinTimeError, RequestError):
            return False
        return True

    v0s = (-1.0, 1.0, 3.5, 3.6, 5.0, 300.0, 400.0, 500.0, float(np.nextafter(500.0, 600.0)), 600.0)
    mus = (-0.1, 0.0, 1e-3, 0.05, 0.2, 1.5, 1.8, 2.0, float(np.nextafter(2.0, 3.0)), 5.0)
    for field, name, values in ((tab.f_v0, "v0_kmh", v0s), (tab.f_mu, "mu", mus)):
        verdicts = []
        for v in values:
            core = takes(Scenario, track="hairpin", **{name: v})
            assert takes(SolveRequest, **{name: v}) == core, (name, v)
            assert field.submit(repr(v)) == core and (field.error is None) == core and field.msg.visible != core, \
                (name, v, field.error)
            verdicts.append(core)
        assert True in verdicts and False in verdicts  # both sides of each end were tried
        assert field.submit("100" if name == "v0_kmh" else "1")
    assert not tab.f_v0.submit("2")
    assert tab.f_v0.error == "Entry speed [km/h]: 2 km/h refused, valid range 3.6 to 500 km/h"
    assert not tab.f_mu.submit("0")
    assert tab.f_mu.error == "Friction μ: 0 refused, valid range 0 (excluded) to 2"
    assert "valid: 0 (excluded) to 2" in tab.f_mu.handle.hint
    tab.f_mu.typed("")
    assert tab.f_mu.error == "Friction μ: the box is empty: type a number from 0 (excluded) to 2"
    for kw, msg in ((dict(v0_kmh=2.0), "v0_kmh must be a number from 3.6 to 500 km/h, got 2.0"),
                    (dict(mu=True), "mu must be a number from 0 (excluded) to 2, got True"),
                    (dict(mu=0.0), "mu must be a number from 0 (excluded) to 2, got 0.0")):
        with pytest.raises(RequestError) as e:
            SolveRequest(**kw)
        assert str(e.value) == msg
