"""The dashboard's Study tab without a browser (issue 10 items 5 and 7): sweep requests and their
refusals, the core.study run behind them (cancel, resume), the sweep plot (a case that did not
solve is never a time), the tab's logic on stand-in widgets (rows arriving live, a click loading
the run, opening a study directory; a study of energy budgets: its energy in kWh in the case list,
the plot and the hover text, never for a case that did not solve, and nothing of it in a study
without energy) and the worker running a sweep and a sensitivity."""
from __future__ import annotations

import contextlib
import shutil
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from app.dashboard.jobs import CANCELLED, DONE, RUNNING, Job, JobRunner
from app.dashboard.runs import RunStore
from app.dashboard.solvejob import (
    MAX_SWEEP_CASES,
    RequestError,
    SensitivityRequest,
    SolveRequest,
    StudyRequest,
    run_study,
    scenario_of_run,
    study_of,
    sweep_values,
)
from app.dashboard.tabs.study import (
    ShownStudy,
    StudyTab,
    case_table,
    case_trajectory_path,
    open_study_dir,
    sweep_request,
)
from app.study_plots import sensitivity_figure, sweep_figure
from core.trajectory import Trajectory

BASE = SolveRequest(track="hairpin", ds_m=10.0)
MU3 = (0.6, 0.8, 1.0)


# ----------------------------------------------------------------------------------------
# requests
# ----------------------------------------------------------------------------------------
def test_sweep_values_are_even_and_refuse_bad_ranges():
    assert sweep_values("mu", 0.6, 1.2, 4) == pytest.approx((0.6, 0.8, 1.0, 1.2))
    assert sweep_values("vehicle.motor_power_max_w", 20, 60, 3) == (20000.0, 40000.0, 60000.0)  # kW in, W out
    assert sweep_values("v0_kmh", 120, 60, 3) == (120.0, 90.0, 60.0)  # downwards is a range too
    for args, msg in ((("mu", 0.6, 1.2, 1), "from 2 to"), (("mu", 0.6, 1.2, MAX_SWEEP_CASES + 1), "from 2 to"),
                      (("mu", 0.8, 0.8, 3), "give a range"), (("wings", 0, 1, 3), "unknown sweep parameter")):
        with pytest.raises(RequestError, match=msg):
            sweep_values(*args)


def test_study_request_refusals_are_one_line():
    ok = StudyRequest(base=BASE, parameter="mu", values=MU3)
    assert "sweep Friction μ 0.6 to 1 (3 cases)" in ok.label
    cases = [
        (dict(parameter="vehicle.motor_power_max_w", values=(2e4, 4e4)), "only matters with the motor limits"),
        (dict(base=SolveRequest(track="hairpin", allocation="online qp12")), "minimum-time solves"),
        (dict(base=SolveRequest(track="/tmp/road.geojson")), "GeoJSON"),
        (dict(values=(0.6, 3.0)), r"3.0 refused, valid range 0 \(excluded\) to 2"),
        (dict(values=(0.0, 0.6)), r"0.0 refused, valid range 0 \(excluded\) to 2"),
        (dict(values=(0.6, 0.6)), "given twice"),
        (dict(values=(0.6,)), "2 to 25 cases"),
        (dict(continuation="lukewarm"), "continuation"),
    ]
    for kw, msg in cases:
        d = {**dict(base=BASE, parameter="mu", values=MU3), **kw}
        with pytest.raises(RequestError, match=msg) as e:
            StudyRequest(**d)
        assert "\n" not in str(e.value)
    # the motor sweep is accepted with the motor limits
    StudyRequest(base=SolveRequest(track="hairpin", limits="motors"), parameter="vehicle.motor_power_max_w",
                 values=(2e4, 4e4))


def test_study_request_key_and_round_trip():
    a = StudyRequest(base=BASE, parameter="mu", values=MU3)
    assert StudyRequest.from_dict(a.to_dict()) == a
    assert a.key == StudyRequest(base=BASE, parameter="mu", values=MU3, out="/elsewhere").key
    assert a.key != StudyRequest(base=BASE, parameter="mu", values=(0.6, 0.8)).key
    assert a.key != StudyRequest(base=BASE, parameter="mu", values=MU3, continuation="cold").key
    assert a.key != BASE.key and a.kind == "study" and not a.closed_loop


