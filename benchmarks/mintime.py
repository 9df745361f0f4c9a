"""Wall time, iterations and problem size of the minimum-time solver (core.mintime).

    .venv/bin/python benchmarks/mintime.py [--reps 3] [--only hairpin-5,...] [--write]

Cases (issue 3): the hairpin at 100 km/h (ds 5 m and 1 m), the last 900 m of Monaco (ds 2.5 m,
350 m run-in, free entry speed) and a closed Norisring lap (ds 3 m), all 4WIM + 2WS, optimal
allocation, friction limits, forward Euler (the paper's scheme). For each case:

* **cold**: a new process state (the in-process NLP cache cleared): building the NLP and the
  IPOPT solver, the point-mass initial guess, the solve;
* **warm**: the same scenario again, warm-started from the cold solution (the NLP is reused);
* **warm, mu 0.95** (laps only): a neighbouring scenario warm-started from the cold solution,
  the dashboard's typical re-solve (the result carries IPOPT's multipliers within the process);
* **file, mu 0.95** (laps only): the same from the cold solution saved to disk and loaded again
  (primal start interpolated in s, no multipliers), as in a new process.

*old* and *new* (issue 13): every run is made twice in the same process, interleaved, with IPOPT's
options as they were before issue 13 (:data:`OLD_IPOPT`: the monotone barrier everywhere) and with
the defaults now (adaptive for cold starts of open manoeuvres, ``Transcription.mu_strategy``); the ratio new/old of the wall times is what the option change bought under the same
load, and the manoeuvre times and statuses of both are printed (they must agree to the solver
tolerance).

``--fatrop`` (issue 13, item 1a) compares instead, on the open manoeuvres, IPOPT/MUMPS as the
solver runs today (*ipopt*) with FATROP on the same NLP in stage order (*fatrop*,
``core.mintime.stages``), both cold and interleaved in the same process: wall time (FATROP's
includes building its stage form, its solver and the result), iterations, manoeuvre time, status,
and FATROP's own split (``init``: its solver's construction, ``sd``: the search directions, i.e.
the Riccati recursion, ``eval``: function and derivative evaluations).

*cpu* is the process's CPU time (all its threads) over the same span as the wall time: on a
shared machine a job that waits for a core keeps its CPU time, so the cpu ratio shows what a
change buys with less of the other jobs' noise than the wall ratio.

Each figure is the median of ``--reps`` repetitions (wall clock; the machine is shared, so the
load average is printed too). Where the time goes comes from CasADi's timers: function and
derivative evaluations (``eval``), IPOPT's own work (``ipopt``: MUMPS factorisations and
solves, line search) and the build. ``--write`` records the table, the machine and the date in
the mintime section of docs/benchmarks.md (between its markers; other sections are left alone).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _docsection import cpu_model, machine_use  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from _docsection import write_section as replace_doc_section  # noqa: E402

from core.mintime import MinTimeProblem, Scenario, SolveOptions  # noqa: E402
from core.mintime.problem import clear_transcription_cache  # noqa: E402

BEGIN, END = "<!-- mintime:begin -->", "<!-- mintime:end -->"
TARGETS_S = {("hairpin-5", "cold"): 0.3, ("norisring-3", "cold"): 15.0, ("norisring-3", "warm"): 5.0,
             ("norisring-3", "warm, mu 0.95"): 5.0, ("norisring-3", "file, mu 0.95"): 5.0}
TARGETS13_S = {("hairpin-5", "cold"): 0.05, ("monaco900-2.5", "cold"): 1.0, ("norisring-3", "cold"): 3.0}
"""Issue 13's goals (cold, wall clock)."""
OLD_IPOPT = (("mu_strategy", "monotone"),)
"""IPOPT's barrier strategy before issue 13 (now ``adaptive`` for cold open manoeuvres: fewer iterations, same optima)."""
REFERENCE = "an established open-source double-track optimiser (CasADi + IPOPT, Legendre collocation, 3 m) takes ~72 s cold on a 2.3 km lap here"

CASES = {
    "hairpin-5": dict(track="hairpin", ds_m=5.0, v0_kmh=100.0),
    "hairpin-1": dict(track="hairpin", ds_m=1.0, v0_kmh=100.0),
    "monaco900-2.5": dict(track="monaco-last900", ds_m=2.5, v0_kmh=None, run_in_m=350.0),
    "norisring-3": dict(track="norisring", ds_m=3.0),
}


