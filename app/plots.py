"""Plotly figures of Trajectories: the dashboard's panels, also written as HTML by the CLI.

Every figure takes one run or a list of runs; the first run is drawn with solid lines and
each further run (the comparison) with dashed lines of the same colours, so a run and its
overlay read as pairs (optimal vs causal, say). Figures:

* :func:`speed_figure`: speed against distance;
* :func:`gg_figure`: longitudinal against lateral acceleration, in g, with the friction
  envelope |a| = mu g of each run;
* :func:`torque_figure`: the four wheel torques (mintime Fig. 9);
* :func:`friction_use_figure`: eta^2 per wheel (mintime Fig. 11);
* :func:`gamma_figure`: the allocation ratios gamma0..2 of mintime eq (22) (Fig. 10);
* :func:`steering_figure`: steer angle per wheel.
"""
from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from core.trajectory import Trajectory

WHEEL_LABELS = ("FL", "FR", "RL", "RR")
WHEEL_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
RUN_DASHES = ("solid", "dash", "dot", "dashdot")
GAMMA_COLORS = ("#6a3d9a", "#1f77b4", "#e377c2")
SPEED_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")

PANELS = ("speed", "gg", "torque", "friction_use", "gamma", "steering")
"""The dashboard's panel names, in display order."""


def _runs(runs: Trajectory | Sequence[Trajectory | None]) -> list[Trajectory]:
    if isinstance(runs, Trajectory):
        return [runs]
    return [r for r in runs if r is not None]


def run_label(traj: Trajectory, index: int = 0) -> str:
    """A short legend name for a run."""
    return traj.label or f"run {index + 1}"


_AXIS = dict(gridcolor="#e5e5e5", zerolinecolor="#c8c8c8", linecolor="#c8c8c8", showline=True)


def _figure(traces: list[dict], title: str, xtitle: str, ytitle: str, height: int = 300,
            **layout) -> go.Figure:
    """One ``go.Figure`` built from plain dicts in a single validation pass.

    (Adding traces one by one and applying ``template="plotly_white"`` costs about 7 times as
    much, which the dashboard would pay on every new pair of runs.) Margins are fixed
    (``autoexpand`` off): plotly.js's auto-margin redraws race with the dashboard replacing a
    figure and raise in the browser.
    """
    lay = dict(
        title=dict(text=title, x=0.02, font=dict(size=13)),
        height=height,
        margin=dict(l=56, r=12, t=34, b=96, autoexpand=False),
        legend=dict(orientation="h", x=0.0, xanchor="left", y=-0.3, yanchor="top", font=dict(size=10)),
        hovermode="x unified",
        paper_bgcolor="white",
        plot_bgcolor="white",
        font=dict(size=11, color="#2a3f5f"),
        xaxis=dict(title=dict(text=xtitle, standoff=6), automargin=False, **_AXIS),
        yaxis=dict(title=dict(text=ytitle, standoff=4), automargin=False, **_AXIS),
    )
    for k, v in layout.items():
        if isinstance(v, dict) and isinstance(lay.get(k), dict):
            lay[k] = {**lay[k], **v}
        else:
            lay[k] = v
    return go.Figure(dict(data=traces, layout=lay))


def _run_styles(rs: list[Trajectory]) -> list[dict]:
    """Legend-only entries telling which line style is which run (when there are several)."""
    if len(rs) < 2:
        return []
    return [dict(type="scatter", x=[None], y=[None], mode="lines", name=run_label(r, k),
                 line=dict(color="#555", dash=RUN_DASHES[k % len(RUN_DASHES)], width=1.6),
                 hoverinfo="skip", meta={"run": k, "quantity": "legend"})
            for k, r in enumerate(rs)]


def _line(x, y, name: str, color: str, dash: str, width: float, meta: dict, **kw) -> dict:
    return dict(type="scatter", x=np.asarray(x), y=np.asarray(y), mode=kw.pop("mode", "lines"), name=name,
                line=dict(color=color, dash=dash, width=width), meta=meta, **kw)


def speed_figure(runs) -> go.Figure:
    """Speed (km/h) against distance (m)."""
    rs = _runs(runs)
    traces = [
        _line(r["s_m"], 3.6 * r["speed_mps"], f"{run_label(r, k)} ({r.duration_s:.2f} s)",
              SPEED_COLORS[k % len(SPEED_COLORS)], RUN_DASHES[k % len(RUN_DASHES)], 2,
              {"run": k, "quantity": "speed_kmh"})
        for k, r in enumerate(rs)
    ]
    return _figure(traces, "Speed", "distance s [m]", "speed [km/h]")


