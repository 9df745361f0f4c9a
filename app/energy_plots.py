"""Plotly figures of energy results: the time-energy Pareto fronts and a run's energy along s.

* :func:`pareto_figure`: lap (manoeuvre) time against net battery energy, one line per front
  (optimal and causal allocation, axle motors with open differentials), from
  ``core.study.pareto.ParetoFront.to_dict()`` mappings; only solved points are drawn.
* :func:`energy_figure`, :func:`battery_power_figure`, :func:`energy_split_figure`: the
  dashboard's energy panels (runs of the energy model, ``core.energy``): cumulated energies
  along s or t, battery power with its limits, and per wheel where the energy went;
* :func:`family_front_figure`: the time-energy front of a run family in the dashboard (one
  line per powertrain / allocation, a point per run; a click on a point shows that run).
* :func:`write_pareto_html`: the front chart as one self-contained HTML file (atomic write).
"""
from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from app.plots import (
    RUN_COLORS,
    WHEEL_LABELS,
    _figure,
    _legend_entry,
    _line,
    _names,
    _runs,
    _style_legend,
    _xaxis,
)
from core.trajectory import Trajectory, atomic_write

FRONT_COLORS = {"optimal": "#1f77b4", "causal": "#d62728", "axle-diff": "#2ca02c"}
CONFIG_FRONTS = {"4wim-2ws · optimal": "optimal", "4wim-2ws · causal": "causal", "axle-diff · optimal": "axle-diff"}
"""The named fronts (``core.study.pareto.FRONTS``) of ``powertrain · allocation`` names: one colour each."""
J_PER_KWH = 3.6e6


def gain_text(gain_s: float) -> str:
    """A time the front check saved, in words a reader can tell from zero: milliseconds (two
    significant figures) below 10 ms, else seconds to the millisecond (``0.009 ms``, ``0.040 s``)."""
    if gain_s < 0.01:
        return f"{gain_s * 1e3:.2g} ms"
    return f"{gain_s:.3f} s"


FRONT_LABELS = {"optimal": "4WIM+2WS, optimal allocation", "causal": "4WIM+2WS, causal (γ) allocation",
                "axle-diff": "axle motors, open differentials"}
"""The named fronts (``core.study.pareto.FRONTS``) in words: ``optimal`` alone does not say it is
the four-motor car (the ``axle-diff`` front is optimal allocation too)."""
PARETO_NOTE = ("each point: the minimum time within an energy budget; the fast end: the least energy at the "
               "minimum time; budgets that did not solve are not drawn")


def pareto_figure(fronts: Sequence[Mapping], title: str = "Minimum time against net battery energy (Pareto fronts)",
                  y_title: str = "time (s)", note: str | None = PARETO_NOTE) -> go.Figure:
    """Time (s) against net battery energy (kWh), one line with markers per front (named in words,
    :data:`FRONT_LABELS`); ``title`` should say what is plotted and of which scenario, ``note``
    (a line under it) which points are drawn."""
    traces = []
    for k, f in enumerate(fronts):
        pts = sorted((p for p in f["points"] if p.get("ok")), key=lambda p: p["energy_kwh"])
        color = FRONT_COLORS.get(f["name"], ("#9467bd", "#8c564b", "#e377c2")[k % 3])
        name = FRONT_LABELS.get(f["name"], f["name"])
        traces.append(dict(
            type="scatter", mode="lines+markers", name=name, x=[p["energy_kwh"] for p in pts],
            y=[p["time_s"] for p in pts], line=dict(color=color, width=2), marker=dict(size=7),
            hovertemplate="%{x:.4f} kWh, %{y:.3f} s<extra>" + html.escape(name) + "</extra>",
            meta={"front": f["name"]},
        ))
    text = html.escape(title) + (f"<br><sub>{html.escape(note)}</sub>" if note else "")
    return _figure(traces, text, "net battery energy (kWh)", y_title, height=440, hovermode="closest",
                   margin=dict(t=64), legend=dict(orientation="v", x=0.99, xanchor="right", yref="paper", y=0.99, yanchor="top",
                                                  bgcolor="rgba(255,255,255,0.8)"), showlegend=True)