def test_the_sweep_is_a_core_study_around_the_scenario_tab_settings():
    base = SolveRequest(track="hairpin", powertrain="4wim-4ws", allocation="causal", limits="motors", ds_m=10.0,
                        v0_kmh=90.0, mu=0.9)
    st = study_of(StudyRequest(base=base, parameter="vehicle.mass_kg", values=(1000.0, 1200.0), continuation="warm"))
    cases = st.build_cases()
    assert [c.scenario.vehicle.mass_kg for c in cases] == [1000.0, 1200.0]
    for c in cases:
        sc = c.scenario
        assert (sc.powertrain, sc.allocation, sc.limits, sc.ds_m, sc.v0_kmh, sc.mu) == \
            ("4wim-4ws", "causal", "motors", 10.0, 90.0, 0.9)
        assert sc.vehicle.motor_power_max_w == 36000.0  # the rest of the preset is kept
    mu = study_of(StudyRequest(base=base, parameter="mu", values=(0.7, 0.9))).build_cases()
    assert [c.scenario.mu for c in mu] == [0.7, 0.9]
    # the energy model of the Scenario tab goes with the sweep (as with a solve: solvejob.scenario_for)
    from app.dashboard.solvejob import scenario_for

    for energy in ("account", "budget"):
        b = SolveRequest(track="hairpin", ds_m=10.0, energy=energy, energy_kwh=0.3)
        (c,) = [c for c in study_of(StudyRequest(base=b, parameter="mu", values=(1.0, 0.9))).build_cases()
                if c.scenario.mu == 1.0]
        assert c.scenario.to_dict() == scenario_for(b).to_dict()


def test_tab_request_refuses_a_fractional_case_count(tmp_path):
    with pytest.raises(RequestError, match="Cases: 2.5 is not a whole number"):
        sweep_request(BASE, "Friction μ", 0.6, 1.0, 2.5, "check", tmp_path)
    r = sweep_request(BASE, "Entry speed", 60, 120, 3, "cold", tmp_path)
    assert r.values == (60.0, 90.0, 120.0) and r.out == str(tmp_path / r.key[:16])


# ----------------------------------------------------------------------------------------
# a real (tiny) sweep, run as the worker runs it
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mu_study(tmp_path_factory):
    """Three friction values on the hairpin at ds 10 m, solved in this process by solvejob.run_study."""
    out = tmp_path_factory.mktemp("study") / "mu"
    req = StudyRequest(base=BASE, parameter="mu", values=MU3, continuation="warm", out=str(out))
    rows, reports = [], []
    res = run_study(req, progress=reports.append, cancel=threading.Event(), on_case=rows.append)
    return req, res, rows, reports


def test_sweep_rows_arrive_per_case_and_the_physics_holds(mu_study):
    req, res, rows, reports = mu_study
    assert res["status"] == "done" and res["message"] == "3 of 3 cases solved"
    assert sorted(r["mu"] for r in rows) == list(MU3) and all(r["ok"] for r in rows)
    times = [r["time_s"] for r in sorted(rows, key=lambda r: r["mu"])]
    assert times[0] > times[1] > times[2]  # more grip, less time
    fr = [r.fraction for r in reports]
    assert reports and 0.0 <= min(fr) and max(fr) < 1.0  # a fraction of the whole sweep
    assert max(r.fraction for r in reports if r.stage == "case 1 of 3") <= 1 / 3 + 1e-9
    assert min(r.fraction for r in reports if r.stage == "case 3 of 3") >= 2 / 3 - 1e-9
    assert {r.stage for r in reports} >= {"case 1 of 3", "case 3 of 3"}


def test_a_resumed_sweep_reports_its_finished_rows_and_runs_nothing(mu_study):
    req, _, _, _ = mu_study
    rows = []
    res = run_study(req, progress=lambda p: None, cancel=threading.Event(), on_case=rows.append)
    assert res["status"] == "done" and sorted(r["case"] for r in rows) == [0, 1, 2]


# ----------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------
def _rows():
    return [
        {"case": 0, "mu": 0.6, "ok": True, "status": "solved", "time_s": 11.1, "trajectory": "runs/a.npz"},
        {"case": 1, "mu": 0.4, "ok": False, "status": "infeasible", "time_s": None, "trajectory": "runs/b.failed.npz"},
        {"case": 2, "mu": 1.0, "ok": True, "status": "acceptable", "time_s": 8.7, "trajectory": "runs/c.npz"},
    ]


def test_sweep_figure_never_shows_a_failed_case_as_a_time():
    fig = sweep_figure(_rows(), "mu", label="Friction μ", pending=[1.2])
    assert fig.layout.meta["study"] is True
    times = [t for t in fig.data if t.yaxis in (None, "y")]
    assert len(times) == 1 and list(times[0].x) == [0.6, 1.0] and list(times[0].y) == [11.1, 8.7]
    assert list(times[0].customdata) == [0, 2]
    bad = next(t for t in fig.data if t.name.startswith("not solved"))
    assert bad.yaxis == "y2" and list(bad.x) == [0.4] and list(bad.text) == ["infeasible"] and list(bad.customdata) == [1]
    to_come = next(t for t in fig.data if t.name == "to come")
    assert to_come.yaxis == "y2" and list(to_come.x) == [1.2] and to_come.customdata is None  # nothing to click yet
    assert "2 solved, 1 not solved, 1 to come of 4" in fig.layout.title.text


