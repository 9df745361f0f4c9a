"""The Norisring cost of a lost motor: minimum-time laps with one wheel motor lost, against the healthy lap.

    .venv/bin/python docs/faultcost.py            # solve what docs/faultcost.json lacks, then write the page section
    .venv/bin/python docs/faultcost.py --resolve  # solve every case again (cold, no result cache)
    .venv/bin/python docs/faultcost.py --render   # only rewrite the section of docs/closedloop.md from the JSON

Each case is ``torquelab solve --track norisring --ds 3 --limits motors [--fault WHEEL:lost]
[--powertrain 4wim-4ws]``: the closed lap with the faulty motor's torque and power limits times
zero (``core.mintime.Scenario.faults``). The lap NLP has local optima a few tenths of a second
apart, so each case is solved from several starts and the fastest solved lap is kept (any solved
lap is an upper bound on the true optimum): cold (the point-mass guess, what ``torquelab solve``
does; cached in the result cache), warm from its powertrain's healthy lap (fault cases), and
warm from the other powertrain's lap with the same fault (each warm start from the cold solution
of its source case, so every kept lap can be reproduced from cold solves). Every attempt is in
``docs/faultcost.json``; the page says which start won. The section between the markers
``<!-- norisring-faults:begin -->`` and ``<!-- norisring-faults:end -->`` of
``docs/closedloop.md`` is rewritten; ``docs/closedloop.py`` renders the same section from the
JSON when it rewrites that page. ``tests/test_faultcost.py`` checks the page against the JSON,
the figures against what a lost motor can cost, and re-solves the headline cases.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DATA = ROOT / "docs" / "faultcost.json"
MD = ROOT / "docs" / "closedloop.md"
BEGIN = "<!-- norisring-faults:begin -->"
END = "<!-- norisring-faults:end -->"
TRACK = "norisring"
DS_M = 3.0
LIMITS = "motors"
POWERTRAINS = ("4wim-2ws", "4wim-4ws")
FAULTS = ("", "fl:lost", "fr:lost", "rl:lost", "rr:lost")
"""The healthy lap first, then each wheel's motor lost (wheel order fl, fr, rl, rr)."""


def case_key(powertrain: str, fault: str) -> str:
    return f"{powertrain}/{fault or 'healthy'}"


def scenario(powertrain: str, fault: str):
    from core.mintime import Scenario

    return Scenario(track=TRACK, ds_m=DS_M, limits=LIMITS, powertrain=powertrain, faults=(fault,) if fault else ())


def command(powertrain: str, fault: str) -> str:
    """The CLI line that solves the same case."""
    cmd = f"torquelab solve --track {TRACK} --ds {DS_M:g} --limits {LIMITS}"
    if powertrain != "4wim-2ws":
        cmd += f" --powertrain {powertrain}"
    return cmd + (f" --fault {fault}" if fault else "")


def _fields(traj, start: str, elapsed_s: float) -> dict:
    from core.mintime import OK_STATUSES

    st = traj.stats
    ok = st.status in OK_STATUSES
    return {"start": start, "status": st.status, "ok": ok, "lap_s": float(traj.duration_s) if ok else None,
            "iterations": int(st.iterations), "solve_wall_s": round(float(st.wall_s), 2),
            "elapsed_s": round(elapsed_s, 2)}


def solve_start(powertrain: str, fault: str, warm=None, start: str = "cold", cache: bool = True):
    """One solve of a case: cold (through the result cache unless ``cache`` is False) or warm from
    ``warm`` (a Trajectory). Returns (fields, trajectory)."""
    from core.mintime import MinTimeProblem, solve

    sc = scenario(powertrain, fault)
    t0 = time.monotonic()
    if warm is None:
        traj = solve(sc, cache=cache)
    else:
        traj = MinTimeProblem(sc).solve(warm_start=warm)
    return _fields(traj, start, time.monotonic() - t0), traj


def starts_of(powertrain: str, fault: str) -> list[tuple[str, str, str]]:
    """The warm starts of a case after its cold one: (label, source powertrain, source fault)."""
    other = POWERTRAINS[1 - POWERTRAINS.index(powertrain)]
    out = []
    if fault:
        out.append((f"warm from the {powertrain} healthy lap", powertrain, ""))
    out.append((f"warm from {other} {fault or 'healthy'}", other, fault))
    return out


SAME_S = 1e-3
"""Laps closer than this are the same optimum: the earlier start (cold first) is kept."""