def _ipopt_version() -> str:
    """IPOPT's and MUMPS's versions from IPOPT's banner (printed by the C library on fd 1)."""
    import re
    import tempfile

    import casadi

    x = casadi.SX.sym("x")
    solver = casadi.nlpsol("v", "ipopt", {"x": x, "f": x * x}, {"ipopt.print_level": 5, "print_time": False})
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            solver(x0=1)
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode(errors="replace")
    m = re.search(r"Ipopt version ([\d.]*\d), running with linear solver (\S+) ([\d.]*\d)", text)
    return f"{m.group(1)} with {m.group(2)} {m.group(3)}" if m else "unknown"


def _lscpu() -> str:
    """A one-line summary of ``lscpu``."""
    import subprocess

    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    keep = ("Model name", "CPU(s)", "Thread(s) per core", "Hypervisor vendor", "L2 cache", "L3 cache")
    fields = {}
    for ln in out.splitlines():
        k, _, v = ln.partition(":")
        if k.strip() in keep and k.strip() not in fields:
            fields[k.strip()] = " ".join(v.split())
    return "; ".join(f"{k} {v}" for k, v in fields.items())


def machine() -> dict:
    import casadi

    cpu = cpu_model()
    return {"cpu": cpu, "cores": os.cpu_count(), "load": os.getloadavg(), "python": platform.python_version(),
            "casadi": casadi.__version__, "ipopt": _ipopt_version(), "lscpu": _lscpu(),
            "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"), "host": platform.node()}


def _run(sc: Scenario, warm=None, cold: bool = True):
    if cold:
        clear_transcription_cache()
    t0, c0 = time.perf_counter(), time.process_time()
    traj = MinTimeProblem(sc).solve(warm_start=warm)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = traj.stats
    tm = st.extra.get("timing", {})
    return {"wall": wall, "cpu": cpu, "iterations": st.iterations, "n_variables": st.n_variables, "n_constraints": st.n_constraints,
            "time": traj.duration_s, "status": st.status, "build": st.extra.get("build_s", 0.0),
            "eval": tm.get("evaluations_s", 0.0), "ipopt": tm.get("internal_s", 0.0) + tm.get("callback_s", 0.0),
            "hess": tm.get("nlp_hess_l_s", 0.0)}, traj


def _median(rows: list[dict]) -> dict:
    out = dict(rows[0])
    for k in ("wall", "cpu", "build", "eval", "ipopt", "hess"):
        out[k] = statistics.median(r[k] for r in rows)
    return out


def _pair(runs: dict, reps: int) -> dict:
    """Run ``runs[version]()`` for old and new ``reps`` times each, interleaved: {version: median row}."""
    rows = {"old": [], "new": []}
    for r in range(reps):
        for v in (("old", "new") if r % 2 == 0 else ("new", "old")):
            rows[v].append(runs[v]())
    return {v: _median(rs) for v, rs in rows.items()}


def bench(name: str, reps: int) -> list[tuple[str, str, dict]]:
    scs = {"new": Scenario(**CASES[name]), "old": Scenario(**CASES[name], options=SolveOptions(ipopt=OLD_IPOPT))}
    res = []
    trajs = {}

    def cold(v):
        def go():
            row, trajs[v] = _run(scs[v])
            return row
        return go

    res.append((name, "cold", _pair({v: cold(v) for v in scs}, reps)))
    res.append((name, "warm", _pair({v: (lambda v=v: _run(scs[v], warm=trajs[v], cold=False)[0]) for v in scs}, reps)))
    if CASES[name]["track"] == "norisring":
        sc2 = {v: sc.replace(mu=0.95) for v, sc in scs.items()}
        res.append((name, "warm, mu 0.95", _pair({v: (lambda v=v: _run(sc2[v], warm=trajs[v], cold=False)[0]) for v in scs}, reps)))
        import tempfile

        from core.trajectory import Trajectory

        saved = {}
        with tempfile.TemporaryDirectory() as d:  # a saved result: no multipliers, interpolated primal start
            for v in scs:
                saved[v] = Trajectory.load(trajs[v].save(Path(d) / f"lap-{v}.npz"))
        res.append((name, "file, mu 0.95", _pair({v: (lambda v=v: _run(sc2[v], warm=saved[v], cold=False)[0]) for v in scs}, reps)))
    return res


