"""Plotly figures of Trajectories: the dashboard's panels, also written as HTML by the CLI.

Every figure takes one run or a list of up to four runs (the first is the reference, the
others are compared with it) and an x axis, ``"s"`` (distance) or ``"t"`` (time). With one
run, per-wheel quantities are coloured by wheel; with several, every run has its own colour
(:data:`RUN_COLORS`, Okabe-Ito, colour-blind safe) in every plot and the wheels are told
apart by line style. Each figure's ``layout.meta`` says how the dashboard draws its playback
cursor: ``{"panel": name, "cursor": "x"}`` (a vertical line at the current s or t) or
``{"cursor": "xy", "keys": [...]}`` (a dot, e.g. in the gg diagram). Where a run stopped
being valid (spun, left the road) is marked with a vertical line in its colour.

Panels (:data:`PANELS`, in display order; add one by appending a :class:`Panel`):

* ``map``: the driven paths seen from above (the car is a dot on it);
* ``speed``: speed;
* ``delta_t``: time difference of each compared run against the reference, against
  distance ("variance" in MoTeC terms), completed runs only;
* ``gg``: a_x against a_y in g with the friction envelope |a| = mu g;
* ``torque``: the four wheel torques (mintime Fig. 9);
* ``friction_use``: eta^2 per wheel (mintime Fig. 11);
* ``shares``: torque shares bounded to [0, 1] (front share, left share per axle), with the
  raw gammas of mintime eq (22) available in the legend (Fig. 10);
* ``steering``: steer angle per wheel;
* ``energy``, ``battery_power``, ``energy_split`` (runs of the energy model only,
  :mod:`app.energy_plots`): cumulated energies, battery power with its limits, energy per wheel.
"""
from __future__ import annotations

import html
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from app.outcome import outcome_of
from app.visual import fault_marks
from core.trajectory import Trajectory

WHEEL_LABELS = ("FL", "FR", "RL", "RR")
WHEEL_COLORS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7")
WHEEL_DASHES = ("solid", "dash", "dot", "dashdot")
RUN_COLORS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7")
"""One colour per run (reference first), also used for its ghost car in the scene."""
RUN_DASHES = ("solid", "dash", "dot", "dashdot")
GAMMA_COLORS = ("#6a3d9a", "#0072B2", "#D55E00")
GAMMA_MULTI_COLORS = ("#6a3d9a", "#E69F00", "#000000")
"""The raw gammas with several runs: none a run's colour (in :data:`GAMMA_COLORS`, the one-run
colours of the shares, raw gamma 1 and 2 were drawn dotted in the first two runs' colours, as
their rear left shares)."""
MAX_RUNS = 4
"""A reference and up to three compared runs."""
X_AXES = {"s": ("s_m", "distance s [m]", "m"), "t": ("t_s", "time t [s]", "s")}
"""x axis choice -> (Trajectory column, axis title, unit)."""
_MIN_SHARE_TORQUE_NM = 1.0
"""Below this total |torque| (N m) a share is undefined (coasting) and left as a gap."""


def _runs(runs: Trajectory | Sequence[Trajectory | None]) -> list[Trajectory]:
    if isinstance(runs, Trajectory):
        return [runs]
    return [r for r in runs if r is not None][:MAX_RUNS]


def run_label(traj: Trajectory, index: int = 0) -> str:
    """A short legend name for a run."""
    return traj.label or f"run {index + 1}"


def _names(rs: list[Trajectory], names: Sequence[str] | None) -> list[str]:
    if names is not None:
        return [str(n) for n in names][:len(rs)]
    return [run_label(r, k) for k, r in enumerate(rs)]


UNDER_PLOT_LEGEND = dict(orientation="h", x=0.0, xanchor="left", yref="container", y=0.0, yanchor="bottom",
                         traceorder="normal", font=dict(size=10))
