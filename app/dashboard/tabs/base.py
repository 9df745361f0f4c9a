"""The base class of a controls tab (one module per tab in this package)."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.dashboard.jobs import Job
    from app.dashboard.runs import Run
    from app.dashboard.session import Session


class Tab:
    """One tab of a browser's controls panel.

    Subclass it in a module of :mod:`app.dashboard.tabs`, set :attr:`title` (and :attr:`icon`,
    a Tabler icon name), build the widgets in :meth:`build` with ``self.gui`` (the client's
    GUI, so each browser has its own), and add the class to ``TABS`` in
    ``app/dashboard/tabs/__init__.py``. The session calls the ``on_*`` hooks; all are optional.
    The session's state: ``self.session.run`` (the shown run), ``self.session.compares``
    (compared runs), ``self.session.dash`` (the shared :class:`~app.dashboard.Dashboard`:
    ``store`` of runs, ``jobs`` runner, ``submit``).
    """

    title: str = ""
    icon: str | None = None

    def __init__(self, session: Session) -> None:
        self.session = session
        self.gui = session.client.gui

    def build(self) -> None:
        """Create the tab's widgets (called inside the tab's context)."""

    def on_run_selected(self, run: Run, compares: list[Run]) -> None:
        """The shown run (or its comparison) changed."""

    def on_runs_changed(self) -> None:
        """A run was added to the shared store."""

    def on_job(self, job: Job, run: Run | None) -> None:
        """A job changed state (any browser's: check ``job.concerns(self.session.client_id)``)."""

    def on_track_picked(self, track: Any) -> None:
        """The Scenario tab's track choice changed (``track``: a ``core.track.Track``)."""

    def cancel_own_job(self, job: Job | None, what: str = "job") -> None:
        """Cancel ``job`` if it is this browser's and still running; another browser's is refused in
        ``self.w_status`` (only the browser that started a job may cancel it)."""
        if job is None or job.final:
            return
        if job.owner != self.session.client_id:
            from app.dashboard.fields import error_md

            self.w_status.content = error_md(f"this {what} was started by another browser: only that browser can cancel it")
            return
        self.session.dash.jobs.cancel(job.id, by=self.session.client_id)