def test_sweep_figure_units_and_groups():
    rows = [{"case": k, "p": p, "pt": pt, "ok": True, "time_s": t} for k, (p, pt, t) in
            enumerate([(20e3, "a", 10.0), (40e3, "a", 9.0), (20e3, "b", 11.0), (40e3, "b", 9.5)])]
    fig = sweep_figure(rows, "p", label="Motor power", unit="kW", si_per_unit=1000.0, group_by=("pt",))
    assert [list(t.x) for t in fig.data] == [[20.0, 40.0], [20.0, 40.0]]
    assert [t.name for t in fig.data] == ["pt a", "pt b"] and fig.layout.xaxis.title.text == "Motor power [kW]"


def test_energy_figure_keeps_cases_without_an_energy_off_the_axis():
    """The battery energy against the axis: a failed case and a solved case without the energy model
    are on the strip (never an energy of 0), the hover names kWh and each point's time."""
    rows = _rows()
    rows[0]["energy_kwh"], rows[2]["energy_kwh"] = 0.1234, 0.0987
    rows[1]["energy_kwh"] = 0.5  # a failed case never shows an energy, even with a (stray) figure
    rows.append({"case": 3, "mu": 0.8, "ok": True, "status": "solved", "time_s": 9.5, "energy_kwh": None})
    fig = sweep_figure(rows, "mu", label="Friction μ", column="energy_kwh")
    (line,) = [t for t in fig.data if t.yaxis in (None, "y")]
    assert list(line.x) == [0.6, 1.0] and list(line.y) == [0.1234, 0.0987] and list(line.customdata) == [0, 2]
    assert "energy %{y:.4f} kWh" in line.hovertemplate and list(line.text) == ["<br>time 11.100 s", "<br>time 8.700 s"]
    (strip,) = [t for t in fig.data if t.yaxis == "y2"]
    assert list(strip.customdata) == [1, 3] and list(strip.text) == ["infeasible", "no energy"]
    assert list(strip.y) == [0.0, 0.0] and "no battery energy" in strip.hovertemplate
    assert fig.layout.yaxis.title.text == "net battery energy [kWh]" and fig.layout.yaxis2.title.text == "no energy"
    assert "battery energy against Friction μ" in fig.layout.title.text
    assert "2 solved with energy, 1 without, 1 not solved of 4" in fig.layout.title.text
    # the time figure of the same rows: every solved case, its energy in the hover where it has one
    fig = sweep_figure(rows, "mu", label="Friction μ")
    (line,) = [t for t in fig.data if t.yaxis in (None, "y")]
    assert list(line.customdata) == [0, 3, 2] and list(line.text) == ["<br>energy 0.1234 kWh", "", "<br>energy 0.0987 kWh"]
    # without energy the hover is as before: no text, no kWh
    (line,) = [t for t in sweep_figure(_rows(), "mu").data if t.yaxis in (None, "y")]
    assert line.text is None and "kWh" not in line.hovertemplate


def test_sensitivity_figure_integrates_to_the_whole_run():
    s = np.linspace(0.0, 100.0, 11)
    local = np.full(11, -0.1)
    local[-1] = 0.0  # a lap's closing sample
    fig = sensitivity_figure(s, np.full(11, 0.05), local)
    per_m = np.asarray(fig.data[1].y)  # ms per 0.01 mu per m
    assert np.sum(per_m[:-1] * 10.0) == pytest.approx(1e3 * 0.01 * local.sum())
    assert "Σ -10.0 ms" in fig.layout.annotations[1].text
    assert list(fig.data[0].y) == pytest.approx([50.0] * 11)


# ----------------------------------------------------------------------------------------
# the tab on stand-in widgets
# ----------------------------------------------------------------------------------------
class _Handle(SimpleNamespace):
    def on_update(self, fn):
        self.cb = fn

    on_click = on_upload = on_update