"""The runs' legend, at the foot of the figure in its bottom margin whatever the plot's height (at
``y = -0.3`` of the plot area it was cut off in a taller plot: the gg diagram's, or any plot in a
wide plots panel), the entries side by side (plotly's "grouped" order, taken when a figure has
legend groups, stacked them one per row: a third and fourth run fell out of the figure)."""

_AXIS = dict(gridcolor="#e5e5e5", zerolinecolor="#c8c8c8", linecolor="#c8c8c8", showline=True)

MODEBAR = dict(remove=["select2d", "lasso2d"])
"""Every figure's tool bar without box and lasso select: nothing reads a selection, a drag is the
playback seek (``dragmode`` off), and plotly shows the two buttons only for plots of selectable
traces (bars, markers), so there the bar was about 48 px wider and reached the title ("Energy per
wheel over the run" ended 1 px from it, the line plots' titles 23 px or more at 450 px); with
them gone every plot has the same bar, the one the title length rule is made for
(tests/test_plots.py)."""


def _figure(traces: list[dict], title: str, xtitle: str, ytitle: str, height: int = 300, *,
            meta: dict | None = None, **layout) -> go.Figure:
    """One ``go.Figure`` built from plain dicts in a single validation pass.

    (Adding traces one by one and applying ``template="plotly_white"`` costs about 7 times as
    much, which the dashboard would pay on every new set of runs.) Margins are fixed
    (``autoexpand`` off): plotly.js's auto-margin redraws race with the dashboard replacing a
    figure and raise in the browser. ``dragmode`` is off: a drag in a plot moves the playback
    cursor (the dashboard's seek), the wheel zooms; the tool bar has no select buttons (:data:`MODEBAR`).
    """
    lay = dict(
        title=dict(text=title, x=0.02, font=dict(size=13)),
        height=height,
        margin=dict(l=56, r=12, t=34, b=96, autoexpand=False),
        legend=UNDER_PLOT_LEGEND,
        hovermode="x unified",
        dragmode=False,
        modebar=MODEBAR,
        paper_bgcolor="white",
        plot_bgcolor="white",
        font=dict(size=11, color="#2a3f5f"),
        xaxis=dict(title=dict(text=xtitle, standoff=6), automargin=False, hoverformat=".1f", **_AXIS),
        yaxis=dict(title=dict(text=ytitle, standoff=4), automargin=False, **_AXIS),
        meta=meta or {"cursor": "x"},
    )
    m = re.fullmatch(r"(.+?)\s*\[(.+)\]", xtitle)
    if m:  # the unified hover's header names the x value and its unit ("distance s = 180.3 m", not "180.3")
        lay["xaxis"]["unifiedhovertitle"] = dict(text=f"{html.escape(m.group(1))} = %{{x:.1f}} {html.escape(m.group(2))}")
    for k, v in layout.items():
        if isinstance(v, dict) and isinstance(lay.get(k), dict):
            lay[k] = {**lay[k], **v}
        else:
            lay[k] = v
    return go.Figure(dict(data=traces, layout=lay))


def _line(x, y, name: str, color: str, dash: str, width: float, meta: dict, unit: str = "",
          fmt: str = ".2f", **kw) -> dict:
    tmpl = f"{html.escape(name)}: %{{y:{fmt}}} {unit}<extra></extra>"
    return dict(type="scatter", x=np.asarray(x), y=np.asarray(y), mode=kw.pop("mode", "lines"), name=name,
                line=dict(color=color, dash=dash, width=width), meta=meta, hovertemplate=tmpl, **kw)


def _legend_entry(name: str, color: str, dash: str, meta: dict) -> dict:
    return dict(type="scatter", x=[None], y=[None], mode="lines", name=name,
                line=dict(color=color, dash=dash, width=1.6), hoverinfo="skip", meta=meta)


def _run_legend(rs: list[Trajectory], names: list[str], keep: Sequence[bool] | None = None) -> list[dict]:
    """Legend-only entries naming each run's colour (when there are several; ``keep``: only the
    runs drawn in the plot)."""
    ks = [k for k in range(len(rs)) if keep is None or keep[k]]
    if len(ks) < 2:
        return []
    return [_legend_entry(names[k], RUN_COLORS[k], "solid", {"run": k, "quantity": "legend"}) for k in ks]


