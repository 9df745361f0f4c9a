"""Per-call latency and accuracy of the online force allocators (core.allocation), in Python on one core.

    .venv/bin/python benchmarks/allocation.py [--reference mintime|pointmass] [--reps 5] [--baseline REF] [--write]

Inputs: the Norisring ``limit`` and ``unfeasible`` cases (safety paper section 5.6; the closed
minimum-time lap from core.mintime, or with ``--reference pointmass`` the quasi-steady point-mass
lap). Each allocator runs the lap in order (as a controller would, so warm starts carry over), once
to warm up and then ``--reps`` times; every call is timed with ``time.perf_counter`` around
``allocate(..., invert=False)`` (input repair, problem data, solver, checks, result assembly).

Every allocator runs twice, interleaved lap by lap in the same process: as it is now (*new*) and
as it was at ``--baseline`` (default: main before issue 13, benchmarks/_baseline.py; *old*), so
the ratio new/old of the medians is measured under the same load. The old and new allocations
are compared sample by sample (largest per-wheel force difference, statuses).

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

from _baseline import BASELINE_REF, baseline_core  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from _docsection import machine_use  # noqa: E402
from _docsection import write_section as replace_doc_section  # noqa: E402

from core.allocation import TyreInverter, make_allocator  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.study.allocation_norisring import PAPER_DRIVE_BOUND, lap_reference, make_case  # noqa: E402

CONFIGS = [("pinv-qp", "daqp"), ("pinv-qp", "osqp"), ("qp6", "daqp"), ("qp6", "osqp"), ("qp12", "daqp"),
           ("qp12", "osqp"), ("socp", "clarabel"), ("socp", "cuts"), ("causal", "-")]
"""(allocator, backend); ``socp``/``cuts`` (cutting planes on DAQP, core.allocation.circle_cuts) is
compared with the baseline's Clarabel SOCP, the reference (its "old" is Clarabel)."""
TARGET_MEDIAN_US = {"qp12": 100.0, "pinv-qp": 60.0, "socp": 500.0}
TARGET_P99_US = 1000.0
GOAL13_US = {"qp12": 20.0, "qp6": 20.0, "pinv-qp": 20.0, "socp": 100.0}
"""Issue 13's goals for the median call (DAQP for the QPs; the exact circle by any method)."""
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
    import casadi
    import clarabel
    import osqp

    vers = {"python": platform.python_version(), "numpy": np.__version__, "casadi": casadi.__version__,
            "osqp": osqp.__version__, "clarabel": clarabel.__version__}
    try:
        from importlib.metadata import version

        vers["daqp"] = version("daqp")
    except Exception:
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


