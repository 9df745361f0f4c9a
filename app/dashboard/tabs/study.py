"""The Study tab: sweep one parameter of the Scenario tab's settings, open a finished study, and
see where on the road the shown run's time is won or lost.

* **Sweep**: μ, the entry speed, the mass or a motor limit from a value to another in N cases.
  The sweep is a :class:`core.study.spec.Study` run by :func:`core.study.run.run_study` in the
  dashboard's worker process (a :class:`~app.dashboard.solvejob.StudyRequest` job: never in the
  viser thread), in a directory of its own (the same sweep again resumes there). Each case's row
  arrives as it finishes and the plot (:func:`app.study_plots.sweep_figure`) grows; a case that
  did not solve is a cross on the "no time" strip, never a time. Cancel stops the running solve.
* **Open**: a directory written by ``torquelab study run --out DIR`` is shown the same way.
* **Energy**: when a solved case has the battery energy it used (the energy model: the Scenario
  tab's energy setting, or an opened study's ``energy`` / ``energy_kwh`` cases), a **Plot** choice
  shows the energy against the axis instead of the time, and a list of the cases gives time and
  energy in their units (:func:`case_table`; a case that did not solve has no energy, never 0).
  The cases keep the study's order: energies are compared only at equal time, so there is no
  energy ranking. Without such a case the tab shows the time alone, as before.
* **Click a point**: that case's run is added to the run store and shown in the 3D view and
  the plots (the session's own ``select_run``). The click is read in the browser by a small
  script (:data:`PICK_SCRIPT`: viser 1.1 has no plotly events) and sent back through a hidden
  text field, like the plots' click-to-seek (:mod:`app.dashboard.browser`).
* **Where is the time won?**: the shown run is solved again in the worker from itself
  (:func:`core.study.sensitivity.sensitivities`): time density dt/ds and d T / d μ of the local
  friction along s (:func:`app.study_plots.sensitivity_figure`), and d T / d μ, mass, power.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from app.dashboard.fields import CheckedNumber, error_md, esc
from app.dashboard.guard import user_message
from app.dashboard.jobs import CANCELLED, DONE, FAILED, QUEUED, RUNNING, Job
from app.dashboard.runs import PLOT_CONFIG, Run
from app.dashboard.solvejob import (
    MAX_SWEEP_CASES,
    SWEEP_CONTINUATIONS,
    SWEEP_PARAMETERS,
    RequestError,
    SensitivityRequest,
    StudyRequest,
    sweep_values,
)
from app.dashboard.tabs.base import Tab
from core.validation import is_number

log = logging.getLogger(__name__)

PICK_LABEL = "tl-study-pick"
SENSITIVITY_CHANNELS = ("time_density_spm", "d_time_d_mu_local")
"""The sample channels of a sensitivity result (``torquelab sensitivity --out``, ``app.recording``)."""
OK_STATUSES = ("solved", "acceptable")
PLOT_CHOICES = ("time_s", "energy_kwh")
"""The result columns the plot offers (:data:`app.study_report.QUANTITIES`), the first by default."""
RESULT_AXES = {"axis:energy_kwh": ("Energy budget", "kWh"), "axis:time_s": ("Time bound", "s")}
"""Words and unit of an opened study's axis named like a result column (:func:`core.study.table.axis_column`)."""
STEPS = {"mu": 0.05, "v0_kmh": 5.0, "vehicle.mass_kg": 50.0, "vehicle.motor_power_max_w": 1.0,
         "vehicle.motor_torque_max_nm": 10.0}
"""Arrow step of the From / To fields, per parameter (GUI units)."""