STYLE_LEGEND = dict(orientation="v", x=1.0, xanchor="left", y=1.0, yanchor="top", font=dict(size=9),
                    bgcolor="rgba(255,255,255,0.85)")
"""The second legend (line styles: wheels, energy quantities) at the right of a plot of several
runs; the runs' colours keep the legend under the plot (in one legend the styles scrolled out of sight)."""
STYLE_LEGEND_MARGIN_PX = 118


def _style_legend(items: Sequence[tuple[str, str, dict]]) -> tuple[list[dict], dict]:
    """Legend-only traces of ``(name, dash, meta)`` line styles in the second legend, and the
    layout for it (:data:`STYLE_LEGEND`, the plot's right margin widened to hold it)."""
    traces = [{**_legend_entry(name, "#555", dash, meta), "legend": "legend2"} for name, dash, meta in items]
    return traces, dict(legend2=STYLE_LEGEND, margin=dict(r=STYLE_LEGEND_MARGIN_PX))


def with_outcome(name: str, traj: Trajectory) -> str:
    """``name (left the road)`` for a run that did not complete, once (a name may carry it already)."""
    o = outcome_of(traj)
    if o.completed or o.label in name:
        return name
    return f"{name} ({o.label})"


def _events(rs: list[Trajectory], x: str, first: int = 0) -> list[dict]:
    """Vertical lines where a run stopped being valid (spun, left the road), in its colour
    (``rs[0]`` is run number ``first`` of the plot's runs, whose colour it has)."""
    shapes = []
    for k, r in enumerate(rs, start=first):
        o = outcome_of(r)
        where = o.where_s_m if x == "s" else o.where_t_s
        if o.completed or where is None:
            continue
        color = RUN_COLORS[k % len(RUN_COLORS)]
        shapes.append(dict(type="line", xref="x", yref="paper", x0=where, x1=where, y0=0, y1=1,
                           line=dict(color=color, dash="dash", width=1.5),
                           label=dict(text=o.label, font=dict(size=10, color=color), textposition="end", textangle=0,
                                      xanchor="right", yanchor="top")))  # inside the plot, clear of its title
    return shapes + _fault_marks(rs, x, first)


def fault_times(traj: Trajectory) -> list[tuple[float, float, str]]:
    """(t_s, s_m, label) of each motor fault of a closed-loop run that happened within the run."""
    return [(m.t_s, m.s_m, f"fault {m.text}") for m in fault_marks(traj) if m.timed]


def _fault_marks(rs: list[Trajectory], x: str, first: int = 0) -> list[dict]:
    """Vertical dotted lines at the motor-fault times of closed-loop runs, in the run's colour."""
    shapes = []
    for k, r in enumerate(rs, start=first):
        color = RUN_COLORS[k % len(RUN_COLORS)]
        for tf, sf, label in fault_times(r):
            where = sf if x == "s" else tf
            shapes.append(dict(type="line", xref="x", yref="paper", x0=where, x1=where, y0=0, y1=1,
                               line=dict(color=color, dash="dot", width=1.5),
                               label=dict(text=label, font=dict(size=10, color=color), textposition="start",
                                          textangle=0, xanchor="left", yanchor="bottom")))  # inside, at the foot
    return shapes


def _xaxis(x: str) -> tuple[str, str, str]:
    if x not in X_AXES:
        raise ValueError(f"x axis must be one of {', '.join(X_AXES)}, got {x!r}")
    return X_AXES[x]