class FakeGui:
    """Just enough of viser's client.gui for a tab: handles remember what the tab sets."""

    def __init__(self):
        self.plots = []

    def _h(self, value=None, **kw):
        return _Handle(value=value, content="", visible=kw.get("visible", True), disabled=kw.get("disabled", False),
                       label=kw.get("label", ""), hint=kw.get("hint"), step=kw.get("step"), cb=None, figure=None,
                       _impl=SimpleNamespace(uuid="u1"), options=kw.get("options"))

    def add_markdown(self, content="", **kw):
        h = self._h(**kw)
        h.content = content
        return h

    def add_dropdown(self, label, options, initial_value=None, **kw):
        return self._h(initial_value if initial_value is not None else options[0], label=label, options=options, **kw)

    def add_number(self, label, initial, **kw):
        return self._h(initial, label=label, **kw)

    def add_slider(self, label, min, max, step, initial_value, **kw):
        return self._h(initial_value, label=label, step=step, **kw)

    def add_text(self, label, initial_value="", **kw):
        return self._h(initial_value, label=label, **kw)

    def add_button(self, label, **kw):
        return self._h(label=label, **kw)

    def add_progress_bar(self, value, **kw):
        return self._h(value, **kw)

    def add_folder(self, label, **kw):
        return contextlib.nullcontext()

    def add_plotly(self, figure, **kw):
        h = self._h(**kw)
        h.figure = figure
        self.plots.append(h)
        return h


def _tab(tmp_path, scenario_request=None):
    """A built StudyTab in a stand-in session: a real run store, jobs recorded, not run."""
    submitted = []
    store = RunStore(None)
    selected = []

    class Jobs:
        def join(self, req, client_id):
            return None

        def jobs_ahead(self, job):
            return 0

        def cancel(self, job_id, by):
            submitted[-1].cancel_requested = True

    def submit(req, owner, track=None):
        job = Job(id=len(submitted) + 1, request=req, owner=owner)
        submitted.append(job)
        return job

    scen = SimpleNamespace(request=scenario_request or (lambda: (BASE, None)))
    dash = SimpleNamespace(workdir=tmp_path, uploads_dir=tmp_path, store=store, jobs=Jobs(), submit=submit)
    session = SimpleNamespace(client=SimpleNamespace(gui=FakeGui()), client_id=7, dash=dash, run=None,
                              tab=lambda cls: scen, default_compares=lambda run: [],
                              select_run=lambda run, cs: selected.append(run) or setattr(session, "run", run))
    tab = StudyTab(session)
    tab.build()
    return tab, submitted, selected


def test_tab_refuses_bad_fields_visibly_and_submits_a_sweep(tmp_path):
    tab, submitted, _ = _tab(tmp_path)
    assert not tab.f_to.submit("3")  # out of range: refused next to the field
    assert tab.f_to.msg.visible and "To: 3 refused, valid range 0 (excluded) to 2" in tab.f_to.msg.content
    tab.run_sweep()
    assert not submitted and "not run: To: 3 refused" in tab.w_status.content
    assert tab.f_to.submit("1.0") and tab.f_n.submit("3")
    tab.run_sweep()
    (job,) = submitted
    assert job.request.values == pytest.approx(MU3) and job.request.out.startswith(str(tmp_path / "studies"))
    assert not tab.w_cancel.disabled and "starting" in tab.w_status.content
    # the plot shows the three cases to come before any result
    fig = tab.gui.plots[0].figure
    assert next(t for t in fig.data if t.name == "to come").x == pytest.approx(MU3)
    tab.cancel()
    assert job.cancel_requested


def test_only_the_browser_that_started_a_sweep_cancels_it(tmp_path):
    tab, submitted, _ = _tab(tmp_path)
    tab.f_to.submit("1.0") and tab.f_n.submit("3")
    tab.run_sweep()
    (job,) = submitted
    job.owner = 8  # another browser's sweep, joined by this one
    tab.cancel()
    assert not getattr(job, "cancel_requested", False)
    assert "this sweep was started by another browser: only that browser can cancel it" in tab.w_status.content
    job.owner = 7
    tab.cancel()
    assert job.cancel_requested


def test_tab_refuses_a_motor_sweep_under_friction_limits(tmp_path):
    tab, submitted, _ = _tab(tmp_path)
    tab.w_param.value = "Motor power (each)"
    tab._on_param()
    assert tab.f_from.value == 20.0 and tab.f_from.unit == "kW" and tab.f_from.hi == 300.0
    tab.run_sweep()
    assert not submitted and "only matters with the motor limits" in tab.w_status.content


