"""The Runs tab: the shown run, up to three compared runs, run info, ranking, Rerun streaming.

Comparison as in a data-analysis tool: the reference run and up to three others, each in its
own colour in every plot and as a ghost car in the scene, plus a time-difference plot. Only
runs on the same road can be compared; only completed runs are compared as times or ranked
(a run that spun or left the road keeps its badge and is listed, never timed).
"""
from __future__ import annotations

from app.dashboard.fields import error_md, esc
from app.dashboard.guard import check_rerun_url, user_message
from app.dashboard.runs import Run
from app.dashboard.tabs.base import Tab
from app.plots import MAX_RUNS, RUN_COLORS

NO_RUN = "(no runs yet)"
NO_COMPARE = "(none)"


def minimises_energy(run: Run) -> bool:
    """A least-energy run (``--time-s``): its time is the bound, its energy the result (the Run
    counterpart of :func:`app.study_report.minimises_energy`, which reads a study table's row)."""
    return "time bound" in run.conditions


def time_difference_text(ref: Run, other: Run) -> str:
    """``B is 0.065 s slower than A (+0.70 %)``, or why the two are not compared as times. Two
    least-energy runs under the same time bound are compared by the energy they used."""
    a, b = ref.outcome, other.outcome
    if not b.completed:
        return f"{other.short} {b.badge}: not compared as a time"
    if not a.completed:
        return f"{ref.short} {a.badge}: no reference time to compare with"
    ta, tb = ref.traj.duration_s, other.traj.duration_s
    d = tb - ta
    rel = 100.0 * abs(d) / ta if ta > 0 else float("nan")
    diff = ref.conditions_against(other)
    caveat = f" (not like for like: {diff})" if diff else ""
    ea, eb = ref.energy_kwh, other.energy_kwh
    if not diff and minimises_energy(ref) and ea is not None and eb is not None:
        de = eb - ea
        if abs(de) < 5e-5:
            return f"{other.short} uses as much energy as {ref.short} ({eb:.4f} kWh, both in {tb:.3f} s)"
        word = "more" if de > 0 else "less"
        pct = f", {100.0 * abs(de) / abs(ea):.2f} %" if abs(ea) > 1e-9 else ""
        return (f"{other.short} uses {abs(de):.4f} kWh {word} than {ref.short} ({eb:.4f} kWh against {ea:.4f} kWh{pct}; "
                f"{tb:.3f} s against {ta:.3f} s)")
    if abs(d) < 0.0005:
        return f"{other.short} is as fast as {ref.short} ({tb:.3f} s){caveat}"
    word = "slower" if d > 0 else "quicker"
    return f"{other.short} is {abs(d):.3f} s {word} than {ref.short} ({tb:.3f} s against {ta:.3f} s, {rel:.2f} %){caveat}"