def speed_figure(runs, x: str = "s", names: Sequence[str] | None = None) -> go.Figure:
    """Speed (km/h) against distance or time; the axis spans at least 10 km/h (a constant-speed
    run on the dlc would otherwise show noise as a 0.6 km/h swing)."""
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    traces = [
        _line(r[col], 3.6 * r["speed_mps"], f"{nm[k]} ({r.duration_s:.2f} s)" if outcome_of(r).completed
              else with_outcome(nm[k], r), RUN_COLORS[k], "solid", 2,
              {"run": k, "quantity": "speed_kmh"}, unit="km/h", fmt=".1f")
        for k, r in enumerate(rs)
    ]
    v = np.concatenate([3.6 * np.asarray(r["speed_mps"], float) for r in rs]) if rs else np.zeros(1)
    v = v[np.isfinite(v)] if np.any(np.isfinite(v)) else np.zeros(1)
    lo, hi = float(np.min(v)), float(np.max(v))
    # autorange said explicitly: plotly.js keeps a figure's explicit range when the next figure
    # in the same plot gives none, which left varying runs on a constant run's 10 km/h window
    yaxis = dict(autorange=True)
    if hi - lo < 10.0:
        mid = 0.5 * (lo + hi)
        yaxis = dict(range=[mid - 5.0, mid + 5.0], autorange=False)
    return _figure(traces, "Speed", xtitle, "speed [km/h]", meta={"panel": "speed", "cursor": "x"},
                   shapes=_events(rs, x), yaxis=yaxis)


def delta_t_figure(runs, x: str = "s", names: Sequence[str] | None = None) -> go.Figure:
    """Time difference t_k(s) - t_ref(s) of each compared run against the reference (the first run),
    on the reference's distance grid over the distance both cover; positive: slower than the
    reference there. Runs that did not complete are left out (their time is no result)."""
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    traces: list[dict] = []
    notes: list[str] = []
    if len(rs) >= 2:
        ref = rs[0]
        s_ref = np.maximum.accumulate(np.asarray(ref["s_m"], float))
        t_ref = np.asarray(ref["t_s"], float)
        xref = np.asarray(ref[col], float)
        o_ref = outcome_of(ref)
        for k, r in enumerate(rs[1:], start=1):
            o = outcome_of(r)
            if not o_ref.completed:
                notes.append(f"{with_outcome(nm[0], ref)}: no reference time")
                break
            if not o.completed:
                notes.append(f"{with_outcome(nm[k], r)}: not compared as a time")
                continue
            s_k = np.maximum.accumulate(np.asarray(r["s_m"], float))
            # the reference's grid over the distance both cover, with that span's two ends (a
            # closed-loop run can end a few metres short of the reference's last node: its last
            # difference is then still drawn, next to the gap the run info quotes)
            a, b = max(s_ref[0], s_k[0]), min(s_ref[-1], s_k[-1])
            if b < a:
                notes.append(f"{nm[k]}: no distance in common with {nm[0]}")
                continue
            s_at = np.unique(np.concatenate([[a], s_ref[(s_ref > a) & (s_ref < b)], [b]]))
            dt = np.interp(s_at, s_k, np.asarray(r["t_s"], float)) - np.interp(s_at, s_ref, t_ref)
            x_at = s_at if col == "s_m" else np.interp(s_at, s_ref, xref)
            traces.append(_line(x_at, dt, f"{nm[k]} − {nm[0]}", RUN_COLORS[k], "solid", 1.8,
                                {"run": k, "quantity": "delta_t"}, unit="s", fmt="+.3f"))
    title = "Time difference to the reference"  # (a longer title ran under the plot's tool bar)
    ann = []
    if not traces:
        text = "; ".join(notes) if notes else "compare runs (Runs tab) to see where time is gained or lost"
        ann = [dict(text=html.escape(text), xref="paper", yref="paper", x=0.5, y=0.5, showarrow=False,
                    font=dict(size=11, color="#777"))]
    zero = dict(type="line", xref="paper", x0=0, x1=1, yref="y", y0=0.0, y1=0.0, line=dict(color="#888", width=1))
    return _figure(traces, title, xtitle, "Δt [s], > 0: slower", meta={"panel": "delta_t", "cursor": "x"},
                   shapes=[zero] + _events(rs[1:], x, first=1), annotations=ann)