def has_energy(traj: Trajectory | None) -> bool:
    """True for a run of the energy model (its samples hold the cumulated battery energy)."""
    return traj is not None and "battery_energy_j" in traj.samples and "loss_energy_j" in traj.samples


ENERGY_QUANTITIES = (
    ("battery (net)", "battery_energy_j", "#0072B2", "solid"),
    ("traction", "traction_energy_j", "#E69F00", "dash"),
    ("regenerated", "regen_energy_j", "#009E73", "dot"),
    ("motor + inverter losses", "loss_energy_j", "#D55E00", "dashdot"),
    ("friction brakes", "brake_energy_j", "#CC79A7", "longdash"),
)
"""(name, Trajectory field, colour with one run, line style with several) of :func:`energy_figure`."""


def _no_energy_note(rs: Sequence[Trajectory]) -> list[dict]:
    if any(has_energy(r) for r in rs):
        return []
    return [dict(text="no energy model in this run (solve with an energy budget or --energy)", xref="paper",
                 yref="paper", x=0.5, y=0.5, showarrow=False, font=dict(size=11, color="#777"))]


def _no_energy_entries(rs: Sequence[Trajectory], names: Sequence[str]) -> list[dict]:
    """Legend entries (no data) naming the runs without the energy model when others have it: the
    panel shows the others' energy only (a note inside the plot would hide data under it)."""
    if not any(has_energy(r) for r in rs):
        return []
    return [dict(type="scatter", mode="lines", x=[None], y=[None], name=f"{n}: no energy model",
                 line=dict(color="#bbb", width=1, dash="dot"), hoverinfo="skip", showlegend=True,
                 meta={"quantity": "no_energy", "run": k})
            for k, (r, n) in enumerate(zip(rs, names)) if not has_energy(r)]


def energy_figure(runs: Trajectory | Sequence[Trajectory], x: str = "s", names: Sequence[str] | None = None) -> go.Figure:
    """Energy along the road (kWh, cumulated from the start): net from the battery, traction,
    regenerated, motor + inverter losses and friction-brake dissipation (summed over the wheels).

    With one run the quantities have their own colours; with several each run has its colour
    (:data:`app.plots.RUN_COLORS`) and the quantities a line style, also when only one of them
    has the energy model (its energy in the quantities' colours under bare quantity names read
    as the shown run's). Runs without the energy model are left out, named in the legend as
    such. The playback cursor is a vertical line (``meta.cursor = "x"``).
    """
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    multi = len(rs) > 1
    traces = []
    for k, r in enumerate(rs):
        if not has_energy(r):
            continue
        smp = r.samples
        for name, fld, color, dash in ENERGY_QUANTITIES:
            y = np.asarray(smp[fld], float)
            y = y if y.ndim == 1 else y.sum(axis=1)
            traces.append(_line(r[col], y / J_PER_KWH, name if not multi else f"{name} · {nm[k]}",
                                RUN_COLORS[k] if multi else color, dash if multi else "solid", 1.8,
                                {"run": k, "quantity": fld}, unit="kWh", fmt=".4f",
                                legendgroup=f"run{k}" if multi else fld, showlegend=not multi))
    layout: dict = {}
    if multi:
        traces += [_legend_entry(nm[k], RUN_COLORS[k], "solid", {"run": k, "quantity": "legend"})
                   for k, r in enumerate(rs) if has_energy(r)]
        # (the longest name on two lines: the key fits the plot's right margin)
        key, layout = _style_legend([(name.replace("inverter losses", "inverter<br>losses"), dash, {"quantity": "legend"})
                                     for name, _, _, dash in ENERGY_QUANTITIES])
        traces += key
    traces += _no_energy_entries(rs, nm)
    return _figure(traces, "Energy along the road (cumulated)", xtitle, "energy [kWh]",
                   meta={"panel": "energy", "cursor": "x"}, annotations=_no_energy_note(rs), **layout)