PICK_SCRIPT = r"""
(function () {
  if (window.__tlStudy) { return; }
  const st = window.__tlStudy = { pickId: null, n: 0 };
  const find = () => {
    if (!st.pickId) return null;
    let b = document.querySelector('label[for="' + st.pickId + '"]');
    for (let i = 0; i < 8 && b; i++) {
      const inp = b.querySelector && b.querySelector("input");
      if (inp) return { inp: inp, box: b.parentElement || b };
      b = b.parentElement;
    }
    return null;
  };
  let hidden = null;  // the hidden field's box: once hidden, a DOM change costs one check
  new MutationObserver(() => {
    if (hidden && hidden.isConnected && hidden.style.display === "none") return;
    const f = find();
    if (f) { f.box.style.display = "none"; hidden = f.box; }
  }).observe(document.body, { childList: true, subtree: true });
  const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  // the case under the pointer: the nearest point (within 14 px) of a trace that carries case indices
  st.caseAt = function (gd, clientX, clientY) {
    const fl = gd._fullLayout;
    if (!fl || !(fl.meta || {}).study) return null;
    const r = gd.getBoundingClientRect(), px = clientX - r.left, py = clientY - r.top;
    let best = null, bd = 14;
    (gd._fullData || []).forEach((tr) => {
      if (!tr.customdata || tr.visible === false) return;
      const xa = fl["xaxis" + (tr.xaxis || "x").slice(1)], ya = fl["yaxis" + (tr.yaxis || "y").slice(1)];
      if (!xa || !ya) return;
      for (let i = 0; i < tr.x.length; i++) {
        if (tr.x[i] === null || tr.y[i] === null) continue;
        const dx = xa._offset + xa.l2p(tr.x[i]) - px, dy = ya._offset + ya.l2p(tr.y[i]) - py;
        const d = Math.sqrt(dx * dx + dy * dy);
        if (d < bd) { bd = d; best = tr.customdata[i]; }
      }
    });
    return best;
  };
  st.pick = function (k) {
    const f = find();
    if (!f || k === null || k === undefined) return;
    setter.call(f.inp, String(k) + "|" + (++st.n));
    f.inp.dispatchEvent(new Event("input", { bubbles: true }));
  };
  document.addEventListener("click", (ev) => {
    const gd = ev.target.closest && ev.target.closest(".js-plotly-plot");
    if (!gd) return;
    const k = st.caseAt(gd, ev.clientX, ev.clientY);
    if (k !== null) st.pick(k);
  }, true);
})();
"""


@dataclass
class ShownStudy:
    """The study the tab's plot shows (a running sweep or an opened directory)."""

    directory: Path
    """The study directory (its rows' ``trajectory`` paths are relative to it)."""
    axis: str
    """The column on the x axis."""
    label: str
    """The axis in words."""
    unit: str = ""
    si_per_unit: float = 1.0
    group_by: tuple[str, ...] = ()
    """Other axes of an opened study (one line per combination)."""
    values: tuple[float, ...] = ()
    """A sweep's values (SI), to show the cases still to come."""
    rows: dict[int, dict] = field(default_factory=dict)
    """Results-table rows by case index."""
    name: str = ""
    """The study's name (the track for a sweep): the plot's title starts with it."""

    def pending(self) -> list[float]:
        have = [r.get(self.axis) for r in self.rows.values()]
        return [v for v in self.values
                if not any(isinstance(h, (int, float)) and math.isclose(float(h), v, rel_tol=1e-9, abs_tol=1e-12)
                           for h in have)]

    def has_energy(self) -> bool:
        """Whether a solved case has its battery energy (:func:`app.study_report.has_energy`)."""
        from app.study_report import has_energy

        return has_energy(list(self.rows.values()))

    def figure(self, column: str = "time_s"):
        """The plot of result ``column`` (one of :data:`PLOT_CHOICES`) against the axis."""
        from app.study_plots import sweep_figure
        from app.study_report import QUANTITIES

        title = f"{self.name}: {QUANTITIES[column].title} against {self.label}" if self.name else None
        return sweep_figure(list(self.rows.values()), self.axis, label=self.label, unit=self.unit,
                            si_per_unit=self.si_per_unit, group_by=self.group_by, pending=self.pending(),
                            title=title, column=column)

    def axis_value(self, row: dict) -> str:
        """A row's axis value in the axis's unit, without the unit (``0.6``; empty without one)."""
        v = row.get(self.axis)
        return f"{float(v) / self.si_per_unit:.4g}" if is_number(v) else ""

    def others(self, row: dict) -> list[tuple[str, str, str]]:
        """(words, unit, value) of each other axis of an opened study for ``row`` (the
        allocation, the track, ...: cases of equal x value differ by these)."""
        out = []
        for a in self.group_by:
            label, unit, per = _axis_words(a)
            v = row.get(a)
            out.append((label, unit, f"{float(v) / per:.4g}" if is_number(v) else "—" if v is None else str(v)))
        return out

    def where(self, row: dict) -> str:
        """A case in words: its axis value, then the other axes' (``Energy budget 0.05 kWh, allocation causal``)."""
        value = self.axis_value(row)
        parts = [f"{self.label} {value} {self.unit}".rstrip()] if value else []
        return ", ".join(parts + [f"{label} {v} {unit}".rstrip() for label, unit, v in self.others(row)])


