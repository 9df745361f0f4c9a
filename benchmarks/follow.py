"""Speed of the closed loop driving a minimum-time run: the Norisring flying lap with QP(12).

    .venv/bin/python benchmarks/follow.py [--scale 0.95] [--allocator qp12] [--write]

Target (issue 16): >= 5 simulated seconds per wall second on the design plant. The lap (the
Norisring optimum with motor limits on a 3 m grid, a 4WIM+2WS run, from the result cache) is
driven at the given speed scale twice in the same run: as its own powertrain, the rear steers
fixed at zero (the default, :mod:`core.allocation.rear`), and with four free steers
(``powertrain="4wim-4ws"``, the safety paper's allocation); the figure is simulated time / wall
time of :func:`core.closedloop.simulate` (reference built from the run, the loop, the assembly of
the Trajectory), the target judged on the default.

Because the machine is shared, the same run also times a **baseline**: the plant alone (the same
number of control periods of ``Plant.step``, 10 RK4 steps each, with the lap's recorded inputs),
which no controller or allocator can undercut. The ratio loop / plant says how much the
reference, the controller and the allocator add, and is what to compare across machines and
loads. ``--write`` records both in docs/benchmarks.md (follow section, between its markers).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from _docsection import machine_use, write_section  # noqa: E402

from core.closedloop import follow_scenario, simulate  # noqa: E402
from core.mintime import Scenario, solve  # noqa: E402
from core.params import load_vehicle  # noqa: E402
from core.plant import LAYOUT, make_plant  # noqa: E402

BEGIN, END = "<!-- follow:begin -->", "<!-- follow:end -->"
TARGET = 5.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.95)
    ap.add_argument("--allocator", default="qp12")
    ap.add_argument("--write", action="store_true", help="record the figures in docs/benchmarks.md")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()[0]
    run = solve(Scenario(track="norisring", ds_m=3.0, limits="motors"))
    rows = []
    for powertrain in ("4wim-2ws", "4wim-4ws"):
        sc = follow_scenario(run, a.scale, allocator=a.allocator, follow="norisring-ds3-motors", powertrain=powertrain)
        simulate(follow_scenario(run, a.scale, allocator=a.allocator, follow="warm-up", duration_s=0.2,
                                 powertrain=powertrain), run=run)
        t0 = time.perf_counter()
        traj = simulate(sc, run=run)
        loop_wall = time.perf_counter() - t0
        rows.append((powertrain, sc, traj, loop_wall))
    _, sc, traj, _ = rows[0]
    # baseline: the plant alone, the same control periods with the (2WS) lap's inputs
    plant = make_plant(load_vehicle(sc.vehicle), "design", plant_dt_s=sc.plant_dt_s, substeps=sc.substeps,
                       limits=sc.limits)
    u = np.column_stack([traj["torque_cmd_nm"], traj["steer_rad"]])
    x = plant.initial_state(float(traj["vx_mps"][0]))
    x[LAYOUT["omega"]] = traj["omega_radps"][0]
    plant.step(x, u[0], sc.mu_true)
    t0 = time.perf_counter()
    for k in range(u.shape[0]):
        x = plant.step(x, u[k], sc.mu_true)
    plant_wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    steer = {"4wim-2ws": "rear steers zero", "4wim-4ws": "four free steers"}
    table = []
    for powertrain, _sc, traj_i, loop_wall in rows:
        sim_s = float(traj_i["t_s"][-1])
        rate = sim_s / loop_wall
        # the plant alone for this run's number of control periods
        plant_i = plant_wall * traj_i["t_s"].size / u.shape[0]
        ratio = loop_wall / plant_i
        ex = traj_i.stats.extra
        print(f"norisring flying lap, {a.allocator} at F = {a.scale:g}, {powertrain} ({steer[powertrain]}): "
              f"{ex['outcome']}, {sim_s:.2f} s simulated in {loop_wall:.2f} s wall -> {rate:.2f} simulated s per "
              f"wall s (target >= {TARGET:g}); loop / plant = {ratio:.2f}")
        table.append((powertrain, ex["outcome"], sim_s, loop_wall, rate, plant_i, ratio))
    print(f"baseline, the plant alone for the same {u.shape[0]} control periods: {plant_wall:.2f} s "
          f"({float(traj['t_s'][-1]) / plant_wall:.2f} simulated s per wall s)")
    print(f"2WS / 4WS wall time: {rows[0][3] / rows[1][3]:.2f}")
    print(f"load average {load0:.1f} at the start, {load1:.1f} at the end")
    if a.write:
        import casadi

        when = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
        cpu = platform.processor() or platform.machine()
        rate = table[0][4]
        verdict = "meets" if rate >= TARGET else "misses"
        block = "\n".join([
            BEGIN,
            "## Closed loop following the optimum (`benchmarks/follow.py`)",
            "",
            f"Measured {when} on `{platform.node()}`: {cpu}, {os.cpu_count()} cores, "
            f"{machine_use(load0, load1)}; python {platform.python_version()}, "
            f"numpy {np.__version__}, casadi {casadi.__version__}.",
            "",
            "| run | outcome | simulated (s) | wall (s) | simulated s per wall s | plant alone, wall (s) | loop / plant |",
            "|---|---|---|---|---|---|---|",
            *[f"| Norisring flying lap, {a.allocator}, F = {a.scale:g}, {pt} ({steer[pt]}), design plant | {oc} | "
              f"{sim:.2f} | {w:.2f} | {r:.2f} | {pw:.2f} | {rt:.2f} |" for pt, oc, sim, w, r, pw, rt in table],
            "",
            f"Target >= {TARGET:g} simulated s per wall s (the run's own powertrain, rear steers zero): {verdict} "
            "on this machine at this load; both rows from the same invocation. The plant alone "
            "(10 RK4 steps per control period) is the floor no controller or allocator can go under; the ratio "
            "loop / plant is the overhead of the reference, the controller, the allocator and the recording.",
            END,
            "",
        ])
        write_section(ROOT / "docs" / "benchmarks.md", block, BEGIN, END)
        print("wrote docs/benchmarks.md (follow section)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
