"""The Drive tab: "Drive this run": the real-time closed loop follows the shown minimum-time run.

The sliding-mode controller and the chosen online allocator follow the run's racing line at a
fraction of its speed (``core.control.follow``, ``docs/follow.md``) in the worker process. The
result is shown with the optimum as its comparison (ghost car, dashed lines, the time-difference
plot), its outcome, gap and path error here, and an "Against the optimum" figure (time gap and
path error along s) in the plots panel.
"""
from __future__ import annotations

from typing import Any

from app import plots
from app.dashboard.fields import error_md, esc
from app.dashboard.jobs import DONE, FAILED, Job
from app.dashboard.runs import Run
from app.dashboard.solvejob import CLOSED_LOOP_PLANTS, ONLINE_ALLOCATORS, ONLINE_PREFIX, SolveRequest
from app.dashboard.tabs.base import Tab
from core.control.reference import REAR_SLIP_RULES

OK_STATUSES = ("solved", "acceptable")


def follow_info(run: Run) -> str | None:
    """One line on a run that drove an optimum (outcome, time, gap, path error), else None."""
    ex = run.traj.stats.extra if isinstance(run.traj.stats.extra, dict) else {}
    fol = ex.get("follow")
    if not fol:
        return None
    o = run.outcome   # 'left the road (CoG 0.9 m beyond the road edge at s = 95.5 m, ...)', not the token 'left_road'
    head = f"**{esc(o.label)}**" + (f" ({esc(o.detail)})" if o.detail and not o.completed else "")
    if fol.get("gap_s") is not None:
        t_opt = fol.get("optimum_time_s")
        # the optimum's time over the distance the run drove: an open run ends 0.5 m before the
        # road's end, so it is not the optimum's manoeuvre time in its label
        against = ""
        if isinstance(t_opt, (int, float)):
            against = (f"; the optimum's lap {t_opt:.2f} s" if fol.get("closed") else
                       f"; the optimum {t_opt:.2f} s over the same distance, to 0.5 m before the road's end")
        head += (f" · time {fol['time_s']:.2f} s, gap to the optimum **{fol['gap_s']:+.2f} s** "
                 f"({fol['gap_pct']:+.1f} %{against})")
    return head + f" · peak path error {fol['max_path_error_m']:.2f} m"


def energy_caveat(run: Run, optimum: Run | None) -> str | None:
    """What the closed loop left out of an energy optimum it drove, with the figures: it applies
    no energy budget and no battery power limit (its allocators know the motors' torque and
    power only), so its gap to the optimum is not like for like on energy. None when the optimum
    has no energy model or the driven run no energy account."""
    from app.energy_plots import J_PER_KWH, battery_power_w, has_energy

    if optimum is None or not has_energy(optimum.traj) or not has_energy(run.traj):
        return None
    used = float(run.traj["battery_energy_j"][-1]) / J_PER_KWH
    opt = float(optimum.traj["battery_energy_j"][-1]) / J_PER_KWH
    budget = ((optimum.traj.scenario or {}).get("energy") or {}).get("budget_kwh")
    peak = float(max(battery_power_w(run.traj))) / 1000.0
    en = getattr(run.traj.vehicle(), "energy", None)
    lim = None if en is None else en.battery_discharge_max_w / 1000.0
    over = (isinstance(budget, (int, float)) and used > budget * (1 + 1e-6)) or (lim is not None and peak > lim * (1 + 1e-6))
    text = (f"the closed loop applies no energy budget and no battery power limit: it used {used:.4f} kWh "
            f"(the optimum {opt:.4f} kWh" + (f", within its budget of {budget:g} kWh" if isinstance(budget, (int, float)) else "")
            + f"), battery power up to {peak:.0f} kW" + (f" (limit {lim:.0f} kW)" if lim is not None else ""))
    return error_md(text) if over else esc(text)


