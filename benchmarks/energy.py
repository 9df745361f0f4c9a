"""Cost of energy-limited laps and of a Pareto front (core.energy, core.study.pareto).

    .venv/bin/python benchmarks/energy.py [--reps N] [--before REF] [--write]

In one run (the machine is shared, so only ratios within a run mean much), each Norisring solve in
a fresh process (cold: the NLP built, the point-mass guess), wall and CPU time of the solve:

* **baseline**: the Norisring at 3 m, motor limits, no energy model, cold (today's lap);
* **energy, no budget**: the same with the energy model (brake split, battery state): its lap
  energy E_0 is the unconstrained use;
* **budget 0.9 E_0, cold**: minimum time with a binding budget, from the point-mass guess.
  The issue's goal (<= 1.5x the iterations and wall time of "the unconstrained lap") is judged
  against the energy model's lap without a budget: the issue calls that lap's energy "the
  unconstrained use", and the budget is the only constraint it lacks. The ratio against the
  lap without the energy model is printed beside it: what the energy model itself costs;
* **front**: a 10-point optimal-allocation front of the hairpin at 5 m (``pareto_front``: the
  minimum-time run, the least energy within 1.3x its time, 9 budgets), its total wall time.

``--reps N`` repeats the Norisring solves N times (in reverse order every other time) and
reports each row's median wall and CPU time: one cold solve on a shared machine can be slowed
by half by a neighbour's burst. ``--before REF`` also solves the two energy runs with the code of the git revision REF (its
``core`` and ``assets`` extracted by ``benchmarks/_baseline.py``), interleaved with this code's,
so that a change's effect is measured in the same run (the baseline lap, without the energy model,
is this code's).

``--write`` records the table with machine, date and load in the energy section of
docs/benchmarks.md (between its markers).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _baseline import baseline_tree, resolve  # noqa: E402
from _docsection import machine_use, write_section  # noqa: E402

from core.mintime import Scenario  # noqa: E402
from core.study.pareto import pareto_front  # noqa: E402

BEGIN, END = "<!-- energy:begin -->", "<!-- energy:end -->"
NORI = dict(track="norisring", ds_m=3.0, limits="motors")

_SOLVE = r"""
import json, sys, time
from core.mintime import MinTimeProblem, Scenario
t0, c0 = time.perf_counter(), time.process_time()
prob = MinTimeProblem(Scenario(**json.loads(sys.argv[1])))
tr = prob.solve()
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
nlp = prob.transcription._nlp
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "iterations": tr.stats.iterations, "time_s": tr.duration_s,
                  "energy_kwh": tr.stats.extra.get("energy_kwh"), "status": tr.stats.status,
                  "n_variables": tr.stats.n_variables, "n_constraints": tr.stats.n_constraints,
                  "jac_nnz": nlp.options["jac_g"].sparsity_out(1).nnz(), "hess_nnz": nlp.hessian_sparsity.nnz()}))
