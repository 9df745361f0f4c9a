"""Write docs/bridge.md: the bridge table between the minimum-time optimum and the real-time closed loop.

    .venv/bin/python docs/bridge.py                      # every case, then the page
    .venv/bin/python docs/bridge.py --cases norisring --save /tmp/b.json   # a part (no page)
    .venv/bin/python docs/bridge.py --plants rich --save /tmp/r.json       # one plant's part
    .venv/bin/python docs/bridge.py --merge /tmp/a.json /tmp/b.json        # the page from parts

For the hairpin, Monaco's last 900 m and the Norisring lap (all with motor limits), the OCP
optimum and the OCP with the causal rule (``core.mintime.solve``, cached in the result cache) and
the closed loop (``core.closedloop.simulate`` following the optimum, :mod:`core.control.follow`)
with each online allocator at speed scales 1.00, 0.98, 0.95 and 0.90 on the design plant and on
the rich plant (``assets/plants/rich.toml``, each with its own headline): time,
gap to the optimum, completed or not (and where not), peak path error, peak friction use, mean
allocation residual. The headline is the smallest margin 1 - F at which each allocator completes.
Every number on the page comes from the runs of one invocation; the generation time is stated.
``tests/test_bridge.py`` checks the headline against a fresh run.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.closedloop import follow_scenario, simulate  # noqa: E402
from core.mintime import OK_STATUSES, Scenario, solve  # noqa: E402
from core.trajectory import atomic_write  # noqa: E402

MD = ROOT / "docs" / "bridge.md"
DATA = ROOT / "docs" / "bridge.json"

CASES = {
    "hairpin": ("Hairpin (mintime §5.1), 100 km/h entry, 2.5 m grid",
                dict(track="hairpin", ds_m=2.5, v0_kmh=100.0, limits="motors")),
    "monaco": ("Monaco, last 900 m, 350 m run-in, 5 m grid",
               dict(track="monaco-last900", ds_m=5.0, v0_kmh=None, run_in_m=350.0, limits="motors")),
    "norisring": ("Norisring lap (flying), 3 m grid", dict(track="norisring", ds_m=3.0, limits="motors")),
}
"""The manoeuvres: label and :class:`core.mintime.Scenario` keywords (the optimum; ``allocation='causal'`` for the causal row)."""
ALLOCATORS = ("pinv-qp", "qp6", "qp12", "socp", "causal")
SCALES = (1.00, 0.98, 0.95, 0.90)
POWERTRAIN = None
"""The car the closed loop drives (``ClosedLoopScenario.powertrain``): ``None``, the followed run's
own, i.e. 4WIM+2WS with the rear steers fixed at zero (:mod:`core.allocation.rear`)."""
PLANT = "design"
"""The plant of the main table (``runs``, ``headline``)."""
RICH = "rich"
"""The second plant (``assets/plants/rich.toml``: suspension, tyre relaxation, actuator lags, sensor
delay and noise, parameters off the controller's): each case's ``rich`` entry, its own headline."""


def optimum(kw: dict, allocation: str = "optimal"):
    """The cached OCP run (solved once into the result cache)."""
    traj = solve(Scenario(**kw, allocation=allocation))
    if traj.stats.status not in OK_STATUSES:
        raise SystemExit(f"{kw['track']} {allocation}: the OCP ended {traj.stats.status} ({traj.stats.message})")
    return traj


def row(traj) -> dict:
    ex = traj.stats.extra
    f = ex["follow"]
    where = None
    if ex["outcome"] != "completed":
        where = traj.stats.message
    return {"outcome": ex["outcome"], "where": where, "time_s": f["time_s"], "gap_s": f["gap_s"],
            "gap_pct": f["gap_pct"], "gap_to_scaled_pct": f["gap_to_scaled_pct"],
            "distance_m": f["distance_m"], "line_length_m": f["line_length_m"],
            "max_path_error_m": f["max_path_error_m"], "max_friction_use": ex["max_friction_use"],
            "mean_abs_residual": f["mean_abs_residual"], "wall_s": traj.stats.wall_s,
            "sim_s": float(traj["t_s"][-1])}


def run_case(name: str, progress=print, checkpoint=None, allocators=ALLOCATORS, causal: bool = True,
             plants=(PLANT, RICH)) -> dict:
    """The rows of one case: the closed-loop runs on each plant first, then the causal OCP
    (``checkpoint(res)`` after each run, so a part can be saved as it grows). The design plant's
    runs are ``res["runs"]``, the rich plant's ``res["rich"]["runs"]``."""
    label, kw = CASES[name]
    t0 = time.perf_counter()
    opt = optimum(kw)
    res = {"label": label, "scenario": kw, "optimum_s": opt.duration_s, "causal_s": None,
           "optimum_friction_use": float(opt.stats.extra.get("max_friction_use", math.nan)),
           "ocp_wall_s": time.perf_counter() - t0, "runs": {}}
    for plant in plants:
        runs = res["runs"] if plant == PLANT else res.setdefault(plant, {"runs": {}})["runs"]
        for alloc in allocators:
            for F in SCALES:
                pt = {} if POWERTRAIN is None else {"powertrain": POWERTRAIN}
                sc = follow_scenario(opt, F, allocator=alloc, follow=f"{name}-optimal", plant=plant, **pt)
                traj = simulate(sc, run=opt)
                r = row(traj)
                runs[f"{alloc}@{F:.2f}"] = r
                progress(f"{name} {plant} {alloc} x{F:.2f}: {r['outcome']} {r['time_s'] or float('nan'):.2f} s, "
                         f"wall {r['wall_s']:.1f} s")
                if checkpoint is not None:
                    checkpoint(res)
    if causal:
        t1 = time.perf_counter()
        res["causal_s"] = optimum(kw, "causal").duration_s
        res["ocp_wall_s"] += time.perf_counter() - t1
    return res


def headline(res: dict) -> dict[str, float | None]:
    """Per allocator: the largest scale F (smallest margin 1 - F) at which it completes."""
    out: dict[str, float | None] = {}
    for alloc in ALLOCATORS:
        ok = [F for F in SCALES if res["runs"].get(f"{alloc}@{F:.2f}", {}).get("outcome") == "completed"]
        out[alloc] = max(ok) if ok else None
    return out


def missing(res: dict) -> list[str]:
    """The runs of a case that were not simulated (a part saved before its end)."""
    return [f"{a}@{F:.2f}" for a in ALLOCATORS for F in SCALES if f"{a}@{F:.2f}" not in res["runs"]]


def _f(v, nd=2, signed=False):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:+.{nd}f}" if signed else f"{v:.{nd}f}"


