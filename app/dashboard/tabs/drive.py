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
from app.dashboard.solvejob import ONLINE_ALLOCATORS, ONLINE_PREFIX, SolveRequest
from app.dashboard.tabs.base import Tab

OK_STATUSES = ("solved", "acceptable")


def follow_info(run: Run) -> str | None:
    """One line on a run that drove an optimum (outcome, time, gap, path error), else None."""
    ex = run.traj.stats.extra if isinstance(run.traj.stats.extra, dict) else {}
    fol = ex.get("follow")
    if not fol:
        return None
    head = f"**{esc(str(ex.get('outcome', '')))}**"
    if fol.get("gap_s") is not None:
        head += (f" · time {fol['time_s']:.2f} s, gap to the optimum **{fol['gap_s']:+.2f} s** "
                 f"({fol['gap_pct']:+.1f} %)")
    return head + f" · peak path error {fol['max_path_error_m']:.2f} m"


class DriveTab(Tab):
    title = "Drive"
    icon = "steering-wheel"

    def build(self) -> None:
        gui = self.gui
        gui.add_markdown("Drive the shown minimum-time run in closed loop: the sliding-mode controller and an "
                         "online allocator follow its racing line at a fraction of its speed.")
        self.w_alloc = gui.add_dropdown("Allocator", ONLINE_ALLOCATORS, initial_value="qp12")
        self.w_scale = gui.add_slider("Speed scale", min=0.5, max=1.2, step=0.01, initial_value=0.95)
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
                               speed_scale=round(float(self.w_scale.value), 3), follow_label=run.name)
        except Exception as exc:  # FollowError, RequestError, TrajectoryError, OSError: shown in the GUI
            self.w_info.content = error_md(" ".join(str(exc).split()))
            return
        self.w_info.content = f"driving {esc(run.name)} with {esc(self.w_alloc.value)} in the worker …"
        cached = s.dash.store.for_request(req)
        if cached is not None:
            s.select_run(cached, [run])
            return
        self.job = s.dash.submit(req, owner=s.client_id, track=run.track)
        s.on_job(self.job, None)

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
        self.w_info.content = info
        fig = plots.follow_figure(run.traj)
        if self.w_plot is None:
            from app.dashboard.runs import PLOT_CONFIG

            with self.session.dash.plots_tab:
                self.w_plot = self.gui.add_plotly(fig, config=PLOT_CONFIG, aspect=0.62)
        else:
            self.w_plot.figure = fig
            self.w_plot.visible = True


__all__ = ["DriveTab", "follow_info"]
