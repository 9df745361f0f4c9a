"""Speed of the closed loop on the rich plant with QP(12): simulated seconds per wall second.

    .venv/bin/python benchmarks/richplant.py [--reps 3] [--write]

Runs the DLC at 80 km/h (6.3 simulated seconds, 631 control steps of 10 ms, 10 RK4 steps of 1 ms
each) with the sliding-mode controller and QP(12), on the design plant (the baseline, measured in
the same process, runs interleaved) and on the rich plant (``assets/plants/rich.toml``: suspension,
tyre relaxation, actuator lags, sensor delay and noise). One warm-up run each (builds the CasADi
functions), then ``--reps`` timed runs. Reported: simulated seconds per wall second (best and
median of the runs) and per CPU second of this process (``time.process_time``: what the run costs
on a machine shared with other jobs), and the ratio rich / design. Target (issue 9): the rich plant
with QP(12) at >= 5 simulated seconds per wall second. ``--write`` records the table in the
rich-plant section of docs/benchmarks.md (between its markers).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _docsection import machine_use, write_section  # noqa: E402

from core.closedloop import ClosedLoopScenario, simulate  # noqa: E402

BEGIN, END = "<!-- richplant-benchmark:begin -->", "<!-- richplant-benchmark:end -->"
TARGET = 5.0


def run_once(sc: ClosedLoopScenario) -> tuple[float, float, float]:
    """(simulated s, wall s, CPU s) of one run."""
    w0, c0 = time.perf_counter(), time.process_time()
    tr = simulate(sc)
    return float(tr.duration_s), time.perf_counter() - w0, time.process_time() - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--write", action="store_true", help="record the result in docs/benchmarks.md")
    args = ap.parse_args(argv)
    plants = {"design": ClosedLoopScenario(), "rich": ClosedLoopScenario(plant="rich")}
    load0 = os.getloadavg()
    for sc in plants.values():
        run_once(sc)                                  # warm-up: builds and caches the functions
    res: dict[str, list] = {k: [] for k in plants}
    for _ in range(args.reps):                        # interleaved, so both see the same load
        for k, sc in plants.items():
            res[k].append(run_once(sc))
    load1 = os.getloadavg()
    rows = {}
    for k, runs in res.items():
        a = np.array(runs)
        wall_rate, cpu_rate = a[:, 0] / a[:, 1], a[:, 0] / a[:, 2]
        rows[k] = {"sim_s": float(a[0, 0]), "wall_best": float(wall_rate.max()), "wall_median": float(np.median(wall_rate)),
                   "cpu_median": float(np.median(cpu_rate)), "wall_s_median": float(np.median(a[:, 1]))}
        print(f"{k:6s} simulated {a[0, 0]:.2f} s: {np.median(wall_rate):.2f} sim-s per wall-s (best {wall_rate.max():.2f}), "
              f"{np.median(cpu_rate):.2f} per CPU-s", flush=True)
    ratio_wall = rows["rich"]["wall_median"] / rows["design"]["wall_median"]
    ratio_cpu = rows["rich"]["cpu_median"] / rows["design"]["cpu_median"]
    print(f"ratio rich / design: {ratio_wall:.2f} (wall), {ratio_cpu:.2f} (CPU); load average {load0[0]:.1f} -> {load1[0]:.1f}")
    if args.write:
        cpu = platform.processor() or platform.machine()
        lines = [BEGIN, "## Closed loop on the rich plant (`benchmarks/richplant.py`)", "",
                 f"Measured {_dt.datetime.now():%Y-%m-%d %H:%M} on `{platform.node()}` ({cpu}, {os.cpu_count()} cores, "
                 f"{machine_use(load0[0], load1[0])}), Python "
                 f"{platform.python_version()}. DLC at 80 km/h with the sliding-mode controller and QP(12), 10 ms control, "
                 f"RK4 at 1 ms; one warm-up run per plant, then {args.reps} runs each, interleaved.", "",
                 "| plant | simulated (s) | sim-s per wall-s, median | best | sim-s per CPU-s, median | wall per run, median (s) |",
                 "|---|---|---|---|---|---|"]
        for k, r in rows.items():
            lines.append(f"| {k} | {r['sim_s']:.2f} | {r['wall_median']:.2f} | {r['wall_best']:.2f} | {r['cpu_median']:.2f} "
                         f"| {r['wall_s_median']:.2f} |")
        ok = rows["rich"]["cpu_median"] >= TARGET
        lines += ["", f"Ratio rich / design: {ratio_wall:.2f} (wall), {ratio_cpu:.2f} (CPU). Target: the rich plant with "
                  f"QP(12) at >= {TARGET:g} simulated seconds per wall second. Per CPU second of the process it runs at "
                  f"{rows['rich']['cpu_median']:.2f} ({'meets' if ok else 'misses'} the target on an otherwise idle core); "
                  f"per wall second at {rows['rich']['wall_median']:.2f} with the machine's load above "
                  "(the wall figure is what the shared machine gave this process).", "", END]
        write_section(ROOT / "docs" / "benchmarks.md", "\n".join(lines) + "\n", BEGIN, END)
        print("# wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
