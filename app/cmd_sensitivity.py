"""``torquelab sensitivity``: d(manoeuvre time)/d(parameter) at the optimum, from the NLP (no re-solve).

The parameters enter the minimum-time NLP as CasADi parameters; IPOPT's ``lam_p`` gives the
derivatives (:mod:`core.study.sensitivity`). Printed in engineering units (ms per 10 kg, per kW
per motor, per 0.01 mu, per cm of CoG height); ``--json`` maps each name as given to seconds per
SI unit (``d_time_d_param``). ``--out RUN.npz`` saves the solution with two more sample
channels, ``time_density_spm`` (dt/ds) and ``d_time_d_mu_local`` (where on the road the time
depends on the friction), which ``torquelab record`` and the dashboard plot.
"""
from __future__ import annotations

import argparse

from app import cliutil
from app.cmd_solve import add_scenario_arguments, scenario_from_args


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "sensitivity", help="lap-time sensitivities d(time)/d(parameter) from the NLP's multipliers",
        description=(
            "Solve one minimum-time scenario and give the derivative of its time with respect to\n"
            "vehicle parameters and the friction, from IPOPT's parametric multipliers (lam_p) at the\n"
            "optimum: no re-solve per parameter. Names as in a study's axes (mu, vehicle.mass_kg) or\n"
            "short: mass, power (per motor), torque (per motor), h_cog, inertia, friction."
        ),
        examples=[
            "torquelab sensitivity --track norisring --limits motors --param mass,mu,power,torque,h_cog",
            "torquelab sensitivity --track hairpin --param vehicle.mass_kg,mu --json",
            "torquelab sensitivity --track norisring --param mu --out runs/nori-sens.npz",
        ],
    )
    p.add_argument("--track", default="hairpin", metavar="NAME|FILE", help="track (default: %(default)s)")
    add_scenario_arguments(p)
    p.add_argument("--param", required=True, metavar="NAMES",
                   help="comma-separated parameter names, e.g. mass,mu,power,torque,h_cog")
    p.add_argument("--out", metavar="RUN.npz", type=cliutil.run_file_name,
                   help="save the solution with the sensitivity channels along s")
    cliutil.add_force_flag(p)
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


MOTOR_LIMIT_PARAMS = ("vehicle.motor_power_max_w", "vehicle.motor_torque_max_nm")
"""Parameters that enter the problem only through the motor limits (``--limits motors``)."""


def run(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    from core.study.sensitivity import parse_parameters
    from core.study.spec import StudyError

    try:
        names = parse_parameters(args.param)
    except StudyError as exc:
        args._parser.error(str(exc))  # exit 2, and the usage JSON line under --json (app.cli)
    from core.study.sensitivity import sensitivities
    from core.study.spec import ALIASES

    scenario = scenario_from_args(args)
    if scenario.objective != "time":
        args._parser.error("sensitivities are of the minimum time, and --time-s makes the run minimise energy at "
                           "that time instead; leave out --time-s (an energy budget, --energy-kwh, is fine)")
    cliutil.check_run_output(args._parser, args.out, force=args.force, out=out)  # before the solve
    out.info(f"solving {scenario.label()} ...")
    # SIGINT / SIGTERM set `cancel`: IPOPT stops at its next iteration; leaving the block raises
    # cliutil.Cancelled (exit 130 / 143, nothing saved)
    with cliutil.cancellable() as cancel:
        res = sensitivities(scenario, names, cancel=cancel)
    if res.status not in ("solved", "acceptable"):
        raise cliutil.CliError(f"{scenario.label()}: the solve ended {res.status}; no sensitivities", status=res.status)
    saved = None
    if args.out:
        traj = res.trajectory
        samples = {**traj.samples, "time_density_spm": res.time_density_spm, "d_time_d_mu_local": res.d_time_d_mu_local}
        from core.trajectory import Trajectory

        saved = str(Trajectory(samples=samples, scenario=traj.scenario, stats=traj.stats, label=traj.label).save(
            args.out, force=args.force))
    lines = [f"{scenario.label()}: {res.status}, T = {res.time_s:.4f} s (solve {res.solve_s:.1f} s, "
             f"per-node analysis {res.analysis_s:.3f} s)"]
    w = max(len(n) for n in names)
    # a motor rating under friction limits enters no row of the problem: its zero says nothing of the car
    unlimited = [n for n in names if scenario.limits == "friction" and ALIASES.get(n, n) in MOTOR_LIMIT_PARAMS]
    for n in names:
        v, unit = res.engineering[n]
        why = "   (no motor limits in this run: --limits motors)" if n in unlimited else ""
        lines.append(f"  {n.ljust(w)}  {v:+10.3f} {unit}   ({res.d_time_d_param[n]:+.4e} s per SI unit){why}")
    if saved:
        lines.append(f"saved {saved} (channels time_density_spm, d_time_d_mu_local)")
    fields = {**res.to_dict(), "label": scenario.label(), "params": names, "not_in_problem": unlimited}
    if saved:
        fields["out"] = saved
    out.result(fields, "\n".join(lines))
    return cliutil.EXIT_OK