def gg_figure(runs, mu: Sequence[float] | float | None = None, g_mps2: float = 9.81, x: str = "s",
              names: Sequence[str] | None = None) -> go.Figure:
    """a_x / g against a_y / g with the friction envelope of radius mu of each run.

    ``mu`` is one value or one per run; by default it is the run's own
    (:meth:`core.trajectory.Trajectory.friction_coefficient`). ``x`` is ignored (the axes are
    accelerations); the cursor is a dot at the current (a_y, a_x).
    """
    from app.scene import estimate_mu

    rs = _runs(runs)
    nm = _names(rs, names)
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
            traces.append(dict(type="scatter", x=m * np.cos(th), y=m * np.sin(th), mode="lines",
                               name=f"envelope μ = {m:.2f}", line=dict(color="#888", dash="dot", width=1),
                               meta={"run": k, "quantity": "envelope", "mu": m}, hoverinfo="skip"))
        traces.append(dict(type="scatter", x=np.asarray(r["ay_mps2"]) / g_mps2, y=np.asarray(r["ax_mps2"]) / g_mps2,
                           mode="lines+markers", marker=dict(size=3), name=nm[k],
                           line=dict(color=RUN_COLORS[k], dash="solid", width=1.5),
                           meta={"run": k, "quantity": "gg"},
                           hovertemplate=f"{html.escape(nm[k])}<br>a_y %{{x:+.2f}} g<br>a_x %{{y:+.2f}} g<extra></extra>"))
    lim = 1.15 * max(mus + [1e-3])
    return _figure(traces, "gg diagram", "a_y [g]", "a_x [g]", height=320, hovermode="closest",
                   meta={"panel": "gg", "cursor": "xy", "keys": ["gx", "gy"]},
                   xaxis=dict(range=[-lim, lim], zeroline=True),
                   yaxis=dict(range=[-lim, lim], zeroline=True, scaleanchor="x", scaleratio=1))


def map_figure(runs, x: str = "s", names: Sequence[str] | None = None) -> go.Figure:
    """The driven paths from above (x east, y north, equal scale); the cursor is the car."""
    rs = _runs(runs)
    nm = _names(rs, names)
    traces = [dict(type="scatter", x=np.asarray(r["x_m"]), y=np.asarray(r["y_m"]), mode="lines", name=nm[k],
                   line=dict(color=RUN_COLORS[k], width=2 if k == 0 else 1.2), meta={"run": k, "quantity": "path"},
                   hoverinfo="skip")
              for k, r in enumerate(rs)]
    for k, r in enumerate(rs[:1]):
        traces.append(dict(type="scatter", x=[float(r["x_m"][0])], y=[float(r["y_m"][0])], mode="markers",
                           marker=dict(symbol="triangle-up", size=9, color="#333"), name="start",
                           meta={"run": k, "quantity": "start"}, hoverinfo="skip", showlegend=False))
    # (no room for axis titles in its 230 px: the ticks carry the unit; the title names the marks)
    return _figure(traces, "Track map (▲ start, ● car)", "x [m]", "y [m]", height=230, hovermode=False,
                   meta={"panel": "map", "cursor": "xy", "keys": ["mx", "my"]}, showlegend=False,
                   margin=dict(l=40, r=8, t=28, b=30),
                   yaxis=dict(scaleanchor="x", scaleratio=1, showgrid=False, title=dict(text=""), ticksuffix=" m"),
                   xaxis=dict(showgrid=False, title=dict(text=""), ticksuffix=" m"))


