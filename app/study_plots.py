"""Plotly figures of a study for the dashboard: manoeuvre time (or the battery energy used)
against a swept parameter, and where on the road a run's time is won or lost
(:mod:`core.study.sensitivity`'s per-node split).

A case that did not solve (infeasible, failed, timeout, error; spun or left the road in a
closed-loop study) never appears as a time or an energy: it is a cross on a separate strip under
the value axis, labelled with its status (so is, in an energy figure, a solved case without the
energy model); cases still to come are open grey circles on the same strip.
Every point of a case carries its case index as ``customdata`` (the dashboard's click-to-load,
:mod:`app.dashboard.tabs.study`); the figure is marked ``layout.meta.study``.
"""
from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import plotly.graph_objects as go

from app.outcome import COLOR
from app.plots import _AXIS, _figure
from app.study_report import QUANTITIES

OK_COLOR = "#0072B2"
PENDING_COLOR = "#999999"
LINE_COLORS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def row_ok(row: dict) -> bool:
    """A results-table row that has a manoeuvre time (its case solved or completed)."""
    return bool(row.get("ok")) and _is_num(row.get("time_s"))


def _status_color(status: str) -> str:
    if status in ("spun",):
        return COLOR["spun"]
    if status in ("left_road", "left the road"):
        return COLOR["left_road"]
    if status == "cancelled":
        return COLOR["cancelled"]
    return COLOR["failed"]


def sweep_figure(rows: Sequence[dict], axis: str, *, label: str | None = None, unit: str = "",
                 si_per_unit: float = 1.0, group_by: Sequence[str] = (), pending: Sequence[float] = (),
                 title: str | None = None, height: int = 360, column: str = "time_s") -> go.Figure:
    """Manoeuvre time (or another result ``column``) against ``axis`` (its values divided by
    ``si_per_unit``, shown in ``unit``).

    Parameters
    ----------
    rows : sequence of dict
        Results-table rows (:mod:`core.study.table`); other axes' values become one line each.
    axis : str
        The column on the x axis (a numeric axis of the study).
    group_by : sequence of str
        The study's other axes: one line per combination of their values.
    pending : sequence of float
        Axis values (SI) of cases not yet finished, drawn on the strip.
    column : str
        The result plotted, a key of :data:`app.study_report.QUANTITIES`: ``time_s`` (manoeuvre
        time) or ``energy_kwh`` (battery energy; a solved case without it goes on the strip as
        ``no energy``). A point's hover names the other of the two when its case has it.
    """
    q = QUANTITIES[column]
    aside = QUANTITIES["energy_kwh" if column == "time_s" else "time_s"]
    label = label or axis
    xt = f"{label} [{unit}]" if unit else label
    by_case = {r.get("case"): r for r in rows}
    rows = [by_case[k] for k in sorted(by_case, key=lambda k: (not isinstance(k, int), k if isinstance(k, int) else 0))]
    others = [a for a in group_by if a != axis]
    ok = [r for r in rows if row_ok(r) and _is_num(r.get(column)) and _is_num(r.get(axis))]
    bad = [r for r in rows if not row_ok(r)]
    lacking = [r for r in rows if row_ok(r) and not _is_num(r.get(column))]  # solved without this result
    traces: list[go.Scatter] = []
    groups: dict[tuple, list[dict]] = {}
    for r in ok:
        groups.setdefault(tuple(str(r.get(a)) for a in others), []).append(r)
    for g, (key, rs) in enumerate(sorted(groups.items())):
        rs = sorted(rs, key=lambda r: float(r[axis]))
        name = ", ".join(f"{a} {v}" for a, v in zip(others, key)) or q.title
        beside = [f"<br>{aside.short} {aside.text(r[aside.column])}" if _is_num(r.get(aside.column)) else ""
                  for r in rs]
        traces.append(go.Scatter(
            x=[float(r[axis]) / si_per_unit for r in rs], y=[float(r[column]) for r in rs], mode="lines+markers",
            name=name, customdata=[int(r["case"]) for r in rs], marker=dict(size=9, color=LINE_COLORS[g % len(LINE_COLORS)]),
            line=dict(color=LINE_COLORS[g % len(LINE_COLORS)]),
            **(dict(text=beside) if any(beside) else {}),
            hovertemplate=f"{html.escape(xt)} %{{x:.4g}}<br>{q.hover}{'%{text}' if any(beside) else ''}"
                          f"<br>case %{{customdata}} · click to show<extra>{html.escape(name)}</extra>"))
    off = bad + lacking
    if off:
        xs = [float(r[axis]) / si_per_unit if _is_num(r.get(axis)) else None for r in off]
        status = [str(r.get("status") or "failed") for r in bad] + [f"no {q.short}"] * len(lacking)
        traces.append(go.Scatter(
            x=xs, y=[0.0] * len(off), yaxis="y2", mode="markers+text",
            name=f"not solved: no {q.short}" if not lacking else f"no {q.short}",
            customdata=[int(r["case"]) for r in off], text=status, textposition="top center", cliponaxis=False,
            textfont=dict(size=10, color=COLOR["failed"]),
            marker=dict(symbol="x", size=11, color=[_status_color(s) for s in status], line=dict(width=1)),
            hovertemplate=f"{html.escape(xt)} %{{x:.4g}}<br>%{{text}}: no {q.title}<br>case %{{customdata}}"
                          "<extra></extra>"))
    if len(pending):
        traces.append(go.Scatter(
            x=[float(v) / si_per_unit for v in pending], y=[0.0] * len(pending), yaxis="y2", mode="markers",
            name="to come", marker=dict(symbol="circle-open", size=9, color=PENDING_COLOR),
            hovertemplate=f"{html.escape(xt)} %{{x:.4g}}: not solved yet<extra></extra>"))
    n_all = len(rows) + len(pending)
    head = title or f"{q.title} against {label}"
    sub = f"{len(ok)} solved" + (f" with {q.short}, {len(lacking)} without" if lacking else "") + \
        f", {len(bad)} not solved" + (f", {len(pending)} to come" if len(pending) else "") + f" of {n_all}"
    # (app.plots' builder: the tool bar, legend, style and fixed margins of every other plot)
    return _figure(
        traces, f"{html.escape(head)}<br><sub>{sub}</sub>", xt, f"{q.axis} [{q.unit}]", height,
        meta={"study": True}, hovermode="closest", clickmode="event", margin=dict(t=55),
        xaxis=dict(zeroline=False, anchor="y2"),  # ticks under the "no time" strip
        yaxis=dict(domain=[0.24, 1.0], zeroline=False),
        yaxis2=dict(domain=[0.0, 0.12], range=[-1, 1.6], showticklabels=False, showgrid=False, zeroline=False,
                    automargin=False, title=dict(text=f"no {q.short}", font=dict(size=10))))