def margin_text(F: float | None, complete: bool = True) -> str:
    if F is not None:
        return f"{100 * (1 - F):.0f} % (F = {F:.2f})"
    return f"none down to F = {min(SCALES):.2f}" if complete else "not run"


def _run_rows(w, runs: dict) -> None:
    """The table rows of one plant's closed-loop runs, then where the failed ones ended."""
    for alloc in ALLOCATORS:
        for F in SCALES:
            x = runs.get(f"{alloc}@{F:.2f}")
            if x is None:
                continue
            out = x["outcome"] if x["outcome"] == "completed" else (
                f"**{x['outcome']}** after {x['distance_m']:.0f} of {x['line_length_m']:.0f} m")
            res = x["mean_abs_residual"]
            w(f"| {alloc} | {F:.2f} | {out} | {_f(x['time_s'], 3)} | {_f(x['gap_s'], 3, True)} | "
              f"{_f(x['gap_pct'], 2, True)} | {_f(x['gap_to_scaled_pct'], 2, True)} | {x['max_path_error_m']:.2f} | "
              f"{x['max_friction_use']:.2f} | {res[0]:.0f}, {res[1]:.0f}, {res[2]:.0f} | {x['wall_s']:.1f} |")
    fails = [(k, x["where"]) for k, x in runs.items() if x["where"]]
    if fails:
        w("")
        w("Where the runs that did not complete ended: " + "; ".join(f"{k}: {m}" for k, m in fails) + ".")
    w("")