def battery_power_w(traj: Trajectory) -> np.ndarray:
    """Battery power of each step (W, > 0 drawn from the battery): the step's net battery energy
    over its duration, (N - 1,) (the OCP's quadrature of the step; the closed loop's held sample)."""
    e = np.asarray(traj["battery_energy_j"], float)
    dt = np.diff(np.asarray(traj["t_s"], float))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dt > 0, np.diff(e) / dt, np.nan)


def battery_power_figure(runs: Trajectory | Sequence[Trajectory], x: str = "s",
                         names: Sequence[str] | None = None) -> go.Figure:
    """Battery power along the road (kW; > 0 discharging, < 0 charging by regeneration), one
    step line per run, with the reference vehicle's discharge and charge limits dotted."""
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    traces, limits = [], []
    span = [math.inf, -math.inf]
    for k, r in enumerate(rs):
        if not has_energy(r):
            continue
        pw = battery_power_w(r) / 1000.0
        xs = np.asarray(r[col], float)
        span = [min(span[0], float(xs[0])), max(span[1], float(xs[-1]))]
        traces.append(_line(xs, np.append(pw, pw[-1:]), nm[k], RUN_COLORS[k], "solid", 1.6,
                            {"run": k, "quantity": "battery_power_kw"}, unit="kW", fmt=".1f"))
        traces[-1]["line"]["shape"] = "hv"  # the power is the step's (held over the step)
        if not limits:
            en = getattr(r.vehicle(), "energy", None)
            if en is not None:
                limits = [(en.battery_discharge_max_w, "discharge limit"), (-en.battery_charge_max_w, "charge limit")]
    # the limits as dotted lines named in the legend (labels on the lines were clipped by the
    # title or drawn over the data)
    for lim, text in limits:
        kw = lim / 1000.0
        traces.append(_line(span, [kw, kw], f"{text} {abs(kw):.0f} kW", "#888", "dot", 1.0,
                            {"quantity": "battery_limit_kw"}, unit="kW", fmt=".0f", hoverinfo="skip"))
        traces[-1].pop("hovertemplate")
    traces += _no_energy_entries(rs, nm)
    return _figure(traces, "Battery power (> 0: discharging)", xtitle, "power [kW]",
                   meta={"panel": "battery_power", "cursor": "x"}, annotations=_no_energy_note(rs),
                   showlegend=len(traces) > 1)


def energy_split_figure(runs: Trajectory | Sequence[Trajectory], x: str = "s",
                        names: Sequence[str] | None = None) -> go.Figure:
    """Where each wheel's energy went over the whole run (kWh): traction delivered, regenerated,
    motor + inverter losses and friction-brake dissipation, grouped bars per wheel (the
    reference run; ``x`` is ignored, there is no playback cursor)."""
    rs = _runs(runs)
    nm = _names(rs, names)
    k_ref = next((k for k, t in enumerate(rs) if has_energy(t)), None)
    r = None if k_ref is None else rs[k_ref]
    traces = []
    if r is not None:
        for name, fld, color, _ in ENERGY_QUANTITIES[1:]:
            tot = np.asarray(r[fld], float)[-1] / J_PER_KWH + 0.0  # (+ 0.0: no "-0.0" in the hover)
            traces.append(dict(type="bar", x=list(WHEEL_LABELS), y=[float(v) for v in tot], name=name,
                               marker=dict(color=color), meta={"quantity": fld},
                               hovertemplate=f"{html.escape(name)}: %{{y:.4f}} kWh<extra>%{{x}}</extra>"))
    # (the axis title names the run the bars are of: a legend row more would be cut off, and in
    # the title a run's name ran under the plot's tool bar)
    xtitle = "wheel" + (f" ({html.escape(nm[k_ref])})" if r is not None and len(rs) > 1 else "")
    return _figure(traces, "Energy per wheel over the run", xtitle, "energy [kWh]",
                   meta={"panel": "energy_split", "cursor": "none"},
                   barmode="group", hovermode="closest", annotations=_no_energy_note(rs))


