"""Studies on one machine: serial against a pool of 2 against Dask with 2 workers; continuation; sensitivities.

    .venv/bin/python benchmarks/study.py [--quick] [--rounds N] [--write]

1. **Executors** (issue 10 item 9): the 48-case study hairpin x 3 powertrains x 2 allocations x 8
   friction values (0.5 to 1.2; 100 km/h entry, friction limits, 5 m Euler), run in a fresh
   directory serially (this process), on a local process pool of 2 and on a Dask ``LocalCluster``
   of 2 single-threaded worker processes. Cases per minute and the scaling efficiency
   (serial wall / (2 x parallel wall)); the wall times include starting the workers.
2. **Continuation**: the same study with ``continuation = "cold"`` (pool of 2): IPOPT iterations
   against the warm-started runs, and per case whether the warm start found a slower optimum
   than the cold start.
3. **Sensitivities**: a Norisring lap (5 m, motor limits): one cold solve against the extra cost of
   the sensitivities (IPOPT's lam_p: the ``nlp_grad`` evaluation CasADi makes after the solve,
   which every solve pays; and the per-node split of d time / d mu), and against central
   differences (two warm re-solves per parameter).

``--quick`` runs 12 cases (2 mu values) instead of 48. ``--write`` records the figures with the
machine, the date and the load in the study section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _docsection import cpu_model, machine_use, write_section  # noqa: E402

from core.study.run import run_study  # noqa: E402
from core.study.spec import study_from_dict  # noqa: E402
from core.study.table import read_table  # noqa: E402

BEGIN, END = "<!-- study:begin -->", "<!-- study:end -->"
MU_48 = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]


def study(mus, continuation="warm"):
    return study_from_dict({
        "name": f"bench-{len(mus) * 6}", "continuation": continuation,
        "base": {"track": "hairpin", "v0_kmh": 100.0, "limits": "friction", "ds_m": 5.0},
        "axes": {"powertrain": ["4wim-2ws", "4wim-4ws", "axle-diff"], "allocation": ["optimal", "causal"], "mu": mus},
    })


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


EXECUTOR_RUNS = (("serial", {"executor": "serial"}), ("pool-2", {"executor": "pool", "workers": 2}),
                 ("dask-2", {"executor": "dask", "workers": 2}))


def run_executors(mus, tmp: Path, rounds: int = 3) -> dict:
    """Each executor ``rounds`` times, interleaved (serial, pool, dask, then dask, pool, serial, ...) so
    that a drift of the host's speed during the benchmark touches all three alike; medians reported."""
    st = study(mus)
    out = {"load0": os.getloadavg()[0], "rounds": rounds}
    runs: dict[str, list] = {name: [] for name, _ in EXECUTOR_RUNS}
    for r in range(rounds):
        for name, kw in (EXECUTOR_RUNS if r % 2 == 0 else EXECUTOR_RUNS[::-1]):
            load0 = _load()
            t0 = time.perf_counter()
            res = run_study(st, tmp / f"{name}-{r}", **kw)
            wall = time.perf_counter() - t0
            rows = read_table(res.table_path)[1]
            runs[name].append({"wall": wall, "ok": res.n_ok, "cases": res.n_cases, "iterations": res.iterations,
                               "rows": rows, "load": f"{load0} -> {_load()}"})
            print(f"{name:8s} round {r + 1}: {res.n_ok}/{res.n_cases} solved, {wall:7.1f} s, "
                  f"{60 * res.n_cases / wall:6.1f} cases/min, {res.iterations} iterations, load {runs[name][-1]['load']}",
                  flush=True)
    for name, rr in runs.items():
        walls = sorted(x["wall"] for x in rr)
        med = walls[len(walls) // 2] if len(walls) % 2 else 0.5 * (walls[len(walls) // 2 - 1] + walls[len(walls) // 2])
        its = [x["iterations"] for x in rr]
        out[name] = dict(rr[0], rows_all=[x["rows"] for x in rr], wall=med, walls=[x["wall"] for x in rr], iterations_all=its, iterations=sum(its) / len(its),
                         ok=min(x["ok"] for x in rr), load="; ".join(x["load"] for x in rr))
    load0 = _load()
    t0 = time.perf_counter()
    cold = run_study(study(mus, "cold"), tmp / "cold", executor="pool", workers=2)
    out["cold"] = {"wall": time.perf_counter() - t0, "iterations": cold.iterations, "rows": read_table(cold.table_path)[1],
                   "ok": cold.n_ok, "cases": cold.n_cases, "load": f"{load0} -> {_load()}"}
    print(f"cold     {cold.n_ok}/{cold.n_cases} solved, {out['cold']['wall']:7.1f} s, {cold.iterations} iterations "
          f"(pool of 2, no continuation)", flush=True)
    return out


def _schedule_notes(ex: dict) -> list[str]:
    """Why a parallel round took more IPOPT iterations than the executor's quickest round: the
    cases whose iterations differ most, and whether each was warm-started (from which case) or cold."""
    notes = []
    for name in ("pool-2", "dask-2"):
        e = ex[name]
        its = e["iterations_all"]
        best = its.index(min(its))
        ref = {r["case"]: r for r in e["rows_all"][best]}
        for k, rows in enumerate(e["rows_all"]):
            if its[k] == its[best]:
                continue
            diffs = sorted(((int(r["iterations"] or 0) - int(ref[r["case"]]["iterations"] or 0), r) for r in rows
                            if r["case"] in ref), key=lambda d: -abs(d[0]))
            if not diffs:  # no case in common with the quickest round (cannot happen for one study)
                continue
            d, r = diffs[0]
            o = ref[r["case"]]

            def how(row):
                return "cold" if row.get("warm_from") is None else f"warm-started from case {row['warm_from']}"
            notes.append(f"{name} round {k + 1}: {its[k]} IPOPT iterations against {its[best]} in round {best + 1}; "
                         f"most of it case {r['case']} ({r['powertrain']}, {r['allocation']}, mu {r['mu']:g}): "
                         f"{r['iterations']} iterations {how(r)} against {o['iterations']} {how(o)} "
                         f"({d:+d}; the worker that took its chain's upper half decides which).")
    if notes:
        notes = ["", "Which worker runs a case depends on the timing (a worker with nothing queued takes the upper half "
                 "of another's chain), and so does whether a case is warm-started: " + " ".join(notes)]
    return notes


def sensitivity_cost(ds_m: float = 5.0) -> dict:
    import casadi as ca

    from core.mintime import MinTimeProblem, Scenario
    from core.mintime.problem import nlp_solution
    from core.params import load_vehicle
    from core.study.sensitivity import local_contributions

    base = load_vehicle("mintime2014")
    sc = Scenario(track="norisring", limits="motors", ds_m=ds_m, vehicle=base)
    prob = MinTimeProblem(sc)
    t0 = time.perf_counter()
    traj = prob.solve()
    solve = time.perf_counter() - t0
    z, lam_x, lam_g = nlp_solution(traj)
    tr = prob.transcription
    pval = tr.parameters(prob.params, sc.options.gamma0_eps, sc.options.smoothing_weight)
    grad = tr.solver(False).get_function("nlp_grad")
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        grad(x=ca.DM(z), p=ca.DM(pval), lam_f=1.0, lam_g=ca.DM(lam_g))
    t_lam_p = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    local_contributions(prob, z, lam_g, pval)
    t_local = time.perf_counter() - t0
    d = traj.stats.extra["d_objective_d_param"]
    fd_wall, fd = 0.0, {}
    for name, h in (("mass_kg", 20.0), ("motor_power_max_w", 1000.0)):
        times = []
        for sgn in (1, -1):
            t1 = time.perf_counter()
            r = MinTimeProblem(sc.replace(vehicle=base.replace(**{name: getattr(base, name) + sgn * h}))).solve(warm_start=traj)
            fd_wall += time.perf_counter() - t1
            times.append(r.stats.extra["manoeuvre_time_s"])
        fd[name] = (times[0] - times[1]) / (2 * h)
    out = {"solve": solve, "iterations": traj.stats.iterations, "lam_p": t_lam_p, "local": t_local,
           "fd_wall_per_param": fd_wall / 2, "d": d, "fd": fd, "lap_s": traj.stats.extra["manoeuvre_time_s"]}
    print(f"norisring {ds_m:g} m: solve {solve:.2f} s ({traj.stats.iterations} it); lam_p (nlp_grad) {1e3 * t_lam_p:.1f} ms, "
          f"per-node split {1e3 * t_local:.1f} ms: {100 * (t_lam_p + t_local) / solve:.2f} % of the solve; central "
          f"differences {out['fd_wall_per_param']:.2f} s per parameter (2 warm re-solves)", flush=True)
    for k in fd:
        print(f"  d T/d {k}: lam_p {d[k]:+.5e}, central difference {fd[k]:+.5e} ({100 * (d[k] / fd[k] - 1):+.2f} %)")
    return out


def machine() -> str:
    cpu = cpu_model()
    import distributed

    return (f"{platform.node()}, {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"distributed {distributed.__version__}, {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} UTC")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="12 cases instead of 48")
    ap.add_argument("--write", action="store_true", help="record the figures in docs/benchmarks.md")
    ap.add_argument("--skip-sensitivity", action="store_true")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the three executors (medians)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds must be a positive integer, got {args.rounds}")
    mus = MU_48[4:6] if args.quick else MU_48
    mach = machine()
    print(mach, flush=True)
    with tempfile.TemporaryDirectory() as td:
        ex = run_executors(mus, Path(td), args.rounds)
    sens = None if args.skip_sensitivity else sensitivity_cost()
    ser = ex["serial"]["wall"]
    lines = [BEGIN, "## Studies (`benchmarks/study.py`)", "",
             f"Measured {mach}, {machine_use(ex['load0'], os.getloadavg()[0])}; the load average (1/5/15 min, before -> "
             "after each run) is given with each figure. Wall times include starting the worker processes.", "",
             f"{ex['serial']['cases']}-case study: hairpin x 3 powertrains x optimal/causal x {len(mus)} mu values "
             f"({', '.join(f'{m:g}' for m in mus)}), 100 km/h, friction limits, 5 m Euler, warm-started along mu.", "",
             "| executor | solved | wall (s), median | each round (s) | cases/min | scaling efficiency | each round | "
             "per IPOPT iteration | IPOPT iterations | load |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    it_ser = max(ex["serial"]["iterations"], 1)
    for name in ("serial", "pool-2", "dask-2"):
        e = ex[name]
        eff = "1 (baseline)" if name == "serial" else f"{ser / (2 * e['wall']):.2f}"
        eff_r = "" if name == "serial" else ", ".join(f"{a / (2 * b):.2f}" for a, b in zip(ex["serial"]["walls"], e["walls"]))
        eff_it = "1" if name == "serial" else f"{(ser / it_ser) / (2 * e['wall'] / max(e['iterations'], 1)):.2f}"
        lines.append(f"| {name} | {e['ok']}/{e['cases']} | {e['wall']:.1f} | {', '.join(f'{w:.1f}' for w in e['walls'])} | "
                     f"{60 * e['cases'] / e['wall']:.1f} | {eff} | {eff_r} | {eff_it} | "
                     f"{', '.join(map(str, e['iterations_all']))} | {e['load']} |")
    lines += ["", f"{ex['rounds']} rounds, interleaved (serial, pool, dask, then in reverse order), so that a drift of the "
              "shared host's speed touches every executor alike; *each round*: the round's serial wall against the same "
              "round's parallel wall. Pool workers run one BLAS/OpenMP thread each, as Dask's workers do.",
              "", "Scaling efficiency: serial wall / (2 x parallel wall), the goal's measure (>= 0.85). *Per IPOPT "
              "iteration*: the same with each wall time divided by the run's IPOPT iterations, which differ because a "
              "worker with nothing queued takes the upper half of another worker's chain and starts it cold (the "
              "warm starts along mu follow a slower branch of local optima from mu 0.5 on, docs/studies.md, so the "
              "split chains also take fewer iterations)."]
    lines += _schedule_notes(ex)
    warm_rows = {r["case"]: r for r in ex["pool-2"]["rows"]}
    cold_rows = {r["case"]: r for r in ex["cold"]["rows"]}
    warmed = [c for c, r in warm_rows.items() if r.get("warm_from") is not None]
    it_w = sum(warm_rows[c]["iterations"] or 0 for c in warmed)
    it_c = sum(cold_rows[c]["iterations"] or 0 for c in warmed)
    worse = [c for c in warmed if warm_rows[c]["ok"] and cold_rows[c]["ok"]
             and warm_rows[c]["time_s"] > cold_rows[c]["time_s"] * (1 + 1e-6)]
    dmax = max((abs(warm_rows[c]["time_s"] - cold_rows[c]["time_s"]) for c in warmed
                if warm_rows[c]["ok"] and cold_rows[c]["ok"]), default=0.0)
    lines += ["", f"Continuation: the {len(warmed)} warm-started cases took {it_w} IPOPT iterations, "
              f"{it_c} from cold starts ({100 * (1 - it_w / max(it_c, 1)):.0f} % saved; whole study "
              f"{ex['pool-2']['iterations_all'][0]} against {ex['cold']['iterations']}, cold wall {ex['cold']['wall']:.1f} s on the "
              f"pool of 2, load {ex['cold']['load']}). Warm start slower than cold (a worse local optimum): "
              f"{len(worse)} of {len(warmed)} cases{' (' + ', '.join(map(str, worse)) + ')' if worse else ''}; "
              f"largest |warm - cold| manoeuvre time {dmax:.2e} s."]
    for c in worse:
        print(f"  warm slower: case {c} ({', '.join(f'{k}={warm_rows[c][k]}' for k in ('powertrain', 'allocation', 'mu'))}): "
              f"warm {warm_rows[c]['time_s']:.4f} s, cold {cold_rows[c]['time_s']:.4f} s")
    print("\n".join(lines[-1:]))
    if sens is not None:
        s = sens
        lines += ["", f"Sensitivities on a Norisring lap (5 m, motor limits, T = {s['lap_s']:.3f} s): one cold solve "
                  f"{s['solve']:.2f} s ({s['iterations']} iterations); lam_p (CasADi's `nlp_grad` after the solve, paid by "
                  f"every solve) {1e3 * s['lam_p']:.1f} ms and the per-node split of d T / d mu {1e3 * s['local']:.1f} ms: "
                  f"{100 * (s['lam_p'] + s['local']) / s['solve']:.2f} % of the solve (goal <= 20 %), for all 11 parameters "
                  f"at once. Central differences instead: {s['fd_wall_per_param']:.2f} s per parameter (two warm re-solves).",
                  "", "| parameter | lam_p (s per SI unit) | central difference | difference |", "|---|---|---|---|"]
        for k, v in s["fd"].items():
            lines.append(f"| {k} | {s['d'][k]:+.5e} | {v:+.5e} | {100 * (s['d'][k] / v - 1):+.2f} % |")
    lines += ["", END]
    block = "\n".join(lines) + "\n"
    print(block)
    if args.write:
        write_section(ROOT / "docs" / "benchmarks.md", block, BEGIN, END)
        print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