def test_rows_arrive_live_and_a_click_loads_that_run(tmp_path, mu_study):
    req, _, rows, _ = mu_study
    tab, submitted, selected = _tab(tmp_path)
    assert tab.f_n.submit("3") and tab.f_to.submit("1.0")
    tab.run_sweep()
    job = submitted[0]
    tab.shown.directory = Path(req.out)  # the sweep of the fixture, already solved there
    job.state = RUNNING
    for k, row in enumerate(sorted(rows, key=lambda r: r["case"]), start=1):
        job.rows.append(row)
        tab.on_job(job, None)
        fig = tab.gui.plots[0].figure
        timed = [t for t in fig.data if t.yaxis in (None, "y")]
        assert sum(len(t.x) for t in timed) == k  # one more point per arrived case
        assert f"{k} of 3 cases done" in tab.w_status.content
    job.state = DONE
    tab.on_job(job, None)
    assert "to come" not in [t.name for t in tab.gui.plots[0].figure.data]
    # a click on the mu = 0.6 point (case 0): the browser script writes "0|n" into the hidden field
    tab.w_pick.value = "0|1"
    tab.w_pick.cb(SimpleNamespace(client=object()))
    (run,) = selected
    assert run.traj.scenario["mu"] == 0.6 and run.origin == "study"
    assert "Friction μ 0.6" in run.name and tab.session.dash.store.get(run.key) is run
    assert "showing case 0 (Friction μ 0.6)" in tab.w_pick_msg.content
    assert f"{run.traj.duration_s:.3f} s" in tab.w_pick_msg.content


def test_opening_a_study_directory_and_its_refusals(tmp_path, mu_study):
    req, _, _, _ = mu_study
    shown = open_study_dir(req.out)
    assert shown.axis == "mu" and sorted(shown.rows) == [0, 1, 2] and shown.label == "Friction μ"
    assert case_trajectory_path(shown, 1).is_file()
    for text, msg in (("", "give the directory"), (str(tmp_path / "nope"), "no such directory"),
                      (str(tmp_path), "not a study directory")):
        with pytest.raises(RequestError, match=msg):
            open_study_dir(text)
    bad = ShownStudy(directory=tmp_path, axis="mu", label="mu",
                     rows={0: {"case": 0, "trajectory": "../../etc/passwd"}, 1: {"case": 1, "status": "error",
                                                                                    "message": "worker died"}})
    with pytest.raises(RequestError, match="outside the study directory"):
        case_trajectory_path(bad, 0)
    with pytest.raises(RequestError, match="case 1 .error. has no run to show: worker died"):
        case_trajectory_path(bad, 1)
    # through the tab: the same plot, a click loads the run
    tab, _, selected = _tab(tmp_path)
    tab.w_dir.value = req.out
    tab.open_dir()
    assert "3 cases, 3 solved" in tab.w_open_msg.content
    assert tab.show_case(2) is selected[0] and selected[0].traj.scenario["mu"] == 1.0
    tab.w_dir.value = str(tmp_path / "nope")
    tab.open_dir()
    assert "no such directory" in tab.w_open_msg.content


def test_a_running_sweep_never_writes_into_a_study_opened_meanwhile(tmp_path, mu_study):
    """A study directory opened while this browser's sweep runs: the sweep's next rows went into the
    opened study's cases by case index (its case 0 then showed the sweep's time and status), and
    the plot was redrawn from the mix. The opened study stays as read; the status line still
    follows the sweep."""
    req, _, _, _ = mu_study
    tab, submitted, _ = _tab(tmp_path)
    assert tab.f_n.submit("3") and tab.f_to.submit("1.0")
    tab.run_sweep()
    job = submitted[0]
    tab.w_dir.value = req.out
    tab.open_dir()
    opened = {k: dict(r) for k, r in tab.shown.rows.items()}
    drawn = tab.gui.plots[0].figure
    job.state = RUNNING
    job.rows.append({"case": 0, "mu": 0.6, "ok": False, "status": "infeasible", "time_s": None})
    tab.on_job(job, None)
    assert tab.shown.rows == opened and tab.gui.plots[0].figure is drawn
    assert "1 of 3 cases done (0 solved)" in tab.w_status.content
    job.state = DONE
    tab.on_job(job, None)
    assert tab.shown.rows == opened and tab.gui.plots[0].figure is drawn
    tab.run_sweep()  # the sweep shown again: its own rows
    assert tab.shown.directory != Path(req.out).resolve() and tab.shown.axis == "mu"


# ----------------------------------------------------------------------------------------
# a real study of energy budgets (hairpin, 5 m, the study engine) opened in the tab
# ----------------------------------------------------------------------------------------
ENERGY = ("energy_kwh", "regen_kwh", "losses_kwh")
BUDGETS = {"name": "budgets", "base": {"track": "hairpin", "limits": "motors", "ds_m": 5.0},
           "axes": {"energy_kwh": [0.12, 0.2]}}
"""A binding budget (0.12 kWh) and a loose one (the minimum time uses about 0.150 kWh)."""


