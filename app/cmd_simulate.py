"""``torquelab simulate``: a closed-loop manoeuvre (safety paper section 6, :mod:`core.closedloop`).

The plant (two-track model with wheel dynamics and motor limits) follows a track's centre line
under the sliding-mode motion controller and an online allocator. Prints the outcome (completed,
left the road, spun, ...), cone hits on the double lane change, tracking errors and friction
use; ``--out RUN.npz`` saves the :class:`~core.trajectory.Trajectory` (which ``torquelab record
--from`` turns into a Rerun file); ``--json`` ends stdout with one JSON object.

Exit status 0 only for a run that reached the end of the track without hitting a cone; a run that
left the road, spun, diverged, timed out or hit cones exits 1 with ``"ok": false``. A reference
the car cannot follow (faster than its top speed, or a point-mass profile planned beyond the
friction estimate; ``core.closedloop.check_reference``) is refused as a usage error (exit 2).

``--follow RUN.npz`` drives a minimum-time run instead (:mod:`core.control.follow`): its racing
line at ``--speed-scale`` times its speed, a flying lap on a closed track, reported with the
lap time and its gap to the optimum; the run's track, vehicle, powertrain, limits and friction
are the defaults (a ``4wim-2ws`` run is driven with the rear steers at zero, ``--powertrain``
overrides).
"""
from __future__ import annotations

import argparse
import math
import sys

from app import cliutil

ALLOCATORS = ("qp12", "qp6", "pinv-qp", "socp", "causal")
ACCEL_MAX_G_DEFAULT = 0.6
"""``--accel-max-g`` when not given, g: ``core.closedloop.ClosedLoopScenario.accel_max_g``'s default
(not imported here: it would load casadi before ``--help``)."""