def best(attempts: list[dict]) -> dict | None:
    """The fastest solved attempt, the earliest of those within :data:`SAME_S` of it (None if none solved)."""
    ok = [a for a in attempts if a["ok"]]
    if not ok:
        return None
    fastest = min(a["lap_s"] for a in ok)
    return next(a for a in ok if a["lap_s"] <= fastest + SAME_S)


def case_record(powertrain: str, fault: str, attempts: list[dict]) -> dict:
    b = best(attempts)
    head = b or attempts[0]
    return {"powertrain": powertrain, "fault": fault or None, "status": head["status"], "ok": b is not None,
            "lap_s": b["lap_s"] if b else None, "iterations": head["iterations"], "start": head["start"],
            "solve_wall_s": head["solve_wall_s"], "attempts": attempts, "command": command(powertrain, fault)}


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def load_data() -> dict:
    if DATA.exists():
        return json.loads(DATA.read_text())
    return {"meta": {}, "runs": {}}


def save_data(data: dict) -> None:
    from core.trajectory import atomic_write

    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    atomic_write(DATA, lambda fh: fh.write(text.encode()))
    DATA.chmod(0o644)


def costs(data: dict) -> dict[str, float | None]:
    """Lap time of each solved case minus its powertrain's healthy lap, s (None if either did not solve)."""
    out: dict[str, float | None] = {}
    for key, r in data["runs"].items():
        base = data["runs"].get(case_key(r["powertrain"], ""))
        ok = r["ok"] and base is not None and base["ok"]
        out[key] = r["lap_s"] - base["lap_s"] if ok else None
    return out


def _t(v, nd=3, sign=False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:+.{nd}f}" if sign else f"{v:.{nd}f}"


def _start_text(r: dict) -> str:
    """Which start gave the kept lap, and by how much it beat the cold one."""
    cold = next((a for a in r.get("attempts", []) if a["start"] == "cold"), None)
    if r["start"] == "cold" or cold is None:
        return "cold"
    gain = f", {cold['lap_s'] - r['lap_s']:.3f} s faster than cold" if cold["ok"] else ", cold failed"
    return r["start"].replace("warm from the ", "from ").replace("warm from ", "from ") + gain


def render(data: dict) -> str:
    """The page section (with its markers) from the JSON."""
    runs = data["runs"]
    cost = costs(data)
    lines = [BEGIN, "", f"Norisring lap, {DS_M:g} m grid, 777 N m / 36 kW motors, optimal allocation (`docs/faultcost.py`; "
             "every attempt in `docs/faultcost.json`). The lap NLP has local optima tenths of a second apart, so each "
             "case is solved cold (as `torquelab solve` does), warm from its powertrain's healthy lap and warm from the "
             "other powertrain's lap with the same fault; the fastest solved lap is kept and its start named:", "",
             "| fault | " + " | ".join(f"{p} lap (s) | {p} cost (s) | {p} status" for p in POWERTRAINS) + " |",
             "|---|" + "---|---|---|" * len(POWERTRAINS)]
    for f in FAULTS:
        cells = []
        for p in POWERTRAINS:
            r = runs.get(case_key(p, f))
            if r is None:
                cells += ["not run", "-", "-"]
            else:
                cells += [_t(r["lap_s"]), _t(cost[case_key(p, f)], sign=True), f"{r['status']}, {_start_text(r)}"]
        lines.append(f"| {f or 'none (healthy)'} | " + " | ".join(cells) + " |")
    lines.append("")
    worst = {p: max(((cost[case_key(p, f)], f) for f in FAULTS[1:] if cost.get(case_key(p, f)) is not None),
                    default=None) for p in POWERTRAINS}
    gain = None
    h2, h4 = runs.get(case_key("4wim-2ws", "")), runs.get(case_key("4wim-4ws", ""))
    if h2 and h4 and h2["ok"] and h4["ok"]:
        gain = h2["lap_s"] - h4["lap_s"]
    for p in POWERTRAINS:
        if worst[p] is not None:
            c, f = worst[p]
            lines.append(f"* {p}: the costliest lost motor is **{f.split(':')[0]}**, **{c:+.3f} s** per lap "
                         f"({100 * c / runs[case_key(p, '')]['lap_s']:.2f} % of the healthy "
                         f"{runs[case_key(p, '')]['lap_s']:.3f} s).")
    if gain is not None:
        lines.append(f"* Rear steer (4wim-4ws) saves {gain:.3f} s on the healthy lap.")
    for f in FAULTS[1:]:
        a, b = runs.get(case_key("4wim-2ws", f)), runs.get(case_key("4wim-4ws", f))
        if not (a and b and a["ok"] and b["ok"]):
            break
    else:
        both = [(cost[case_key("4wim-2ws", f)], cost[case_key("4wim-4ws", f)]) for f in FAULTS[1:]]
        lines.append("* With rear steer a lost motor costs " + ", ".join(
            f"{f.split(':')[0]} {c4:+.3f} s (2WS {c2:+.3f} s)" for f, (c2, c4) in zip(FAULTS[1:], both))
            + f": rear steer changes the cost of a lost motor by at most {max(abs(c4 - c2) for c2, c4 in both):.2f} s, "
            "while the lap with a lost motor stays faster with it ("
            + ", ".join(f"{f.split(':')[0]} {runs[case_key('4wim-2ws', f)]['lap_s'] - runs[case_key('4wim-4ws', f)]['lap_s']:.3f} s"
                        for f in FAULTS[1:]) + " faster).")
    spread = [a["lap_s"] for r in runs.values() for a in r.get("attempts", []) if a["ok"]]
    gaps = [max(a["lap_s"] for a in r["attempts"] if a["ok"]) - r["lap_s"] for r in runs.values()
            if r["ok"] and r.get("attempts")]
    if spread and gaps:
        lines.append(f"* Local optima: the starts of one case ended up to {max(gaps):.3f} s apart; a single cold solve "
                     "is within that of the kept lap.")
    m = data.get("meta", {})
    if m:
        lines.append(f"\nSolved {m.get('date', '?')} at commit {m.get('commit', '?')} on {m.get('machine', '?')}; "
                     f"solve wall times {m.get('min_solve_s', 0):.0f}-{m.get('max_solve_s', 0):.0f} s each on the "
                     "shared machine. One case, cold: `" + command("4wim-2ws", "rl:lost") + "`.")
    lines += ["", END]
    return "\n".join(lines)


