"""Compiled block functions (core/compiled.py) against CasADi's SX interpreter, in one run.

    .venv/bin/python benchmarks/compiled.py [--reps N] [--write]

Each solve runs in a fresh process (cold: NLP built, point-mass guess): the Norisring at 3 m
with motor limits, without and with the energy model's binding budget (0.9 x the energy of its
unconstrained lap, 1.5539 kWh: the case of ``benchmarks/energy.py``), each

* **interpreted** (``TORQUELAB_COMPILE=off``: the baseline, today's code path without a compiler),
* **first compile** (``auto`` with an empty directory of compiled functions: the wall time
  includes building the structure's libraries once per machine),
* **compiled** (``auto`` with that directory filled: every later solve of the structure),

interleaved over ``--reps`` rounds (medians), with the NLP's build time (the first compile's cost
shows there), IPOPT's iterations and the manoeuvre time,
which must be the same in all three (the compiled code computes the interpreter's numbers).
``--write`` records the table with machine, date and load in docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _docsection import cpu_model, machine_use, write_section  # noqa: E402

BEGIN, END = "<!-- compiled:begin -->", "<!-- compiled:end -->"
CASES = {"norisring-3": {}, "norisring-3 budget 1.5539 kWh": {"energy_kwh": 1.5539}}
RUNS = ("interpreted", "first compile", "compiled")

_SOLVE = r"""
import json, sys, time
t0 = time.perf_counter()
from core.mintime import MinTimeProblem, Scenario
prob = MinTimeProblem(Scenario(track="norisring", ds_m=3.0, limits="motors", **json.loads(sys.argv[1])))
tr = prob.solve()
print(json.dumps({"wall_s": time.perf_counter() - t0, "iterations": tr.stats.iterations, "time_s": tr.duration_s,
                  "status": tr.stats.status, "build_s": prob.transcription.build_s}))
"""


def _solve(kw: dict, mode: str, compiled_dir: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TORQUELAB_COMPILE": "off" if mode == "interpreted" else "auto",
           "TORQUELAB_COMPILED_DIR": str(compiled_dir)}
    if mode == "first compile":
        shutil.rmtree(compiled_dir, ignore_errors=True)
    r = subprocess.run([sys.executable, "-c", _SOLVE, json.dumps(kw)], cwd=ROOT, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"solve {kw} ({mode}) failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=2, help="rounds of the six solves (default 2)")
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    args = ap.parse_args()
    if args.reps < 1:
        ap.error(f"--reps must be a positive integer, got {args.reps}")
    from core import compiled

    cc = compiled.compiler()
    if cc is None:
        print("no C compiler on this machine: nothing to compare (the solves are interpreted)")
        return 1
    load0 = os.getloadavg()[0]
    t_start = _dt.datetime.now(_dt.UTC)
    res: dict = {(c, m): [] for c in CASES for m in RUNS}
    with tempfile.TemporaryDirectory(prefix="torquelab-compiled-bench-") as tmp:
        cdir = Path(tmp) / "compiled"
        for k in range(args.reps):
            for case, kw in (CASES.items() if k % 2 == 0 else reversed(list(CASES.items()))):
                for mode in RUNS:  # first compile before compiled: it fills the directory
                    r = _solve(kw, mode, cdir)
                    res[(case, mode)].append(r)
                    print(f"   {case:32s} {mode:14s} wall {r['wall_s']:6.2f} s  it {r['iterations']:3d}  "
                          f"T {r['time_s']:.4f} s  {r['status']}", flush=True)
    load1 = os.getloadavg()[0]
    rows = []
    for case in CASES:
        base = statistics.median(r["wall_s"] for r in res[(case, "interpreted")])
        for mode in RUNS:
            rs = res[(case, mode)]
            wall = statistics.median(r["wall_s"] for r in rs)
            its = sorted({r["iterations"] for r in rs})
            ts = sorted({round(r["time_s"], 6) for r in rs})
            build = statistics.median(r["build_s"] for r in rs)
            rows.append((case, mode, wall, wall / base, its, ts, sorted({r["status"] for r in rs}), build))
    print(f"\n# {t_start:%Y-%m-%d %H:%M} UTC, {cpu_model()}, load {load0:.1f} -> {load1:.1f}; compiler {cc}")
    for case, mode, wall, ratio, its, ts, st, build in rows:
        print(f"{case:32s} {mode:14s} wall {wall:6.2f} s  x{ratio:.2f}  build {build:5.2f} s  iterations {its}  T {ts}  {st}")
    same = all(len({(tuple(r[4]), tuple(r[5])) for r in rows if r[0] == c}) == 1 for c in CASES)  # iterations, T
    print(f"same iterations and manoeuvre times in all three: {same}")
    if args.write:
        lines = [BEGIN, "## Compiled block functions (`benchmarks/compiled.py`)", "",
                 f"Measured {t_start:%Y-%m-%d %H:%M} UTC on `{platform.node()}`: {cpu_model() or platform.machine()}, "
                 f"{os.cpu_count()} cores, {machine_use(load0, load1)}; python {platform.python_version()}, "
                 f"compiler `{cc}` ({' '.join(compiled.CC_FLAGS)}). {args.reps} rounds, interleaved, medians; each solve "
                 "cold in a fresh process (NLP built, point-mass guess), Norisring 3 m, 4WIM + 2WS, optimal allocation, "
                 "motor limits, forward Euler. *interpreted*: `TORQUELAB_COMPILE=off` (CasADi's SX interpreter, the "
                 "baseline); *first compile*: `auto` with no compiled functions yet (the wall time includes building "
                 "them); *compiled*: `auto` with them built.", "",
                 "| case | run | wall (s) | wall / interpreted | NLP and solver build, incl. compiling (s) | iterations | "
                 "manoeuvre time (s) | status |",
                 "|---|---|---|---|---|---|---|---|"]
        for case, mode, wall, ratio, its, ts, st, build in rows:
            lines.append(f"| {case} | {mode} | {wall:.2f} | {ratio:.2f} | {build:.2f} | {', '.join(map(str, its))} | "
                         f"{', '.join(f'{t:.4f}' for t in ts)} | {', '.join(st)} |")
        lines += ["", f"Same iterations and manoeuvre times in all three runs of each case: {'yes' if same else '**no**'}.",
                  END, ""]
        write_section(ROOT / "docs" / "benchmarks.md", "\n".join(lines), BEGIN, END)
        print("wrote docs/benchmarks.md")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