def time_laps(allocs: dict, states: dict, case, reps: int) -> dict:
    """Interleaved laps of several allocators: {key: (times (reps, N) in s, allocations of the last lap)}.

    ``states[key]`` are the per-sample VehicleStates of that allocator's own package. One warm-up
    lap each, then ``reps`` rounds in which every allocator runs one lap, the order alternating."""
    n = case.n_samples
    keys = list(allocs)
    for k in keys:                                   # warm-up lap (compilation, workspaces)
        allocs[k].reset()
        for i in range(n):
            allocs[k].allocate(case.fstar[i], states[k][i], invert=False)
    out = {k: (np.empty((reps, n)), []) for k in keys}
    for r in range(reps):
        for k in (keys if r % 2 == 0 else keys[::-1]):
            alloc, st, (t, last) = allocs[k], states[k], out[k]
            alloc.reset()
            keep = r == reps - 1
            for i in range(n):
                t0 = time.perf_counter()
                a = alloc.allocate(case.fstar[i], st[i], invert=False)
                t[r, i] = time.perf_counter() - t0
                if keep:
                    last.append(a)
    return out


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
    ap.add_argument("--baseline", default=BASELINE_REF, help="git revision of the 'old' code (default %(default)s)")
    ap.add_argument("--write", action="store_true", help="update the allocation section of docs/benchmarks.md")
    args = ap.parse_args()
    pin = pin_one_core()
    base_pkg, base_sha = baseline_core(args.baseline)
    import importlib

    old_alloc = importlib.import_module(base_pkg.__name__ + ".allocation")
    p = load_vehicle("safety2014")
    try:
        ref = lap_reference(p, source=args.reference)
    except Exception as exc:  # say so and fall back, the latency does not depend on it much
        if args.reference != "mintime":
            raise
        print(f"# minimum-time lap unavailable ({type(exc).__name__}: {exc}); using the point-mass lap", flush=True)
        ref = lap_reference(p, source="pointmass")
    m = machine()
    print(f"# {m['date']}  {m['cpu']} ({m['cores']} cores, {pin}), load {m['load'][0]:.2f} {m['load'][1]:.2f} {m['load'][2]:.2f}")
    print(f"# {' '.join(f'{k} {v}' for k, v in m['versions'].items())}")
    print(f"# reference: {ref.label} ({ref.n_samples} samples), {args.reps} timed laps per allocator after one warm-up lap")
    print(f"# old = {args.baseline} ({base_sha}), new = this checkout; laps interleaved")
    m["baseline"] = f"{args.baseline} ({base_sha})"
    rows = []
    for case_name in args.cases.split(","):
        case = make_case(ref, case_name, p)
        ref_daqp = {}
        for name, backend in CONFIGS:
            opts = {} if backend in ("clarabel", "-") else {"backend": backend}
            # the same load model for old and new (the baseline's default was include_resistance=True)
            opts["include_resistance"] = make_allocator("qp6", p).model.include_resistance
            old_opts = {k: v for k, v in opts.items() if not (backend == "cuts" and k == "backend")}
            # the paper's drive bound (eq A4), the formulation the baseline had
            allocs = {"new": make_allocator(name, p, drive_bound=PAPER_DRIVE_BOUND, **opts),
                      "old": old_alloc.make_allocator(name, p, **old_opts)}
            states = {"new": [case.state(i) for i in range(case.n_samples)],
                      "old": [old_alloc.VehicleState(s.vx_mps, s.vy_mps, s.yaw_rate_radps, s.mu, s.fz_n)
                              for s in (case.state(i) for i in range(case.n_samples))]}
            laps = time_laps(allocs, states, case, args.reps)
            t, last = laps["new"]
            t_old, last_old = laps["old"]
            st = stats_us(t)
            st_old = stats_us(t_old)
            vs_old = float(np.max(np.abs(np.array([a.f_xy for a in last]) - np.array([a.f_xy for a in last_old]))))
            same_status = sum(a.status == b.status for a, b in zip(last, last_old, strict=True))
            fxy = np.array([a.f_xy for a in last])
            statuses = {}
            for a in last:
                statuses[a.status] = statuses.get(a.status, 0) + 1
            if backend == "daqp":
                ref_daqp[name] = fxy
            dev = float(np.max(np.abs(fxy - ref_daqp[name]))) if backend == "osqp" and name in ref_daqp else float("nan")
            iters = np.array([a.iterations for a in last])
            kkt_note = ""
            if backend == "cuts":   # the SOCP's optimality conditions at every answer (not timed)
                kk = [allocs["new"].kkt(case.fstar[i], states["new"][i]) for i in range(case.n_samples)]
                n_ref = sum(bool(a.extra.get("reference_solve")) for a in last)
                kkt_note = (f"KKT stationarity max {max(k['stationarity'] for k in kk):.1e} (null space of B "
                            f"{max(k['stationarity_null'] for k in kk):.1e}), circle violation max "
                            f"{max(k['circle_violation'] for k in kk):.1e}; {n_ref} calls solved by the reference SOCP "
                            "(DAQP cycled)")
            row = dict(case=case_name, allocator=name, backend=backend, **st, dev_n=dev, statuses=statuses,
                       iter_median=float(np.median(iters)), iter_max=int(iters.max()), old_median=st_old["median"],
                       old_best_median=st_old["best_median"], ratio=st["median"] / st_old["median"],
                       vs_old_n=vs_old, same_status=same_status, n=len(last), kkt_note=kkt_note)
            rows.append(row)
            tgt = TARGET_MEDIAN_US.get(name)
            flag = ""
            if tgt is not None:
                flag = ("median ok" if st["median"] <= tgt else f"median OVER {tgt:.0f}") + \
                       (", p99 ok" if st["p99"] <= TARGET_P99_US else ", p99 OVER 1 ms") + \
                       (", best-of-R p99 ok" if st["best_p99"] <= TARGET_P99_US else ", best-of-R p99 OVER 1 ms")
            devs = "" if dev != dev else f"  split vs daqp {dev:.2e} N"
            print(f"{case_name:10s} {name:8s} {backend:8s} median old {st_old['median']:7.1f} new {st['median']:7.1f} us "
                  f"ratio {row['ratio']:.2f}  vs old {vs_old:.1e} N, statuses equal {same_status}/{len(last)}  "
                  f"p99 {st['p99']:7.1f}  max {st['max']:8.1f}  "
                  f"best-of-{args.reps} median {st['best_median']:6.1f} p99 {st['best_p99']:7.1f}  iters {row['iter_median']:.0f}/{row['iter_max']}"
                  f"  {statuses}{devs}  [{flag}]" + (f"\n           {kkt_note}" if kkt_note else ""), flush=True)
        # tyre force inversion alone
        inv = TyreInverter(p)
        alloc = make_allocator("qp12", p, drive_bound=PAPER_DRIVE_BOUND)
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
                         iter_median=0.0, iter_max=0, old_median=float("nan"), old_best_median=float("nan"),
                         ratio=float("nan"), vs_old_n=float("nan"), same_status=0, n=0))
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
                   f"p99 {p99:.0f} us raw ({'meets' if p99 <= TARGET_P99_US else 'misses'} <= 1 ms on this machine), "
                   f"{bp99:.0f} us best-of-R ({'meets' if bp99 <= TARGET_P99_US else 'misses'}).")
    out += ["", "Issue 13 goals (median per call, default backends; old and new measured in the same run, worst case "
            "over the cases):", ""]
    for name, goal in GOAL13_US.items():
        rs = [r for r in rows if r["allocator"] == name and r["backend"] in ("daqp", "cuts")]
        if not rs:
            continue
        w = max(rs, key=lambda r: r["median"])
        out.append(f"* {name} ({w['backend']}{' vs old Clarabel' if w['backend'] == 'cuts' else ''}): "
                   f"old {w['old_median']:.1f} us, new {w['median']:.1f} us, ratio "
                   f"{max(r['ratio'] for r in rs):.2f} (worst), same forces to {max(r['vs_old_n'] for r in rs):.0e} N and "
                   f"{sum(r['same_status'] for r in rs)}/{sum(r['n'] for r in rs)} statuses equal; goal <= {goal:.0f} us: "
                   f"{'met' if w['median'] <= goal else 'not met on this run'}.")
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
             f"Measured {m['date']} on `{m['host']}`: {m['cpu']}, {m['cores']} cores, "
             f"{machine_use(m['load'][0], m['load_end'][0])}, {pin}; "
             + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + ".",
             f"Input: {ref.label}, {ref.n_samples} samples per lap; one warm-up lap, then {args.reps} timed laps per "
             "allocator, calls in lap order (warm starts carry over). Time per call of `allocate(..., invert=False)` "
             "in microseconds (input repair, compiled problem data, solver, checks, result). `best-of-R`: each "
             "sample's fastest repetition, which removes most of the scheduling noise of the shared machine. "
             f"*old*: the same allocator at {m['baseline']} (main before issue 13), run in the same process with its laps "
             "interleaved with the new one's; *ratio* = new median / old median; *vs old*: the largest per-wheel "
             "force difference between the old and the new allocation of the same sample, and how many statuses agree.",
             "", "| case | allocator | backend | old median | median | ratio | vs old | p99 | max | best-of-R median | best-of-R p99 | iterations median/max | statuses | per-wheel split vs DAQP |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        dev = "" if r["dev_n"] != r["dev_n"] else f"{r['dev_n']:.1e} N"
        stt = ", ".join(f"{k} {v}" for k, v in r["statuses"].items())
        old = "" if r["old_median"] != r["old_median"] else f"{r['old_median']:.0f}"
        ratio = "" if r["ratio"] != r["ratio"] else f"{r['ratio']:.2f}"
        vs = "" if r["vs_old_n"] != r["vs_old_n"] else f"{r['vs_old_n']:.0e} N, {r['same_status']}/{r['n']}"
        lines.append(f"| {r['case']} | {r['allocator']} | {r['backend']} | {old} | {r['median']:.0f} | {ratio} | {vs} | {r['p99']:.0f} | {r['max']:.0f} | "
                     f"{r['best_median']:.0f} | {r['best_p99']:.0f} | {r['iter_median']:.0f}/{r['iter_max']} | {stt} | {dev} |")
    lines += ["", "Targets: median QP(12) <= 100 us, PINV+QP <= 60 us, SOCP <= 500 us, p99 of each <= 1 ms. "
              "The paper's CVXGEN C code: ~1 ms mean for QP(12), < 400 us for PINV+QP.", ""]
    notes = [f"* socp/cuts, {r['case']}: {r['kkt_note']}." for r in rows if r.get("kkt_note")]
    if notes:
        lines += ["The exact circle by cutting planes (core/allocation/circle_cuts.py) against Clarabel, every sample:", ""]
        lines += notes + [""]
    lines += verdict(rows)
    lines.append(END)
    replace_doc_section(path, "\n".join(lines) + "\n", BEGIN, END)
    print(f"# wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    raise SystemExit(main())