@pytest.fixture(scope="module")
def budget_study(tmp_path_factory):
    """(directory, a failed case's row, its run's energy): the budgets study, and a case of the same budget axis that
    did not solve (3 iterations; its run carries energy figures, its row none), from its own study."""
    from core.study.run import run_study as core_run_study
    from core.study.spec import study_from_dict
    from core.study.table import read_table

    root = tmp_path_factory.mktemp("budgets")
    res = core_run_study(study_from_dict(BUDGETS), root / "s", executor="serial")
    assert res.ok, read_table(res.table_path)[1]
    bad = {**BUDGETS, "name": "bad", "base": {**BUDGETS["base"], "options": {"max_iter": 3}},
           "axes": {"energy_kwh": [0.15]}}
    (row,) = read_table(core_run_study(study_from_dict(bad), root / "bad", executor="serial").table_path)[1]
    assert row["status"] == "failed" and all(row[c] is None for c in ENERGY)
    extra = Trajectory.load(root / "bad" / row["trajectory"]).stats.extra
    assert extra["energy_kwh"] > 0  # the run has a figure: the tab must not take it from there
    for f in (root / "bad" / row["trajectory"]).parent.glob(Path(row["trajectory"]).name.split(".")[0] + ".*"):
        shutil.copy(f, root / "s" / "runs")  # its run beside the others (a click on it loads it)
    return root / "s", row, extra["energy_kwh"]


def _cells(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()]


def test_an_energy_study_shows_its_battery_energy_in_kwh(tmp_path, budget_study):
    d, bad, bad_energy = budget_study
    tab, _, selected = _tab(tmp_path)
    tab.w_dir.value = str(d)
    tab.open_dir()
    sh = tab.shown
    assert sh.axis == "axis:energy_kwh" and (sh.label, sh.unit) == ("Energy budget", "kWh")
    extra = {k: Trajectory.load(d / r["trajectory"]).stats.extra for k, r in sh.rows.items()}
    energy = {k: e["energy_kwh"] for k, e in extra.items()}
    assert energy[0] == pytest.approx(0.12, rel=1e-3) and 0.13 < energy[1] < 0.19  # the budget binds, or not

    # the case list: time and the three energy columns in their units, each the run's own figure
    assert tab.w_cases.visible
    head, rule, *lines = _cells(tab.w_cases.content)
    assert head == ["case", "Energy budget [kWh]", "status", "time [s]", "energy [kWh]", "regen [kWh]",
                    "losses [kWh]"] and set(rule) == {"---"}
    for k, cells in zip((0, 1), lines):
        assert cells[:3] == [str(k), f"{sh.rows[k]['axis:energy_kwh']:.4g}", "solved"]
        assert cells[3] == f"{Trajectory.load(d / sh.rows[k]['trajectory']).duration_s:.3f}"
        assert cells[4:] == [f"{extra[k][c]:.4f}" for c in ENERGY]

    # the plot: the time first (each point's energy in its hover), then the battery energy chosen
    assert tab.w_quantity.visible and tab.w_quantity.options == ("manoeuvre time", "battery energy")
    fig = tab.gui.plots[0].figure
    (line,) = [t for t in fig.data if t.yaxis in (None, "y")]
    assert fig.layout.yaxis.title.text == "time [s]"
    assert list(line.text) == [f"<br>energy {energy[k]:.4f} kWh" for k in (0, 1)]
    tab.w_quantity.value = "battery energy"
    tab.w_quantity.cb(None)
    fig = tab.gui.plots[0].figure
    (line,) = [t for t in fig.data if t.yaxis in (None, "y")]
    assert list(line.x) == [0.12, 0.2] and list(line.y) == [energy[0], energy[1]] and list(line.customdata) == [0, 1]
    assert fig.layout.xaxis.title.text == "Energy budget [kWh]"
    assert fig.layout.yaxis.title.text == "net battery energy [kWh]" and "kWh" in line.hovertemplate
    assert "budgets: battery energy against Energy budget" in fig.layout.title.text

    # a click on a point: its time and energy
    run = tab.show_case(0)
    assert run is selected[0]
    assert tab.w_pick_msg.content.endswith(f": {run.traj.duration_s:.3f} s · battery energy {energy[0]:.4f} kWh")

    # a case that did not solve: on the strip, a dash in every figure cell, never 0 or nan
    sh.rows[2] = {**bad, "case": 2}
    tab._draw()
    fig = tab.gui.plots[0].figure
    (line,) = [t for t in fig.data if t.yaxis in (None, "y")]
    (strip,) = [t for t in fig.data if t.yaxis == "y2"]
    assert list(line.customdata) == [0, 1] and list(strip.customdata) == [2] and list(strip.text) == ["failed"]
    assert list(strip.x) == [0.15]
    failed = _cells(tab.w_cases.content)[-1]
    assert failed == ["2", "0.15", "failed", "—", "—", "—", "—"]
    tab.show_case(2)
    assert tab.w_pick_msg.content == "showing case 2 (Energy budget 0.15 kWh): failed: no manoeuvre time"
    # back to the time: the failed case is a cross there too, and its energy nowhere
    tab.w_quantity.value = "manoeuvre time"
    tab.w_quantity.cb(None)
    fig = tab.gui.plots[0].figure
    assert [list(t.customdata) for t in fig.data] == [[0, 1], [2]]
    assert f"{bad_energy:.4f}" not in tab.w_cases.content and "nan" not in tab.w_cases.content.lower()