def family_front_figure(points: Sequence[Mapping], current: str | None = None,
                        title: str = "Time against energy: click a point to show that run") -> go.Figure:
    """The time-energy front of a run family (runs of one track, vehicle and grid with different
    energy budgets): one line with markers per configuration, the shown run ringed.

    ``points``: mappings with ``key`` (the run's key, returned by a click as the point's
    ``customdata``), ``config`` (line name, e.g. ``4wim-2ws · optimal``), ``time_s``,
    ``energy_kwh``, ``ok`` (only completed runs are drawn: a failed solve is no point of a
    front) and optionally ``min_energy`` (a least-energy run whose time bound did not bind: a marker of
    its own, not joined to the minimum-time points, which it need not be on). ``layout.meta.cursor = "pick"`` tells the dashboard's browser script that a click
    picks the nearest point instead of seeking.
    """
    good = [p for p in points if p.get("ok") and math.isfinite(p["energy_kwh"]) and math.isfinite(p["time_s"])]
    configs = list(dict.fromkeys(p["config"] for p in good))
    traces = []
    for k, c in enumerate(configs):
        color = FRONT_COLORS.get(CONFIG_FRONTS.get(c, ""), ("#9467bd", "#8c564b", "#e377c2")[k % 3])
        for least in (False, True):
            pts = sorted((p for p in good if p["config"] == c and bool(p.get("min_energy")) == least),
                         key=lambda p: p["energy_kwh"])
            if not pts:
                continue
            name = f"{c}: least energy within a time" if least else c
            traces.append(dict(
                type="scatter", mode="markers" if least else "lines+markers", name=name,
                x=[float(p["energy_kwh"]) for p in pts], y=[float(p["time_s"]) for p in pts],
                customdata=[str(p["key"]) for p in pts], line=dict(color=color, width=1.8),
                marker=dict(size=10 if least else 9, symbol="x" if least else "circle", color=color),
                hovertemplate="%{x:.4f} kWh, %{y:.3f} s<extra>" + html.escape(name) + "</extra>",
                meta={"config": c, "min_energy": least},
            ))
    cur = [p for p in good if current is not None and p["key"] == current]
    if cur:
        traces.append(dict(type="scatter", mode="markers", name="shown run", x=[float(cur[0]["energy_kwh"])],
                           y=[float(cur[0]["time_s"])], marker=dict(size=17, symbol="circle-open", color="#222",
                                                                    line=dict(width=2.5)),
                           hoverinfo="skip", meta={"quantity": "current"}))
    n_bad = len(points) - len(good)
    ann = []
    if n_bad:
        ann.append(dict(text=f"{n_bad} run{'s' if n_bad != 1 else ''} of this family did not solve: not on the front",
                        xref="paper", yref="paper", x=0.0, y=1.0, xanchor="left", yanchor="bottom", showarrow=False,
                        font=dict(size=9, color="#777")))
    return _figure(traces, title, "net battery energy [kWh]", "time [s]", height=400, hovermode="closest",
                   meta={"panel": "front", "cursor": "pick"}, annotations=ann, margin=dict(t=44, b=120),
                   legend=dict(yref="paper", y=-0.22, yanchor="top"), showlegend=True)


def write_pareto_html(fronts: Sequence[Mapping], path: str | Path, title: str = "TorqueLab Pareto fronts",
                      **kw) -> Path:
    """The front chart as a self-contained HTML file (plotly.js embedded), written atomically;
    ``kw``: :func:`pareto_figure`'s ``y_title`` and ``note``."""
    path = Path(path)
    fig = pareto_figure(fronts, title, **kw)
    doc = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>"
           f"<div style='max-width:900px'>{fig.to_html(full_html=False, include_plotlyjs=True)}</div></body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(doc.encode()))
    return path
