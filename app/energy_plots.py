"""Plotly figures of energy results: the time-energy Pareto fronts and a run's energy along s.

* :func:`pareto_figure`: lap (manoeuvre) time against net battery energy, one line per front
  (optimal and causal allocation, axle motors with open differentials), from
  ``core.study.pareto.ParetoFront.to_dict()`` mappings; only solved points are drawn.
* :func:`energy_figure`: a run's battery energy, regenerated energy and losses along s (runs
  of the energy model; ``core.energy``).
* :func:`write_pareto_html`: the front chart as one self-contained HTML file (atomic write).
"""
from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from app.plots import _figure, run_label
from core.trajectory import Trajectory, atomic_write

FRONT_COLORS = {"optimal": "#1f77b4", "causal": "#d62728", "axle-diff": "#2ca02c"}
J_PER_KWH = 3.6e6


def pareto_figure(fronts: Sequence[Mapping], title: str = "Time against energy (Pareto fronts)") -> go.Figure:
    """Time (s) against net battery energy (kWh), one line with markers per front."""
    traces = []
    for k, f in enumerate(fronts):
        pts = sorted((p for p in f["points"] if p.get("ok")), key=lambda p: p["energy_kwh"])
        color = FRONT_COLORS.get(f["name"], ("#9467bd", "#8c564b", "#e377c2")[k % 3])
        traces.append(dict(
            type="scatter", mode="lines+markers", name=f["name"], x=[p["energy_kwh"] for p in pts],
            y=[p["time_s"] for p in pts], line=dict(color=color, width=2), marker=dict(size=7),
            hovertemplate="%{x:.4f} kWh, %{y:.3f} s<extra>" + html.escape(f["name"]) + "</extra>",
            meta={"front": f["name"]},
        ))
    return _figure(traces, title, "net battery energy (kWh)", "time (s)", height=420, hovermode="closest",
                   legend=dict(orientation="v", x=0.99, xanchor="right", y=0.99, yanchor="top",
                               bgcolor="rgba(255,255,255,0.8)"), showlegend=True)


def energy_figure(runs: Trajectory | Sequence[Trajectory]) -> go.Figure:
    """Battery energy (net, cumulated), regenerated energy and losses (kWh) against distance."""
    rs = [runs] if isinstance(runs, Trajectory) else [r for r in runs if r is not None]
    traces = []
    for k, r in enumerate(rs):
        s = r.samples
        if "battery_energy_j" not in s:
            continue
        dash = ("solid", "dash", "dot")[k % 3]
        for name, y, color in (("battery (net)", s["battery_energy_j"], "#1f77b4"),
                               ("regenerated", s["regen_energy_j"].sum(axis=1), "#2ca02c"),
                               ("losses", s["loss_energy_j"].sum(axis=1), "#d62728")):
            traces.append(dict(type="scatter", mode="lines", x=np.asarray(s["s_m"]), y=np.asarray(y) / J_PER_KWH,
                               name=f"{name} ({run_label(r, k)})" if len(rs) > 1 else name,
                               line=dict(color=color, dash=dash, width=1.8), meta={"run": k, "quantity": name}))
    return _figure(traces, "Energy along the road", "s (m)", "energy (kWh)")


def write_pareto_html(fronts: Sequence[Mapping], path: str | Path, title: str = "TorqueLab Pareto fronts") -> Path:
    """The front chart as a self-contained HTML file (plotly.js embedded), written atomically."""
    path = Path(path)
    fig = pareto_figure(fronts, title)
    doc = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>"
           f"<div style='max-width:900px'>{fig.to_html(full_html=False, include_plotlyjs=True)}</div></body></html>")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(doc.encode()))
    return path