def sensitivity_figure(s_m: np.ndarray, time_density_spm: np.ndarray, d_time_d_mu_local: np.ndarray, *,
                       title: str = "", height: int = 420) -> go.Figure:
    """Where the time goes along s: dt/ds (ms per m) above, d T / d μ of the local friction (ms per
    0.01 μ per metre of road: the per-node split divided by the node's step, so its integral over s is
    the whole run's d T / d μ) below."""
    s = np.asarray(s_m, float)
    dens = np.asarray(time_density_spm, float)
    local = np.asarray(d_time_d_mu_local, float)
    step = np.diff(s)
    step = np.concatenate([step, step[-1:]]) if step.size else np.ones_like(s)
    per_m = np.where(step > 0, local / np.where(step > 0, step, 1.0), 0.0) * 1e3 * 0.01
    total_ms = float(np.nansum(local)) * 1e3 * 0.01
    traces = [
        dict(type="scatter", x=s, y=dens * 1e3, mode="lines", name="dt/ds", line=dict(color=OK_COLOR),
             hovertemplate="dt/ds %{y:.2f} ms/m<extra></extra>"),
        dict(type="scatter", x=s, y=per_m, mode="lines", name="d T / d μ local", line=dict(color="#D55E00"),
             fill="tozeroy", yaxis="y2", hovertemplate="d T / d μ %{y:+.3f} ms per 0.01 μ per m<extra></extra>"),
    ]
    top, bottom = (0.545, 1.0), (0.0, 0.455)  # two rows on one distance axis (plotly's subplots' spacing)
    titles = [dict(text=text, xref="paper", yref="paper", x=0.5, y=y, xanchor="center", yanchor="bottom",
                   showarrow=False, font=dict(size=11))
              for text, y in (("time density dt/ds [ms/m]", top[1]),
                              (f"local dT/dμ [ms per 0.01 μ per m] · Σ {total_ms:+.1f} ms", bottom[1]))]
    # (app.plots' builder: the tool bar, style and fixed margins of every other plot; one hover for both rows)
    return _figure(traces, html.escape(title), "distance s [m]", "", height, meta={"sensitivity": True},
                   showlegend=False, annotations=titles, margin=dict(t=60 if title else 35, b=45),
                   xaxis=dict(anchor="y2"), yaxis=dict(domain=list(top)),
                   yaxis2=dict(domain=list(bottom), automargin=False, **_AXIS))


__all__ = ["sweep_figure", "sensitivity_figure", "row_ok"]