def test_the_case_list_of_a_study_of_several_axes_names_the_other_axes():
    """A study of allocation x energy budget opened in the tab listed its cases by the budget alone:
    "0.05 | solved | 9.285" and "0.05 | solved | 9.419" with no word of which was causal; the list
    and a click's line name the other axes (in the GUI's units: a mass axis in kg, power in kW)."""
    rows = {k: {"case": k, "allocation": a, "axis:energy_kwh": b, "vehicle.motor_power_max_w": 36000.0, "ok": True,
                "status": "solved", "time_s": t, "energy_kwh": b, "regen_kwh": 0.1, "losses_kwh": 0.02}
            for k, (a, b, t) in enumerate((("optimal", 0.05, 9.285), ("causal", 0.05, 9.419)))}
    sh = ShownStudy(directory=Path("."), axis="axis:energy_kwh", label="Energy budget", unit="kWh",
                    group_by=("allocation", "vehicle.motor_power_max_w"), rows=rows)
    head, _, first, second = _cells(case_table(sh))
    assert head[:5] == ["case", "Energy budget [kWh]", "allocation", "Motor power (each) [kW]", "status"]
    assert first[:6] == ["0", "0.05", "optimal", "36", "solved", "9.285"]
    assert second[:6] == ["1", "0.05", "causal", "36", "solved", "9.419"]
    assert sh.where(rows[1]) == "Energy budget 0.05 kWh, allocation causal, Motor power (each) 36 kW"
    single = ShownStudy(directory=Path("."), axis="mu", label="Friction μ", rows={0: {"case": 0, "mu": 0.6}})
    assert single.where(single.rows[0]) == "Friction μ 0.6"


def test_a_study_without_energy_shows_times_alone(tmp_path, mu_study):
    req, _, _, _ = mu_study
    tab, _, _ = _tab(tmp_path)
    tab.w_dir.value = req.out
    tab.open_dir()
    assert not tab.w_quantity.visible and not tab.w_cases.visible and tab.w_cases.content == ""
    fig = tab.gui.plots[0].figure
    assert "manoeuvre time against Friction μ" in fig.layout.title.text and fig.layout.yaxis.title.text == "time [s]"
    assert all(t.text is None and "kWh" not in t.hovertemplate for t in fig.data)
    tab.w_quantity.value = "battery energy"  # even if chosen once: no energy, no energy plot
    tab.w_quantity.cb(None)
    assert tab.gui.plots[0].figure.layout.yaxis.title.text == "time [s]"
    tab.show_case(0)
    assert "kWh" not in tab.w_pick_msg.content
    # the case list itself, asked for, has empty energy cells (no energy model), never 0
    assert {c for line in _cells(case_table(tab.shown))[2:] for c in line[4:]} == {"—"}


def test_sensitivity_button_refuses_without_a_solved_run(tmp_path):
    from helpers import circle_run

    from app.dashboard.runs import Run

    tab, submitted, _ = _tab(tmp_path)
    tab.sensitivity()
    assert "show a solved minimum-time run first" in tab.w_sens_msg.content
    tab.session.run = Run(key="k", traj=circle_run())
    tab.sensitivity()
    assert not submitted and "show a solved minimum-time run first" in tab.w_sens_msg.content


def test_a_run_rebuilds_its_exact_scenario(mu_study):
    req, _, rows, _ = mu_study
    traj = Trajectory.load(Path(req.out) / rows[0]["trajectory"])
    from core.trajectory import scenario_hash

    assert scenario_hash(scenario_of_run(traj).to_dict()) == scenario_hash(traj.scenario)
    from helpers import circle_run

    with pytest.raises(RequestError, match="minimum-time run"):
        scenario_of_run(circle_run())


# ----------------------------------------------------------------------------------------
# the real worker process
# ----------------------------------------------------------------------------------------
def _wait(job, timeout):
    end = time.time() + timeout
    while not job.final and time.time() < end:
        time.sleep(0.05)
    assert job.final, f"job {job.id} still {job.state}"


