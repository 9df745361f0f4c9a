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


_FAULT_CASES = [  # (fault, allocation, limits, powertrain)
    ("rl:lost", "optimal", "motors", "4wim-2ws"), ("RR:Derated:0.50", "optimal", "motors", "4wim-4ws"),
    ("rl:lost@2", "optimal", "motors", "4wim-2ws"), ("rl:stuck:300", "optimal", "motors", "4wim-2ws"),
    ("rl:lost", "causal", "motors", "4wim-2ws"), ("rl:lost", "optimal", "friction", "4wim-2ws"),
    ("rl:lost", "optimal", "motors", "axle-diff"), ("xx:lost", "optimal", "motors", "4wim-2ws"),
    ("rl:derated:2", "optimal", "motors", "4wim-2ws"), ("rl:derated", "optimal", "motors", "4wim-2ws"),
]


def test_a_minimum_time_fault_is_refused_exactly_when_the_scenario_refuses_it():
    """The Motor fault of a minimum-time request is checked by core's rules (core.faultcheck, which
    core.mintime.Scenario uses too), with core's messages; the scenario the worker builds carries it,
    its label names it and its key differs from the healthy run's."""
    from app.dashboard.solvejob import RequestError, SolveRequest, scenario_for
    from core.mintime.scenario import MinTimeError, Scenario
    from core.trajectory import scenario_hash

    for fault, alloc, limits, pt in _FAULT_CASES:
        kw = dict(allocation=alloc, limits=limits, powertrain=pt)
        try:
            sc = Scenario(track="hairpin", faults=(fault,), **kw)
            core_msg = None
        except MinTimeError as exc:
            core_msg = str(exc)
        try:
            req = SolveRequest(fault=fault, **kw)
            msg = None
        except RequestError as exc:
            msg = str(exc)
        assert (msg is None) == (core_msg is None), (fault, kw, msg, core_msg)
        if msg is None:
            assert scenario_for(req).faults == sc.faults == (req.fault,) and req.fault == fault.lower().replace("0.50", "0.5")
        else:  # the same sentence, with the dashboard's name for the motor limits
            assert msg == core_msg.replace("--limits motors", "Limits 'motors'"), (fault, kw)
    assert "the minimum-time run takes lost or derated:F" in _refusal(fault="rl:stuck:300", limits="motors")
    assert "whole run" in _refusal(fault="rl:lost@2", limits="motors")
    healthy, lost = SolveRequest(limits="motors"), SolveRequest(limits="motors", fault="rl:lost")
    assert lost.label == "hairpin · 4wim-2ws · optimal · 100 km/h · μ 1 · motors limits · fault rl:lost"
    assert healthy.label == "hairpin · 4wim-2ws · optimal · 100 km/h · μ 1 · motors limits"
    assert lost.key != healthy.key and lost.key == SolveRequest(limits="motors", fault=" RL:lost ".strip()).key
    assert scenario_hash(scenario_for(lost).to_dict()) != scenario_hash(scenario_for(healthy).to_dict())
    # a sweep from the Scenario tab keeps the fault in every case, and says so
    from app.dashboard.solvejob import StudyRequest, study_of

    sweep = StudyRequest(base=lost, parameter="mu", values=(0.8, 1.0))
    assert dict(study_of(sweep).base)["faults"] == ("rl:lost",) and "fault rl:lost" in sweep.label
    assert sweep.key != StudyRequest(base=healthy, parameter="mu", values=(0.8, 1.0)).key
    # with the energy model too (core takes both since commit 2f6a298)
    assert scenario_for(SolveRequest(limits="motors", fault="rl:lost", energy="budget", energy_kwh=0.2)).faults == ("rl:lost",)


def _refusal(**kw) -> str:
    from app.dashboard.solvejob import RequestError, SolveRequest

    with pytest.raises(RequestError) as e:
        SolveRequest(**kw)
    return str(e.value)


def test_checking_a_minimum_time_fault_does_not_load_the_solver():
    """The dashboard process never imports core.mintime (tests/test_dashboard_jobs.py): the fault's
    check goes through core.faultcheck."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    code = ("import json, sys\n"
            "from app.dashboard.solvejob import RequestError, SolveRequest\n"
            "import app.dashboard.tabs.scenario\n"
            "assert SolveRequest(limits='motors', fault='rl:lost').fault == 'rl:lost'\n"
            "try:\n    SolveRequest(limits='motors', fault='rl:lost@1')\nexcept RequestError:\n    pass\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('core.mintime', 'core.closedloop')))))\n")
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=root,
                         env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []


def test_the_motor_fault_field_takes_each_modes_syntax_and_refuses_next_to_it(gui):
    from types import SimpleNamespace

    from app.dashboard.solvejob import RequestError
    from app.dashboard.tabs.scenario import FAULT_HINTS, ScenarioTab

    tab = ScenarioTab(SimpleNamespace(client=SimpleNamespace(gui=gui)))
    tab.build()
    assert not tab.w_fault.disabled and tab.w_fault.hint == FAULT_HINTS["minimum time"]
    assert "WHEEL:lost or WHEEL:derated:F" in tab.w_fault.hint and not tab.w_fault_msg.visible

    def typed(text: str) -> str | None:
        tab.w_fault.value = text
        tab._check_fault()
        assert tab.w_fault_msg.visible == (tab.fault_error is not None)
        return tab.fault_error

    assert typed("rl:lost") == "Motor fault: a motor fault scales the motor limits; use Limits 'motors'"
    tab.w_limits.value = "motors"
    assert typed("rl:lost") is None
    req, _ = tab.request()
    assert req.fault == "rl:lost" and "fault rl:lost" in req.label and not req.closed_loop
    msg = typed("rl:lost@2")
    assert msg.startswith("Motor fault: 'rl:lost@2': a minimum-time fault holds for the whole run") and "\n" not in msg
    assert "Motor fault" in tab.w_fault_msg.content
    with pytest.raises(RequestError, match="not solved: Motor fault: 'rl:lost@2'"):
        tab.request()
    assert typed("rl:stuck:300").endswith("the minimum-time run takes lost or derated:F")
    assert typed("") is None and tab.request()[0].fault == ""
    # a closed-loop run: the hint says WHEEL:KIND@T_S, and a fault without a time is refused
    tab.w_allocation.value = "online qp12"
    tab._on_allocation()
    assert tab.w_fault.hint == FAULT_HINTS["closed loop"] and "WHEEL:KIND@T_S" in tab.w_fault.hint
    assert "missing fault time" in typed("rl:lost")
    assert typed("rl:lost@2") is None and tab.request()[0].fault == "rl:lost@2"
    tab.w_allocation.value = "optimal"   # back: the closed-loop fault is refused under the field at once
    tab._on_allocation()
    assert "whole run" in tab.fault_error and tab.w_fault_msg.visible
