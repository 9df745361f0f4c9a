"""The time-energy front of the shown run's family, in the dashboard's Plots tab.

A **run family** is the set of minimum-time runs of the energy model on one road with one
vehicle, grid, limit set and solver options that differ only in the energy budget, the time
bound (a minimum-energy run) and the powertrain / allocation: the runs of ``torquelab pareto
--save-runs DIR`` (``torquelab serve --example DIR`` shows them), or runs solved one by one with
different budgets. When the shown run belongs to a family of at least two completed runs, the
Plots tab shows their front (:func:`app.energy_plots.family_front_figure`, one line per
powertrain / allocation); a click on a point shows that run (compared with the run shown
before). The figure is sent when the shown run or the family changes, never during playback.
"""
from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

from app.dashboard.runs import PLOT_CONFIG, Run
from app.energy_plots import family_front_figure, has_energy

if TYPE_CHECKING:
    from app.dashboard.session import Session

FRONT_ASPECT = 0.7
_VARYING = ("energy", "powertrain", "allocation", "label")
"""Scenario keys that may differ between the runs of one family."""


def family_key(run: Run) -> str | None:
    """What the runs of one family share (their scenario without budget, time bound, powertrain and
    allocation), or None for a run that is not a minimum-time run of the energy model."""
    sc = run.traj.scenario or {}
    if sc.get("kind") != "mintime" or "energy" not in sc or not has_energy(run.traj):
        return None
    d = {k: v for k, v in sc.items() if k not in _VARYING}
    if "mu" in d:  # "the vehicle's own" (None) and that value stated are the same road
        d["mu"] = round(run.traj.friction_coefficient(), 9)
    return json.dumps(d, sort_keys=True, default=str)


def family(runs: list[Run], ref: Run) -> list[Run]:
    """The runs of ``ref``'s family among ``runs`` (``ref`` included), or [] if it has none."""
    key = family_key(ref)
    if key is None:
        return []
    return [r for r in runs if r is ref or family_key(r) == key]


def config_name(run: Run) -> str:
    """The front a run belongs to: ``powertrain · allocation``."""
    sc = run.traj.scenario or {}
    return f"{sc.get('powertrain', '?')} · {sc.get('allocation', '?')}"


def front_points(members: list[Run]) -> list[dict[str, Any]]:
    """The points of :func:`app.energy_plots.family_front_figure` for a family (only completed
    runs are ``ok``: a failed or cut-short solve is never drawn as a point of the front).

    A least-energy run whose time bound binds (it takes the time it was given) is a point of the
    front like a budget's (the epsilon-constraint either way: a front's fast end, the least
    energy at the minimum time, is one); one whose bound does not bind is a marker of its own
    (``min_energy``)."""
    out = []
    for r in members:
        e = math.nan if r.energy_kwh is None else r.energy_kwh
        en = (r.traj.scenario or {}).get("energy") or {}
        bound = en.get("time_s")
        t = float(r.traj.duration_s)
        binding = isinstance(bound, (int, float)) and t >= float(bound) * (1 - BINDING_REL)
        out.append({"key": r.key, "config": config_name(r), "time_s": t, "energy_kwh": e,
                    "ok": bool(r.outcome.completed), "min_energy": en.get("objective", "time") == "energy" and not binding})
    return out


BINDING_REL = 1e-4
"""A time bound binds when the run takes at least (1 - this) x the bound."""


class FrontPanel:
    """The front figure of one browser (created on first need, hidden when there is no family)."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.handle = None
        self._json: str | None = None

    def update(self) -> None:
        """Show the front of the shown run's family (or hide it); resend only if it changed."""
        s = self.session
        with s.lock:
            members = family(s.dash.store.list(), s.run) if s.run is not None else []
            pts = front_points(members)
            if sum(p["ok"] for p in pts) < 2:
                if self.handle is not None and self.handle.visible:
                    self.handle.visible = False
                return
            fig = family_front_figure(pts, current=s.run.key)
            js = fig.to_json()
            js = js[:js.rindex("}")] + f', "config": {json.dumps(PLOT_CONFIG)}}}'
            if self.handle is None:
                with s.dash.plots_tab:
                    self.handle = s.client.gui.add_plotly(fig, config=PLOT_CONFIG, aspect=FRONT_ASPECT)
            elif js != self._json:
                from app.dashboard.session import _set_plotly_json

                _set_plotly_json(self.handle, js)
            self._json = js
            if not self.handle.visible:
                self.handle.visible = True

    def pick(self, key: str) -> None:
        """A click on the point of run ``key``: show it, compared with the run shown so far."""
        s = self.session
        run = s.dash.store.get(key)
        if run is None or run is s.run:
            return
        s.select_run(run, s.default_compares(run))