def line(name: str, kind: str, pair: dict) -> str:
    r, o = pair["new"], pair["old"]
    tgt = TARGETS_S.get((name, kind))
    verdict = "" if tgt is None else f" [target < {tgt:g} s: {'met' if r['wall'] < tgt else 'MISSED'}]"
    g13 = TARGETS13_S.get((name, kind))
    verdict += "" if g13 is None else f" [issue 13 goal <= {g13:g} s: {'met' if r['wall'] <= g13 else 'not met'}]"
    return (f"mintime {name:14s} {kind:14s} wall old {o['wall']:7.3f} new {r['wall']:7.3f} s ratio {r['wall'] / o['wall']:.2f}  "
            f"cpu old {o['cpu']:.3f} new {r['cpu']:.3f} s ratio {r['cpu'] / o['cpu']:.2f}  "
            f"it old {o['iterations']} new {r['iterations']}  T old {o['time']:.4f} new {r['time']:.4f} s  "
            f"status old {o['status']} new {r['status']}  (new: build {r['build']:.3f}, eval {r['eval']:.3f}, "
            f"ipopt {r['ipopt']:.3f}; {r['n_variables']} var, {r['n_constraints']} con){verdict}")


def write_section(results, m, reps: int) -> None:
    path = ROOT / "docs" / "benchmarks.md"
    lines = [BEGIN, "## Minimum-time solver (`benchmarks/mintime.py`)", "",
             f"Measured {m['date']} on `{m['host']}`: {m['cpu']}, {m['cores']} cores, "
             f"{machine_use(m['load0'][0], m['load'][0])}; python {m['python']}, casadi {m['casadi']}, "
             f"IPOPT {m['ipopt']}. Median of {reps} repetitions, wall clock.", "", f"`lscpu`: {m['lscpu']}.",
             "", "All cases: 4WIM + 2WS, optimal allocation, friction limits, forward Euler, default options "
             "(smoothing weight 0.1, MUMPS; barrier update adaptive for cold open manoeuvres, monotone otherwise: Transcription.mu_strategy). *cold*: NLP and solver built from scratch, point-mass guess; "
             "*warm*: the same scenario from the cold solution (with IPOPT's multipliers, kept in the process); "
             "*warm, mu 0.95*: a neighbouring scenario from it; *file, mu 0.95*: the same from the solution saved and "
             "loaded again (primal start only).", "",
             "*old*: IPOPT's options before issue 13 (monotone barrier), *new*: the defaults now (adaptive barrier for cold "
             "open manoeuvres), "
             "both in the same process, interleaved; *ratio* = new / old wall time.", "",
             "| case | run | old wall (s) | wall (s) | ratio | old iterations | iterations | old T (s) | manoeuvre time T (s) | statuses old/new | build (s) | evaluations (s) | IPOPT internal (s) | variables | constraints | target | issue 13 goal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, kind, pair in results:
        r, o = pair["new"], pair["old"]
        tgt = TARGETS_S.get((name, kind))
        t = "" if tgt is None else f"< {tgt:g} s: {'met' if r['wall'] < tgt else '**missed**'}"
        g13 = TARGETS13_S.get((name, kind))
        g = "" if g13 is None else f"<= {g13:g} s: {'met' if r['wall'] <= g13 else '**not met**'}"
        lines.append(f"| {name} | {kind} | {o['wall']:.3f} | {r['wall']:.3f} | {r['wall'] / o['wall']:.2f} | {o['iterations']} | "
                     f"{r['iterations']} | {o['time']:.4f} | {r['time']:.4f} | {o['status']}/{r['status']} | {r['build']:.3f} | "
                     f"{r['eval']:.3f} | {r['ipopt']:.3f} | {r['n_variables']} | {r['n_constraints']} | {t} | {g} |")
    lines += ["", f"For scale: {REFERENCE}.", "", "See docs/reproduction.md (\"Solver performance\") for where the time "
              "goes and what was done about it.", END]
    replace_doc_section(path, "\n".join(lines) + "\n", BEGIN, END)
    print(f"wrote the mintime section of {path}")


def _fatrop_cold(sc: Scenario) -> dict:
    """One cold FATROP solve of ``sc`` (open manoeuvre) from the first point-mass guess."""
    import numpy as np

    from core.mintime.output import trajectory_from_solution
    from core.mintime.stages import FATROP_STATUS, StageNLP
    from core.trajectory import SolverStats

    clear_transcription_cache()
    t0, c0 = time.perf_counter(), time.process_time()
    prob = MinTimeProblem(sc)
    tr = prob.transcription
    opt = sc.options
    t1 = time.perf_counter()
    sn = StageNLP(tr)
    solver = sn.solver(opt.tol, opt.acceptable_tol, opt.max_iter, 0)
    init = time.perf_counter() - t1
    z0 = prob._pack(prob.point_mass_guess(opt.guess_mu_scales[0]))
    lbx, ubx = sn.bounds(*prob._bounds())
    lbg, ubg = sn.gbounds(*prob._gbounds())
    pval = tr.parameters(prob.params, opt.gamma0_eps, opt.smoothing_weight)
    sol = solver(x0=np.clip(sn.to_stage(z0), lbx, ubx), p=pval, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    st = solver.stats()
    z = sn.from_stage(np.asarray(sol["x"]).ravel())
    status = FATROP_STATUS.get(int(st["return_status"]), "failed")
    t_man, _ = tr.time_and_penalty(z, pval)
    traj = trajectory_from_solution(prob, z, opt.gamma0_eps, SolverStats(status=status, iterations=int(st["iter_count"])))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    fs = st.get("fatrop", {})
    ev = sum(float(v) for k, v in st.items() if k.startswith("t_wall_nlp_"))
    return {"wall": wall, "cpu": cpu, "iterations": int(st["iter_count"]), "time": traj.duration_s, "status": status,
            "objective": float(t_man), "init": init, "sd": float(fs.get("compute_sd_time", 0.0)), "eval": ev,
            "n_variables": sn.n_variables, "n_constraints": sn.n_constraints, "build": init, "ipopt": 0.0, "hess": 0.0}


def bench_fatrop(name: str, reps: int) -> dict:
    """IPOPT (the solver as it runs today) against FATROP on the stage form, cold, interleaved."""
    sc = Scenario(**CASES[name])
    return _pair({"old": lambda: _run(sc)[0], "new": lambda: _fatrop_cold(sc)}, reps)


def fatrop_line(name: str, pair: dict) -> str:
    o, r = pair["old"], pair["new"]
    return (f"fatrop {name:14s} cold wall ipopt {o['wall']:7.3f} fatrop {r['wall']:7.3f} s ratio {r['wall'] / o['wall']:.2f}  "
            f"cpu ipopt {o['cpu']:.3f} fatrop {r['cpu']:.3f} s ratio {r['cpu'] / o['cpu']:.2f}  "
            f"it ipopt {o['iterations']} fatrop {r['iterations']}  T ipopt {o['time']:.5f} fatrop {r['time']:.5f} s  "
            f"status ipopt {o['status']} fatrop {r['status']}  (ipopt: build {o['build']:.3f}, eval {o['eval']:.3f}, "
            f"ipopt {o['ipopt']:.3f}; fatrop: init {r['init']:.3f}, eval {r['eval']:.3f}, sd {r['sd']:.3f}; "
            f"{r['n_variables']} var, {r['n_constraints']} con in stage form)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3, help="repetitions per figure (median), default 3")
    ap.add_argument("--only", help="comma-separated case names: " + ", ".join(CASES))
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    ap.add_argument("--fatrop", action="store_true",
                    help="compare IPOPT with FATROP on the stage form instead (open manoeuvres only)")
    args = ap.parse_args()
    names = args.only.split(",") if args.only else list(CASES)
    m0 = machine()
    print(f"# {m0['date']} {m0['cpu']} x{m0['cores']}, load {m0['load'][0]:.1f}; python {m0['python']}, casadi {m0['casadi']}")
    if args.fatrop:
        for name in names:
            if CASES[name]["track"] == "norisring":
                print(f"fatrop {name:14s} skipped: a periodic lap has no stage form (core/mintime/stages.py)")
                continue
            print(fatrop_line(name, bench_fatrop(name, args.reps)), flush=True)
        print(f"# load average at the end {os.getloadavg()[0]:.1f}")
        return 0
    results = []
    for name in names:
        for row in bench(name, args.reps):
            results.append(row)
            print(line(*row), flush=True)
    m = machine()
    m["load0"] = m0["load"]
    print(f"# load average at the end {m['load'][0]:.1f}; for scale: {REFERENCE}")
    if args.write:
        write_section(results, m, args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
