"""Per-call latency and accuracy of the online force allocators (core.allocation), in Python on one core.

    .venv/bin/python benchmarks/allocation.py [--reference mintime|pointmass] [--reps 5] [--write]

Inputs: the Norisring ``limit`` and ``unfeasible`` cases (safety paper section 5.6; the closed
minimum-time lap from core.mintime, or with ``--reference pointmass`` the quasi-steady point-mass
lap). Each allocator runs the lap in order (as a controller would, so warm starts carry over), once
to warm up and then ``--reps`` times; every call is timed with ``time.perf_counter`` around
``allocate(..., invert=False)`` (input repair, problem data, solver, checks, result assembly).

Reported per allocator and backend:

* ``median``, ``p99``, ``max`` of all timed calls (what a controller on this machine would see);
* ``best-of-R p99``: the p99 over samples of each sample's fastest repetition, which removes most
  of the scheduling noise of a machine shared with other jobs (the raw p99 is dominated by it);
* accuracy: the largest per-wheel force difference to the DAQP answer (QP backends) and the
  statuses; the SOCP's answers are Newton-polished and KKT-checked.

Targets (issue 4): median QP(12) <= 100 us, PINV+QP <= 60 us, SOCP <= 500 us, p99 of each <= 1 ms.
The paper's generated C code (CVXGEN) took ~1 ms on average for QP(12) and < 400 us for PINV+QP.
``--write`` records the tables, the machine and the date in the allocation section of
docs/benchmarks.md (between its markers; other sections are left alone).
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

from _docsection import write_section as replace_doc_section  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from core.allocation import TyreInverter, make_allocator  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.study.allocation_norisring import lap_reference, make_case  # noqa: E402

CONFIGS = [("pinv-qp", "daqp"), ("pinv-qp", "osqp"), ("qp6", "daqp"), ("qp6", "osqp"), ("qp12", "daqp"),
           ("qp12", "osqp"), ("socp", "clarabel"), ("causal", "-")]
TARGET_MEDIAN_US = {"qp12": 100.0, "pinv-qp": 60.0, "socp": 500.0}
TARGET_P99_US = 1000.0
BEGIN, END = "<!-- allocation:begin -->", "<!-- allocation:end -->"


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import casadi  # noqa: E401
    import clarabel
    import osqp

    vers = {"python": platform.python_version(), "numpy": np.__version__, "casadi": casadi.__version__,
            "osqp": osqp.__version__, "clarabel": clarabel.__version__}
    try:
        from importlib.metadata import version

        vers["daqp"] = version("daqp")
    except Exception:  # noqa: BLE001
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load": os.getloadavg(), "versions": vers,
            "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"), "host": platform.node()}


def pin_one_core() -> str:
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return f"pinned to CPU {cpus[-1]}"
    except (AttributeError, OSError):
        return "not pinned"


def time_lap(alloc, case, reps: int) -> tuple[np.ndarray, list]:
    """(times (reps, N) in s, the allocations of the last repetition)."""
    n = case.n_samples
    states = [case.state(i) for i in range(n)]
    alloc.reset()
    for i in range(n):                               # warm-up lap (compilation, workspaces)
        alloc.allocate(case.fstar[i], states[i], invert=False)
    out = np.empty((reps, n))
    last = []
    for r in range(reps):
        alloc.reset()
        for i in range(n):
            t0 = time.perf_counter()
            a = alloc.allocate(case.fstar[i], states[i], invert=False)
            out[r, i] = time.perf_counter() - t0
            if r == reps - 1:
                last.append(a)
    return out, last


def stats_us(t: np.ndarray) -> dict:
    us = 1e6 * t
    best = us.min(axis=0)
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "mean": float(us.mean()), "best_median": float(np.median(best)), "best_p99": float(np.percentile(best, 99))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", choices=("mintime", "pointmass"), default="mintime")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--cases", default="limit,unfeasible")
    ap.add_argument("--write", action="store_true", help="update the allocation section of docs/benchmarks.md")
    args = ap.parse_args()
    pin = pin_one_core()
    p = load_vehicle("safety2014")
    try:
        ref = lap_reference(p, source=args.reference)
    except Exception as exc:  # noqa: BLE001 - say so and fall back, the latency does not depend on it much
        if args.reference != "mintime":
            raise
        print(f"# minimum-time lap unavailable ({type(exc).__name__}: {exc}); using the point-mass lap", flush=True)
        ref = lap_reference(p, source="pointmass")
    m = machine()
    print(f"# {m['date']}  {m['cpu']} ({m['cores']} cores, {pin}), load {m['load'][0]:.2f} {m['load'][1]:.2f} {m['load'][2]:.2f}")
    print(f"# {' '.join(f'{k} {v}' for k, v in m['versions'].items())}")
    print(f"# reference: {ref.label} ({ref.n_samples} samples), {args.reps} timed laps per allocator after one warm-up lap")
    rows = []
    for case_name in args.cases.split(","):
        case = make_case(ref, case_name, p)
        ref_daqp = {}
        for name, backend in CONFIGS:
            opts = {} if backend in ("clarabel", "-") else {"backend": backend}
            alloc = make_allocator(name, p, **opts)
            t, last = time_lap(alloc, case, args.reps)
            st = stats_us(t)
            fxy = np.array([a.f_xy for a in last])
            statuses = {}
            for a in last:
                statuses[a.status] = statuses.get(a.status, 0) + 1
            if backend == "daqp":
                ref_daqp[name] = fxy
            dev = float(np.max(np.abs(fxy - ref_daqp[name]))) if backend == "osqp" and name in ref_daqp else float("nan")
            iters = np.array([a.iterations for a in last])
            row = dict(case=case_name, allocator=name, backend=backend, **st, dev_n=dev, statuses=statuses,
                       iter_median=float(np.median(iters)), iter_max=int(iters.max()))
            rows.append(row)
            tgt = TARGET_MEDIAN_US.get(name)
            flag = ""
            if tgt is not None:
                flag = ("median ok" if st["median"] <= tgt else f"median OVER {tgt:.0f}") + \
                       (", p99 ok" if st["p99"] <= TARGET_P99_US else ", p99 OVER 1 ms") + \
                       (", best-of-R p99 ok" if st["best_p99"] <= TARGET_P99_US else ", best-of-R p99 OVER 1 ms")
            devs = "" if dev != dev else f"  split vs daqp {dev:.2e} N"
            print(f"{case_name:10s} {name:8s} {backend:8s} median {st['median']:7.1f} us  p99 {st['p99']:7.1f}  max {st['max']:8.1f}  "
                  f"best-of-{args.reps} median {st['best_median']:6.1f} p99 {st['best_p99']:7.1f}  iters {row['iter_median']:.0f}/{row['iter_max']}"
                  f"  {statuses}{devs}  [{flag}]", flush=True)
        # tyre force inversion alone
        inv = TyreInverter(p)
        alloc = make_allocator("qp12", p)
        res = [alloc.allocate(case.fstar[i], case.state(i), invert=False) for i in range(case.n_samples)]
        tt = np.empty((args.reps, case.n_samples))
        for r in range(args.reps):
            for i, a in enumerate(res):
                s = case.state(i)
                t0 = time.perf_counter()
                inv.invert(a.fx_n, a.fy_n, a.fz_n, s.mu, s.vx_mps, s.vy_mps, s.yaw_rate_radps)
                tt[r, i] = time.perf_counter() - t0
        st = stats_us(tt)
        rows.append(dict(case=case_name, allocator="inversion", backend="casadi", **st, dev_n=float("nan"), statuses={},
                         iter_median=0.0, iter_max=0))
        print(f"{case_name:10s} {'invert':8s} {'casadi':8s} median {st['median']:7.1f} us  p99 {st['p99']:7.1f}  max {st['max']:8.1f}  "
              f"best-of-{args.reps} median {st['best_median']:6.1f} p99 {st['best_p99']:7.1f}", flush=True)
    m["load_end"] = os.getloadavg()
    print(f"# load at the end {m['load_end'][0]:.2f}")
    if args.write:
        write_section(rows, m, ref, args, pin)
    return 0


def verdict(rows) -> list[str]:
    """Target checks and the backend choice, from the measured rows."""
    out = ["Verdict (default backends, worst case over the measured cases):", ""]
    by = {}
    for r in rows:
        by.setdefault((r["allocator"], r["backend"]), []).append(r)
    for name, backend in (("qp12", "daqp"), ("pinv-qp", "daqp"), ("socp", "clarabel")):
        rs = by.get((name, backend), [])
        if not rs:
            continue
        med = max(r["median"] for r in rs)
        p99 = max(r["p99"] for r in rs)
        bp99 = max(r["best_p99"] for r in rs)
        tgt = TARGET_MEDIAN_US[name]
        out.append(f"* {name} ({backend}): median {med:.0f} us ({'meets' if med <= tgt else 'misses'} <= {tgt:.0f}); "
                   f"p99 {p99:.0f} us raw ({'meets' if p99 <= TARGET_P99_US else 'misses'} <= 1 ms on this loaded machine), "
                   f"{bp99:.0f} us best-of-R ({'meets' if bp99 <= TARGET_P99_US else 'misses'}).")
    worst_osqp = max((r for r in rows if r["backend"] == "osqp"), key=lambda r: r["dev_n"], default=None)
    n_inacc = sum(r["statuses"].get("inaccurate", 0) for r in rows if r["backend"] == "osqp")
    n_osqp = sum(sum(r["statuses"].values()) for r in rows if r["backend"] == "osqp")
    speed = [r2["median"] / r1["median"] for r1 in rows for r2 in rows
             if r1["backend"] == "daqp" and r2["backend"] == "osqp" and r1["allocator"] == r2["allocator"] and r1["case"] == r2["case"]]
    if worst_osqp is not None and speed:
        out += ["", f"Backend choice: **DAQP** is the default. On the same QPs OSQP's median call is {min(speed):.0f}-{max(speed):.0f} "
                f"times slower, {n_inacc} of its {n_osqp} answers end without a polished active set (status `inaccurate`), "
                f"and its per-wheel split differs from DAQP's by up to {worst_osqp['dev_n']:.0f} N "
                f"({worst_osqp['allocator']}, {worst_osqp['case']}); where OSQP reports success the split agrees to ~1e-3 N "
                "(docs/allocation.md, tests/test_allocation.py)."]
    return out


def write_section(rows, m, ref, args, pin) -> None:
    path = ROOT / "docs" / "benchmarks.md"
    lines = [BEGIN, "## Force allocation (`benchmarks/allocation.py`)", "",
             f"Measured {m['date']} on `{m['host']}`: {m['cpu']}, {m['cores']} cores shared with other jobs "
             f"(load average {m['load'][0]:.1f} at the start, {m['load_end'][0]:.1f} at the end), {pin}; "
             + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + ".",
             f"Input: {ref.label}, {ref.n_samples} samples per lap; one warm-up lap, then {args.reps} timed laps per "
             "allocator, calls in lap order (warm starts carry over). Time per call of `allocate(..., invert=False)` "
             "in microseconds (input repair, compiled problem data, solver, checks, result). `best-of-R`: each "
             "sample's fastest repetition, which removes most of the scheduling noise of the shared machine.",
             "", "| case | allocator | backend | median | p99 | max | best-of-R median | best-of-R p99 | iterations median/max | statuses | per-wheel split vs DAQP |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dev = "" if r["dev_n"] != r["dev_n"] else f"{r['dev_n']:.1e} N"
        stt = ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
        lines.append(f"| {r['case']} | {r['allocator']} | {r['backend']} | {r['median']:.0f} | {r['p99']:.0f} | {r['max']:.0f} | "
                     f"{r['best_median']:.0f} | {r['best_p99']:.0f} | {r['iter_median']:.0f}/{r['iter_max']} | {stt} | {dev} |")
    lines += ["", "Targets: median QP(12) <= 100 us, PINV+QP <= 60 us, SOCP <= 500 us, p99 of each <= 1 ms. "
              "The paper's CVXGEN C code: ~1 ms mean for QP(12), < 400 us for PINV+QP.", ""]
    lines += verdict(rows)
    lines.append(END)
    replace_doc_section(path, "\n".join(lines) + "\n", BEGIN, END)
    print(f"# wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    raise SystemExit(main())