"""


def _cold(tree: Path, **kw) -> dict:
    """One Norisring solve with the ``core`` under ``tree``, in a fresh process (cold: NLP built, point-mass guess)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    r = subprocess.run([sys.executable, "-c", _SOLVE, json.dumps({**NORI, **kw})], cwd=tree, env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"solve {kw} with {tree} failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _median(results: list[dict]) -> dict:
    """The first repetition's result with the median wall and CPU time of all of them."""
    return {**results[0], "wall_s": statistics.median(r["wall_s"] for r in results),
            "cpu_s": statistics.median(r["cpu_s"] for r in results), "reps": len(results)}


def _row(case: str, code: str, run: str, r: dict, base: dict) -> str:
    e = r["energy_kwh"]
    return (f"| {case} | {code} | {run} | {r['wall_s']:.2f} | {r['wall_s'] / base['wall_s']:.2f} | {r['cpu_s']:.2f} | "
            f"{r['cpu_s'] / base['cpu_s']:.2f} | {r['iterations']} | {r['iterations'] / max(base['iterations'], 1):.2f} | "
            f"{r['wall_s'] / max(r['iterations'], 1):.3f} | {r['time_s']:.4f} | {'' if e is None else f'{e:.4f}'} | "
            f"{r['jac_nnz']} / {r['hess_nnz']} | {r['status']} |")


def _goal(r: dict, base: dict, judge: bool = True) -> str:
    """Wall, CPU and iteration ratios of ``r`` to ``base``; with ``judge`` the goal's verdicts (<= 1.5x)."""
    rw, rc, ri = (r[k] / max(base[k], 1e-9) for k in ("wall_s", "cpu_s", "iterations"))
    def verdict(x):
        return (" (met)" if x <= 1.5 else " (NOT met)") if judge else ""
    return f"wall x{rw:.2f}{verdict(rw)}, CPU x{rc:.2f}, iterations x{ri:.2f}{verdict(ri)}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", metavar="REF", help="also solve the energy runs with the code of git revision REF")
    ap.add_argument("--reps", type=int, default=1, help="repeat the Norisring solves, report median times")
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    args = ap.parse_args()
    if args.reps < 1:
        ap.error(f"--reps must be a positive integer, got {args.reps}")
    old = None if args.before is None else (baseline_tree(args.before), resolve(args.before)[:7])
    load0 = os.getloadavg()[0]
    codes = ([("before", old[0])] if old else []) + [("this", ROOT)]
    samples: dict = {}  # (code, run) -> results of the repetitions; the old code's run next to the new code's
    for rep in range(args.reps):  # the first in this order: a budget needs its code's E_0
        order = [("this", ROOT, "baseline")] + [(c, t, "energy") for c, t in codes] + [(c, t, "budget") for c, t in codes]
        for code, tree, kind in (order if rep % 2 == 0 else order[::-1]):
            kw = ({} if kind == "baseline" else {"energy": True} if kind == "energy"
                  else {"energy_kwh": 0.9 * samples[code, "energy"][0]["energy_kwh"]})
            samples.setdefault((code, kind), []).append(_cold(tree, **kw))
    runs = {key: _median(rs) for key, rs in samples.items()}
    base = runs["this", "baseline"]
    t0 = time.perf_counter()
    front = pareto_front(Scenario(track="hairpin", ds_m=5.0, limits="motors"), n_points=10, name="optimal")
    w_front = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    this = "this" if old is None else "this checkout"
    lines = ["| case | code | run | wall (s) | wall / baseline | CPU (s) | CPU / baseline | iterations | "
             "iterations / baseline | wall per iteration (s) | lap time (s) | energy (kWh) | "
             "Jacobian / Hessian nonzeros | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
             _row("norisring-3", this, "baseline (no energy model)", base, base)]
    for kind in ("energy", "budget"):
        for code in (("before", "this") if old else ("this",)):
            r = runs[code, kind]
            label = ("energy model, no budget" if kind == "energy" else
                     f"budget 0.9 E_0 = {0.9 * runs[code, 'energy']['energy_kwh']:.4f} kWh, cold")
            lines.append(_row("norisring-3", old[1] if code == "before" else this, label, r, base))
    its = sum(p.iterations for p in front.points) + front.extra.get("slow_run", {}).get("iterations", 0)
    lines.append(f"| hairpin-5 | {this} | 10-point optimal front ({len(front.solved)}/{len(front.points)} solved, "
                 f"monotone: {front.monotone}) | {w_front:.1f} | {w_front / base['wall_s']:.2f} | | | {its} | | | | "
                 f"{front.points[0].time_s:.3f}-{front.solved[-1].time_s:.3f} | "
                 f"{front.solved[-1].energy_kwh:.4f}-{front.points[0].energy_kwh:.4f} | | |")
    table = "\n".join(lines)
    bud, acct = runs["this", "budget"], runs["this", "energy"]
    # the goal: against the unconstrained lap, the same NLP without the budget (the issue's "unconstrained
    # use" is that lap's energy); beside it, against the lap without the energy model (the model's own cost)
    summary = (f"Binding budget against the unconstrained lap (the energy model without a budget, whose energy is the "
               f"unconstrained use; goal <= 1.5x): {_goal(bud, acct)}. The same run against the lap without the energy "
               f"model (what the energy model costs, not the goal): {_goal(bud, base, judge=False)}")
    if old:
        summary += (f"; with the code of {old[1]} in the same run: {_goal(runs['before', 'budget'], runs['before', 'energy'])} "
                    f"against its own unconstrained lap")
    print(table)
    print(summary + f"; load {load0:.1f} -> {load1:.1f}")
    if args.write:
        import casadi

        now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
        per_it = (bud["cpu_s"] / max(bud["iterations"], 1)) / (base["cpu_s"] / max(base["iterations"], 1))
        block = "\n".join([
            BEGIN, "## Energy-limited laps and Pareto fronts (`benchmarks/energy.py`)", "",
            f"Measured {now} on `{platform.node()}`: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"{machine_use(load0, load1)} (the ratios are within one run); "
            f"python {platform.python_version()}, casadi {casadi.__version__}. One run of the script"
            + (f", {args.reps} repetitions of each Norisring solve (median times)." if args.reps > 1 else "."), "",
            "Norisring 3 m, 4WIM + 2WS, optimal allocation, motor limits, forward Euler, cold (NLP built, point-mass "
            "guess), each solve in a fresh process; CPU is the solving process's CPU time (what the load changes "
            "least). The budget is 0.9 x the energy of the unconstrained lap of the same code in the same run."
            + (f" Rows of code {old[1]}: the code before the change, run interleaved with this checkout's." if old else ""),
            "",
            table, "",
            summary + ".",
            f"The energy model adds {acct['n_variables'] - base['n_variables']} variables (four motor torques and the "
            f"battery state per node) and {acct['n_constraints'] - base['n_constraints']} constraints (friction-brake "
            "sign, regeneration power, battery power, tyre dissipation, battery state and mid-step wheel speed rows, "
            "and the nodes' motor-power rows, unbounded under Euler, which the baseline drops and the energy NLP keeps: "
            "docs/pitfalls.md \"Unbounded rows\"): "
            f"IPOPT's KKT system has x{(acct['n_variables'] + acct['n_constraints']) / (base['n_variables'] + base['n_constraints']):.2f} "
            f"the rows and columns of the baseline's, x{acct['jac_nnz'] / base['jac_nnz']:.2f} its Jacobian and "
            f"x{acct['hess_nnz'] / base['hess_nnz']:.2f} its Hessian nonzeros. Per iteration the budget run costs "
            f"x{per_it:.2f} the baseline's CPU time.",
            *([f"The load changed from {load0:.1f} to {load1:.1f} during the run and the processes share 2 cores, so "
               "the wall ratios carry the load's changes as well as the NLP's (see the CPU columns); the "
               "iteration ratios do not depend on the load."]
              if abs(load1 - load0) > 0.1 * max(load0, 1.0) else []),
            END, ""])
        write_section(ROOT / "docs" / "benchmarks.md", block, BEGIN, END)
        print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
