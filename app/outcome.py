"""How a run ended, in one word, for every place that shows or ranks runs.

A minimum-time solve stores IPOPT's status (``stats.status``: ``solved``, ``acceptable``,
``infeasible``, ``failed``, ``timeout``, ``cancelled``, ...); a closed-loop simulation
(:func:`core.closedloop.simulate`) stores ``stats.extra["outcome"]`` (``completed``,
``spun``, ``left_road``, ``diverged``, ``timeout``) and stops where it happened, so the last
sample is the place. :func:`outcome_of` maps both onto the five outcomes the dashboard shows;
a double lane change that reached its end with cones hit (``stats.extra["cone_hits"] > 0``, as
``torquelab simulate`` reports it) is ``failed``, not completed. Only a ``completed`` run has a
time that may be ranked or compared.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from core.trajectory import Trajectory

COMPLETED, SPUN, LEFT_ROAD, FAILED, CANCELLED = "completed", "spun", "left_road", "failed", "cancelled"
OUTCOMES = (COMPLETED, SPUN, LEFT_ROAD, FAILED, CANCELLED)

_LABEL = {COMPLETED: "completed", SPUN: "spun", LEFT_ROAD: "left the road", FAILED: "failed",
          CANCELLED: "cancelled"}
_SYMBOL = {COMPLETED: "✔", SPUN: "⟲", LEFT_ROAD: "⤫", FAILED: "✖", CANCELLED: "⏹"}
#: Colour per outcome (Okabe-Ito, colour-blind safe): bluish green, vermillion, orange, red-purple, grey.
COLOR = {COMPLETED: "#009E73", SPUN: "#D55E00", LEFT_ROAD: "#E69F00", FAILED: "#CC79A7", CANCELLED: "#777777"}


@dataclass(frozen=True)
class Outcome:
    """How one run ended."""

    kind: str
    """One of :data:`OUTCOMES`."""
    message: str
    """The solver's or simulation's own words (may be empty)."""
    where_s_m: float | None = None
    """Distance along the run where it stopped being valid (None: nowhere in particular)."""
    where_t_s: float | None = None
    """Time of that event, s (None: nowhere in particular)."""

    @property
    def completed(self) -> bool:
        """Only completed runs have a manoeuvre time that may be ranked or compared."""
        return self.kind == COMPLETED

    @property
    def label(self) -> str:
        """``completed``, ``spun``, ``left the road``, ``failed``, ``cancelled``."""
        return _LABEL[self.kind]

    @property
    def badge(self) -> str:
        """A symbol and the label, e.g. ``⟲ spun at s = 139 m``."""
        at = f" at s = {self.where_s_m:.0f} m" if self.where_s_m is not None and not self.completed else ""
        return f"{_SYMBOL[self.kind]} {self.label}{at}"

    @property
    def detail(self) -> str:
        """:attr:`message` without a leading outcome token (``left_road: CoG +6.5 m off`` gives
        ``CoG +6.5 m off``): the badge says the outcome already."""
        m = self.message.strip()
        for token in (self.kind, self.label):
            if m.lower().startswith(token + ":"):
                return m[len(token) + 1:].strip()
        return m

    @property
    def color(self) -> str:
        return COLOR[self.kind]

    def badge_html(self) -> str:
        """The badge as a small coloured HTML chip."""
        return (f'<span style="background:{self.color};color:white;border-radius:4px;padding:0 4px;'
                f'font-size:0.85em">{self.badge}</span>')


def outcome_of(traj: Trajectory) -> Outcome:
    """The :class:`Outcome` of a Trajectory (minimum-time solve or closed-loop simulation)."""
    st = traj.stats
    extra = st.extra if isinstance(st.extra, dict) else {}
    cl = extra.get("outcome")
    where_s = where_t = None
    if traj.n_samples:
        try:
            where_s, where_t = float(traj["s_m"][-1]), float(traj["t_s"][-1])
        except (KeyError, IndexError, ValueError):
            where_s = where_t = None
        if where_s is not None and not (math.isfinite(where_s) and math.isfinite(where_t)):
            where_s = where_t = None
    if st.status == "cancelled":
        return Outcome(CANCELLED, st.message)
    if isinstance(cl, str):
        kind = {"completed": COMPLETED, "spun": SPUN, "left_road": LEFT_ROAD}.get(cl, FAILED)
        hits = extra.get("cone_hits")
        if kind == COMPLETED and isinstance(hits, int) and not isinstance(hits, bool) and hits > 0:
            # ISO 3888-1: a double lane change with a cone hit (or passed on the wrong side) is no valid run
            margin = extra.get("min_cone_margin_m")
            m = f" (cone margin {margin:+.2f} m)" if isinstance(margin, (int, float)) and math.isfinite(margin) else ""
            return Outcome(FAILED, f"{hits} cone{'s' if hits != 1 else ''} hit or passed on the wrong side{m}: "
                                   f"not a valid double lane change")
        if kind == COMPLETED:
            return Outcome(COMPLETED, st.message)
        return Outcome(kind, st.message, where_s, where_t)
    if st.status in ("solved", "acceptable", "simulated"):  # "simulated" without an outcome: ran to its end
        return Outcome(COMPLETED, st.message)
    return Outcome(FAILED, st.message or st.status)