def speed_scale(text: str) -> float:
    """argparse type: a speed scale in (0, 1.2]."""
    v = cliutil.positive_float(text)
    if v > 1.2:
        raise argparse.ArgumentTypeError(f"must be in (0, 1.2], got {text!r}")
    return v


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "simulate",
        help="simulate a closed-loop manoeuvre (sliding-mode controller + online allocator)",
        description=(
            "Closed-loop test of de Castro et al. (2014, safety paper section 6): the car follows the\n"
            "centre line of an open track (dlc: ISO 3888-1 double lane change, l90: 90-degree corner)\n"
            "under the sliding-mode speed controller, with the chosen allocator turning the demanded\n"
            "CoG force into wheel torques and steers. The road's friction may differ from the estimate."
        ),
        examples=[
            "torquelab simulate --track dlc --speed-kmh 80",
            "torquelab simulate --track dlc --speed-kmh 60 --mu 0.35 --mu-estimate 1.0 --json",
            "torquelab simulate --track l90 --speed-profile point-mass --speed-kmh 100 --allocator pinv-qp",
            "torquelab simulate --track dlc --feedforward-only --out runs/dlc_ff.npz",
            "torquelab simulate --plant rich --feedforward-only",
            "torquelab simulate --plant rich --mu 0.35 --mu-estimate 1.0 --controller driver-2ws",
            "torquelab simulate --plant rich --fault rl:lost@1.5 --fault-detect-s 0.05",
            "torquelab simulate --follow lap.npz --speed-scale 0.95 --allocator qp12 --json",
            "torquelab simulate --follow hairpin-optimal --speed-scale 0.9",
            "torquelab simulate --follow hairpin-optimal --speed-scale 0.9 --plant rich --rear-slip-rule linear",
        ],
    )
    p.add_argument("--track", metavar="NAME|FILE", help="open track (default: dlc, or the followed run's)")
    p.add_argument("--follow", metavar="RUN.npz|NAME",
                   help="drive a minimum-time run (a `torquelab solve --out` file or a bundled run such as "
                        "hairpin-optimal): its racing line, speed and side slip; a flying lap on a closed track")
    p.add_argument("--speed-scale", type=speed_scale, default=None, metavar="F",
                   help="with --follow: the run's speed times F, in (0, 1.2] (default: 1)")
    p.add_argument("--allocator", choices=ALLOCATORS,
                   help="online allocator of the sliding-mode controller (default: qp12)")
    p.add_argument("--speed-kmh", type=cliutil.positive_float, default=80.0, metavar="KMH",
                   help="constant speed, or the cap of the point-mass profile, km/h, at least 5 (default: %(default)s)")
    p.add_argument("--speed-profile", default="constant", choices=("constant", "point-mass"),
                   help="speed reference (default: %(default)s)")
    p.add_argument("--accel-max-g", type=cliutil.positive_float, default=None, metavar="G",
                   help=f"acceleration radius of the point-mass profile, g (default: {ACCEL_MAX_G_DEFAULT:g}; "
                        "only with --speed-profile point-mass)")
    p.add_argument("--mu", type=cliutil.friction_coefficient, metavar="MU",
                   help=f"true road friction, {cliutil.MU_HELP} (default: 1, or the followed run's)")
    p.add_argument("--mu-estimate", type=cliutil.friction_coefficient, metavar="MU",
                   help=f"the controller's friction estimate, {cliutil.MU_HELP} (default: the true value)")
    p.add_argument("--policy", choices=("zero-slip", "zero-yaw", "follow-beta"),
                   help="side-slip policy of the reference (default: zero-slip; with --follow: follow-beta, "
                        "the run's own side slip)")
    p.add_argument("--rear-slip-rule", choices=("tyre", "linear"), default="tyre",
                   help="following a 4wim-2ws run at --speed-scale F != 1: each rear tyre where it gives F^2 times the "
                        "optimum's force (tyre), or at F^2 times its slip angle (linear, a linear tyre's) "
                        "(default: %(default)s)")
    p.add_argument("--powertrain", choices=("4wim-4ws", "4wim-4ws-indep", "4wim-2ws"),
                   help="the car the allocator drives: four free steers (4wim-4ws, the safety paper's allocation) "
                        "or the rear steers fixed at zero (4wim-2ws) (default: 4wim-4ws, or the followed run's)")
    p.add_argument("--limits", choices=("motors", "friction"),
                   help="777 N m / 36 kW per motor, or tyres only (default: motors, or the followed run's)")
    p.add_argument("--vehicle", metavar="NAME|TOML", help="vehicle (default: safety2014, or the followed run's)")
    p.add_argument("--feedforward-only", action="store_true", help="no feedback: F* = F_r (paper Fig. 7)")
    p.add_argument("--plant", default="design", type=_plant_arg, metavar="design|rich|TOML",
                   help="plant: the controller's model (design), the richer B-class car (rich: suspension, tyre "
                        "relaxation, actuator lags, sensor delay/noise, other parameters) or a plant file "
                        "(default: %(default)s)")
    p.add_argument("--controller", default="sliding-mode", choices=("sliding-mode", "driver-2ws"),
                   help="4WIM+4WS sliding-mode controller, or front steer from a pure-pursuit driver with rear "
                        "steer zero and an equal torque split (paper Fig. 10a) (default: %(default)s)")
    p.add_argument("--fault", action="append", default=[], type=_fault_arg, metavar="WHEEL:KIND@T_S",
                   help="motor fault (repeatable): WHEEL fl|fr|rl|rr, KIND lost | derated:F | stuck:NM, at T_S seconds")
    p.add_argument("--fault-detect-s", type=_detect_arg, default=None, metavar="S|inf",
                   help="delay before the allocator is told of a fault; inf = never (default: 0.05, or 0 when "
                        "following a run solved with motor faults)")
    p.add_argument("--out", metavar="RUN.npz", type=cliutil.run_file_name,
                   help="save the trajectory: RUN.npz and its RUN.json sidecar (written as a pair)")
    cliutil.add_force_flag(p)
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


