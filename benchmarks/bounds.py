"""Energy budgets and time bounds no run can meet, and far ones: time to the answer (core.mintime.problem).

    .venv/bin/python benchmarks/bounds.py [--before REF] [--limit-s S] [--write]

Each case is one cold solve in a fresh process, through ``core.mintime.MinTimeProblem.solve`` with a
wall-time limit of ``--limit-s`` (default 120 s), so that code that would iterate on for minutes
is reported as "no answer within S s" instead of stalling the run:

* **hairpin, time bound 8.5 s** (the fastest run takes 9.128 s): refused with the minimum time found;
* **hairpin, causal, time bound 9.2 s** (the optimal allocation meets it, the causal does not);
* **Norisring 10 m, budget 0.05 kWh** (the least energy found is about 0.147 kWh): refused;
* **Norisring 10 m, budget 0.3 kWh**: feasible, about a fifth of the unconstrained use;
* **Norisring 10 m, causal, budget 0.05 kWh**: refused (no causal run needs less than the optimal
  allocation's least energy);
* **Norisring 10 m, causal, budget 1.2 kWh**: feasible, about 0.78 x the causal lap's unconstrained use (1.54 kWh).

``--before REF`` also runs every case with the code of git revision REF (``benchmarks/_baseline.py``),
interleaved with this code's, so the change is measured in the same run. ``--write`` records the
table with machine, date and load in docs/benchmarks.md (between its markers).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _baseline import baseline_tree, resolve  # noqa: E402
from _docsection import machine_use, write_section  # noqa: E402

BEGIN, END = "<!-- bounds:begin -->", "<!-- bounds:end -->"
MOTORS = dict(limits="motors")
CASES = (
    ("hairpin, time bound 8.5 s", dict(track="hairpin", time_s=8.5)),
    ("hairpin causal, time bound 9.2 s", dict(track="hairpin", allocation="causal", time_s=9.2)),
    ("norisring 10 m, budget 0.05 kWh", dict(track="norisring", ds_m=10.0, energy_kwh=0.05)),
    ("norisring 10 m, budget 0.3 kWh", dict(track="norisring", ds_m=10.0, energy_kwh=0.3)),
    ("norisring 10 m causal, budget 0.05 kWh", dict(track="norisring", ds_m=10.0, allocation="causal", energy_kwh=0.05)),
    ("norisring 10 m causal, budget 1.2 kWh", dict(track="norisring", ds_m=10.0, allocation="causal", energy_kwh=1.2)),
)

_SOLVE = r"""
import json, sys, time
from core.mintime import MinTimeProblem, Scenario
kw, limit = json.loads(sys.argv[1]), float(sys.argv[2])
t0 = time.perf_counter()
try:
    tr = MinTimeProblem(Scenario(**kw)).solve(max_wall_s=limit)
    out = {"outcome": tr.stats.status, "time_s": tr.duration_s, "iterations": tr.stats.iterations,
           "energy_kwh": tr.stats.extra.get("energy_kwh")}
except ValueError as exc:  # core's one-line errors (EnergyError, MinTimeError)
    out = {"outcome": "refused", "message": str(exc)}
out["wall_s"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def _case(tree: Path, kw: dict, limit_s: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    r = subprocess.run([sys.executable, "-c", _SOLVE, json.dumps({**MOTORS, **kw}), str(limit_s)], cwd=tree, env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"case {kw} with {tree} failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _answer(r: dict, limit_s: float) -> str:
    if r["outcome"] == "refused":
        return f"refused: {r['message']}"
    if r["outcome"] == "timeout":
        return f"no answer within {limit_s:g} s (timeout)"
    e = r.get("energy_kwh")
    return (f"{r['outcome']}: {r['time_s']:.3f} s{'' if e is None else f', {e:.4f} kWh'}, "
            f"{r['iterations']} iterations")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", metavar="REF", help="also run every case with the code of git revision REF")
    ap.add_argument("--limit-s", type=float, default=120.0, help="wall-time limit of each solve (default 120 s)")
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    args = ap.parse_args()
    codes = [("this checkout", ROOT)]
    if args.before:
        codes.append((resolve(args.before)[:7], baseline_tree(args.before)))
    load0, t_start = os.getloadavg()[0], _dt.datetime.now()
    rows = []
    for name, kw in CASES:
        for code, tree in codes:
            r = _case(tree, kw, args.limit_s)
            row = f"| {name} | {code} | {r['wall_s']:.1f} | {_answer(r, args.limit_s)} |"
            print(row, flush=True)
            rows.append(row)
    load1 = os.getloadavg()[0]
    if args.write:
        block = "\n".join([
            BEGIN,
            "## Budgets and time bounds no run can meet (`benchmarks/bounds.py`)",
            "",
            f"Measured {t_start:%Y-%m-%d %H:%M} on `{platform.node()}`: {platform.machine()}, {os.cpu_count()} cores, "
            f"{machine_use(load0, load1)}; one cold solve per case in a fresh process, motor limits, a wall-time "
            f"limit of {args.limit_s:g} s per solve" + (", each case with both codes in turn" if args.before else "") + ".",
            "",
            "| case | code | wall (s) | answer |",
            "|---|---|---|---|",
            *rows,
            "",
            "A budget or time bound is checked when the first start has not converged after "
            "`MinTimeProblem.BOUND_CHECK_ITER` iterations; a far budget on a closed lap starts from a speed guess "
            "within it; a causal run's budget is checked against the optimal allocation's least energy, and once "
            "its optimal reference meets the budget the causal starts are not capped (docs/pitfalls.md \"Energy\").",
            END, ""])
        write_section(ROOT / "docs" / "benchmarks.md", block, BEGIN, END)
        print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