def _axis_words(axis: str) -> tuple[str, str, float]:
    """(words, unit, SI per unit) of a study axis: a sweep parameter's, a result-named axis's or its name."""
    p = SWEEP_PARAMETERS.get(axis)
    if p is not None:
        return p.label, p.unit, p.si_per_unit
    label, unit = RESULT_AXES.get(axis, (axis, ""))
    return label, unit, 1.0


def case_table(shown: ShownStudy) -> str:
    """The shown study's cases as a markdown table (case order): the axis value, status, manoeuvre
    time and the energy columns (:data:`core.study.table.ENERGY_COLUMNS`) with their units in the
    header; a cell without a figure (a case that did not solve, or without the energy model) is
    a dash, never 0 or nan."""
    from app.study_report import QUANTITIES
    from core.study.table import ENERGY_COLUMNS

    axis = f"{shown.label} [{shown.unit}]" if shown.unit else shown.label
    cols = [QUANTITIES[c] for c in ("time_s", *ENERGY_COLUMNS)]
    others = [f"{label} [{unit}]" if unit else label for label, unit, _ in shown.others({})]  # cases of one x differ by them
    head = "| case | " + " | ".join([esc(axis), *map(esc, others), "status", *(f"{q.short} [{q.unit}]" for q in cols)]) \
        + " |"
    lines = [head, "|" + "---|" * (3 + len(others) + len(cols))]
    for k in sorted(shown.rows):
        r = shown.rows[k]
        ok = bool(r.get("ok"))
        cells = [f"{float(r[q.column]):.{q.digits}f}" if ok and is_number(r.get(q.column)) else "—" for q in cols]
        status = esc(str(r.get("status") or "error"))
        lines.append(f"| {k} | {shown.axis_value(r) or '—'} | "
                     + "".join(f"{esc(v)} | " for _, _, v in shown.others(r)) + f"{status} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sweep_request(base, parameter_label: str, lo: float, hi: float, n: float, continuation: str,
                  studies_dir: Path) -> StudyRequest:
    """The :class:`StudyRequest` the tab's fields describe, its directory under ``studies_dir``
    (named by the sweep's hash, so the same sweep resumes); raises RequestError."""
    p = next((q for q in SWEEP_PARAMETERS.values() if q.label == parameter_label), None)
    if p is None:
        raise RequestError(f"unknown sweep parameter {parameter_label!r}")
    if not float(n).is_integer():
        raise RequestError(f"Cases: {n:g} is not a whole number")
    req = StudyRequest(base=base, parameter=p.name, values=sweep_values(p.name, float(lo), float(hi), int(n)),
                       continuation=continuation)
    return replace(req, out=str(Path(studies_dir) / req.key[:16]))


def open_study_dir(text: str) -> ShownStudy:
    """A finished (or partly finished) study directory as a :class:`ShownStudy`; one-line
    :class:`RequestError` if it is none."""
    from app.study_report import load_results, numeric_axes
    from core.study.table import TableError

    raw = text.strip()
    if not raw:
        raise RequestError("give the directory of a study (written by torquelab study run --out DIR)")
    d = Path(raw).expanduser()
    if not d.is_dir():
        raise RequestError(f"{raw}: no such directory")
    if not (d / "results.csv").is_file():
        raise RequestError(f"{raw}: not a study directory (no results.csv; write one with torquelab study run --out DIR)")
    try:
        meta, axes, rows = load_results(d)
    except TableError as exc:
        raise RequestError(" ".join(str(exc).split())) from None
    if not rows:
        raise RequestError(f"{raw}: the study has no finished case yet")
    num = numeric_axes(axes, rows)
    axis = num[0] if num else "case"
    p = SWEEP_PARAMETERS.get(axis)
    label, unit = (p.label, p.unit) if p else RESULT_AXES.get(axis, (axis, ""))
    shown = ShownStudy(directory=d.resolve(), axis=axis, label=label, unit=unit,
                       si_per_unit=p.si_per_unit if p else 1.0, group_by=tuple(a for a in axes if a != axis),
                       name=str(meta.get("name") or d.name))
    shown.rows = {int(r["case"]): r for r in rows if isinstance(r.get("case"), int)}
    return shown