def gg_figure(runs, mu: Sequence[float] | float | None = None, g_mps2: float = 9.81) -> go.Figure:
    """a_x / g against a_y / g with the friction envelope of radius mu of each run.

    ``mu`` is one value or one per run; by default it is estimated from each run
    (:func:`app.scene.estimate_mu`).
    """
    from app.scene import estimate_mu

    rs = _runs(runs)
    if mu is None:
        mus = [estimate_mu(r) for r in rs]
    elif np.isscalar(mu):
        mus = [float(mu)] * len(rs)
    else:
        mus = [float(m) for m in mu]
    th = np.linspace(0, 2 * np.pi, 181)
    drawn: set[float] = set()
    traces = []
    for k, (r, m) in enumerate(zip(rs, mus)):
        if round(m, 6) not in drawn:
            drawn.add(round(m, 6))
            traces.append(_line(m * np.cos(th), m * np.sin(th), f"envelope μ = {m:.2f}", "#888", "dot", 1,
                                {"run": k, "quantity": "envelope", "mu": m}, hoverinfo="skip"))
        traces.append(_line(r["ay_mps2"] / g_mps2, r["ax_mps2"] / g_mps2, run_label(r, k),
                            SPEED_COLORS[k % len(SPEED_COLORS)], RUN_DASHES[k % len(RUN_DASHES)], 1.5,
                            {"run": k, "quantity": "gg"}, mode="lines+markers", marker=dict(size=3)))
    lim = 1.15 * max(mus + [1e-3])
    return _figure(traces, "gg diagram", "a_y [g]", "a_x [g]", height=320, hovermode="closest",
                   xaxis=dict(range=[-lim, lim], zeroline=True),
                   yaxis=dict(range=[-lim, lim], zeroline=True, scaleanchor="x", scaleratio=1))


def _per_wheel(runs, field: str, scale: float, title: str, ytitle: str, **layout) -> go.Figure:
    rs = _runs(runs)
    traces = [
        _line(r["s_m"], scale * r[field][:, i], WHEEL_LABELS[i] if k == 0 else f"{WHEEL_LABELS[i]} · {run_label(r, k)}",
              WHEEL_COLORS[i], RUN_DASHES[k % len(RUN_DASHES)], 1.6, {"run": k, "quantity": field, "wheel": i},
              legendgroup=WHEEL_LABELS[i], showlegend=(k == 0))
        for k, r in enumerate(rs) for i in range(4)
    ]
    return _figure(traces + _run_styles(rs), title, "distance s [m]", ytitle, **layout)


def torque_figure(runs) -> go.Figure:
    """Wheel torques T_i (N m) against distance; positive drives, negative brakes."""
    return _per_wheel(runs, "torque_nm", 1.0, "Wheel torques", "torque [N m]")


def friction_use_figure(runs) -> go.Figure:
    """Friction use eta^2 = (F_L^2 + F_C^2) / (mu F_z)^2 per wheel (mintime Fig. 11)."""
    one = dict(type="line", xref="paper", x0=0, x1=1, yref="y", y0=1.0, y1=1.0,
               line=dict(color="#888", dash="dot", width=1))
    return _per_wheel(runs, "friction_use", 1.0, "Friction use η²", "η² [-]", shapes=[one])


def steering_figure(runs) -> go.Figure:
    """Steer angle per wheel (degrees)."""
    return _per_wheel(runs, "steer_rad", 180.0 / np.pi, "Steering", "steer δ [deg]")


def gamma_figure(runs) -> go.Figure:
    """Allocation ratios gamma0 (front/rear), gamma1 (front right/left), gamma2 (rear) of eq (22)."""
    rs = _runs(runs)
    names = ("γ0 front/rear", "γ1 front R/L", "γ2 rear R/L")
    traces = [
        _line(r["s_m"], r[f"gamma{j}"], names[j] if k == 0 else f"{names[j]} · {run_label(r, k)}", GAMMA_COLORS[j],
              RUN_DASHES[k % len(RUN_DASHES)], 1.6, {"run": k, "quantity": f"gamma{j}"}, legendgroup=f"gamma{j}",
              showlegend=(k == 0))
        for k, r in enumerate(rs) for j in range(3)
    ]
    return _figure(traces + _run_styles(rs), "Allocation ratios γ", "distance s [m]", "γ [-]")


FIGURES = {
    "speed": speed_figure,
    "gg": gg_figure,
    "torque": torque_figure,
    "friction_use": friction_use_figure,
    "gamma": gamma_figure,
    "steering": steering_figure,
}


def dashboard_figures(primary: Trajectory, compare: Trajectory | None = None) -> dict[str, go.Figure]:
    """All panels for a run and an optional overlay, keyed as :data:`PANELS`."""
    runs = [primary] if compare is None else [primary, compare]
    return {name: FIGURES[name](runs) for name in PANELS}


def write_html(runs, path: str | Path, title: str = "TorqueLab run") -> Path:
    """All panels of ``runs`` (first solid, others dashed) in one self-contained HTML file.

    plotly.js is embedded once, so the file opens offline.
    """
    rs = _runs(runs)
    if not rs:
        raise ValueError("write_html needs at least one trajectory")
    path = Path(path)
    parts = []
    for k, name in enumerate(PANELS):
        fig = FIGURES[name](rs)
        parts.append(fig.to_html(full_html=False, include_plotlyjs=(k == 0)))
    body = "\n".join(f'<div style="max-width:900px">{p}</div>' for p in parts)
    doc = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>" \
          f"<h2>{html.escape(title)}</h2>{body}</body></html>"
    from core.trajectory import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(doc.encode()))
    return path