def _per_wheel(runs, field: str, scale: float, title: str, ytitle: str, x: str, names, unit: str,
               fmt: str = ".0f", panel: str = "", **layout) -> go.Figure:
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    traces = []
    multi = len(rs) > 1
    for k, r in enumerate(rs):
        for i in range(4):
            name = WHEEL_LABELS[i] if not multi else f"{WHEEL_LABELS[i]} · {nm[k]}"
            color = RUN_COLORS[k] if multi else WHEEL_COLORS[i]
            dash = WHEEL_DASHES[i] if multi else "solid"
            traces.append(_line(r[col], scale * r[field][:, i], name, color, dash, 1.6,
                                {"run": k, "quantity": field, "wheel": i}, unit=unit, fmt=fmt,
                                legendgroup=f"run{k}" if multi else WHEEL_LABELS[i], showlegend=not multi))
    if multi:  # legends: one entry per run colour under the plot, one per wheel line style at the right
        traces += _run_legend(rs, nm)
        key, lay = _style_legend([(WHEEL_LABELS[i], WHEEL_DASHES[i], {"quantity": "legend", "wheel": i})
                                  for i in range(4)])
        traces += key
        layout = {**lay, **layout}
    shapes = list(layout.pop("shapes", [])) + _events(rs, x)
    return _figure(traces, title, xtitle, ytitle, meta={"panel": panel or field, "cursor": "x"},
                   shapes=shapes, **layout)


def torque_figure(runs, x: str = "s", names=None) -> go.Figure:
    """Wheel torques T_i (N m); positive drives, negative brakes."""
    return _per_wheel(runs, "torque_nm", 1.0, "Wheel torques", "torque [N m]", x, names, "N m", panel="torque")


def friction_use_figure(runs, x: str = "s", names=None) -> go.Figure:
    """Friction use eta^2 = (F_L^2 + F_C^2) / (mu F_z)^2 per wheel (mintime Fig. 11)."""
    one = dict(type="line", xref="paper", x0=0, x1=1, yref="y", y0=1.0, y1=1.0,
               line=dict(color="#888", dash="dot", width=1))
    return _per_wheel(runs, "friction_use", 1.0, "Friction use η²", "η² [-]", x, names, "", fmt=".2f",
                      panel="friction_use", shapes=[one])


def steering_figure(runs, x: str = "s", names=None) -> go.Figure:
    """Steer angle per wheel (degrees)."""
    return _per_wheel(runs, "steer_rad", 180.0 / np.pi, "Steering", "steer δ [deg]", x, names, "°", fmt=".1f",
                      panel="steering")


def torque_shares(torque_nm: np.ndarray) -> dict[str, np.ndarray]:
    """Shares of the absolute wheel torque, each in [0, 1] (NaN where undefined).

    ``front``: (|T_fl| + |T_fr|) / sum |T_i|; ``front_left``: |T_fl| / (|T_fl| + |T_fr|);
    ``rear_left``: |T_rl| / (|T_rl| + |T_rr|). Unlike the gammas of mintime eq (22), which
    divide signed torques and so leave [0, 1] (and blow up) when the torques have mixed signs
    or sum to almost zero, these are bounded; where the denominator is below
    :data:`_MIN_SHARE_TORQUE_NM` (coasting) the share is undefined and drawn as a gap.
    """
    a = np.abs(np.asarray(torque_nm, float))
    with np.errstate(invalid="ignore", divide="ignore"):
        tot = a.sum(axis=1)
        f = a[:, 0] + a[:, 1]
        r = a[:, 2] + a[:, 3]
        front = np.where(tot > _MIN_SHARE_TORQUE_NM, f / tot, np.nan)
        fl = np.where(f > _MIN_SHARE_TORQUE_NM, a[:, 0] / f, np.nan)
        rl = np.where(r > _MIN_SHARE_TORQUE_NM, a[:, 2] / r, np.nan)
    return {"front": front, "front_left": fl, "rear_left": rl}