def case_trajectory_path(shown: ShownStudy, case: int) -> Path:
    """The result file of ``case`` (inside the study directory, else RequestError)."""
    row = shown.rows.get(case)
    if row is None:
        raise RequestError(f"case {case} is not in this study")
    rel = row.get("trajectory")
    if not rel:
        raise RequestError(f"case {case} ({row.get('status') or 'error'}) has no run to show: "
                           f"{row.get('message') or 'no result file'}")
    root = shown.directory.resolve()
    path = (root / str(rel)).resolve()
    if root not in path.parents:
        raise RequestError(f"case {case}: its result file lies outside the study directory")
    if not path.is_file():
        raise RequestError(f"case {case}: result file {rel} is missing")
    return path


def sensitivity_text(traj) -> str:
    """The global derivatives of a sensitivity result, one line each (engineering units)."""
    sens = (traj.stats.extra or {}).get("sensitivity") or {}
    lines = [f"re-solved: T = {sens.get('time_s', float('nan')):.3f} s (the shown run: "
             f"{sens.get('run_time_s', float('nan')):.3f} s)"]
    for name, e in (sens.get("engineering") or {}).items():
        lines.append(f"d T / d {esc(name)}: **{float(e['ms']):+.2f} {esc(str(e['per']))}**")
    return "  \n".join(lines)