def _plant_arg(text: str) -> str:
    from core.plant import PlantError, load_plant

    try:
        load_plant(text)
    except PlantError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _fault_arg(text: str) -> str:
    from core.faults import FaultError, parse_fault

    try:
        return parse_fault(text).spec()
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _detect_arg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds (or inf): {text!r}") from None
    if math.isnan(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 seconds or inf, got {text!r}")
    return v


def run(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    from core.closedloop import (
        ClosedLoopLimitError,
        ClosedLoopScenario,
        FaultTimeError,
        check_reference,
        run_outcome,
        simulate,  # imports casadi
    )
    from core.control import ReferenceOptions
    from core.control.follow import load_run, scenario_defaults

    if args.controller == "driver-2ws":   # front steer from a pure-pursuit driver: no allocator, no F* to split
        given = [opt for opt, v in (("--allocator", args.allocator), ("--feedforward-only", args.feedforward_only),
                                    ("--powertrain", args.powertrain)) if v]
        if given:
            args._parser.error(f"{', '.join(given)}: the sliding-mode controller's option{'s' * (len(given) > 1)}; "
                               "--controller driver-2ws steers the front wheels itself with a fixed torque split")
    args.allocator = args.allocator or "qp12"
    if args.accel_max_g is not None and args.speed_profile != "point-mass":
        args._parser.error(f"--accel-max-g {args.accel_max_g:g}: the acceleration radius of the point-mass speed "
                           f"profile; the {args.speed_profile} profile has none (--speed-profile point-mass)")
    accel_max_g = ACCEL_MAX_G_DEFAULT if args.accel_max_g is None else args.accel_max_g
    run = None
    base = {"track": "dlc", "vehicle": "safety2014", "limits": "motors", "mu_true": 1.0}
    if args.follow:
        run = load_run(args.follow)
        base = scenario_defaults(run, args.follow)
    elif args.speed_scale is not None:  # an option that does not apply: a usage error, as --accel-max-g's
        args._parser.error(f"--speed-scale {args.speed_scale:g} needs --follow (a run whose speed it scales)")
    limits = args.limits or base["limits"]
    # a followed run solved with motor faults: its car has them from t = 0, known to the allocator
    # (core.control.follow.scenario_defaults); --fault adds faults of its own
    faults = (*base.get("faults", ()), *args.fault)
    detect_s = args.fault_detect_s if args.fault_detect_s is not None else base.get("fault_detect_s", 0.05)
    if faults and args.controller == "sliding-mode" and args.allocator == "causal":
        which = "--fault" if args.fault else f"--follow {args.follow} (solved with fault {', '.join(base['faults'])})"
        args._parser.error(f"{which}: the causal gamma rule has no way to redistribute around a faulty motor; "
                           "use --allocator qp12, qp6, pinv-qp or socp")
    derated = [f for f in faults if ":derated:" in f]
    if derated and limits != "motors":
        args._parser.error(f"--fault {derated[0]}: a derating scales the motor limits, and --limits {limits} has none; "
                           "use --limits motors")
    from core.faults import FaultError, FaultSchedule

    try:  # two faults on one wheel: a bad --fault, a usage error as in solve (was exit 1)
        FaultSchedule.parse(faults, detect_s)
    except FaultError as exc:
        args._parser.error(f"--fault: {exc}")
    mu = base["mu_true"] if args.mu is None else args.mu
    policy = args.policy or ("follow-beta" if args.follow else "zero-slip")
    scenario = ClosedLoopScenario(
        track=args.track or base["track"], allocator=args.allocator, speed_kmh=args.speed_kmh,
        speed_profile=args.speed_profile, accel_max_g=accel_max_g, mu_true=mu,
        mu_estimate=mu if args.mu_estimate is None else args.mu_estimate,
        vehicle=args.vehicle or base["vehicle"], limits=limits,
        feedback=not args.feedforward_only, reference=ReferenceOptions(policy=policy, rear_slip_rule=args.rear_slip_rule),
        plant=args.plant, controller=args.controller, faults=faults, fault_detect_s=detect_s,
        follow=args.follow, speed_scale=1.0 if args.speed_scale is None else args.speed_scale,
        powertrain=args.powertrain or base.get("powertrain", "4wim-4ws"),
    )
    cliutil.check_run_output(args._parser, args.out, force=args.force, out=out)
    try:
        if run is None:   # a followed run's profile is checked by simulate, once it is built
            check_reference(scenario)  # a speed or acceleration the car cannot follow: a usage error (2)
        with cliutil.progress(f"simulating {scenario.label()}", enabled=not args.json) as bar:
            traj = simulate(scenario, progress=bar, run=run)
    except ClosedLoopLimitError as exc:
        args._parser.error(str(exc))
    except FaultTimeError as exc:
        args._parser.error(f"--fault: {exc}")
    ex = traj.stats.extra
    from app.outcome import outcome_of

    # a double lane change that reached its end with cones hit is "cones_hit", as the study table
    # says (core.closedloop.run_outcome); the simulator's own word for it is "completed"
    kind = run_outcome(ex)
    message = outcome_of(traj).message if kind == "cones_hit" else traj.stats.message
    fields = {
        "status": traj.stats.status, "outcome": kind, "message": message, "label": traj.label,
        "manoeuvre_time_s": traj.duration_s, "wall_s": traj.stats.wall_s, "final_s_m": ex["final_s_m"],
        "cone_hits": ex.get("cone_hits"), "min_cone_margin_m": ex.get("min_cone_margin_m"),
        "min_road_margin_m": ex["min_road_margin_m"], "max_abs_n_m": ex["max_abs_n_m"],
        "max_abs_error": ex["max_abs_error"], "max_friction_use": ex["max_friction_use"],
        "mean_alloc_solve_us": 1e6 * ex["mean_alloc_solve_s"],
        "max_beta_deg": ex["max_beta_deg"], "max_yaw_rate_error_degps": ex["max_yaw_rate_error_degps"],
        "plant": ex["plant"], "controller": ex["controller"], "faults": ex["faults"],
        "powertrain": scenario.powertrain,
    }
    fol = ex.get("follow")
    if fol is not None:
        fields["follow"] = fol
        fields["max_path_error_m"] = fol["max_path_error_m"]
        fields["gap_s"] = fol["gap_s"]
    if args.out:
        fields["out"] = str(traj.save(args.out, force=args.force))
    # 'left_road in 5.96 s' read as a manoeuvre time: only a completed run has one, the others stopped then
    when = "in" if kind == "completed" else "at t ="
    text = (f"{traj.label}: {kind} {when} {traj.duration_s:.2f} s (simulated in {traj.stats.wall_s:.1f} s)\n"
            f"  path error max {ex['max_abs_n_m']:.2f} m, yaw-rate error max {ex['max_abs_error']['yaw_rate_radps']:.3f} rad/s, "
            f"friction use max {ex['max_friction_use']:.2f}")
    if fol is not None:
        text = (f"{traj.label}: {kind}" + (f" in {fol['time_s']:.2f} s" if fol["time_s"] is not None else "")
                + f" (simulated in {traj.stats.wall_s:.1f} s)\n  optimum {fol['optimum_time_s']:.2f} s"
                + (f", gap {fol['gap_s']:+.2f} s ({fol['gap_pct']:+.1f} %; {fol['gap_to_scaled_pct']:+.1f} % against "
                   f"the optimum / {fol['speed_scale']:g})" if fol["gap_s"] is not None
                   else f" over the {fol['distance_m']:.1f} m of the line driven, no gap ({traj.stats.message})")
                + f"\n  path error max {fol['max_path_error_m']:.2f} m (RMS {fol['rms_path_error_m']:.3f} m), "
                f"friction use max {ex['max_friction_use']:.2f}")
    if ex.get("cone_hits") is not None:
        text += f"\n  cones hit: {ex['cone_hits']} (margin {ex['min_cone_margin_m']:+.2f} m)"
    if "out" in fields:
        text += f"\nsaved {fields['out']}"
    failure = None
    if ex["outcome"] != "completed":
        failure = f"{traj.label}: {traj.stats.message}"
    elif ex.get("cone_hits"):
        failure = (f"{traj.label}: {ex['cone_hits']} cones hit or passed on the wrong side "
                   f"(cone margin {ex['min_cone_margin_m']:+.2f} m)")
    if failure is not None:
        if args.json:
            cliutil.emit_json({"ok": False, "error": failure, **fields})
        else:
            print(text, flush=True)
        print(f"{cliutil.PROG}: error: {failure}", file=sys.stderr)
        return cliutil.EXIT_FAILURE
    out.result(fields, text=text)
    return cliutil.EXIT_OK