def write_section(data: dict) -> None:
    from core.trajectory import atomic_write

    text = MD.read_text()
    block = render(data)
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        text = head + block + tail
    else:
        raise SystemExit(f"{MD} has no {BEGIN} ... {END} section (regenerate it with docs/closedloop.py)")
    atomic_write(MD, lambda fh: fh.write(text.encode()))
    MD.chmod(0o644)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolve", action="store_true", help="solve every case again (the cold ones without the cache)")
    ap.add_argument("--render", action="store_true", help="only rewrite the page section from the JSON")
    args = ap.parse_args(argv)
    data = load_data()
    if args.render:  # the kept lap of each case from its attempts (the rule may have changed)
        data["runs"] = {k: case_record(r["powertrain"], r["fault"] or "", r["attempts"]) for k, r in data["runs"].items()}
        save_data(data)
    else:
        from benchmarks._docsection import cpu_model

        cases = [(p, f) for p in POWERTRAINS for f in FAULTS]
        trajs: dict[tuple[str, str], object] = {}
        attempts: dict[tuple[str, str], list[dict]] = {}
        for p, f in cases:  # cold first: every warm start needs its source
            a, trajs[(p, f)] = solve_start(p, f, cache=not args.resolve)
            attempts[(p, f)] = [a]
            print(f"{case_key(p, f):22s} cold{'':38s} {a['status']:10s} lap {_t(a['lap_s'])} s  ({a['iterations']} it, "
                  f"{a['solve_wall_s']:.1f} s)", flush=True)
        for p, f in cases:
            for label, sp, sf in starts_of(p, f):
                src = trajs.get((sp, sf))
                if src is None or best(attempts[(sp, sf)][:1]) is None:
                    continue
                a, tr = solve_start(p, f, warm=src, start=label)
                attempts[(p, f)].append(a)
                print(f"{case_key(p, f):22s} {label:42s} {a['status']:10s} lap {_t(a['lap_s'])} s  "
                      f"({a['iterations']} it, {a['solve_wall_s']:.1f} s)", flush=True)
        data["runs"] = {case_key(p, f): case_record(p, f, attempts[(p, f)]) for p, f in cases}
        walls = [a["solve_wall_s"] for at in attempts.values() for a in at]
        data["meta"] = {"date": datetime.date.today().isoformat(), "commit": _git_commit(),
                        "machine": f"{cpu_model()} ({platform.machine()})", "min_solve_s": min(walls),
                        "max_solve_s": max(walls)}
        save_data(data)
    write_section(data)
    print(f"wrote {MD.relative_to(ROOT)} section from {DATA.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
