"""Write docs/allocation.md and its plotly figures (docs/figures/allocation_*.html).

    .venv/bin/python docs/allocation.py [--reference mintime|pointmass]

Reproduces the safety paper's section 5.6 (Figs 4-6) with core.allocation: every allocator
(PINV+QP, QP(6), QP(12), the exact-circle SOCP and the causal gamma rule) runs open loop along the
Norisring minimum-time lap (core.mintime, cached) in the cases normal / limit / unfeasible; then
the error of QP(N) against N measured from the SOCP, the circumscribed polygon, the two QP backends
and the tyre force inversion checked against the plant's forward model. All numbers in the page
are computed here, so the page never disagrees with the code (about a minute on one core).
"""
from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.allocation import make_allocator  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.study.allocation_norisring import (  # noqa: E402
    CASES,
    PAPER_DRIVE_BOUND,
    error_against_n,
    evaluate,
    lap_reference,
    make_case,
)
from core.trajectory import atomic_write  # noqa: E402
from core.vehicle import VehicleModel  # noqa: E402

FIG = ROOT / "docs" / "figures"
MD = ROOT / "docs" / "allocation.md"
ALLOCATORS = ("pinv-qp", "qp6", "qp12", "socp", "causal")
LABEL = {"pinv-qp": "PINV+QP", "qp6": "QP(6)", "qp12": "QP(12)", "socp": "SOCP", "causal": "causal"}
COLORS = {"pinv-qp": "#1f77b4", "qp6": "#ff7f0e", "qp12": "#2ca02c", "socp": "#d62728", "causal": "#9467bd"}
PAPER = {  # safety paper section 5.6, text (Fig. 5 itself is not in the converted text)
    ("limit", "pinv-qp"): "max Fy 14 %", ("limit", "qp6"): "max Fy 14 %", ("limit", "qp12"): "max Fy 4 %",
    ("unfeasible", "pinv-qp"): "mean Fy 8 %, Mz 11.8 %", ("unfeasible", "qp6"): "mean Fy 7 %, Mz 2.1 %",
    ("unfeasible", "qp12"): "mean Fy 6 %, Mz 1.8 %",
}


def write_fig(fig: go.Figure, name: str) -> str:
    FIG.mkdir(parents=True, exist_ok=True)
    html = fig.to_html(include_plotlyjs="cdn", full_html=True)
    path = FIG / f"allocation_{name}.html"
    atomic_write(path, lambda fh: fh.write(html.encode()))
    path.chmod(0o644)
    return f"figures/allocation_{name}.html"


