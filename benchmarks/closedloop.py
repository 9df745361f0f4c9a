"""Simulated seconds per wall second of the closed loop (core.closedloop), old and new code in one run.

    .venv/bin/python benchmarks/closedloop.py [--reps 3] [--baseline REF] [--write]

The case of issue 13: the default ``ClosedLoopScenario`` (ISO double lane change at 80 km/h, QP(12)
allocator, sliding-mode controller, the design plant: RK4 at 1 ms, control at 10 ms). *old* is
this repository at ``--baseline`` (default: main before issue 13, benchmarks/_baseline.py), *new*
this checkout; each runs in its own Python process (core.closedloop imports ``core.`` absolutely),
one warm-up run (function construction) and then ``--reps`` timed runs, the processes' runs
interleaved: old, new, new, old, ... The figure is simulated time / wall time of ``simulate()``
(median); the allocator's share is the sum of its ``allocate()`` solve times (without the tyre
inversion) over the wall time. The ratio new/old includes every change to the closed loop since the baseline
(other issues' too), not only issue 13's.

Goal (issue 13): >= 20 simulated s per wall s. ``--write`` records the result in the closed-loop
section of docs/benchmarks.md.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _baseline import BASELINE_REF, baseline_tree  # noqa: E402
from _docsection import machine_use, write_section  # noqa: E402

GOAL = 20.0
BEGIN, END = "<!-- closedloop:begin -->", "<!-- closedloop:end -->"

RUNNER = r"""
import json, sys, time
import numpy as np
from core.closedloop import ClosedLoopScenario, simulate
sc = ClosedLoopScenario()
simulate(sc)                                   # warm-up: CasADi functions built
for line in sys.stdin:                         # one timed run per line received
    t0 = time.perf_counter()
    tr = simulate(sc)
    wall = time.perf_counter() - t0
    ex = tr.stats.extra
    alloc = float(ex.get("mean_alloc_solve_s", float("nan"))) * tr.n_samples
    print(json.dumps({"sim_s": float(tr.duration_s), "wall_s": wall, "alloc_s": alloc,
                      "outcome": ex.get("outcome", tr.stats.status)}), flush=True)
"""


def _start(tree: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(tree))
    return subprocess.Popen([sys.executable, "-c", RUNNER], cwd=str(tree), env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def _one(proc: subprocess.Popen) -> dict:
    proc.stdin.write("go\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE_REF)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    load0 = os.getloadavg()
    procs = {"old": _start(baseline_tree(args.baseline)), "new": _start(ROOT)}
    runs = {"old": [], "new": []}
    try:
        for r in range(args.reps):
            for v in (("old", "new") if r % 2 == 0 else ("new", "old")):
                runs[v].append(_one(procs[v]))
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait(timeout=60)
    med = {v: {"rate": statistics.median(x["sim_s"] / x["wall_s"] for x in rs),
               "alloc_share": statistics.median(x["alloc_s"] / x["wall_s"] for x in rs),
               "sim_s": rs[0]["sim_s"], "outcome": rs[0]["outcome"]} for v, rs in runs.items()}
    load1 = os.getloadavg()
    ratio = med["new"]["rate"] / med["old"]["rate"]
    date = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    print(f"# {date} {platform.node()}, {os.cpu_count()} cores shared, load {load0[0]:.1f} -> {load1[0]:.1f}; "
          f"old = {args.baseline}, new = this checkout; {args.reps} interleaved runs each")
    for v in ("old", "new"):
        m = med[v]
        print(f"closedloop dlc qp12 design  {v}: {m['rate']:6.2f} simulated s / wall s  (allocator {100 * m['alloc_share']:.0f} % "
              f"of the wall time; {m['sim_s']:.2f} s simulated, {m['outcome']})")
    print(f"closedloop ratio new/old {ratio:.2f}; goal >= {GOAL:g} simulated s / wall s: "
          f"{'met' if med['new']['rate'] >= GOAL else 'not met on this run'}")
    if args.write:
        lines = [BEGIN, "## Closed loop (`benchmarks/closedloop.py`)", "",
                 f"Measured {date} on `{platform.node()}`, {os.cpu_count()} cores, "
                 f"{machine_use(load0[0], load1[0])}; python {platform.python_version()}. "
                 f"Default `ClosedLoopScenario` (ISO DLC at 80 km/h, QP(12), sliding mode, design plant); old = "
                 f"{args.baseline} and new = this checkout in two processes, {args.reps} interleaved runs each after a warm-up run.",
                 "", "| code | simulated s per wall s | allocator share of the wall time | outcome |", "|---|---|---|---|"]
        for v in ("old", "new"):
            m = med[v]
            lines.append(f"| {v} | {m['rate']:.2f} | {100 * m['alloc_share']:.0f} % | {m['outcome']} |")
        lines += ["", f"Ratio new/old: {ratio:.2f}. Goal (issue 13): >= {GOAL:g} simulated s per wall s: "
                  f"{'met' if med['new']['rate'] >= GOAL else 'not met'} on this run.", END]
        write_section(ROOT / "docs" / "benchmarks.md", "\n".join(lines) + "\n", BEGIN, END)
        print("# wrote the closed-loop section of docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