def shares_figure(runs, x: str = "s", names=None) -> go.Figure:
    """Torque shares in [0, 1] (:func:`torque_shares`), plus the raw gammas of eq (22) (hidden,
    in the legend), with a note on why gamma0 leaves [0, 1]."""
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    labels = (("front", "front share"), ("front_left", "left share, front"), ("rear_left", "left share, rear"))
    multi = len(rs) > 1
    traces = []
    for k, r in enumerate(rs):
        sh = torque_shares(r["torque_nm"])
        for j, (key, lab) in enumerate(labels):
            name = lab if not multi else f"{lab} · {nm[k]}"
            traces.append(_line(r[col], sh[key], name, RUN_COLORS[k] if multi else GAMMA_COLORS[j],
                                WHEEL_DASHES[j] if multi else "solid", 1.6, {"run": k, "quantity": f"share_{key}"},
                                fmt=".2f", legendgroup=f"run{k}" if multi else key, showlegend=not multi))
        if k == 0:  # the reference's raw gammas; with several runs in colours no run has, by the style key
            for j in range(3):
                traces.append(_line(r[col], r[f"gamma{j}"], f"raw γ{j} (eq 22)",
                                    (GAMMA_MULTI_COLORS if multi else GAMMA_COLORS)[j], "dot", 1.0,
                                    {"run": k, "quantity": f"gamma{j}"}, fmt=".2f", visible="legendonly",
                                    **({"legend": "legend2"} if multi else {})))
    layout = {}
    if multi:  # the runs' colours under the plot; the line styles (and the raw gammas) at the right
        traces += _run_legend(rs, nm)
        key, layout = _style_legend([(lab, WHEEL_DASHES[j], {"quantity": "legend"}) for j, (_, lab) in enumerate(labels)])
        traces = [t for t in traces if t.get("legend") != "legend2"] + key + [t for t in traces if t.get("legend") == "legend2"]
    # (one line over the plot: a longer note ran out of the figure at the right)
    note = dict(text="shares of |T| (gaps: no torque); raw γ (eq 22): signed ratios, spikes near ΣT = 0",
                xref="paper", yref="paper", x=0.0, y=1.0, xanchor="left", yanchor="bottom", showarrow=False,
                font=dict(size=9, color="#777"))
    fig = _figure(traces, "Torque shares", xtitle, "share [-]", meta={"panel": "shares", "cursor": "x"},
                  yaxis=dict(range=[-0.05, 1.05]), annotations=[note], shapes=_events(rs, x),
                  **{**layout, "margin": {**layout.get("margin", {}), "t": 44}})
    return fig


def gamma_figure(runs, x: str = "s", names=None) -> go.Figure:
    """Allocation ratios gamma0 (front/rear), gamma1 (front right/left), gamma2 (rear) of eq (22)."""
    rs = _runs(runs)
    nm = _names(rs, names)
    col, xtitle, _ = _xaxis(x)
    labels = ("γ0 front/rear", "γ1 front R/L", "γ2 rear R/L")
    multi = len(rs) > 1
    traces = [
        _line(r[col], r[f"gamma{j}"], labels[j] if not multi else f"{labels[j]} · {nm[k]}",
              RUN_COLORS[k] if multi else GAMMA_COLORS[j], WHEEL_DASHES[j] if multi else "solid", 1.6,
              {"run": k, "quantity": f"gamma{j}"}, fmt=".2f", legendgroup=f"gamma{j}", showlegend=not multi)
        for k, r in enumerate(rs) for j in range(3)
    ]
    return _figure(traces + _run_legend(rs, nm), "Allocation ratios γ (eq 22)", xtitle, "γ [-]",
                   meta={"panel": "gamma", "cursor": "x"})


@dataclass(frozen=True)
class Panel:
    """One dashboard plot panel."""

    name: str
    """Key of the panel (also ``layout.meta.panel`` of its figure)."""
    build: Callable[..., go.Figure]
    """``build(runs, x="s"|"t", names=None) -> go.Figure``."""
    aspect: float = 0.62
    """Height / width in the dashboard's plots panel."""
    shown: Callable[[Sequence[Trajectory]], bool] | None = None
    """``shown(runs)``: whether the panel applies to these runs (the reference first); None: always."""

    def applies(self, runs: Sequence[Trajectory]) -> bool:
        return self.shown is None or bool(self.shown(runs))


