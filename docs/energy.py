"""Write docs/energy.md, its front charts (docs/figures/energy_front_*.html) and their data (energy_fronts.json).

    .venv/bin/python docs/energy.py [--points-hairpin 6] [--points-norisring 4] [--ds-norisring 6]

Runs the Pareto fronts (core.study.pareto, epsilon-constraint, warm-started neighbours) of the
hairpin (5 m, 100 km/h, open) and a Norisring lap, motor limits, for optimal and causal
allocation and axle motors with open differentials. Every number of the page is computed here
(tests/test_energy_docs.py re-solves the headline figure), so the page never disagrees with the code.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.energy_plots import gain_text, write_pareto_html  # noqa: E402
from core.energy import EnergyParams  # noqa: E402
from core.mintime import MinTimeProblem, Scenario  # noqa: E402
from core.study.pareto import FAST_END_TIME_REL, FRONTS, check_by_default, pareto_fronts  # noqa: E402
from core.trajectory import atomic_write  # noqa: E402

FIG = ROOT / "docs" / "figures"
NORI_FRACTIONS = (0.9, 0.75)
"""The Norisring fronts: budgets of 0.9 and 0.75 x the unconstrained use (no minimum-energy end: on a
machine shared by many jobs a slow-end solve of the lap takes too long for a generated page)."""


def _table(fronts) -> str:
    rows = ["| front | budget (kWh) | time (s) | energy (kWh) | regenerated (kWh) | losses (kWh) | iterations | status |",
            "|---|---|---|---|---|---|---|---|"]
    for f in fronts:
        for p in f.points:
            b = "none (fast end)" if p.budget_kwh is None else f"{p.budget_kwh:.4f}"
            rows.append(f"| {f.name} | {b} | {p.time_s:.3f} | {p.energy_kwh:.4f} | {p.regen_kwh:.4f} | "
                        f"{p.losses_kwh:.4f} | {p.iterations} | {p.status} |")
    return "\n".join(rows)


def _summary(fronts) -> list[str]:
    out = []
    for f in fronts:
        s = f.solved
        if len(s) < 2:
            out.append(f"- **{f.name}**: no front ({f.points[0].status}).")
            continue
        a, b = s[0], s[-1]
        low = (f"least energy within {f.slow_time_s:.2f} s: {f.minimum_energy_kwh:.4f} kWh"
               if f.minimum_energy_kwh == f.minimum_energy_kwh else "budgets as fractions of the unconstrained use")
        m = f.extra.get("minimum_time_run") or {}
        raw = (f" (the minimum-time run itself: {m['energy_kwh']:.4f} kWh)" if isinstance(m.get("energy_kwh"), float)
               and m["energy_kwh"] > a.energy_kwh * (1 + 1e-3) else "")
        c = f.extra.get("check") or {}
        chk = ("unchecked" if not c.get("enabled") else
               f"checked: {c['improved']} of {c['checked']} budgets faster from the default starts"
               + (f" (by up to {gain_text(c['max_gain_s'])})" if c["improved"] else ""))
        out.append(f"- **{f.name}**: {a.time_s:.3f} s with {a.energy_kwh:.4f} kWh (fast end){raw} to {b.time_s:.3f} s "
                   f"with {b.energy_kwh:.4f} kWh: {100 * (1 - b.energy_kwh / a.energy_kwh):.0f} % less energy for "
                   f"{100 * (b.time_s / a.time_s - 1):.2f} % more time; {len(s)}/{len(f.points)} points solved, "
                   f"monotone: {'yes' if f.monotone else 'NO'}; {chk}; {low}; {f.wall_s:.0f} s wall.")
    return out


def _gap(fronts) -> str:
    """The fast ends of the causal rule and of axle motors against the optimal allocation's."""
    d = {f.name: f for f in fronts if f.solved}
    if "optimal" not in d:
        return ""
    o = d["optimal"].solved[0]
    words = {"axle-diff": "Torque vectoring against axle motors", "causal": "The causal rule against free torques"}
    return " ".join(f"{words[n]} at the fast end: {d[n].solved[0].time_s - o.time_s:+.3f} s "
                    f"({d[n].solved[0].energy_kwh:.4f} kWh against {o.energy_kwh:.4f} kWh)."
                    for n in ("axle-diff", "causal") if n in d)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points-hairpin", type=int, default=5)
    ap.add_argument("--ds-norisring", type=float, default=8.0)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    cases = {
        "hairpin": (Scenario(track="hairpin", ds_m=5.0, limits="motors"), args.points_hairpin,
                    "hairpin, 5 m steps, 100 km/h at the start (open, free end speed)",
                    dict(names=("optimal", "causal", "axle-diff"))),
        "norisring": (Scenario(track="norisring", ds_m=args.ds_norisring, limits="motors"), len(NORI_FRACTIONS) + 1,
                      f"Norisring lap, {args.ds_norisring:g} m steps (closed)",
                      dict(names=("optimal", "causal", "axle-diff"), fractions=NORI_FRACTIONS)),
    }
    results, data = {}, {}
    for key, (sc, n, _title, kw) in cases.items():
        t0 = time.perf_counter()
        results[key] = pareto_fronts(sc, n_points=n, progress=lambda f, m: print(f"{f:4.0%} {m}", flush=True), **kw)
        print(f"{key}: {time.perf_counter() - t0:.0f} s", flush=True)
        data[key] = {"scenario": {"track": sc.track_name, "ds_m": sc.ds_m, "limits": sc.limits, "points": n},
                     "fronts": [f.to_dict() for f in results[key]]}
        write_pareto_html(data[key]["fronts"], FIG / f"energy_front_{key}.html", title=f"Pareto fronts: {_title}")
    blob = json.dumps(data, indent=1, default=float, allow_nan=True)
    atomic_write(FIG / "energy_fronts.json", lambda fh: fh.write(blob.encode()))
    e = EnergyParams()
    hairpin = cases["hairpin"][0]
    checked = [n for n, (pt, al) in FRONTS.items() if check_by_default(hairpin.replace(powertrain=pt, allocation=al))]
    now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    md = [
        "# Energy: losses, regeneration, energy-limited laps and the time-energy front",
        "",
        "<!-- generated by docs/energy.py: do not edit by hand -->",
        "",
        "Neither paper models energy (the minimum-time paper names \"the joint optimisation of performance and energy",
        "efficiency\" as future work). TorqueLab's energy model (`core/energy.py`) is an assumption, stated here.",
        "",
        "## The model",
        "",
        "Per in-wheel motor (direct drive), motor torque T_m at the wheel, wheel speed omega:",
        "",
        "- motor losses P_loss = k_c T_m^2 + k_i |omega| + k_w omega^2 (copper; iron/friction; windage/eddy);",
        "- inverter losses (1 - eta_inv) |T_m omega| (|.| smoothed over 1 kW);",
        "- electrical power P_el = T_m omega + losses; battery power P_b = sum of the four P_el;",
        "- the wheel torque of the vehicle model is T = T_m + T_b with a friction-brake torque T_b <= 0: the OCP",
        "  chooses the split; regeneration is bounded by T_m >= -T_regen, T_m omega >= -P_regen and P_b >= -P_charge,",
        "  traction by the motor limits on T_m and P_b <= P_discharge.",
        "",
        "Defaults (`[energy]` in `assets/vehicles/*.toml`; a vehicle TOML without the section has no energy model and",
        "solves exactly as before): " + ", ".join(f"`{k}` = {v:g}" for k, v in e.to_dict().items()) + ".",
        "Copper losses of 4 kW at the 777 N m peak and about 0.5 kW of iron and windage losses at 100 km/h give",
        "90-95 % motor + inverter efficiency over most of the range (published in-wheel maps peak at 92-96 %).",
        "",
        "**Efficiency map.** Instead of (or on top of) the coefficients, a motor efficiency map on a torque x speed",
        "grid (`core.energy.EfficiencyMap`): the losses |T omega| (1/eta - 1) at the grid points, interpolated by a",
        "cubic B-spline in |T| and |omega| (twice differentiable; the same CasADi function in the OCP and the",
        "outputs), the edge value outside the grid, the same losses in regeneration as in traction (a stated",
        "assumption). With a map in the TOML the coefficients default to 0; the inverter loss applies on top",
        "(`inverter_efficiency = 1` for a map of motor and inverter together). Bad maps (a grid that is not",
        "strictly increasing, fewer than 4 points, NaN, an efficiency outside (0, 1], a row of the wrong length)",
        "are one-line errors naming the value. `tests/test_energy.py` checks that a map made from the coefficient",
        "model gives its losses (1e-4) and its lap (time 1e-5, energy 2e-3) and that the energy balance closes with it:",
        "",
        "```toml",
        "[energy]",
        "inverter_efficiency = 0.98",
        "[energy.efficiency_map]",
        "torque_nm = [20, 100, 200, 400, 600, 800]        # |T_m|, strictly increasing",
        "speed_radps = [2, 25, 50, 100, 150, 250]         # |omega|",
        "efficiency = [[0.80, 0.90, ...], ...]            # one row per torque, one value per speed, in (0, 1]",
        "```",
        "",
        "## In the minimum-time problem",
        "",
        "`torquelab solve ... --energy` solves with the model and reports `energy_kwh` (net from the battery),",
        "`regen_kwh`, `losses_kwh` (also `traction_kwh`, `brake_kwh`); `--energy-kwh E` is minimum time with at most",
        "E kWh per lap (or per manoeuvre, timed part); `--time-s T` is minimum energy within T s. The battery energy",
        "is a node state integrated with the step quadrature of the motor power check (Euler: at the step's mean",
        "velocity, node k+1's written in node k's frame, so the discrete balance closes exactly;",
        "`tests/test_energy.py` checks battery = kinetic energy + resistance work + tyre slip + friction braking +",
        "losses to 1e-4). A row per step makes the tyres pay for the kinetic energy the discrete dynamics gain",
        "(without it, slow runs with long steps harvested the scheme's O(h^2 a^2) error: negative lap energies).",
        f"A budget or time bound whose first start has not converged after {MinTimeProblem.BOUND_CHECK_ITER} "
        "iterations is checked: the least",
        f"energy within {MinTimeProblem.GENEROUS_TIME_FACTOR:g}x the point-mass time (or the minimum time) is solved, "
        "a bound below it is refused with",
        "that figure, otherwise the solve goes on from that run; a closed lap whose budget its point-mass guess",
        "exceeds starts from that guess capped in speed. A causal run's budget is checked against the optimal",
        "allocation's least energy (the causal rule only constrains that problem further): once the run's optimal",
        "reference, solved with the same budget, meets it, the causal starts go on uncapped (docs/pitfalls.md \"Energy\").",
        "Outputs along s: `battery_energy_j`, `state_of_energy_kwh`, per wheel `motor_torque_nm`,",
        "`brake_torque_nm`, `traction_energy_j`, `regen_energy_j`, `loss_energy_j`, `brake_energy_j`.",
        "",
        "## Pareto fronts",
        "",
        f"Generated {now} on `{platform.node()}` (load average {load0:.1f} at the start, a machine shared by many jobs).",
        "`torquelab pareto` (`core/study/pareto.py`): minimum time, the least energy within 1.3x that time, and",
        "budgets evenly between, each warm-started from its neighbour. The fast end is the least energy within",
        f"(1 + {FAST_END_TIME_REL:g}) x the minimum time: the minimum time fixes the time, not the energy (runs of equal",
        "time differ in how much they brake by friction and how they split the torque), so the minimum-time run's",
        "own energy, which `torquelab solve --energy` reports, is one of many and may exceed the fast end's.",
        "On an open manoeuvre that starts at speed the",
        "least energy is negative (the car can end slower and harvest); budgets must be positive, so the hairpin",
        "fronts stop at 2 % of the unconstrained use. The Norisring fronts take budgets of "
        + " and ".join(f"{f:g}" for f in NORI_FRACTIONS) + " x the unconstrained use",
        "(no minimum-energy end, to keep the page's generation short; `torquelab pareto` runs the fronts with one",
        "on any track).",
        "The warm-started chain finds local optima, and a neighbour's branch can be a slower one than a plain",
        "solve of the same budget finds; the " + " and ".join(checked) + " fronts are checked (`torquelab pareto",
        "--check`, the default for them): each budget is also solved from the scenario's own default starts, as",
        "`torquelab solve --energy-kwh` does, and the faster run is kept (and starts the next point).",
        "",
    ]
    for key, (_sc, _n, title, _kw) in cases.items():
        md += [f"### {title}", "", f"Chart: [figures/energy_front_{key}.html](figures/energy_front_{key}.html)", ""]
        md += _summary(results[key]) + [""]
        gap = _gap(results[key])
        if gap:
            md += [gap, ""]
        md += [_table(results[key]), ""]
    text = "\n".join(md)
    atomic_write(ROOT / "docs" / "energy.md", lambda fh: fh.write(text.encode()))
    print("wrote docs/energy.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