class RunsTab(Tab):
    title = "Runs"
    icon = "list"

    def build(self) -> None:
        gui = self.gui
        self.w_run = gui.add_dropdown("Show run", (NO_RUN,))
        self.w_compare = [gui.add_dropdown("Compare with" if k == 0 else f"… and run {k + 1}", (NO_COMPARE,))
                          for k in range(MAX_RUNS - 1)]
        self.w_compare_msg = gui.add_markdown("", visible=False)
        self.w_run_info = gui.add_markdown("")
        self.w_ranking = gui.add_markdown("")
        self.w_rerun_url = gui.add_text("Rerun viewer URL", "", hint="empty: spawn a local viewer; "
                                        "or rerun+http://HOST:9876/proxy")
        self.w_rerun = gui.add_button("Stream to Rerun", icon="send")
        self.w_rerun_status = gui.add_markdown("")
        self.w_run.on_update(self._on_run_select)
        for w in self.w_compare:
            w.on_update(self._on_compare_select)
        self.w_rerun.on_click(lambda e: self._stream_rerun())

    # hooks ---------------------------------------------------------------------------
    def on_runs_changed(self) -> None:
        runs = self.session.dash.store.list()
        titles = [r.title for r in runs] or [NO_RUN]
        self.w_run.options = titles
        for w in self.w_compare:
            w.options = [NO_COMPARE] + [r.title for r in runs]
        self._show_values()
        self._show_ranking()

    def on_run_selected(self, run: Run, compares: list[Run]) -> None:
        self._show_values()
        self.w_run_info.content = run_info(run, compares)
        self._show_ranking()

    def _show_values(self) -> None:
        s = self.session
        if s.run is not None:
            self.w_run.value = s.run.title
        for k, w in enumerate(self.w_compare):
            w.value = s.compares[k].title if k < len(s.compares) else NO_COMPARE

    def _show_ranking(self) -> None:
        s = self.session
        if s.run is None:
            self.w_ranking.content = ""
            return
        road = [r for r in s.dash.store.list() if r.track_key == s.run.track_key]
        cond = s.run.conditions
        completed = [r for r in road if r.outcome.completed]
        by_energy = minimises_energy(s.run)  # under a time bound the energy is the result, the time the bound
        if by_energy:
            done = sorted((r for r in completed if r.conditions == cond and r.energy_kwh is not None),
                          key=lambda r: r.energy_kwh)
            rows = [f"{i + 1}. {r.energy_kwh:.4f} kWh · {r.traj.duration_s:.3f} s · #{r.index} {esc(r.name)}"
                    for i, r in enumerate(done[:8])]
        else:
            done = sorted((r for r in completed if r.conditions == cond), key=lambda r: r.traj.duration_s)
            rows = [f"{i + 1}. {r.traj.duration_s:.3f} s · #{r.index} {esc(r.name)}" for i, r in enumerate(done[:8])]
        n_bad, n_other = len(road) - len(completed), len(completed) - len(done)
        tail = f"  \n({n_bad} run{'s' if n_bad != 1 else ''} on this road did not complete: not ranked)" if n_bad else ""
        if n_other:  # ranked only under the shown run's conditions
            tail += (f"  \n({n_other} completed run{'s' if n_other != 1 else ''} on this road under other "
                     f"conditions: not ranked with these)")
        where = " · ".join(f"{k} {v}" for k, v in cond.items())
        title = "Least energy on" if by_energy else "Fastest on"
        head = f"**{title} {esc(s.run.road_name)}**" + (f" ({esc(where)})" if where else "")
        self.w_ranking.content = (head + "  \n" + "  \n".join(rows) + tail) if rows or tail else ""

    # widgets -------------------------------------------------------------------------
    def _on_run_select(self, event) -> None:
        if event.client is None:
            return
        s = self.session
        run = s.dash.store.by_title(self.w_run.value)
        if run is not None and run is not s.run:
            keep = [c for c in s.compares if c.track_key == run.track_key and c is not run]
            s.select_run(run, keep)

    def _on_compare_select(self, event) -> None:
        if event.client is None:
            return
        s = self.session
        if s.run is None:
            return
        picked: list[Run] = []
        refused: list[str] = []
        for w in self.w_compare:
            r = s.dash.store.by_title(w.value)
            if r is None or r is s.run or r in picked:
                continue
            if r.track_key != s.run.track_key:
                refused.append(f"{r.short} is on {r.road_name}, not on {s.run.road_name}: only runs on the same "
                               f"road can be compared")
                continue
            picked.append(r)
        if refused:
            self.w_compare_msg.content = error_md(refused[0])
            self.w_compare_msg.visible = True
        else:
            self.w_compare_msg.visible = False
        s.select_run(s.run, picked)

    # rerun ---------------------------------------------------------------------------
    def _stream_rerun(self) -> None:
        run = self.session.run
        if run is None:
            self.w_rerun_status.content = error_md("no run selected")
            return
        url = self.w_rerun_url.value.strip()
        self.w_rerun_status.content = "streaming…"
        try:
            from app.recording import stream_trajectory

            if url:  # the server makes the connection: loopback only unless serve --allow-remote-rerun
                check_rerun_url(url, allow_remote=getattr(getattr(self.session, "dash", None), "allow_remote_rerun", False))
            rec = stream_trajectory(run.traj, spawn=not url, connect_url=url or None, track=run.track)
            rec.disconnect()  # flushed already; do not keep one connection per click open
        except Exception as exc:  # RecordingError, no viewer, network: shown
            self.w_rerun_status.content = error_md(f"Rerun: {user_message(exc)}")
            return
        where = url or "a local viewer"
        self.w_rerun_status.content = f"sent {esc(run.name)} to {esc(where)}"


def run_info(run: Run, compares: list[Run]) -> str:
    """The run info block: outcome badge, time (if completed), solver facts, comparisons."""
    st = run.traj.stats
    o = run.outcome
    if st.status == "simulated":
        how = f"simulated in {st.wall_s:.2f} s · {st.iterations} steps"
    else:
        how = f"status {st.status} · {st.iterations} iterations · solve {st.wall_s:.2f} s · {st.n_variables} variables"
    chip = f'<span style="color:{RUN_COLORS[0]}">■</span>'
    time_txt = f"time **{run.traj.duration_s:.3f} s**" if o.completed else "no manoeuvre time (did not complete)"
    lines = [f"{chip} **{esc(run.name)}**", f"{o.badge_html()} {time_txt} · {how}"]
    if o.detail and not o.completed:
        lines.append(esc(o.detail))
    if run.origin == "example":
        lines.append("(bundled example, solved by `assets/examples/make_examples.py`)")
    elif run.origin == "loaded":
        lines.append("(loaded at start from the file or directory given to `torquelab serve --example`)")
    for k, c in enumerate(compares, start=1):
        chip = f'<span style="color:{RUN_COLORS[k % len(RUN_COLORS)]}">■</span>'
        lines.append(f"{chip} {esc(time_difference_text(run, c))}")
    if compares:
        lines.append("ghost cars in the scene in the runs' colours")
    return "  \n".join(lines)
