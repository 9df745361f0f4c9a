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