def write(results: dict, meta: dict) -> None:
    names = list(results)
    L = []
    w = L.append
    w("# Bridge: the real-time closed loop driving the minimum-time optimum")
    w("")
    par = f" in {meta['processes']} parallel processes" if meta.get("processes", 1) > 1 else ""
    w(f"*Written by `docs/bridge.py` on {meta['date']} ({meta['machine']}; load average {meta['load']}): "
      f"generation time {meta['total_wall_s'] / 60:.1f} min{par} ({meta['cpu_s'] / 60:.1f} CPU min; "
      f"{meta['sim_wall_s'] / 60:.1f} min of closed-loop simulation for {meta['sim_s'] / 60:.1f} simulated minutes; "
      "OCP laps from the result cache or solved once); do not edit by hand. Raw figures: `docs/bridge.json`.*")
    w("")
    w("How much of the optimum does a real-time controller keep, and how much margin does each online allocator")
    w("need? The closed loop (sliding-mode controller, `core.closedloop`, design plant) drives the OCP optimum's")
    w("racing line at F times its speed with the optimum's side slip as its reference (`core.control.follow`,")
    w("[follow.md](follow.md)); each allocator turns the controller's demand into wheel torques and front steers")
    w("(the runs are 4WIM+2WS optima and are driven as such: the rear steers stay at zero, the rear tyres' forces")
    w("on their combined-slip curves, follow.md \"Rear steers at zero\").")
    w("")
    w("## Headline: the smallest speed margin at which each allocator completes")
    w("")
    w("| allocator | " + " | ".join(results[n]["label"].split(",")[0] for n in names) + " |")
    w("|---|" + "---|" * len(names))
    for alloc in ALLOCATORS:
        w(f"| {alloc} | " + " | ".join(
            margin_text(results[n]["headline"][alloc],
                        not any(m.startswith(alloc + "@") for m in missing(results[n]))) for n in names) + " |")
    if any(RICH in results[n] for n in names):
        w("")
        w(f"On the rich plant (`assets/plants/{RICH}.toml`: roll and pitch, tyre relaxation, motor, brake and steer "
          "lags and rate limits, sensor delay and noise, plant parameters off the controller's), same controller "
          "and references:")
        w("")
        w("| allocator | " + " | ".join(results[n]["label"].split(",")[0] for n in names) + " |")
        w("|---|" + "---|" * len(names))
        for alloc in ALLOCATORS:
            cells = []
            for n in names:
                rr = results[n].get(RICH)
                cells.append("not run" if rr is None else margin_text(
                    rr["headline"][alloc], not any(m.startswith(alloc + "@") for m in missing(rr))))
            w(f"| {alloc} | " + " | ".join(cells) + " |")
    w("")
    w("Margin 1 - F: the closed loop asked for F times the optimum's speed everywhere; the largest F of "
      f"{', '.join(f'{F:.2f}' for F in SCALES)} at which the run completes (the whole lap or manoeuvre without the "
      "CoG going more than half the body width beyond a road edge, spinning or diverging).")
    w("")
    for n in names:
        r = results[n]
        w(f"## {r['label']}")
        w("")
        cau = r["causal_s"]
        w(f"OCP optimum **{r['optimum_s']:.3f} s** (peak friction use {r['optimum_friction_use']:.3f}); "
          + (f"OCP with the causal rule {cau:.3f} s ({100 * (cau / r['optimum_s'] - 1):+.2f} %)."
             if cau is not None else "OCP with the causal rule: not solved in this generation."))
        gone = missing(r)
        if gone:
            w("")
            w(f"**Not run in this generation** (out of time on the shared machine): {', '.join(gone)}.")
        w("")
        w("| run | F | outcome | time (s) | gap (s) | gap (%) | vs optimum / F (%) | peak path error (m) "
          "| peak friction use | mean residual Fx, Fy (N), Mz (N m) | sim wall (s) |")
        w("|---|---|---|---|---|---|---|---|---|---|---|")
        w(f"| OCP optimum | 1 | optimum | {r['optimum_s']:.3f} | 0 | 0 | - | 0 | {r['optimum_friction_use']:.2f} | - | - |")
        if cau is not None:
            w(f"| OCP causal rule | 1 | optimum | {cau:.3f} | {cau - r['optimum_s']:+.3f} | "
              f"{100 * (cau / r['optimum_s'] - 1):+.2f} | - | - | - | - | - |")
        _run_rows(w, r["runs"])
        rr = r.get(RICH)
        if rr is not None:
            w(f"On the rich plant (`{RICH}`):")
            w("")
            gone = missing(rr)
            if gone:
                w(f"**Not run in this generation**: {', '.join(gone)}.")
                w("")
            w("| run | F | outcome | time (s) | gap (s) | gap (%) | vs optimum / F (%) | peak path error (m) "
              "| peak friction use | mean residual Fx, Fy (N), Mz (N m) | sim wall (s) |")
            w("|---|---|---|---|---|---|---|---|---|---|---|")
            _run_rows(w, rr["runs"])
    w("## Reading the table")
    w("")
    w("* *gap*: time minus the optimum's over the same distance; *vs optimum / F*: against what an exact follower")
    w("  of the scaled speed profile would take (t*/F), so it isolates what the controller and allocator lose or")
    w("  gain beyond the scaling itself.")
    w("* *peak path error*: the largest distance of the CoG from the optimum's racing line; *friction use*:")
    w("  |F| / (mu F_z) of the plant's tyres (1 = at the friction circle; the slip limiter caps the longitudinal")
    w("  slip at the magic formula's peak); *residual*: the mean |F* - F| the allocator left of the")
    w("  controller's demand (its constraint set could not deliver it).")
    w("* The car: the run's vehicle (`mintime2014`, motor limits 777 N m / 36 kW per wheel) and powertrain,")
    w("  4WIM+2WS: the rear steers are fixed at zero, the allocators' rear tyre forces lie on their combined-slip")
    w("  curves at the slip angle the body motion sets (linearised at the previous step), and the side-slip")
    w("  reference puts each rear tyre where it gives F^2 times the optimum's force, on the rising branch of its")
    w("  curve (F^2 times its slip angle in the linear range; follow.md, \"Rear steers at zero\").")
    w("  Design plant: `body_ode` with wheel dynamics, motor limits, slip limiter, RK4 at 1 ms, control at 10 ms.")
    w(f"* Rich plant (`core.plant`, `--plant {RICH}`): the design plant plus roll and pitch on springs, bars and")
    w("  dampers, tyre relaxation, motor, brake and steer actuator lags and rate limits, sensor delay and noise,")
    w("  and plant parameters off the controller's; the controller and allocators are the same (closedloop.md).")
    w("* The rich plant's car: its `[vehicle]` values are safety2014's changed (+60 kg, I_z +5 %, CoG 30 mm")
    w("  higher, a 7 % softer tyre); under these runs' mintime2014 controller each is scaled by the same ratio")
    w("  (`core.plant.PlantSpec.vehicle_written_for`). Until 2026-12-24 they were taken as they are: the plant")
    w("  then had I_z = 1046 kg m^2 against the controller's 1800 and its CoG at 0.40 m against 0.54 m, a car")
    w("  easier to turn than the controller's model, on which QP(12) completed the Norisring at F = 0.90.")
    w("* The 2WS side-slip reference at the Norisring hairpin (s = 480-520 m): the optimum enters it with the")
    w("  rear tyres at 14-15 deg, just past their peak (12 deg at zero slip ratio). Until 2026-12-25 the reference")
    w("  asked a run at F for the rear slip angle F^2 alpha_r* (a linear tyre's); at F = 0.9 that is 12 deg, where")
    w("  the tyre still gives its peak force, while the slower car needs 0.81 of it: the rear was overloaded")
    w("  laterally, the allocators braked the rear wheels to shed the force while the controller asked for")
    w("  traction, the car fell behind the speed profile and left the road at the hairpin's exit (s = 494-514 m)")
    w("  on the rich plant with every allocator but the SOCP at every F down to 0.90; on the design plant PINV+QP")
    w("  and the causal rule left the road further on at F = 0.90 (s = 1040 and 917 m). With the tyre curve's")
    w("  own answer, 5 deg, all of those laps complete at F = 0.90 but PINV+QP's on the rich plant, which still")
    w("  leaves the road at the hairpin's exit (`tests/test_bridge.py`,")
    w("  `test_rich_norisring_needs_the_tyre_curve_side_slip_reference`, runs both rules). The same rule costs")
    w("  margin in Monaco's chicanes, where the optimum slides at 12-13 deg of body slip: QP(6) and the SOCP on")
    w("  the design plant complete at F = 0.90 instead of 0.95, and the SOCP on the rich plant not down to 0.90;")
    w("  QP(6) on the rich plant neither since the rear trust region adapts (below; its run at 0.90 had")
    w("  completed 1.03 m off the line, now it leaves the road at s = 338 m).")
    w("  There, and wherever a run at the limit fails, the allocation is saturated (a residual of several kN)")
    w("  and the commands jump from one 10 ms call to the next (one-off probes of 2026-12-25 in follow.md,")
    w("  \"Command jumps at saturation\": front steers swinging by 10 deg within a few calls). The rear curve's")
    w("  trust region now adapts per wheel, which settles the jumps of its linearisation (torque jumps on Monaco")
    w("  with QP(6) at F = 0.9: 1506 wheel-calls against 2228; 257 with four free steers); the rest are not the")
    w("  controller's, and neither a rate term in QP(6)'s cost nor a lower friction estimate removed them.")
    w("")
    atomic_write(MD, lambda fh: fh.write(("\n".join(L) + "\n").encode()))
    atomic_write(DATA, lambda fh: fh.write(json.dumps({"meta": meta, "results": results}, indent=1).encode()))