class StudyTab(Tab):
    title = "Study"
    icon = "chart-dots"

    def __init__(self, session) -> None:
        super().__init__(session)
        self.job: Job | None = None
        """This browser's latest sweep (submitted or joined)."""
        self.sens_job: Job | None = None
        self.shown: ShownStudy | None = None
        """What the plot shows: this browser's sweep or an opened directory."""
        self.sweep: ShownStudy | None = None
        """This browser's sweep (its rows arrive here, and are drawn only while it is the one shown)."""
        self.w_plot: Any = None
        self.w_sens_plot: Any = None
        self._sens: dict[str, Any] = {}
        """Sensitivity results by run key (a run shown again gets its plot back)."""
        self._sens_run_key: str | None = None
        self._drawn: tuple | None = None

    # construction --------------------------------------------------------------------
    def build(self) -> None:
        from app.study_report import QUANTITIES

        gui = self.gui
        gui.add_markdown("Sweep one parameter around the **Scenario** tab's settings (track, powertrain, "
                         "allocation, speed, μ, step, limits, energy). Click a point to show that run.")
        labels = tuple(p.label for p in SWEEP_PARAMETERS.values())
        self.w_param = gui.add_dropdown("Sweep", labels, initial_value=labels[0])
        p = next(iter(SWEEP_PARAMETERS.values()))
        self.f_from = CheckedNumber(gui, "From", p.default[0], p.lo, p.hi, STEPS[p.name], p.unit, lo_open=p.lo_open)
        self.f_to = CheckedNumber(gui, "To", p.default[1], p.lo, p.hi, STEPS[p.name], p.unit, lo_open=p.lo_open)
        self.f_n = CheckedNumber(gui, "Cases", 5, 2, MAX_SWEEP_CASES, 1, "", hint="number of cases, evenly spaced")
        self.w_cont = gui.add_dropdown("Continuation", SWEEP_CONTINUATIONS, initial_value="check",
                                       hint="check: each case from its solved neighbour and cold, the faster kept "
                                            "(a warm start alone may keep a slower local optimum); warm; cold")
        self.w_run = gui.add_button("Run sweep", icon="player-play", color="red")
        self.w_cancel = gui.add_button("Cancel sweep", icon="x", disabled=True, hint="cancel this browser's sweep")
        self.w_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.w_status = gui.add_markdown("")
        self.w_quantity = gui.add_dropdown("Plot", tuple(QUANTITIES[c].title for c in PLOT_CHOICES),
                                           initial_value=QUANTITIES[PLOT_CHOICES[0]].title, visible=False,
                                           hint="what the plot shows against the swept parameter (offered when "
                                                "a solved case has the energy model)")
        self.w_plots = gui.add_folder(None)
        self.w_cases = gui.add_markdown("", visible=False)
        self.w_pick_msg = gui.add_markdown("")
        self.w_dir = gui.add_text("Study directory", "", hint="a directory written by torquelab study run --out DIR")
        self.w_open = gui.add_button("Open study", icon="folder-open")
        self.w_open_msg = gui.add_markdown("")
        self.w_sens = gui.add_button("Where is the time won? (shown run)", icon="route",
                                     hint="solve the shown run again in the worker: dt/ds and d T / d μ of the "
                                          "local friction along s, from the NLP's multipliers")
        self.w_sens_msg = gui.add_markdown("")
        self.w_sens_box = gui.add_folder(None)
        self.w_pick = gui.add_text(PICK_LABEL, "")

        self.w_param.on_update(lambda e: self._on_param())
        self.w_quantity.on_update(lambda e: self._draw())
        self.w_run.on_click(lambda e: self.run_sweep())
        self.w_cancel.on_click(lambda e: self.cancel())
        self.w_open.on_click(lambda e: self.open_dir())
        self.w_sens.on_click(lambda e: self.sensitivity())
        self.w_pick.on_update(self._on_pick)
        bridge = getattr(self.session, "bridge", None)
        if bridge is not None:
            bridge.run_js(PICK_SCRIPT)
            bridge.run_js(f"window.__tlStudy&&(__tlStudy.pickId={json.dumps(self.w_pick._impl.uuid)});")

    @property
    def param(self):
        return next(p for p in SWEEP_PARAMETERS.values() if p.label == self.w_param.value)

    def _on_param(self) -> None:
        p = self.param
        for f, v in ((self.f_from, p.default[0]), (self.f_to, p.default[1])):
            f.set_range(p.lo, p.hi, p.lo_open)
            f.unit = p.unit
            f.set(v)
            f.handle.step = STEPS[p.name]
            f.handle.hint = f"valid: {p.range_text}"

    # sweep ---------------------------------------------------------------------------
    def request(self) -> StudyRequest:
        """The sweep the fields and the Scenario tab describe (RequestError / TrackError if refused)."""
        bad = [f.error for f in (self.f_from, self.f_to, self.f_n) if f.error]
        if bad:
            raise RequestError(f"not run: {bad[0]}")
        from app.dashboard.tabs.scenario import ScenarioTab

        scen = self.session.tab(ScenarioTab)
        if scen is None:
            raise RequestError("no Scenario tab to take the settings from")
        base, _track = scen.request()
        return sweep_request(base, self.w_param.value, self.f_from.value, self.f_to.value, self.f_n.value,
                             self.w_cont.value, self.session.dash.workdir / "studies")

    def run_sweep(self) -> None:
        s = self.session
        try:
            req = self.request()
        except Exception as exc:  # RequestError, TrackError: shown in the GUI
            self.w_status.content = error_md(user_message(exc))
            return
        p = req.sweep
        self.shown = self.sweep = ShownStudy(directory=Path(req.out), axis=p.name, label=p.label, unit=p.unit,
                                             si_per_unit=p.si_per_unit, values=req.values,
                                             name=req.base.track_label or req.base.track)
        joined = s.dash.jobs.join(req, s.client_id)
        self.job = joined if joined is not None else s.dash.submit(req, owner=s.client_id)
        self.w_pick_msg.content = ""
        self.on_job(self.job, None)

    def cancel(self) -> None:
        self.cancel_own_job(self.job, "sweep")

    def _show_job(self, j: Job) -> None:
        s = self.session
        self.w_cancel.disabled = j.final or j.owner != s.client_id
        if j.state in (QUEUED, RUNNING):
            self.w_progress.visible = True
            self.w_progress.value = 100.0 * j.fraction if j.state == RUNNING else 0.0
            if j.state == QUEUED:
                ahead = s.dash.jobs.jobs_ahead(j)
                self.w_status.content = f"waiting: {ahead} job{'s' if ahead != 1 else ''} ahead · {esc(j.request.label)}" \
                    if ahead else f"starting: {esc(j.request.label)}"
            else:
                n_ok = sum(1 for r in j.rows if r.get("ok"))
                self.w_status.content = f"{len({r.get('case') for r in j.rows})} of {len(j.request.values)} cases " \
                    f"done ({n_ok} solved) · {esc(j.summary())}"
            return
        self.w_progress.visible = False
        if j.state == DONE:
            self.w_status.content = f"✔ {esc(j.summary())}"
        elif j.state == CANCELLED:
            self.w_status.content = f"⏹ {esc(j.summary())} (finished cases are kept: run the same sweep to resume)"
        else:
            self.w_status.content = error_md(j.summary())

    # hooks ---------------------------------------------------------------------------
    def on_job(self, job: Job, run: Run | None) -> None:
        if job is self.sens_job:
            self._on_sens_job(job)
            return
        if job is not self.job:
            return
        self._show_job(job)
        sh = self.sweep  # never the study opened meanwhile: its cases are not the sweep's
        if sh is None:
            return
        for row in list(job.rows):
            if isinstance(row.get("case"), int):
                sh.rows[row["case"]] = row
        if job.final and job.state in (DONE, CANCELLED):
            self._reload_table(sh)
        if sh is self.shown:
            self._draw()

    def _reload_table(self, sh: ShownStudy) -> None:
        """The results table as written (the authority once the sweep stopped)."""
        from core.study.table import TableError, read_table

        try:
            _, rows = read_table(sh.directory / "results.csv")
        except TableError:
            return
        sh.rows = {int(r["case"]): r for r in rows if isinstance(r.get("case"), int)}

    @property
    def column(self) -> str:
        """The result column the plot shows (the time unless the study has energy and it is chosen)."""
        from app.study_report import QUANTITIES

        return next((c for c in PLOT_CHOICES if QUANTITIES[c].title == self.w_quantity.value), PLOT_CHOICES[0]) \
            if self.w_quantity.visible else PLOT_CHOICES[0]

    def _draw(self) -> None:
        sh = self.shown
        if sh is None:
            return
        energy = sh.has_energy()
        self.w_quantity.visible = energy
        column = self.column
        key = (id(sh), column, tuple(sorted((k, str(r.get("status")), r.get("time_s"), r.get("energy_kwh"))
                                            for k, r in sh.rows.items())), tuple(sh.pending()))
        if key == self._drawn:
            return
        self._drawn = key
        self.w_cases.content = case_table(sh) if energy else ""
        self.w_cases.visible = energy
        fig = sh.figure(column)
        if self.w_plot is None:
            with self.w_plots:
                self.w_plot = self.gui.add_plotly(fig, config=PLOT_CONFIG, aspect=1.1)
        else:
            self.w_plot.figure = fig

    # opening a directory -------------------------------------------------------------
    def open_dir(self) -> None:
        try:
            shown = open_study_dir(self.w_dir.value)
        except Exception as exc:  # RequestError: shown
            self.w_open_msg.content = error_md(user_message(exc))
            return
        self.shown = shown
        n_ok = sum(1 for r in shown.rows.values() if r.get("ok"))
        self.w_open_msg.content = f"opened {esc(str(shown.directory))}: {len(shown.rows)} cases, {n_ok} solved"
        self.w_pick_msg.content = ""
        self._draw()

    # a click on a point --------------------------------------------------------------
    def _on_pick(self, event) -> None:
        if event is not None and getattr(event, "client", 1) is None:
            return
        raw = str(self.w_pick.value).split("|", 1)[0].strip()
        try:
            case = int(raw)
        except ValueError:
            return
        self.show_case(case)

    def show_case(self, case: int) -> Run | None:
        """Load case ``case`` of the shown study into the run store and show it (3D view, plots)."""
        from app.study_report import QUANTITIES
        from core.trajectory import Trajectory

        s = self.session
        sh = self.shown
        if sh is None:
            return None
        try:
            path = case_trajectory_path(sh, case)
            traj = Trajectory.load(path)
        except Exception as exc:  # RequestError, TrajectoryError: shown
            self.w_pick_msg.content = error_md(user_message(exc))
            return None
        row = sh.rows[case]
        where = sh.where(row)
        # the run lists name the case by its value (the store keys runs by scenario, not by label)
        traj = replace(traj, label=" · ".join(x for x in (traj.label or f"case {case}", where) if x))
        run = s.dash.store.add(traj, origin="study")
        time_s, energy = QUANTITIES["time_s"], QUANTITIES["energy_kwh"]
        res = time_s.text(row["time_s"]) if row.get("ok") and is_number(row.get("time_s")) \
            else f"{row.get('status') or 'failed'}: no manoeuvre time"
        if row.get("ok") and is_number(row.get("energy_kwh")):
            res += f" · {energy.title} {energy.text(row['energy_kwh'])}"
        self.w_pick_msg.content = f"showing case {case}" + (f" ({esc(where)})" if where else "") + f": {esc(res)}"
        s.select_run(run, s.default_compares(run))
        return run

    # sensitivity ---------------------------------------------------------------------
    def sensitivity(self) -> None:
        s = self.session
        run = s.run
        if run is None or (run.traj.scenario or {}).get("kind") != "mintime" or run.traj.stats.status not in OK_STATUSES:
            self.w_sens_msg.content = error_md("show a solved minimum-time run first (not a closed-loop or failed run)")
            return
        if run.key in self._sens:
            self._show_sens(run.key, self._sens[run.key])
            return
        if "d_time_d_mu_local" in run.traj.samples:  # a run saved by torquelab sensitivity --out
            self._show_sens(run.key, run.traj)
            return
        path = s.dash.uploads_dir / f"sensitivity-{run.key}.npz"
        try:
            if not path.exists():
                run.traj.save(path)
        except Exception as exc:  # TrajectoryError, OSError
            self.w_sens_msg.content = error_md(user_message(exc))
            return
        req = SensitivityRequest(run=str(path), label=run.name)
        self._sens_run_key = run.key
        self.sens_job = s.dash.jobs.join(req, s.client_id) or s.dash.submit(req, owner=s.client_id)
        self._on_sens_job(self.sens_job)

    def _on_sens_job(self, j: Job) -> None:
        if not j.final:
            self.w_sens_msg.content = f"solving {esc(j.request.label or 'the run')} again in the worker · " \
                f"iteration {j.iteration}"
            return
        if j.state != DONE or not j.result_path:
            self.w_sens_msg.content = error_md(j.summary()) if j.state == FAILED else f"⏹ {esc(j.summary())}"
            return
        from core.trajectory import Trajectory, TrajectoryError

        try:
            traj = Trajectory.load(j.result_path)
        except TrajectoryError as exc:
            self.w_sens_msg.content = error_md(user_message(exc))
            return
        if "d_time_d_mu_local" not in traj.samples:
            self.w_sens_msg.content = error_md(f"the re-solve ended {traj.stats.status}: no sensitivity")
            return
        key = self._sens_run_key or ""
        self._sens[key] = traj
        s = self.session
        run = s.dash.store.get(key)
        if run is not None and len(run.traj["s_m"]) == len(traj["s_m"]):
            # the run itself carries the channels from now on: Stream to Rerun logs plots/sensitivity/*
            run.traj = replace(run.traj, samples={**run.traj.samples, **{k: traj[k] for k in SENSITIVITY_CHANNELS}})
        if s.run is not None and s.run.key == key:
            self._show_sens(key, traj)

    def _show_sens(self, key: str, traj) -> None:
        from app.study_plots import sensitivity_figure

        fig = sensitivity_figure(traj["s_m"], traj["time_density_spm"], traj["d_time_d_mu_local"],
                                 title="where the time goes")
        self.w_sens_msg.content = sensitivity_text(traj) if (traj.stats.extra or {}).get("sensitivity") else \
            "this run carries its sensitivity channels (torquelab sensitivity --out, or computed here before)"
        if self.w_sens_plot is None:
            with self.w_sens_box:
                self.w_sens_plot = self.gui.add_plotly(fig, config=PLOT_CONFIG, aspect=0.95)
        else:
            self.w_sens_plot.figure = fig
            self.w_sens_plot.visible = True

    def on_run_selected(self, run: Run, compares: list[Run]) -> None:
        if self.w_sens_plot is None:
            return
        traj = self._sens.get(run.key) or (run.traj if "d_time_d_mu_local" in run.traj.samples else None)
        if traj is None:
            self.w_sens_plot.visible = False
            self.w_sens_msg.content = ""
        else:
            self._show_sens(run.key, traj)


__all__ = ["StudyTab", "ShownStudy", "sweep_request", "open_study_dir", "case_trajectory_path", "case_table",
           "PICK_SCRIPT"]
