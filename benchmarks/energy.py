"""Cost of energy-limited laps and of a Pareto front (core.energy, core.study.pareto).

    .venv/bin/python benchmarks/energy.py [--write]

In one process, same run (the machine is shared, so only ratios within a run mean much):

* **baseline**: the Norisring at 3 m, motor limits, no energy model, cold (today's lap);
* **energy, no budget**: the same with the energy model (brake split, battery state): its lap
  energy E_0 is the unconstrained use;
* **budget 0.9 E_0, cold**: minimum time with a binding budget, from the point-mass guess
  (the issue's goal: <= 1.5x the baseline's iterations and wall time);
* **front**: a 10-point optimal-allocation front of the hairpin at 5 m (``pareto_front``: the
  minimum-time run, the least energy within 1.3x its time, 9 budgets), its total wall time.

``--write`` records the table with machine, date and load in the energy section of
docs/benchmarks.md (between its markers).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _docsection import machine_use, write_section  # noqa: E402

from core.mintime import MinTimeProblem, Scenario  # noqa: E402
from core.mintime.problem import clear_transcription_cache  # noqa: E402
from core.study.pareto import pareto_front  # noqa: E402

BEGIN, END = "<!-- energy:begin -->", "<!-- energy:end -->"
NORI = dict(track="norisring", ds_m=3.0, limits="motors")


def _cold(sc: Scenario):
    clear_transcription_cache()
    t0 = time.perf_counter()
    traj = MinTimeProblem(sc).solve()
    return traj, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    rows = []
    base, w_base = _cold(Scenario(**NORI))
    rows.append(("norisring-3", "baseline (no energy model)", base, w_base, None))
    acct, w_acct = _cold(Scenario(**NORI, energy=True))
    e0 = acct.stats.extra["energy_kwh"]
    rows.append(("norisring-3", "energy model, no budget", acct, w_acct, None))
    budget = 0.9 * e0
    bud, w_bud = _cold(Scenario(**NORI, energy_kwh=budget))
    rows.append(("norisring-3", f"budget 0.9 E_0 = {budget:.4f} kWh, cold", bud, w_bud, budget))
    t0 = time.perf_counter()
    front = pareto_front(Scenario(track="hairpin", ds_m=5.0, limits="motors"), n_points=10, name="optimal")
    w_front = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    lines = ["| case | run | wall (s) | wall / baseline | iterations | iterations / baseline | wall per iteration (s) | "
             "lap time (s) | energy (kWh) | status |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for case, run, tr, wall, _b in rows:
        e = tr.stats.extra.get("energy_kwh")
        lines.append(f"| {case} | {run} | {wall:.1f} | {wall / w_base:.2f} | {tr.stats.iterations} | "
                     f"{tr.stats.iterations / max(base.stats.iterations, 1):.2f} | "
                     f"{wall / max(tr.stats.iterations, 1):.2f} | {tr.duration_s:.4f} | "
                     f"{'' if e is None else f'{e:.4f}'} | {tr.stats.status} |")
    its = sum(p.iterations for p in front.points) + front.extra.get("slow_run", {}).get("iterations", 0)
    lines.append(f"| hairpin-5 | 10-point optimal front ({len(front.solved)}/{len(front.points)} solved, "
                 f"monotone: {front.monotone}) | {w_front:.1f} | {w_front / w_base:.2f} | {its} | | | "
                 f"{front.points[0].time_s:.3f}-{front.solved[-1].time_s:.3f} | "
                 f"{front.solved[-1].energy_kwh:.4f}-{front.points[0].energy_kwh:.4f} | |")
    ratio_w, ratio_i = w_bud / w_base, bud.stats.iterations / max(base.stats.iterations, 1)
    goal = (f"iterations {'met' if ratio_i <= 1.5 else 'NOT met'}, wall {'met' if ratio_w <= 1.5 else 'NOT met'}")
    per_it = ratio_w / ratio_i
    kkt = ((bud.stats.n_variables + bud.stats.n_constraints) / max(base.stats.n_variables + base.stats.n_constraints, 1))
    table = "\n".join(lines)
    print(table)
    print(f"budget vs baseline: wall x{ratio_w:.2f}, iterations x{ratio_i:.2f} (goal <= 1.5x: {goal}); "
          f"load {load0:.1f} -> {load1:.1f}")
    if args.write:
        import casadi

        now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
        block = "\n".join([
            BEGIN, "## Energy-limited laps and Pareto fronts (`benchmarks/energy.py`)", "",
            f"Measured {now} on `{platform.node()}`: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"{machine_use(load0, load1)} (the ratios are within one run); "
            f"python {platform.python_version()}, casadi {casadi.__version__}. One run of the script.", "",
            "Norisring 3 m, 4WIM + 2WS, optimal allocation, motor limits, forward Euler, cold (NLP built, point-mass "
            "guess). The budget is 0.9 x the energy of the unconstrained lap of the same run.", "",
            table, "",
            f"Binding budget against the baseline lap: wall x{ratio_w:.2f}, iterations x{ratio_i:.2f} "
            f"(goal <= 1.5x: {goal}). The energy model itself costs most of it: without a budget it needs "
            f"x{acct.stats.iterations / max(base.stats.iterations, 1):.2f} the iterations with "
            f"{acct.stats.n_variables} instead of {base.stats.n_variables} variables and {acct.stats.n_constraints} "
            f"instead of {base.stats.n_constraints} constraints (brake torques, battery state, regeneration, battery-power, "
            "tyre-dissipation and mid-step wheel-speed rows); the binding budget adds little to that. "
            f"Per iteration the budget run costs x{per_it:.2f} the baseline's: IPOPT's KKT system has x{kkt:.2f} "
            "the rows and columns, and each iteration evaluates and factorises the energy rows too (the cost per "
            "iteration, not the iterations, stands between this run and the wall goal).",
            *([f"The load changed from {load0:.1f} to {load1:.1f} during the run and the processes share 2 cores, so "
               "the wall ratios carry the load's changes as well as the NLP's (see the wall per iteration); the "
               "iteration ratios do not depend on the load."]
              if abs(load1 - load0) > 0.1 * max(load0, 1.0) else []),
            END, ""])
        write_section(ROOT / "docs" / "benchmarks.md", block, BEGIN, END)
        print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