@pytest.mark.slow
def test_worker_runs_a_sweep_live_cancels_one_and_computes_a_sensitivity(tmp_path):
    import os

    from core.study.table import read_table

    seen = []
    env = dict(os.environ, TORQUELAB_CACHE=str(tmp_path / "cache"))
    r = JobRunner(lambda job: seen.append((job.id, job.state, len(job.rows))), tmp_path / "jobs", env=env,
                  cancel_grace_s=20.0)
    try:
        req = StudyRequest(base=BASE, parameter="mu", values=MU3, continuation="check", out=str(tmp_path / "sweep"))
        job = r.submit(req, owner=1)
        _wait(job, 300)
        assert job.state == DONE, job.message
        assert job.message == "3 of 3 cases solved" and job.result_path == str(tmp_path / "sweep")
        assert sorted(row["case"] for row in job.rows) == [0, 1, 2]
        counts = [n for i, s, n in seen if i == job.id]
        assert counts[-1] == 3 and any(0 < n < 3 for n in counts)  # rows arrived before the end
        _, table = read_table(tmp_path / "sweep" / "results.csv")
        assert [row["time_s"] for row in table] == pytest.approx([row["time_s"] for row in
                                                                  sorted(job.rows, key=lambda x: x["case"])])
        # a sensitivity of case 1: the per-node split sums to the global d T / d mu
        sens = r.submit(SensitivityRequest(run=str(tmp_path / "sweep" / table[1]["trajectory"]), label="mu 0.8"), owner=1)
        _wait(sens, 300)
        assert sens.state == DONE and sens.status in ("solved", "acceptable"), sens.message
        traj = Trajectory.load(sens.result_path)
        info = traj.stats.extra["sensitivity"]
        assert float(np.sum(traj["d_time_d_mu_local"])) == pytest.approx(info["d_time_d_param"]["mu"], rel=1e-6)
        assert info["d_time_d_param"]["mu"] < 0  # more grip, less time
        assert info["time_s"] == pytest.approx(table[1]["time_s"], rel=1e-4)  # the same optimum as the shown run
        # a longer sweep (causal, finer grid) cancelled while its first case solves
        long = r.submit(StudyRequest(base=SolveRequest(track="hairpin", allocation="causal", ds_m=2.5),
                                     parameter="mu", values=(0.7, 0.8, 0.9), continuation="cold",
                                     out=str(tmp_path / "long")), owner=1)
        end = time.time() + 120
        while long.iteration < 3 and not long.final and time.time() < end:
            time.sleep(0.05)
        assert not long.final, "the sweep ended before it could be cancelled"
        t = time.time()
        r.cancel(long.id)
        _wait(long, 60)
        assert long.state == CANCELLED and "restarted" not in long.message and time.time() - t < 15
        assert not long.rows  # the stopped case is no result
    finally:
        r.stop()



def test_a_finished_sensitivity_is_plotted_and_joins_the_runs_channels(tmp_path, mu_study):
    """The Study tab's button: the job's result is plotted for the shown run, its global derivatives
    listed, and the run itself gets the channels (so Stream to Rerun logs plots/sensitivity/*)."""
    from app.dashboard.solvejob import run_sensitivity
    from app.recording import SENSITIVITY_CHANNELS

    req, _, rows, _ = mu_study
    tab, submitted, _ = _tab(tmp_path)
    tab.w_dir.value = req.out
    tab.open_dir()
    run = tab.show_case(1)  # mu 0.8
    tab.sensitivity()
    (job,) = submitted
    assert isinstance(job.request, SensitivityRequest) and Trajectory.load(job.request.run).duration_s == \
        pytest.approx(run.traj.duration_s)
    out = run_sensitivity(job.request, out=str(tmp_path / "s.npz"), progress=lambda p: None, cancel=threading.Event())
    job.state, job.result_path = DONE, str(out.save(tmp_path / "s.npz"))
    tab.on_job(job, None)
    fig = tab.gui.plots[-1].figure
    assert fig.layout.meta["sensitivity"] is True
    assert "d T / d mu: **-" in tab.w_sens_msg.content and "d T / d vehicle.mass_kg" in tab.w_sens_msg.content
    assert {name for name, *_ in SENSITIVITY_CHANNELS} <= set(run.traj.samples)
    np.testing.assert_allclose(run.traj["d_time_d_mu_local"], out["d_time_d_mu_local"])
    # another run shown: the plot goes; back to this one: it returns without a new job
    tab.on_run_selected(SimpleNamespace(key="other", traj=SimpleNamespace(samples={})), [])
    assert tab.gui.plots[-1].visible is False
    tab.on_run_selected(run, [])
    assert tab.gui.plots[-1].visible is True and len(submitted) == 1