def _energy_panel(name: str) -> Callable[..., go.Figure]:
    """A panel builder of :mod:`app.energy_plots` (imported when first drawn: it imports this module)."""
    def build(runs, x: str = "s", names=None) -> go.Figure:
        from app import energy_plots

        return getattr(energy_plots, name)(runs, x=x, names=names)

    build.__name__ = name
    return build


def _any_energy(runs: Sequence[Trajectory]) -> bool:
    from app.energy_plots import has_energy

    return any(has_energy(r) for r in _runs(list(runs)))


PANEL_LIST: list[Panel] = [
    Panel("map", map_figure, 0.5),
    Panel("speed", speed_figure),
    Panel("delta_t", delta_t_figure),
    Panel("gg", gg_figure, 0.95),
    Panel("torque", torque_figure),
    Panel("friction_use", friction_use_figure),
    Panel("shares", shares_figure),
    Panel("steering", steering_figure),
    Panel("energy", _energy_panel("energy_figure"), shown=_any_energy),
    Panel("battery_power", _energy_panel("battery_power_figure"), shown=_any_energy),
    Panel("energy_split", _energy_panel("energy_split_figure"), shown=_any_energy),
]
"""The dashboard's panels in display order (append a :class:`Panel` to add one)."""
PANELS = tuple(p.name for p in PANEL_LIST)
"""The dashboard's panel names, in display order."""
FIGURES = {p.name: p.build for p in PANEL_LIST}


def dashboard_figures(primary: Trajectory, compare: Trajectory | Sequence[Trajectory] | None = None,
                      x: str = "s", names: Sequence[str] | None = None) -> dict[str, go.Figure]:
    """All panels for a reference run and up to three compared runs, keyed as :data:`PANELS`."""
    others = [] if compare is None else [compare] if isinstance(compare, Trajectory) else list(compare)
    runs = [primary] + others
    return {p.name: p.build(runs, x=x, names=names) for p in PANEL_LIST}


def write_html(runs, path: str | Path, title: str = "TorqueLab run", x: str = "s") -> Path:
    """All panels of ``runs`` (the first is the reference) in one self-contained HTML file.

    plotly.js is embedded once, so the file opens offline.
    """
    rs = _runs(runs)
    if not rs:
        raise ValueError("write_html needs at least one trajectory")
    path = Path(path)
    parts = []
    for p in (p for p in PANEL_LIST if p.applies(rs)):
        fig = p.build(rs, x=x)
        parts.append(fig.to_html(full_html=False, include_plotlyjs=not parts))
    body = "\n".join(f'<div style="max-width:900px">{p}</div>' for p in parts)
    doc = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title></head><body>" \
          f"<h2>{html.escape(title)}</h2>{body}</body></html>"
    from core.trajectory import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(doc.encode()))
    return path


def follow_figure(traj: Trajectory) -> go.Figure:
    """A closed loop that drove a minimum-time run (``core.control.follow``): its time gap to the
    optimum (s, positive = behind) and its distance from the optimum's racing line (m), along s."""
    if "time_gap_s" not in traj.samples or "path_error_m" not in traj.samples:
        raise ValueError("follow_figure needs a run that followed a minimum-time run (time_gap_s, path_error_m)")
    s = traj["s_m"]
    traces = [
        _line(s, traj["time_gap_s"], "time gap to the optimum [s]", RUN_COLORS[0], "solid", 2,
              {"run": 0, "quantity": "time_gap_s"}, unit="s"),
        _line(s, traj["path_error_m"], "path error [m]", RUN_COLORS[1 % len(RUN_COLORS)], "solid", 1.5,
              {"run": 0, "quantity": "path_error_m"}, unit="m", yaxis="y2"),
    ]
    return _figure(traces, "Against the optimum", "distance s [m]", "time gap [s]",
                   yaxis2=dict(title=dict(text="path error [m]"), overlaying="y", side="right", **_AXIS),
                   margin=dict(r=56))
