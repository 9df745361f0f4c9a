"""Write docs/closedloop.md and its plotly figures (docs/closedloop/*.html) from fresh simulations.

    .venv/bin/python docs/closedloop.py

Runs the closed-loop manoeuvres of the safety paper's section 6 with :func:`core.closedloop.simulate`
(about 15 s on one core) and writes the results table, the figures and the text. Numbers in the
text are filled from the runs, so the page never disagrees with the code that produced it.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.closedloop import ClosedLoopScenario, dlc_cones, run_outcome, simulate  # noqa: E402
from core.control import ReferenceOptions, linear_regime, reaching_margin  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.plant import RichPlant, load_plant  # noqa: E402
from core.study import closedloop_paper as paper  # noqa: E402
from core.track import dlc_layout, load_track  # noqa: E402
from core.trajectory import atomic_write  # noqa: E402

OUT = ROOT / "docs" / "closedloop"
MD = ROOT / "docs" / "closedloop.md"
WHEELS = ("FL", "FR", "RL", "RR")
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")

L90 = dict(track="l90", speed_profile="point-mass", speed_kmh=90.0, accel_max_g=0.6)
BETA = ReferenceOptions(sideslip_rad=math.radians(-10.0), sideslip_window_m=(70.0, 132.8))

DESIGN_RUNS = {
    "design-dlc": ("design plant: DLC 80 km/h, mu 1, zero slip", ClosedLoopScenario()),
    "design-dlc-ff": ("design plant: same, feedforward only", ClosedLoopScenario(feedback=False)),
    "design-arcs": ("design plant: dlc-arcs 80 km/h, mu 1", ClosedLoopScenario(track="dlc-arcs")),
    "design-arcs-ff": ("design plant: dlc-arcs, feedforward only", ClosedLoopScenario(track="dlc-arcs", feedback=False)),
    "design-low": ("design plant: DLC 80 km/h, mu 0.35 (est. 1.0)", ClosedLoopScenario(mu_true=0.35, mu_estimate=1.0)),
    "design-l90": ("design plant: L90 0.6 g, zero slip", ClosedLoopScenario(**L90)),
    "design-l90-beta": ("design plant: L90, beta_r = -10 deg", ClosedLoopScenario(**L90, reference=BETA)),
}
RUNS = {**paper.RUNS, **paper.fault_runs(), **DESIGN_RUNS}


def write_fig(fig: go.Figure, name: str) -> str:
    OUT.mkdir(parents=True, exist_ok=True)
    html = fig.to_html(include_plotlyjs="cdn", full_html=True)
    atomic_write(OUT / f"{name}.html", lambda fh: fh.write(html.encode()))
    (OUT / f"{name}.html").chmod(0o644)
    return f"closedloop/{name}.html"


def fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def table(res, keys) -> str:
    head = ("| run | outcome | cone hits | min margin (m) | max abs n (m) | max err v_y (m/s) | max err r (deg/s) "
            "| max beta (deg) | max friction use | time at limit (s) | allocation statuses | sim wall (s) |")
    rows = [head, "|" + "---|" * 12]
    for key in keys:
        label = RUNS[key][0]
        e = res[key].stats.extra
        st = ", ".join(f"{k} {v}" for k, v in e["allocator_status_counts"].items()) or "- (no allocator)"
        margin = e.get("min_cone_margin_m", e["min_road_margin_m"])
        rows.append(
            f"| `{key}`: {label} | {run_outcome(e)} | {e.get('cone_hits', '-')} | {fmt(margin)} | {fmt(e['max_abs_n_m'])} "
            f"| {fmt(e['max_abs_error']['vy_mps'])} | {fmt(e['max_yaw_rate_error_degps'], 1)} "
            f"| {fmt(e['max_abs_beta_deg'], 1)} | {fmt(e['max_friction_use'])} | {fmt(e['time_at_friction_limit_s'])} "
            f"| {st} | {fmt(res[key].stats.wall_s, 1)} |")
    return "\n".join(rows)


def fault_table(res, base: str) -> str:
    rows = ["| fault | when (s) | allocator told | outcome | max abs n (m) | max beta (deg) | cone hits | min margin (m) |",
            "|---|---|---|---|---|---|---|---|"]
    for key, (_label, sc) in paper.fault_runs().items():
        if not key.startswith(base + "-"):
            continue
        e = res[key].stats.extra
        f = e["faults"][0]
        told = "never" if not math.isfinite(sc.fault_detect_s) else f"after {sc.fault_detect_s:g} s"
        kind = f["kind"] + ("" if f["value"] is None else f":{f['value']:g}")
        margin = e.get("min_cone_margin_m", e["min_road_margin_m"])
        rows.append(f"| {f['wheel']} {kind} | {f['time_s']:g} | {told} | {run_outcome(e)} | {fmt(e['max_abs_n_m'])} "
                    f"| {fmt(e['max_beta_deg'], 1)} | {e.get('cone_hits', '-')} | {fmt(margin)} |")
    healthy = res["dlc-fb" if base == "dlc" else "l90"].stats.extra
    margin = healthy.get("min_cone_margin_m", healthy["min_road_margin_m"])
    rows.append(f"| none (healthy) | - | - | {run_outcome(healthy)} | {fmt(healthy['max_abs_n_m'])} "
                f"| {fmt(healthy['max_beta_deg'], 1)} | {healthy.get('cone_hits', '-')} | {fmt(margin)} |")
    return "\n".join(rows)


def dlc_path_figure(res, keys, title: str, fault_s: float | None = None) -> go.Figure:
    lay = dlc_layout()
    fig = go.Figure()
    for edge, nm in ((lay["left_edge"], "left cone line"), (lay["right_edge"], "right cone line")):
        fig.add_scatter(x=edge[:, 0], y=edge[:, 1], mode="lines", line=dict(color="#999", dash="dot"), name=nm)
    c = dlc_cones()
    fig.add_scatter(x=c[:, 0], y=c[:, 1], mode="markers", marker=dict(color="orange", size=7, symbol="triangle-up"),
                    name="cones")
    tr = load_track("dlc")
    fig.add_scatter(x=tr.x_m, y=tr.y_m, mode="lines", line=dict(color="#555", width=1), name="reference path (C2)")
    for i, key in enumerate(keys):
        S = res[key].samples
        fig.add_scatter(x=S["x_m"], y=S["y_m"], mode="lines", line=dict(color=COLORS[i % len(COLORS)]), name=RUNS[key][0])
        if fault_s is not None:
            j = int(np.searchsorted(S["t_s"], fault_s))
            if j < len(S["t_s"]):
                fig.add_scatter(x=[S["x_m"][j]], y=[S["y_m"][j]], mode="markers", showlegend=i == 0,
                                marker=dict(color="red", size=10, symbol="x"), name=f"fault at {fault_s:g} s")
    fig.update_layout(title=title, xaxis_title="x (m)", yaxis_title="y (m)", height=520, template="plotly_white")
    return fig


def yaw_beta_figure(res, keys, title: str) -> go.Figure:
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, subplot_titles=("yaw rate (deg/s)", "side slip beta (deg)"))
    for i, key in enumerate(keys):
        S = res[key].samples
        kw = dict(line=dict(color=COLORS[i]), legendgroup=key)
        fig.add_scatter(x=S["s_m"], y=np.degrees(S["yaw_rate_radps"]), name=RUNS[key][0], **kw, row=1, col=1)
        fig.add_scatter(x=S["s_m"], y=np.degrees(S["yaw_rate_ref_radps"]), name="reference", showlegend=False,
                        line=dict(color=COLORS[i], dash="dot"), row=1, col=1)
        fig.add_scatter(x=S["s_m"], y=np.degrees(np.arctan2(S["vy_mps"], S["vx_mps"])), name=RUNS[key][0],
                        showlegend=False, **kw, row=2, col=1)
    fig.update_xaxes(title_text="s (m)", row=2)
    fig.update_layout(title=title, height=600, template="plotly_white")
    return fig


def tracking_figure(tr, title: str) -> go.Figure:
    S = tr.samples
    t = S["t_s"]
    fig = make_subplots(rows=3, cols=2, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=("v_x (m/s)", "F_x (kN)", "v_y (m/s)", "F_y (kN)", "yaw rate (rad/s)", "M_z (kN m)"))
    for row, (a, r) in enumerate((("vx_mps", "vx_ref_mps"), ("vy_mps", "vy_ref_mps"), ("yaw_rate_radps", "yaw_rate_ref_radps")), 1):
        fig.add_scatter(x=t, y=S[a], name="plant", line=dict(color=COLORS[0]), showlegend=row == 1, row=row, col=1)
        fig.add_scatter(x=t, y=S[r], name="reference v_r", line=dict(color=COLORS[1], dash="dash"), showlegend=row == 1, row=row, col=1)
    for row, (a, d, f) in enumerate((("fx_n", "fx_demand_n", "fx_ff_n"), ("fy_n", "fy_demand_n", "fy_ff_n"),
                                     ("mz_nm", "mz_demand_nm", "mz_ff_nm")), 1):
        fig.add_scatter(x=t, y=S[a] / 1e3, name="achieved (plant)", line=dict(color=COLORS[2]), showlegend=row == 1, row=row, col=2)
        fig.add_scatter(x=t, y=S[d] / 1e3, name="demand F*", line=dict(color=COLORS[3], dash="dash"), showlegend=row == 1, row=row, col=2)
        fig.add_scatter(x=t, y=S[f] / 1e3, name="feedforward F_r", line=dict(color="#aaa", dash="dot"), showlegend=row == 1, row=row, col=2)
    fig.update_xaxes(title_text="t (s)", row=3)
    fig.update_layout(title=title, height=720, template="plotly_white")
    return fig


def wheels_figure(tr, title: str, x_field: str = "t_s", fault_s: float | None = None) -> go.Figure:
    S = tr.samples
    x = S[x_field]
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("wheel torque (N m)", "steer (deg)", "friction use |F| / (mu F_z)"))
    for i, w in enumerate(WHEELS):
        kw = dict(line=dict(color=COLORS[i]), legendgroup=w)
        fig.add_scatter(x=x, y=S["torque_nm"][:, i], name=w, **kw, row=1, col=1)
        fig.add_scatter(x=x, y=np.degrees(S["steer_rad"][:, i]), name=w, showlegend=False, **kw, row=2, col=1)
        fig.add_scatter(x=x, y=np.sqrt(S["friction_use"][:, i]), name=w, showlegend=False, **kw, row=3, col=1)
    if fault_s is not None:
        xf = fault_s if x_field == "t_s" else float(np.interp(fault_s, S["t_s"], x))
        for row in (1, 2, 3):
            fig.add_vline(x=xf, line=dict(color="red", dash="dash"), row=row, col=1)
    fig.update_xaxes(title_text="t (s)" if x_field == "t_s" else "s (m)", row=3)
    fig.update_layout(title=title, height=720, template="plotly_white")
    return fig


def l90_figure(res) -> go.Figure:
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, subplot_titles=("side-slip beta (deg)", "speed (m/s)"))
    for i, key in enumerate(("l90", "l90-beta", "design-l90", "design-l90-beta")):
        S = res[key].samples
        fig.add_scatter(x=S["s_m"], y=np.degrees(np.arctan2(S["vy_mps"], S["vx_mps"])), name=RUNS[key][0],
                        line=dict(color=COLORS[i]), row=1, col=1)
        fig.add_scatter(x=S["s_m"], y=S["speed_mps"], name=RUNS[key][0], showlegend=False, line=dict(color=COLORS[i]), row=2, col=1)
        fig.add_scatter(x=S["s_m"], y=S["vx_ref_mps"], name="v_x,r", showlegend=i == 0,
                        line=dict(color=COLORS[i], dash="dot"), row=2, col=1)
    fig.update_xaxes(title_text="s (m)", row=2)
    fig.update_layout(title="L90: side-slip and speed along the corner", height=560, template="plotly_white")
    return fig


def _faultcost():
    """docs/faultcost.py as a module (the Norisring fault-cost section, rendered from its JSON)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("faultcost", ROOT / "docs" / "faultcost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    t0 = time.perf_counter()
    res = {}
    for key, (_label, sc) in RUNS.items():
        res[key] = simulate(sc)
        print(f"{key:28s} {res[key].stats.message}  ({res[key].stats.wall_s:.1f} s)", flush=True)
    fr = paper.fault_runs()
    figs = {
        "fig7": write_fig(dlc_path_figure(res, ("dlc-fb", "dlc-ff", "dlc-fb-zy", "dlc-ff-zy"),
                                          "Fig. 7 (rich plant): DLC at 80 km/h, mu 1, feedforward only against FF + FB"), "fig7_paths"),
        "fig8": write_fig(tracking_figure(res["dlc-fb-zy"], "Fig. 8a (rich plant): zero yaw rate, FF + FB"), "fig8_tracking"),
        "fig8w": write_fig(wheels_figure(res["dlc-fb-zy"], "Fig. 8b (rich plant): zero yaw rate, wheels"), "fig8_wheels"),
        "fig9": write_fig(tracking_figure(res["dlc-fb"], "Fig. 9a (rich plant): zero side slip, FF + FB"), "fig9_tracking"),
        "fig9w": write_fig(wheels_figure(res["dlc-fb"], "Fig. 9b (rich plant): zero side slip, wheels"), "fig9_wheels"),
        "fig10": write_fig(dlc_path_figure(res, ("low-2ws", "low-4ws"),
                                           "Fig. 10 (rich plant): DLC at 80 km/h, mu 0.35, estimate 1.0"), "fig10_paths"),
        "fig10y": write_fig(yaw_beta_figure(res, ("low-2ws", "low-4ws"), "Fig. 10: yaw rate and side slip"), "fig10_yaw_beta"),
        "fig11": write_fig(tracking_figure(res["low-4ws"], "Fig. 11a (rich plant): 4WS on mu 0.35, est. 1.0"), "fig11_tracking"),
        "fig11w": write_fig(wheels_figure(res["low-4ws"], "Fig. 11b (rich plant): wheels and friction use"), "fig11_wheels"),
        "fault": write_fig(dlc_path_figure(res, tuple(k for k in fr if k.startswith("dlc-")),
                                           "DLC with one motor fault at 2 s (rich plant)", fault_s=paper.DLC_FAULT_S), "fault_paths"),
        "faultw": write_fig(wheels_figure(res["dlc-rl-lost-told"], RUNS["dlc-rl-lost-told"][0] + ": wheels",
                                          fault_s=paper.DLC_FAULT_S), "fault_wheels"),
        "l90": write_fig(l90_figure(res), "l90_beta"),
        "l90_w": write_fig(wheels_figure(res["l90"], RUNS["l90"][0] + " (rich plant): wheels", "s_m"), "l90_wheels"),
        "l90b_w": write_fig(wheels_figure(res["l90-beta"], RUNS["l90-beta"][0] + " (rich plant): wheels", "s_m"),
                            "l90_beta_wheels"),
    }
    # minimum-time cost of single-motor faults (core.mintime, cached)
    from core.mintime import Scenario as MinTimeScenario
    from core.mintime import solve as mintime_solve

    mt_rows = []
    for spec in ("", "rl:lost", "fl:lost", "rr:derated:0.5"):
        msc = MinTimeScenario(track="hairpin", limits="motors", ds_m=5.0, faults=(spec,) if spec else ())
        mtr = mintime_solve(msc)
        mt_rows.append((spec or "none", mtr.stats.status, mtr.duration_s))
        print(f"mintime hairpin {spec or 'healthy'}: {mtr.stats.status} {mtr.duration_s:.3f} s", flush=True)
    t_ok = mt_rows[0][2]
    mt_table = "\n".join(["| fault | status | hairpin time (s) | cost (s) |", "|---|---|---|---|"] + [
        f"| {f} | {st} | {t:.3f} | {t - t_ok:+.3f} |" for f, st, t in mt_rows])
    for old in OUT.glob("*.html"):
        if f"closedloop/{old.name}" not in figs.values():
            old.unlink()
    p = load_vehicle("safety2014")
    g = p.controller
    lin = {j: linear_regime(g.k_a[i], g.k_eta[i], g.epsilon[i]) for i, j in enumerate("xyψ")}
    marg = {j: reaching_margin(g.k_a[i], g.k_eta[i], g.epsilon[i]) for i, j in enumerate("xyψ")}
    e = {k: r.stats.extra for k, r in res.items()}
    rich = RichPlant(p, load_plant("rich"))
    susp = rich.susp
    pr = rich.params
    roll_grad = math.degrees(pr.mass_kg * susp["e_roll_m"] * pr.gravity_mps2 / susp["k_roll_eff"])
    dlc = load_track("dlc")
    arcs = load_track("dlc-arcs")
    v80 = 80 / 3.6
    S = res["low-4ws"].samples
    fu = np.sqrt(S["friction_use"])
    first = [float(S["t_s"][np.argmax(fu[:, i] > 0.9)]) for i in range(4)]
    head = ["| run | what | outcome | cone hits | min margin (m) | max abs n (m) | max beta (deg) | max yaw-rate error (deg/s) |",
            "|---|---|---|---|---|---|---|---|"]
    for k in paper.HEADLINE:
        head.append(paper.headline_row(k, RUNS[k][0], paper.summary(res[k])))
    spin = res["low-2ws"].stats.message

    x = e["design-dlc-ff"]  # what feedforward alone did on the design plant (the page said "clears the DLC")
    design_ff = (f"clears the cones (margin {x['min_cone_margin_m']:.2f} m)" if not x.get("cone_hits") else
                 f"still hits {x['cone_hits']} cones (margin {x['min_cone_margin_m']:.2f} m, up to "
                 f"{x['max_abs_n_m']:.2f} m off the path)")
    arcs_ff = ("" if not e["design-arcs-ff"].get("cone_hits") else
               f" (feedforward alone there: {e['design-arcs-ff']['cone_hits']} cones hit)")
    text = TEMPLATE.format(
        headline="\n".join(head), rich_table=table(res, list(paper.RUNS)), design_table=table(res, list(DESIGN_RUNS)),
        dlc_faults=fault_table(res, "dlc"), l90_faults=fault_table(res, "l90"), figs=figs, e=e,
        first=", ".join(f"{w} {t:.2f} s" for w, t in zip(WHEELS, first)), spread=max(first) - min(first),
        wn={k: f"{v['omega_n']:.2f}" for k, v in lin.items()}, zeta={k: f"{v['zeta']:.2f}" for k, v in lin.items()},
        marg={k: f"{v:+.2f}" for k, v in marg.items()}, total=time.perf_counter() - t0,
        susp=susp, roll_grad=roll_grad, dlc_r=1 / float(np.max(np.abs(dlc.curvature_1pm))),
        dlc_ay=float(np.max(np.abs(dlc.curvature_1pm))) * v80 ** 2, arcs_ay=float(np.max(np.abs(arcs.curvature_1pm))) * v80 ** 2,
        spin=spin, design_ff=design_ff, arcs_ff=arcs_ff, pv=pr, mt_table=mt_table, norisring_faults=_faultcost().render(_faultcost().load_data()), dlc_ay_g=float(np.max(np.abs(dlc.curvature_1pm))) * v80 ** 2 / 9.81,
    )
    atomic_write(MD, lambda fh: fh.write(text.encode()))
    MD.chmod(0o644)
    print(f"wrote {MD} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")


TEMPLATE = """# Closed loop: reference, controller, allocator and plant (safety paper, section 6)

*Written by `docs/closedloop.py` from fresh runs of `core.closedloop.simulate` (total {total:.0f} s);
do not edit by hand. The headline table is checked against fresh runs by
`tests/test_closedloop_paper.py`; the runs are defined once in `core/study/closedloop_paper.py`.*

The safety paper (de Castro et al. 2014, sections 3, 4 and 6) closes the loop around its force
allocators with a sliding-mode speed controller and tests it in CarSim, a plant with dynamics the
controller never modelled, on a double lane change (DLC) at high and low friction and on a
90-degree corner (L90). TorqueLab reproduces those tests on two plants: the **design plant** (the
controller's own two-track model plus wheel dynamics and actuator limits) and the **rich plant**
(`--plant rich`: suspension roll and pitch, tyre relaxation, actuator lags, sensor delay and noise,
and a car that differs from the controller's).

```
track + speed profile -> PathFollowingReference -> v_r, v_r'  (core.control.reference)
            v, v_r, v_r' -> SlidingModeController -> F* = [Fx, Fy, Mz]  (core.control.sliding, eqs 14-19)
      F*, v, mu_estimate -> allocator (core.allocation: qp12, pinv-qp, qpN, socp, causal) -> T_i, delta_i
       T_i, delta_i, mu_true -> plant (core.plant.RichPlant: design or rich), RK4 1 ms
 or:   pose, v_x -> driver-2ws (core.control.driver: pure pursuit, front steer only) -> T_i, delta_f
```

```
torquelab simulate --plant rich --feedforward-only                      # Fig. 7: leaves the cones
torquelab simulate --plant rich --mu 0.35 --mu-estimate 1.0 --controller driver-2ws   # Fig. 10a: spins
torquelab simulate --plant rich --fault rl:lost@2 --fault-detect-s 0.05 --json
```

## Headline: the paper's claims on the rich plant

<!-- headline:begin -->
{headline}
<!-- headline:end -->

* **Fig. 7 (agrees).** At 80 km/h on mu = 1, feedforward alone (F* = F_r) leaves the cones with
  both side-slip policies ({e[dlc-ff][cone_hits]} cones with zero side slip, {e[dlc-ff-zy][cone_hits]}
  with zero yaw rate; up to {e[dlc-ff][max_abs_n_m]:.2f} m off the path); feedforward + feedback clears
  them (margins {e[dlc-fb][min_cone_margin_m]:.2f} m and {e[dlc-fb-zy][min_cone_margin_m]:.2f} m). The cause is
  the paper's: unmodelled dynamics (the roll and pitch lag of the load transfer, the tyre lag, the
  20 ms sensor delay, the steering lag) and a car 60 kg heavier with a softer tyre than the
  controller believes. On the design plant, whose model is the controller's up to the wheel
  dynamics, feedforward alone {design_ff}, against {e[dlc-ff][cone_hits]} cones here (table below).
* **Fig. 10 (agrees).** At 80 km/h on mu = 0.35 with the controller assuming 1.0, the front-steer-only
  car with a pure-pursuit driver spins ({spin}); the 4WIM + 4WS sliding-mode car reaches the end
  without spinning, with side slip <= {e[low-4ws][max_beta_deg]:.1f} deg and yaw-rate error <= {e[low-4ws][max_yaw_rate_error_degps]:.1f} deg/s.
  It does not follow the path: the demand is infeasible (the path needs {dlc_ay:.1f} m/s^2 at
  80 km/h, the road gives 3.4), so it runs wide ({e[low-4ws][cone_hits]} cones, {e[low-4ws][max_abs_n_m]:.2f} m
  off the line). The paper shows the 4WS car inside the lanes at low friction; its speed for this
  test is not given (ours is the high-friction test's).
* **Fault (beyond the paper).** The rear-left motor lost at 2.0 s (end of the first lane change),
  the allocator told 0.05 s later: the sliding-mode car completes without touching a cone.

Outcome `cones_hit`: a DLC run that reached its end with cones hit or passed on the wrong side, not a
valid run (ISO 3888-1); `torquelab simulate` exits 1 on it and the study table gives the same status
(`core.closedloop.run_outcome`).

## The rich plant (`core/plant.py`, `assets/plants/rich.toml`)

Each extra is a table of the plant file and can be switched off; with all off the rich plant runs
exactly the design plant's equations (same `core.vehicle` functions; `tests/test_plant.py` checks
the trajectories agree to round-off).

* **Suspension**: roll and pitch of the sprung mass on springs, anti-roll bars and dampers about
  roll centres (0.05 m front, 0.10 m rear) and a pitch centre on the ground. From the file's
  values: roll stiffness {susp[k_roll_front]:.0f} / {susp[k_roll_rear]:.0f} N m/rad front / rear, roll gradient
  {roll_grad:.2f} deg/g, roll frequency {susp[roll_frequency_hz]:.2f} Hz with damping ratio
  {susp[roll_damping_ratio]:.2f}, pitch frequency {susp[pitch_frequency_hz]:.2f} Hz with damping ratio
  {susp[pitch_damping_ratio]:.2f}. The load transfer now lags the accelerations; in a steady turn it
  settles at the quasi-static value of the roll model, and a roll step decays with the damping ratio
  above while the roll energy only falls, by the damper work (all tested).
* **Tyre relaxation**: first-order slip dynamics, sigma_x = 0.15 m, sigma_y = 0.40 m, in the
  slip-velocity form that stays finite at standstill (a start from 1 m/s is tested).
* **Actuators**: motor torque lag 10 ms and 20 kN m/s, friction brake lag 50 ms (the motor
  regenerates first), steering lag 30 ms and 1 rad/s at the wheel.
* **Sensors**: v, wheel speeds and pose read 20 ms late with noise (0.05 m/s on v_x and v_y,
  0.2 deg/s on the yaw rate; seeded, so runs repeat exactly).
* **Car**: m = {pv.mass_kg:g} kg (controller: 1100), I_z = {pv.yaw_inertia_kgm2:g} kg m^2 (996),
  h = {pv.cog_height_m:g} m (0.37), tyre B = {pv.tyre_b:g}, C = {pv.tyre_c:g} (7, 1.6). These are
  safety2014's values changed (the file's `written_for`); under another controller vehicle (a
  followed mintime2014 run) each is scaled by the same ratio to that vehicle's.

## The double lane change

ISO 3888-1 (the closed-loop severe lane change, driven at constant speed, which is how the paper
describes its test; ISO 3888-2 is the shorter obstacle-avoidance test entered with the throttle
released). Cone layout for a 1.8 m car: `core.track.dlc_layout`. The reference path (`dlc`,
`core/track/dlc.py`) is C2: each lane change a quintic smoothstep, from x = 10 to 52 m and from
62 to 102 m, so heading and curvature are continuous; a car following it exactly, body yawed with
the path, keeps 0.16 m from every cone line. Smallest radius {dlc_r:.1f} m: **peak centre-line lateral
acceleration {dlc_ay:.2f} m/s^2 ({dlc_ay_g:.2f} g) at 80 km/h**. The former centre line of circular arcs
stays available as `dlc-arcs`; it needs {arcs_ay:.1f} m/s^2 at 80 km/h, more than mu = 1 gives.

## Runs on the rich plant

{rich_table}

Margin: the smallest distance from a body corner (4.0 m x 1.8 m box) to a cone line of a gated
section (DLC) or to the road edge (L90), or minus the depth of a cone inside the body; negative means
across the line. Cone hits count distinct cones (every <= 2.5 m on both lines of the gated sections
1, 3, 5, 6) that were inside the body box or passed on the wrong side, with the pose interpolated
between samples: there are hits exactly when the margin is negative. Friction use is |F| / (mu_true F_z) in the plant; "time at limit" counts
control periods with some tyre above 0.95. `driver-2ws` runs have no allocator.

### Fig. 7-9: DLC on high friction

[Fig. 7: CoG paths and cones]({figs[fig7]}) · [Fig. 8a: zero yaw, tracking]({figs[fig8]}) ·
[Fig. 8b: zero yaw, wheels]({figs[fig8w]}) · [Fig. 9a: zero slip, tracking]({figs[fig9]}) ·
[Fig. 9b: zero slip, wheels]({figs[fig9w]})

As in the paper's Fig. 8, with the zero-yaw policy the feedforward asks for no yaw moment and the
yaw rate still drifts without feedback (error {e[dlc-ff-zy][max_yaw_rate_error_degps]:.1f} deg/s); with
feedback it stays within {e[dlc-fb-zy][max_yaw_rate_error_degps]:.1f} deg/s thanks to the yaw-moment
demand. Steering: with zero yaw the front and rear steers point the same way with similar angles,
with zero side slip the rear ones are smaller (Figs 8b, 9b).

### Fig. 10-11: DLC on low friction

[Fig. 10: paths]({figs[fig10]}) · [Fig. 10: yaw rate and side slip]({figs[fig10y]}) ·
[Fig. 11a: 4WS tracking]({figs[fig11]}) · [Fig. 11b: 4WS wheels and friction use]({figs[fig11w]})

The four tyres of the 4WS car reach 90 % friction use at {first} (spread {spread:.2f} s): the
"(almost) equal distribution of the friction usage" of the paper's Fig. 11(b). The driver-2ws car,
steering only its front wheels from the path geometry, first ploughs, then loses the rear in the
second lane change and spins; on mu = 1 the same driver reaches the end but hits {e[high-2ws][cone_hits]}
cones (pure pursuit cuts the lane changes; CarSim's driver model is better tuned than ours).

### L90 (section 6.3)

[side slip and speed]({figs[l90]}) · [wheels, zero slip]({figs[l90_w]}) · [wheels, high beta]({figs[l90b_w]})

The 40 m left corner at up to 0.6 g combined on the rich plant: tracking within
{e[l90][max_abs_n_m]:.2f} m (zero slip) and {e[l90-beta][max_abs_n_m]:.2f} m with beta_r = -10 deg injected
mid-corner (peak side slip {e[l90-beta][max_beta_deg]:.1f} deg); the torque split keeps the paper's structure
(front wheels braking into the corner, rear ones accelerating out, outer wheels more).

## Motor faults (`core/faults.py`)

[DLC paths with faults]({figs[fault]}) · [rear-left motor lost: wheels, fault time marked]({figs[faultw]})

A fault acts in the plant from its time on; the allocator is told after the detection delay and
then bounds that wheel's drive force (lost: F_x <= 0, the friction brake still works; derated:F:
F x the motor limits; stuck:NM: the motor holds NM, within its torque and power limits, F_x <= NM / r). Never told, the allocator keeps
asking the dead wheel for torque and the feedback has to absorb the missing force.

DLC (80 km/h, mu 1, zero slip, qp12), fault at 2.0 s:

{dlc_faults}

L90 (0.6 g point-mass profile), fault at 3.0 s (braking into the corner):

{l90_faults}

Minimum-time cost of single-motor faults (`torquelab solve --fault`, the optimal allocation with the
faulty motor's torque and power limits times 0 or F; the causal gamma rule refuses a fault: it has
no way to redistribute). Hairpin, 5 m grid, 777 N m / 36 kW motors:

{mt_table}

The same on the Norisring lap (solved by `docs/faultcost.py`, which rewrites only this section;
this page's generator renders it from `docs/faultcost.json`):

{norisring_faults}

## The design plant

{design_table}

On the design plant the controller's model is exact up to the wheel dynamics, the 10 ms hold and
the allocator's approximations; feedforward alone {design_ff}, and on the arcs layout the car with
feedback clears the cones with its tyres at the limit{arcs_ff}.

## Findings on the paper's equations

* **Eq (26)**, as converted, prints the constant term of the characteristic polynomial as k_a/eps.
  Eq (25) gives lambda^2 + (k_a/eps) lambda + k_a k_eta/eps (tested). Table A1's gains give
  omega_n = {wn[x]} / {wn[y]} / {wn[ψ]} rad/s and zeta = {zeta[x]} / {zeta[y]} / {zeta[ψ]} for x / y / psi.
* **Condition (20)**, k_a > D_bar + 2 k_eta eps, leaves the disturbance margins
  {marg[x]} m/s^2 (x), {marg[y]} m/s^2 (y), {marg[ψ]} rad/s^2 (psi): Table A1's x-channel gains do not
  satisfy it even without disturbance. (20) is only sufficient; the x loop works as a PI loop.
* **The set Xi of eq (21)** prints |sigma_j| <= eps_j / k_eta_j; the proof's argument gives
  |sigma_j| <= eps_j and |e_j| <= 2 eps_j, which is what the tests check.

## Choices and limits

* Our design, not the paper's: the path follower (line of sight, L = max(5 m, 1.2 s V), heading
  gain 2/s: chosen on the rich plant's low-friction DLC, where 0.8 s and 4/s gave 11.9 deg of side
  slip), the reference model, the pure-pursuit driver (preview 0.6 s), the slip limiter, the brake
  floor, the car body box for the cone check, the rich plant's values (each with its source or
  assumption in `assets/plants/rich.toml`).
* The rich plant is not CarSim: no heave, no compliance or kinematic steer, no camber, the whole
  mass sprung, roll and pitch small-angle; the sensor delay is rounded to whole control periods.
"""


if __name__ == "__main__":
    main()