def f2(v, nd=2):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", choices=("mintime", "pointmass"), default="mintime")
    args = ap.parse_args()
    t_start = time.time()
    p = load_vehicle("safety2014")
    mg = p.mass_kg * p.gravity_mps2
    note = ""
    try:
        ref = lap_reference(p, source=args.reference)
    except Exception as exc:
        if args.reference != "mintime":
            raise
        note = (f"**The minimum-time lap was not available when this page was written ({type(exc).__name__}: {exc}); "
                "the quasi-steady point-mass lap stands in for it.**\n\n")
        ref = lap_reference(p, source="pointmass")
    cases = {c: make_case(ref, c, p) for c in CASES}
    res = {}
    for c, rc in cases.items():
        for name in ALLOCATORS:
            res[(c, name)] = evaluate(make_allocator(name, p, drive_bound=PAPER_DRIVE_BOUND), rc, invert=True)
            print(f"{c:10s} {name:8s} {res[(c, name)].summary['max_error']}", flush=True)

    # ---- load model: the paper's F / m (default) against F - R(v) ------------------------------
    load_rows = []
    m_paper = make_allocator("qp12", p, drive_bound=PAPER_DRIVE_BOUND).model
    m_res = make_allocator("qp12", p, drive_bound=PAPER_DRIVE_BOUND, include_resistance=True).model

    def fu_under(model, f_xy, rc):
        worst = np.empty(rc.n_samples)
        for i in range(rc.n_samples):
            fz = model.loads_at(f_xy[i], float(rc.vx_mps[i]), float(rc.vy_mps[i]))
            mag = np.hypot(f_xy[i, 0::2], f_xy[i, 1::2])
            worst[i] = np.max(mag / (rc.mu * np.maximum(fz, 1e-9)))
        return worst

    for c in ("normal", "limit"):
        for name in ("qp12", "socp"):
            rr = evaluate(make_allocator(name, p, drive_bound=PAPER_DRIVE_BOUND, include_resistance=True), cases[c], invert=False)
            dev = np.abs(rr.f_xy - res[(c, name)].f_xy).max(axis=1)
            fu_r = fu_under(m_paper, rr.f_xy, cases[c])
            fu_p = fu_under(m_res, res[(c, name)].f_xy, cases[c])
            load_rows.append((c, name, float(dev.max()), float(np.median(dev)), float(fu_r.max()), int(np.sum(fu_r > 1 + 1e-6)),
                              float(fu_p.max()), int(np.sum(fu_p > 1 + 1e-6)), rr.summary["max_error"]["fy"],
                              res[(c, name)].summary["max_error"]["fy"]))
            print(f"load model {c} {name} dev max {dev.max():.0f} N", flush=True)

    # ---- error against N, measured from the SOCP ------------------------------------------------
    vs_n = {c: error_against_n(cases[c], p, socp_result=res[(c, "socp")]) for c in ("limit", "unfeasible")}
    circ = {c: {n: evaluate(make_allocator(f"qp{n}", p, drive_bound=PAPER_DRIVE_BOUND, polygon="circumscribed"), cases[c], invert=False) for n in (6, 12)}
            for c in ("limit", "unfeasible")}

    # ---- QP backends: OSQP beside DAQP, per-wheel split ---------------------------------------
    backends = {}
    for c in ("normal", "limit", "unfeasible"):
        for name in ("pinv-qp", "qp12"):
            r = evaluate(make_allocator(name, p, drive_bound=PAPER_DRIVE_BOUND, backend="osqp"), cases[c], invert=False)
            dev = np.abs(r.f_xy - res[(c, name)].f_xy).max(axis=1)
            backends[(c, name)] = (r, dev)
            print(f"osqp {c} {name} dev max {dev.max():.3g} N", flush=True)

    # ---- tyre force inversion against the plant's forward model --------------------------------
    vm = VehicleModel(p)
    inv_rows = []
    for c in ("normal", "limit"):
        for name in ("qp12", "socp"):
            r = res[(c, name)]
            rc = cases[c]
            n = rc.n_samples
            rr = np.asarray(vm.resistance.map(n)(rc.vx_mps.reshape(1, -1), rc.vy_mps.reshape(1, -1)))
            ax = (r.achieved[:, 0] - rr[0]) / p.mass_kg
            ay = (r.achieved[:, 1] - rr[1]) / p.mass_kg
            # kappa from the allocation's own commands (re-run the inversion to get kappa per sample)
            alloc = make_allocator(name, p, drive_bound=PAPER_DRIVE_BOUND)
            kap = np.empty((n, 4))
            lim = np.zeros(n, dtype=bool)
            for i in range(n):
                a = alloc.allocate(rc.fstar[i], rc.state(i), invert=True)
                kap[i] = a.commands.kappa
                lim[i] = bool(np.any(a.commands.steer_limited))
            out = vm.steady_forces.map(n)(rc.vx_mps.reshape(1, -1), rc.vy_mps.reshape(1, -1), rc.yaw_rate_radps.reshape(1, -1),
                                          r.steer_rad.T, kap.T, ax.reshape(1, -1), ay.reshape(1, -1), rc.mu)
            fx, fy = np.asarray(out[3]).T, np.asarray(out[4]).T
            err = np.maximum(np.abs(fx - r.f_xy[:, 0::2]), np.abs(fy - r.f_xy[:, 1::2])).max(axis=1)
            gen = np.asarray(out[8]).T
            inv_rows.append((c, name, float(err.max()), float(np.abs(gen - r.achieved).max()), int(lim.sum()),
                             float(np.degrees(np.nanmax(np.abs(r.steer_rad)))), float(np.nanmax(np.abs(r.torque_nm)))))

    # ---- figures --------------------------------------------------------------------------------
    figs = {}
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, subplot_titles=("F*_x (N)", "F*_y (N)", "M*_z (N m)"))
    dash = {"normal": "dot", "limit": "solid", "unfeasible": "dash"}
    for c, rc in cases.items():
        for j in range(3):
            fig.add_trace(go.Scatter(x=rc.s_m, y=rc.fstar[:, j], name=c, legendgroup=c, showlegend=(j == 0),
                                     line=dict(dash=dash[c])), row=j + 1, col=1)
    fig.update_xaxes(title_text="distance along the lap (m)", row=3, col=1)
    fig.update_layout(title=f"Reference F* along the lap (safety paper Fig. 4): {ref.label}", height=800)
    figs["reference"] = write_fig(fig, "reference")

    fig = make_subplots(rows=2, cols=3, subplot_titles=("mean error Fx", "mean error Fy", "mean error Mz",
                                                        "max error Fx", "max error Fy", "max error Mz"))
    for name in ALLOCATORS:
        for k, key in enumerate(("mean_error", "max_error")):
            for j, comp in enumerate(("fx", "fy", "mz")):
                fig.add_trace(go.Bar(x=list(CASES), y=[res[(c, name)].summary[key][comp] for c in CASES], name=LABEL[name],
                                     marker_color=COLORS[name], legendgroup=name, showlegend=(k == 0 and j == 0)),
                              row=k + 1, col=j + 1)
    fig.update_yaxes(title_text="% of the case's max |F*_k|")
    fig.update_layout(barmode="group", height=700, title="Allocation errors (safety paper Fig. 5)")
    figs["errors"] = write_fig(fig, "errors")

    fig = make_subplots(rows=1, cols=2, subplot_titles=("mean time per call (us)", "max time per call (us)"))
    for name in ALLOCATORS:
        for j, key in enumerate(("solve_us_mean", "solve_us_max")):
            fig.add_trace(go.Bar(x=list(CASES), y=[res[(c, name)].summary[key] for c in CASES], name=LABEL[name],
                                 marker_color=COLORS[name], legendgroup=name, showlegend=(j == 0)), row=1, col=j + 1)
    fig.update_yaxes(type="log")
    fig.update_layout(barmode="group", height=450, title="Compute time in Python (safety paper Fig. 6; see docs/benchmarks.md)")
    figs["time"] = write_fig(fig, "time")

    fig = make_subplots(rows=1, cols=2, subplot_titles=("limit", "unfeasible"))
    for j, c in enumerate(("limit", "unfeasible")):
        ns = [r["n"] for r in vs_n[c]]
        fig.add_trace(go.Scatter(x=ns, y=[r["gap_max"]["fy"] for r in vs_n[c]], name="max |Fy(QP(N)) - Fy(SOCP)|",
                                 mode="lines+markers", legendgroup="a", showlegend=(j == 0)), row=1, col=j + 1)
        fig.add_trace(go.Scatter(x=ns, y=[r["gap_mean"]["fy"] for r in vs_n[c]], name="mean |Fy(QP(N)) - Fy(SOCP)|",
                                 mode="lines+markers", legendgroup="b", showlegend=(j == 0)), row=1, col=j + 1)
        fig.add_trace(go.Scatter(x=ns, y=[r["gap_max"]["fx"] for r in vs_n[c]], name="max |Fx(QP(N)) - Fx(SOCP)|",
                                 mode="lines+markers", legendgroup="c", showlegend=(j == 0)), row=1, col=j + 1)
        fig.add_trace(go.Scatter(x=ns, y=[100 * (1 - math.cos(math.pi / n)) for n in ns], name="100 (1 - cos(pi/N))",
                                 mode="lines", line=dict(dash="dash", color="black"), legendgroup="d", showlegend=(j == 0)),
                      row=1, col=j + 1)
    fig.update_xaxes(type="log", title_text="N (half-spaces per tyre)")
    fig.update_yaxes(type="log", title_text="% of the case's max |F*_k|")
    fig.update_layout(height=450, title="QP(N) against the exact friction circle (SOCP)")
    figs["vs_n"] = write_fig(fig, "vs_n")

    fig = make_subplots(rows=3, cols=1, shared_xaxes=True,
                        subplot_titles=("limit: F_y demanded and achieved (N)", "limit: F_y error (N)", "limit: max friction use over the four tyres"))
    rc = cases["limit"]
    fig.add_trace(go.Scatter(x=rc.s_m, y=rc.fstar[:, 1], name="F*_y", line=dict(color="black", width=1)), row=1, col=1)
    for name in ALLOCATORS:
        r = res[("limit", name)]
        fig.add_trace(go.Scatter(x=rc.s_m, y=r.achieved[:, 1], name=LABEL[name], line=dict(color=COLORS[name]),
                                 legendgroup=name), row=1, col=1)
        fig.add_trace(go.Scatter(x=rc.s_m, y=r.residual[:, 1], name=LABEL[name], line=dict(color=COLORS[name]),
                                 legendgroup=name, showlegend=False), row=2, col=1)
        fig.add_trace(go.Scatter(x=rc.s_m, y=r.friction_use.max(axis=1), name=LABEL[name], line=dict(color=COLORS[name]),
                                 legendgroup=name, showlegend=False), row=3, col=1)
    fig.update_xaxes(title_text="distance along the lap (m)", row=3, col=1)
    fig.update_layout(height=850, title="Limit driving along the lap")
    figs["limit_lap"] = write_fig(fig, "limit_lap")

    # ---- the page ---------------------------------------------------------------------------------
    elapsed = time.time() - t_start
    nrm = cases["normal"].info
    lines = [
        "# Force allocation: PINV+QP, QP(N), the exact friction circle, the causal rule",
        "",
        f"*Written by `docs/allocation.py` from fresh runs (total {elapsed:.0f} s on {platform.node()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}); do not edit by hand.*",
        "",
        note + "The safety paper (de Castro et al. 2014, section 5) turns a demanded CoG force and moment "
        "F* = [F_x, F_y, M_z] into four tyre forces F_xy (then torques and steers) by a QP: the friction-use "
        "metric ||R(F*) F_xy||^2 (eqs 30-31) plus the allocation error ||Q (B F_xy - F*)||^2, Q = diag(1, 1, 5), "
        "subject to the friction circle with quasi-static load transfer (eqs 29c-d, 40d) and the motor torque "
        "and power limit F_x,i <= min(T/r, P/v_x) (eq 40f, Appendix 3). This page runs the allocators so, "
        "on the body-frame F_x,i (`drive_bound=\"body\"`, the paper's W(delta) ~ I); by default, and in the "
        "closed loop, they bound the wheel-frame longitudinal force whose torque the motor gives "
        "(docs/pitfalls.md \"The drive bound of a steered wheel\"). `core.allocation` implements:",
        "",
        "| allocator | what | solver |",
        "|---|---|---|",
        "| `pinv-qp` | Algorithm 1: weighted pseudo-inverse (eq 33) fixes each tyre's force direction, a QP on the four magnitudes (eq 37) | DAQP (or OSQP) |",
        "| `qpN`, `qp6`, `qp12` | Algorithm 2: each friction circle as an N-gon (eqs 39-40), inscribed, a facet facing sideways | DAQP (or OSQP) |",
        "| `socp` | the exact circle (eq 29c) as a second-order cone, the accuracy reference | Clarabel + Newton polish on the active set |",
        "| `causal` | the mintime paper's gamma rule (eqs 22, 25) online: torque split by the rule, lateral forces to meet F_y and M_z, then clipped to the limits | none |",
        "",
        "```python",
        "from core.allocation import make_allocator, VehicleState",
        "alloc = make_allocator(\"qp12\", load_vehicle(\"safety2014\"))            # backend=\"daqp\" (default) or \"osqp\"",
        "a = alloc.allocate([fx, fy, mz], VehicleState(vx_mps=30, vy_mps=0.5, yaw_rate_radps=0.3, mu=1.0))",
        "a.fx_n, a.fy_n, a.achieved, a.residual, a.friction_use, a.status, a.solve_time_s",
        "a.commands.torque_nm, a.commands.steer_rad, a.commands.kappa            # tyre force inversion (section 5.7)",
        "```",
        "",
        "## The reference (Fig. 4)",
        "",
        f"`limit`: {ref.label}, {ref.n_samples} samples, lap time {f2(ref.info.get('lap_time_s'))} s "
        f"(safety2014 car of Table A1 with 777 N m / 36 kW motors; "
        + ("core.mintime, 4WIM + 2WS optimal allocation, 3 m steps). Every allocator's car has four torques and four "
           "steers, so the lap's own tyre forces are one feasible allocation of each F*: the demand sits exactly on the "
           "limit of the friction circle (the SOCP meets all of it)." if ref.source == "mintime" else
           "quasi-steady point-mass lap on the centre line).")
        + f" `normal`: the same path with speeds scaled by {f2(nrm.get('speed_scale'), 3)} (accelerations by "
        f"{f2(nrm.get('accel_scale'), 3)}; peak {f2(nrm.get('peak_accel_g'), 3)} g). `unfeasible`: 1.5 F* at the limit speeds. "
        f"[Figure]({figs['reference']}).",
        "",
        "## Errors and compute time (Figs 5 and 6)",
        "",
        "Errors are |F*_k - (B F_xy)_k| as a percentage of the case's largest |F*_k| along the lap (scales below), "
        "and for F_x, F_y also of m g; the paper does not say how it normalises. Time: wall time per "
        "`allocate` call in Python, in lap order, on a machine shared with other jobs (the p99 and max are "
        "dominated by scheduling; `benchmarks/allocation.py` measures properly, see docs/benchmarks.md). "
        f"[Errors figure]({figs['errors']}), [time figure]({figs['time']}), [limit lap figure]({figs['limit_lap']}).",
        "",
    ]
    for c in CASES:
        sc = res[(c, "socp")].summary["scale"]
        lines += [f"### {c}", "",
                  f"Scales: max|F*_x| = {sc['fx']:.0f} N, max|F*_y| = {sc['fy']:.0f} N, max|M*_z| = {sc['mz']:.0f} N m; m g = {mg:.0f} N.", "",
                  "| allocator | mean Fx % | mean Fy % | mean Mz % | max Fx % | max Fy % | max Mz % | mean Fx, Fy % m g | max Fx, Fy % m g "
                  "| max friction use | median / mean / max time (us) | statuses | paper |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name in ALLOCATORS:
            s = res[(c, name)].summary
            me, mx, mem, mxm = s["mean_error"], s["max_error"], s["mean_error_mg"], s["max_error_mg"]
            st = ", ".join(f"{k} {v}" for k, v in s["status_counts"].items())
            paper = PAPER.get((c, name), "zero error" if c == "normal" and name != "causal" else "")
            lines.append(f"| {LABEL[name]} | {f2(me['fx'])} | {f2(me['fy'])} | {f2(me['mz'])} | {f2(mx['fx'])} | {f2(mx['fy'])} | "
                         f"{f2(mx['mz'])} | {f2(mem['fx'])}, {f2(mem['fy'])} | {f2(mxm['fx'])}, {f2(mxm['fy'])} | "
                         f"{f2(s['max_friction_use'], 4)} | {s['solve_us_median']:.0f} / {s['solve_us_mean']:.0f} / {s['solve_us_max']:.0f} | {st} | {paper} |")
        lines.append("")

    lim, unf = res, res
    cn = res[("normal", "causal")].summary["max_error"]
    causal_normal = (
        f"The causal gamma rule (not one of the paper's allocators) meets them too on this lap (largest error "
        f"{max(cn.values()):.1e} %)." if max(cn.values()) < 1e-3 else
        f"The causal gamma rule (not one of the paper's allocators) does not meet them exactly: max errors "
        f"{cn['fx']:.2f} / {cn['fy']:.2f} / {cn['mz']:.2f} % in F_x / F_y / M_z (its longitudinal split is fixed by "
        "the rule, eq 22).")
    lines += [
        "### Against the paper",
        "",
        f"* **Normal driving**: zero error for the paper's allocators PINV+QP, QP(6), QP(12) and the SOCP (largest "
        f"error {max(max(res[('normal', n)].summary['max_error'].values()) for n in ALLOCATORS if n != 'causal'):.1e} %), "
        "as in the paper. " + causal_normal + " "
        "On this lap PINV+QP meets every demand too; that is a property of the lap, not of Algorithm 1 "
        "(`tests/test_allocation.py` shows PINV+QP missing feasible demands whose pseudo-inverse breaks a motor limit).",
        f"* **Limit driving**: peak F_y error {f2(lim[('limit', 'pinv-qp')].summary['max_error']['fy'], 1)} % (PINV+QP), "
        f"{f2(lim[('limit', 'qp6')].summary['max_error']['fy'], 1)} % (QP(6)), {f2(lim[('limit', 'qp12')].summary['max_error']['fy'], 1)} % (QP(12)) "
        "against the paper's 14 %, 14 % and 4 %. The polygon's share is analytic: an inscribed N-gon with a facet "
        "facing sideways reaches only cos(pi/N) of the circle in pure cornering, a loss of 13.4 % for N = 6 and 3.4 % for "
        "N = 12; PINV+QP loses as much because its fixed directions (forces in proportion to F_z^2, eq 33) "
        "cannot move load-limited force to the other tyres. The exact circle (SOCP) meets "
        f"{res[('limit', 'socp')].summary['status_counts'].get('exact', 0)} of {ref.n_samples} samples exactly "
        f"(max F_y error {f2(lim[('limit', 'socp')].summary['max_error']['fy'], 3)} %).",
        f"* **Unfeasible driving**: mean F_y / M_z errors {f2(unf[('unfeasible', 'pinv-qp')].summary['mean_error']['fy'], 1)} / "
        f"{f2(unf[('unfeasible', 'pinv-qp')].summary['mean_error']['mz'], 1)} % (PINV+QP), "
        f"{f2(unf[('unfeasible', 'qp6')].summary['mean_error']['fy'], 1)} / {f2(unf[('unfeasible', 'qp6')].summary['mean_error']['mz'], 1)} % (QP(6)), "
        f"{f2(unf[('unfeasible', 'qp12')].summary['mean_error']['fy'], 1)} / {f2(unf[('unfeasible', 'qp12')].summary['mean_error']['mz'], 1)} % (QP(12)) "
        "against the paper's 8 / 11.8, 7 / 2.1 and 6 / 1.8 %. The ordering and the F_y figures agree; our M_z errors are "
        "smaller. With Q = diag(1, 1, 5) on N and N m the M_z error costs 25 times an F_y error of the same size, so "
        "every QP allocator gives up F_x and F_y before M_z; the paper's larger M_z errors suggest a different scaling of "
        "M_z (its normalisation is not stated, and its reference lap and its CarSim vehicle differ from ours).",
        "* **Compute time**: the paper's CVXGEN C code took about 1 ms on average for QP(12) and under 400 us for "
        "PINV+QP; here, in Python, the median is tens of microseconds for the DAQP-backed QPs and a few hundred for "
        "the SOCP (docs/benchmarks.md).",
        "",
        "## QP(N) against N, measured from the SOCP",
        "",
        "Mean and max over the lap of |B F_xy(QP(N)) - B F_xy(SOCP)| per component (% of the case's max |F*_k|); "
        f"the analytic loss of an inscribed N-gon at the lateral limit is 1 - cos(pi/N). [Figure]({figs['vs_n']}).",
        "",
    ]
    for c in ("limit", "unfeasible"):
        lines += [f"**{c}**", "", "| N | 1 - cos(pi/N) % | mean gap Fx, Fy, Mz % | max gap Fx, Fy, Mz % | max error Fy % | median time (us) |",
                  "|---|---|---|---|---|---|"]
        for r in vs_n[c]:
            g, gm = r["gap_mean"], r["gap_max"]
            lines.append(f"| {r['n']} | {r['analytic_loss_pct']:.2f} | {g['fx']:.3f}, {g['fy']:.3f}, {g['mz']:.3f} | "
                         f"{gm['fx']:.2f}, {gm['fy']:.2f}, {gm['mz']:.2f} | {r['max_error']['fy']:.2f} | {r['solve_us_median']:.0f} |")
        lines.append("")
    lines += [
        "## Inscribed or circumscribed polygon",
        "",
        "The paper does not say. `qpN` uses the **inscribed** N-gon (vertices on the circle, D = cos(pi/N)) turned so that "
        "a facet faces sideways for even N (pi/2 + 2 pi k / N; for odd N a facet faces forward), which keeps the "
        "allocation left/right symmetric and reproduces the paper's 14 % / 4 % peaks. It never plans more than a tyre's "
        "circle. The circumscribed one (`polygon=\"circumscribed\"`, D = 1) loses nothing mid-facet but may ask a tyre for up "
        "to 1/cos(pi/N) of its circle at a vertex (1.155 for N = 6, 1.035 for N = 12); `friction_use` reports it:",
        "",
        "| case | N | max Fx, Fy, Mz error % | max friction use | samples with friction use > 1 |",
        "|---|---|---|---|---|",
    ]
    for c in ("limit", "unfeasible"):
        for n, r in circ[c].items():
            s = r.summary
            lines.append(f"| {c} | {n} | {f2(s['max_error']['fx'])}, {f2(s['max_error']['fy'])}, {f2(s['max_error']['mz'])} | "
                         f"{s['max_friction_use']:.4f} | {s['samples_friction_use_above_1']} |")
    lines += [
        "",
        "## QP backends and the accuracy of the per-wheel split",
        "",
        "With Q on newtons and R ~ 1/(mu F_z) per newton the error term outweighs the friction-use term by ~10^7 "
        "(docs/pitfalls.md \"Conditioning of the allocation QP\"), and the friction-use term alone decides how force is split between the wheels. The QP "
        "backends were therefore judged on the per-wheel forces, not on B F_xy:",
        "",
        "* **DAQP** (dual active set, dense; default): solves the KKT system of its active set exactly; "
        "`tests/test_allocation.py` certifies its answers by a solver-independent KKT check (NNLS multipliers on the "
        "active set) whose stationarity is measured separately in the null space of B, the directions that only move "
        "force between wheels.",
        "* **OSQP** (ADMM, the design card's choice): on the eliminated form (dense H, eigenvalues ~1 to ~1e8) the split "
        "stayed off by 20-400 N even at eps 1e-9 after 10^4 iterations, with polishing skipped or failing. It is posed in "
        "*slack form* instead ([x; z], P = 2 diag(w, w_z), M x + z = t as equality rows), warm-started, eps 1e-6, rho 0.1, "
        "polishing on, at most 4000 iterations. Against DAQP along the lap (largest per-wheel difference over the four "
        "tyres and both axes):",
        "",
        "| case | allocator | median / p95 / max split difference (N) | OSQP statuses | OSQP median / max iterations | median time (us) |",
        "|---|---|---|---|---|---|",
    ]
    for (c, name), (r, dev) in backends.items():
        st = ", ".join(f"{k} {v}" for k, v in r.summary["status_counts"].items())
        lines.append(f"| {c} | {LABEL[name]} | {np.median(dev):.1e} / {np.percentile(dev, 95):.1e} / {dev.max():.1e} | {st} | "
                     f"{r.summary['iter_median']:.0f} / {r.summary['iter_max']} | {r.summary['solve_us_median']:.0f} |")
    lines += [
        "",
        "OSQP is exact (to ~1e-5 N) in normal driving, but at and beyond the friction limit ADMM needs thousands of "
        "iterations on this conditioning and often stops without a polishable active set (status `inaccurate`, split "
        "off by up to the values above). DAQP answers the same QPs in a few active-set iterations, to round-off, in "
        "microseconds of solver time: **DAQP is the default** (accuracy and speed; docs/benchmarks.md).",
        "",
        "**SOCP**: Clarabel alone (interior point) certified by the usual relative KKT residuals left the split off by up "
        "to tens of newtons at saturation (the active cones' multipliers, ~1e7, cancel only to ~1e-9 relative). Each "
        "answer is therefore polished: the active set read from Clarabel's point defines an equality-constrained problem "
        "(cones squared) solved by Newton; the result is accepted only if it is feasible, its multipliers have the right "
        "sign and its stationarity is small in the null space of B too (else status `inaccurate`). Polished answers are "
        "left/right mirror symmetric to ~1e-12 N (tests).",
        "",
        "## The load model: the paper's (default) against the resistance term",
        "",
        "The allocators' loads follow the paper's allocation equations (27e, 29d, 37d, 40d): a = B F_xy / m, no "
        "resistance term, loads in the weights R(F*) saturated to [0.05, 3] m g / 4 (eq 31). The variant "
        "`include_resistance=True` uses a = (B F_xy - R(v)) / m as eq (12e) does (the plant's quasi-static loads). "
        "Along the lap, per wheel force component, the largest difference between the two allocations, and the friction "
        "use of each allocation under the other model's loads:",
        "",
        "| case | allocator | max per-wheel difference (N) | median (N) | resistance variant: max friction use under the "
        "paper's loads | samples above 1 | paper model: max friction use under the loads with R(v) | samples above 1 "
        "| max F_y error %: variant / paper |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c, name, dmax, dmed, fr, nr, fp, npp, ev, ep in load_rows:
        lines.append(f"| {c} | {LABEL[name]} | {dmax:.0f} | {dmed:.0f} | {fr:.4f} | {nr} | {fp:.4f} | {npp} | {ev:.2f} / {ep:.2f} |")
    lines += [
        "",
        "The drag that the resistance term adds to the longitudinal acceleration shifts load to the front at speed "
        "(about m h R_x / (m l) per axle), so the two models disagree most at the end of the straights; each model's "
        "allocation may ask a tyre for more than its circle under the other model's loads.",
        "",
        "## Tyre force inversion (section 5.7)",
        "",
        "Per wheel, the force direction in the wheel frame fixes the slip direction, and the kinematics fix the slip angle "
        "alpha = delta - beta (beta: direction of the wheel point's velocity, eq 6). Both hold at once for the steer given "
        "in closed form by e^{i phi} = s + t e^{i psi} (see `core/allocation/inversion.py`); then kappa, alpha from the "
        "inverse magic formula, T = r F_L, omega = v_L (1 + kappa) / r. Checked here along the lap by driving the plant's "
        "steady-state tyre model (`VehicleModel.steady_forces`) with the commands:",
        "",
        "| case | allocator | max per-wheel force error (N) | max error in B F_xy (N, N m) | samples with a steer at its limit | max steer (deg) | max torque (N m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, name, e1, e2, nlim, smax, tmax in inv_rows:
        lines.append(f"| {c} | {LABEL[name]} | {e1:.1e} | {e2:.1e} | {nlim} | {smax:.1f} | {tmax:.0f} |")
    lines += [
        "",
        "## Choices and departures, stated",
        "",
        "* Load transfer in the friction limits uses the paper's a = B F_xy / m (eqs 27e, 40d), not (B F_xy - R(v)) / m "
        "(eq 12e); `include_resistance=True` gives the latter (the plant's quasi-static loads; measured above).",
        "* R(F*) (eq 31) uses the loads implied by F*, saturated to [0.05, 3] m g / 4 per wheel.",
        "* Eq (29f) is read with P / v_x (the print has P / r_x); below 1 m/s the power limit is evaluated at 1 m/s.",
        "* F_z > 0 (eq 40e) is implied by the friction constraints (mu F_z >= |F|) and not added as a row.",
        "* The slack z is eliminated as in the paper's section 5.6 (cost ||Q (B F_xy - F*)||^2); OSQP and Clarabel get "
        "the equivalent slack form for conditioning.",
        "* Bad input never raises: NaN in F* (that component taken as 0), mu <= 0 or NaN (zero forces), a negative or NaN "
        "load estimate (that wheel's load taken as 0), NaN speeds: status `invalid_input` with `input_issues`; an "
        "infeasible demand: status `saturated` with the best compromise under Q; a solver failure: status `failed` and "
        "the pseudo-inverse scaled into each circle and drive limit.",
        "* The causal allocator takes the front steer of eq (25a) as the kinematic steer of the front axle (the allocator "
        "runs before the steers exist) and F_x,i = T_i / r (small steer, Appendix 3).",
        "",
    ]
    text = "\n".join(lines)
    atomic_write(MD, lambda fh: fh.write(text.encode()))
    MD.chmod(0o644)
    print(f"wrote {MD.relative_to(ROOT)} and {len(figs)} figures in {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