class DriveTab(Tab):
    title = "Drive"
    icon = "steering-wheel"

    def build(self) -> None:
        gui = self.gui
        gui.add_markdown("Drive the shown minimum-time run in closed loop: the sliding-mode controller and an "
                         "online allocator follow its racing line at a fraction of its speed.")
        self.w_alloc = gui.add_dropdown("Allocator", ONLINE_ALLOCATORS, initial_value="qp12")
        self.w_scale = gui.add_slider("Speed scale", min=0.5, max=1.2, step=0.01, initial_value=0.95)
        self.w_plant = gui.add_dropdown("Plant", CLOSED_LOOP_PLANTS, initial_value="design",
                                        hint="design: the controller's model with wheel dynamics; rich: suspension, tyre "
                                             "relaxation, actuator lags, sensor delay and noise, parameters off the controller's")
        self.w_rule = gui.add_dropdown("Rear slip (2WS)", REAR_SLIP_RULES, initial_value="tyre",
                                       hint="a 2WS car at a speed scale != 1: each rear tyre where it gives F^2 times the "
                                            "optimum's force (tyre), or at F^2 times its slip angle (linear)")
        self.w_drive = gui.add_button("Drive this run", icon="steering-wheel")
        self.w_info = gui.add_markdown("")
        self.w_plot: Any = None
        self.job: Job | None = None
        self.w_drive.on_click(lambda e: self.drive())

    def drive(self) -> None:
        s = self.session
        run = s.run
        if run is None or (run.traj.scenario or {}).get("kind") != "mintime" or run.traj.stats.status not in OK_STATUSES:
            self.w_info.content = error_md("show a solved minimum-time run first (not a closed-loop run)")
            return
        path = s.dash.uploads_dir / f"follow-{run.key}.npz"
        try:
            from core.control.follow import scenario_defaults

            scenario_defaults(run.traj, run.name)  # FollowError: a powertrain the closed loop cannot drive
            if not path.exists():
                run.traj.save(path)
            req = SolveRequest(track=str(run.traj.scenario.get("track")), allocation=ONLINE_PREFIX + self.w_alloc.value,
                               limits=str(run.traj.scenario.get("limits") or "friction"), follow=str(path),
                               speed_scale=round(float(self.w_scale.value), 3), follow_label=run.name,
                               plant=str(self.w_plant.value), rear_slip_rule=str(self.w_rule.value))
        except Exception as exc:  # FollowError, RequestError, TrajectoryError, OSError: shown in the GUI
            self.w_info.content = error_md(" ".join(str(exc).split()))
            return
        where = "" if req.plant == "design" else f" on the {esc(req.plant)} plant"
        self.w_info.content = f"driving {esc(run.name)} with {esc(self.w_alloc.value)}{where} in the worker …"
        cached = s.dash.store.for_request(req)
        if cached is not None:
            s.select_run(cached, [run])
            return
        self.job = s.dash.submit(req, owner=s.client_id, track=run.track)
        s.on_job(self.job, None)

    def _optimum_of(self, run: Run) -> Run | None:
        """The minimum-time run that ``run`` drove (its file ``follow-<key>.npz`` names it)."""
        from pathlib import Path

        follow = (run.traj.scenario or {}).get("follow")
        stem = Path(str(follow)).stem if follow else ""
        return self.session.dash.store.get(stem[len("follow-"):]) if stem.startswith("follow-") else None

    # hooks ---------------------------------------------------------------------------
    def on_job(self, job: Job, run: Run | None) -> None:
        if job is not self.job or not job.final:
            return
        if job.state == FAILED or (job.state == DONE and run is None):
            self.w_info.content = error_md(job.summary())
        elif job.state != DONE:
            self.w_info.content = esc(job.summary())

    def on_run_selected(self, run: Run, compares: list[Run]) -> None:
        info = follow_info(run)
        if info is None:
            if self.w_plot is not None:
                self.w_plot.visible = False
            return
        caveat = energy_caveat(run, self._optimum_of(run))
        self.w_info.content = info + (f"  \n{caveat}" if caveat else "")
        fig = plots.follow_figure(run.traj)
        if self.w_plot is None:
            from app.dashboard.runs import PLOT_CONFIG

            with self.session.dash.plots_tab:
                self.w_plot = self.gui.add_plotly(fig, config=PLOT_CONFIG, aspect=0.62)
        else:
            self.w_plot.figure = fig
            self.w_plot.visible = True


__all__ = ["DriveTab", "energy_caveat", "follow_info"]