def _subset(ap: argparse.ArgumentParser, flag: str, value: str, known) -> tuple[str, ...]:
    """The names of a comma-separated option in ``known``'s order; an unknown or empty one is a
    one-line usage error naming it (before anything runs)."""
    names = [x.strip() for x in value.split(",") if x.strip()]
    bad = [x for x in names if x not in known]
    if bad:
        ap.error(f"{flag}: unknown {', '.join(map(repr, bad))} (choose from {', '.join(known)})")
    if not names:
        ap.error(f"{flag}: empty (choose from {', '.join(known)})")
    return tuple(x for x in known if x in names)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of: " + ", ".join(CASES))
    ap.add_argument("--save", metavar="PART.json", help="save this run's results to a file instead of writing the page")
    ap.add_argument("--allocators", default=",".join(ALLOCATORS), help="comma-separated subset (with --save)")
    ap.add_argument("--no-causal", action="store_true", help="skip the causal OCP (another part solves it)")
    ap.add_argument("--plants", default=f"{PLANT},{RICH}", help="comma-separated subset of: design, rich")
    ap.add_argument("--merge", nargs="+", metavar="PART.json",
                    help="write the page from saved parts (run in parallel processes) without simulating")
    a = ap.parse_args(argv)
    if a.merge:
        parts = [json.loads(Path(p).read_text()) for p in a.merge]
        results: dict = {}
        for p in parts:   # parts may split a case by allocator: their runs are joined
            for k, v in p["results"].items():
                if k not in results:
                    results[k] = v
                    continue
                r = results[k]
                if abs(r["optimum_s"] - v["optimum_s"]) > 1e-9:
                    ap.error(f"the parts of {k} followed different optima ({r['optimum_s']} and {v['optimum_s']} s)")
                r["runs"].update(v["runs"])
                if RICH in v:
                    r.setdefault(RICH, {"runs": {}})["runs"].update(v[RICH]["runs"])
                r["causal_s"] = r["causal_s"] if r["causal_s"] is not None else v["causal_s"]
        missing = [c for c in CASES if c not in results]
        if missing:
            ap.error(f"the parts lack case(s): {', '.join(missing)}")
        results = {c: results[c] for c in CASES}
        for r in results.values():
            r["headline"] = headline(r)
            if RICH in r:
                r[RICH]["headline"] = headline(r[RICH])
        metas = [p["meta"] for p in parts]
        meta = dict(metas[0])
        meta["processes"] = len(metas)
        meta["total_wall_s"] = max(m["total_wall_s"] for m in metas)
        for k in ("sim_wall_s", "sim_s", "cpu_s"):
            meta[k] = sum(m[k] for m in metas)
        meta["load"] = "; ".join(m["load"] for m in metas)
        write(results, meta)
        print(f"wrote {MD.relative_to(ROOT)} from {len(parts)} parts")
        return 0
    names = _subset(ap, "--cases", a.cases, CASES)
    allocators = _subset(ap, "--allocators", a.allocators, ALLOCATORS)
    plants = _subset(ap, "--plants", a.plants, (PLANT, RICH))
    t0, c0 = time.perf_counter(), time.process_time()
    results: dict = {}

    def make_meta() -> dict:
        import os

        runs = [x for r in results.values() for x in [*r["runs"].values(), *r.get(RICH, {}).get("runs", {}).values()]]
        return {"date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
                "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
                "load": ", ".join(f"{v:.1f}" for v in os.getloadavg()),
                "total_wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                "sim_wall_s": sum(x["wall_s"] for x in runs), "processes": 1,
                "sim_s": sum(x["sim_s"] for x in runs), "plants": [PLANT, RICH], "scales": list(SCALES),
                "allocators": list(ALLOCATORS)}

    def save(partial: bool) -> None:
        if a.save:
            Path(a.save).write_text(json.dumps({"meta": make_meta(), "partial": partial, "results": results}, indent=1))

    for n in names:
        def checkpoint(res, n=n):
            results[n] = res
            save(True)

        results[n] = run_case(n, progress=lambda m: print(m, flush=True), checkpoint=checkpoint, allocators=allocators,
                              causal=not a.no_causal, plants=plants)
        results[n]["headline"] = headline(results[n])
        if RICH in results[n]:
            results[n][RICH]["headline"] = headline(results[n][RICH])
        save(n != names[-1])
    meta = make_meta()
    if a.save:
        print(f"saved {a.save}")
        return 0
    write(results, meta)
    print(f"wrote {MD.relative_to(ROOT)} in {meta['total_wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
