"""``torquelab solve``: solve a minimum-time manoeuvre or lap (``core.mintime``).

Prints the manoeuvre time and the solver's figures; ``--out RUN.npz`` saves the
:class:`~core.trajectory.Trajectory` (npz + json sidecar); ``--json`` ends stdout with one
JSON object (``status``, ``manoeuvre_time_s``, ``solve_wall_s``, ``iterations``,
``n_variables``, ...). Results are cached by scenario hash in ``$TORQUELAB_CACHE`` (default
``~/.cache/torquelab``); ``--no-cache`` always solves. Ctrl-C cancels the solve cleanly (exit 130).
"""
from __future__ import annotations

import argparse
import sys
import time

from app import cliutil

POWERTRAINS = ("4wim-2ws", "4wim-4ws", "axle-diff")


V0_DEFAULT_KMH = 100.0
"""Speed at the start of an open manoeuvre when ``--v0-kmh`` is not given, km/h (Section 5.1)."""
V0_RANGE_KMH = (3.6, 500.0)
"""The speeds ``--v0-kmh`` takes, km/h: :data:`core.params.V0_RANGE_KMH` (a copy, as this
module does not import casadi; tests/test_mintime_cli.py holds them equal)."""


def v0_speed(text: str) -> float:
    """argparse type: a start speed in km/h within :data:`V0_RANGE_KMH`. A speed out of the range is
    a usage error, like a negative one (1000 was refused by the scenario, as a failed run, exit 1)."""
    return cliutil.float_in(text, *V0_RANGE_KMH, unit="km/h")


def _v0(text: str) -> float | str:
    """argparse type for --v0-kmh: :func:`v0_speed`, or ``free`` (kept as the word: the option's
    default is ``None``, so that a value given on a closed lap, which has no start, is refused)."""
    if text.strip().lower() == "free":
        return "free"
    return cliutil.float_in(text, *V0_RANGE_KMH, unit="km/h", alternative="'free'")


def v0_from_args(args: argparse.Namespace) -> float | None:
    """The scenario's ``v0_kmh`` from ``--v0-kmh``: the default when not given, ``None`` for ``free``."""
    v0 = getattr(args, "v0_kmh", None)
    return V0_DEFAULT_KMH if v0 is None else None if v0 == "free" else float(v0)


def refuse_v0_on_lap(args: argparse.Namespace, closed: bool) -> None:
    """A usage error (exit 2) when ``--v0-kmh`` was given for a periodic lap, which has no start
    speed (it was ignored without a word)."""
    if closed and getattr(args, "v0_kmh", None) is not None and getattr(args, "_parser", None) is not None:
        args._parser.error(f"--v0-kmh {args.v0_kmh}: a closed lap is periodic and has no start speed "
                           "(--open solves the track as an open manoeuvre from that speed)")


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "solve",
        help="solve a minimum-time manoeuvre or lap (two-track model, CasADi + IPOPT)",
        description=(
            "Solve the minimum-time problem of de Castro et al. (2014) on a track: an open manoeuvre\n"
            "from a given speed to the end of the road, or a periodic lap on a closed track.\n"
            "Tracks: hairpin, corner-90/130/180, l90, dlc, norisring, monaco, monaco-last900, the other\n"
            "bundled circuits, or a .csv (TUM format) / .geojson file."
        ),
        examples=[
            "torquelab solve --track hairpin",
            "torquelab solve --track hairpin --allocation causal --limits motors --json",
            "torquelab solve --track norisring --ds 3 --out runs/norisring.npz",
            "torquelab solve --track corner-130 --powertrain axle-diff --scheme trapezoidal --ds 2.5",
            "torquelab solve --track monaco-last900 --ds 2.5 --v0-kmh free --run-in-m 350",
            "torquelab solve --track norisring --ds 3 --limits motors --energy --json      # energy used",
            "torquelab solve --track norisring --ds 3 --limits motors --energy-kwh 1.2     # energy budget",
            "torquelab solve --track hairpin --limits motors --time-s 9.5                  # least energy",
        ],
    )
    p.add_argument("--track", required=True, metavar="NAME|FILE", help="track name or file (.csv, .geojson)")
    add_scenario_arguments(p)
    p.add_argument("--warm-start", metavar="RUN.npz", help="start from an earlier solution")
    p.add_argument("--max-wall-s", type=cliutil.positive_float, metavar="S", help="wall-time limit of the solve")
    p.add_argument("--out", metavar="RUN.npz", type=cliutil.run_file_name,
                   help="save the trajectory: RUN.npz and its RUN.json sidecar (written as a pair)")
    cliutil.add_force_flag(p)
    p.add_argument("--no-cache", action="store_true", help="solve even if a cached result exists, cache nothing")
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


SCENARIO_DESTS = ("powertrain", "allocation", "ds_m", "scheme", "v0_kmh", "limits", "vehicle", "mu", "closed",
                  "run_in_m", "energy", "energy_kwh", "time_s")
"""Destinations of the options :func:`add_scenario_arguments` adds (all but ``--track``)."""


def add_scenario_arguments(parser) -> None:
    """Add the options of a :class:`core.mintime.Scenario` (all but ``--track``) to a parser or group.

    Shared by ``torquelab solve`` and ``torquelab record`` so both spell and check them alike;
    :func:`scenario_from_args` turns the parsed values into the scenario.
    """
    parser.add_argument("--powertrain", default="4wim-2ws", choices=POWERTRAINS,
                        help="powertrain (default: %(default)s)")
    parser.add_argument("--allocation", default="optimal", choices=("optimal", "causal"),
                        help="torque allocation: free torques, or the causal gamma rule (default: %(default)s)")
    parser.add_argument("--ds", "--ds-m", dest="ds_m", type=cliutil.positive_float, default=5.0, metavar="M",
                        help="step along the centre line, m (default: %(default)s)")
    parser.add_argument("--scheme", default="euler", choices=("euler", "trapezoidal"),
                        help="transcription: forward Euler (the paper) or trapezoidal (default: %(default)s)")
    parser.add_argument("--v0-kmh", type=_v0, default=None, metavar="KMH",
                        help=f"speed at the start of an open manoeuvre, {V0_RANGE_KMH[0]:g}-{V0_RANGE_KMH[1]:g} km/h, "
                             f"or 'free' (default: {V0_DEFAULT_KMH:g}; refused for a closed lap)")
    parser.add_argument("--limits", default="friction", choices=("friction", "motors"),
                        help="tyres only, or 777 N m / 36 kW per motor too; with the energy model the battery's power "
                             "limits apply as well (default: %(default)s)")
    parser.add_argument("--vehicle", default="mintime2014", metavar="NAME|TOML",
                        help="vehicle preset or TOML file (default: %(default)s)")
    parser.add_argument("--mu", type=cliutil.friction_coefficient, metavar="MU",
                        help=f"peak friction coefficient, {cliutil.MU_HELP} (default: the vehicle's)")
    lap = parser.add_mutually_exclusive_group()
    lap.add_argument("--closed", dest="closed", action="store_const", const=True,
                     help="periodic lap (default for closed tracks)")
    lap.add_argument("--open", dest="closed", action="store_const", const=False,
                     help="open manoeuvre on a closed track (start at s = 0, end at the line)")
    parser.add_argument("--run-in-m", type=cliutil.nonnegative_float, default=0.0, metavar="M",
                        help="solved but untimed road before a segment (monaco-last900), m (default: 0)")
    # -- energy (core.energy; docs/energy.md) --
    parser.add_argument("--energy", action="store_true",
                        help="with the vehicle's energy model (losses, regeneration, battery): report the energy used")
    en = parser.add_mutually_exclusive_group()
    en.add_argument("--energy-kwh", type=cliutil.positive_float, metavar="E",
                    help="minimum time using at most E kWh net from the battery (per lap or manoeuvre)")
    en.add_argument("--time-s", type=cliutil.positive_float, metavar="T",
                    help="minimum battery energy within a manoeuvre time of at most T s")
    # -- motor faults (core.faults) --
    parser.add_argument("--fault", action="append", default=[], type=_mintime_fault, metavar="WHEEL:KIND",
                        help="motor fault for the whole run (repeatable): WHEEL fl|fr|rl|rr, KIND lost | derated:F "
                             "(needs --limits motors and the optimal allocation)")


def _mintime_fault(text: str) -> str:
    from core.faults import FaultError, parse_fault

    try:
        f = parse_fault(text, need_time=False)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if f.kind == "stuck":
        raise argparse.ArgumentTypeError("a stuck motor is a closed-loop fault (torquelab simulate --fault); use lost or derated:F")
    return f.spec(with_time=False)


def scenario_from_args(args: argparse.Namespace):
    """The :class:`core.mintime.Scenario` the options of :func:`add_scenario_arguments` and ``--track`` describe."""
    from core import mintime  # imports casadi

    try:
        sc = mintime.Scenario(
            track=args.track, vehicle=args.vehicle, powertrain=args.powertrain, allocation=args.allocation,
            limits=args.limits, ds_m=args.ds_m, scheme=args.scheme, v0_kmh=v0_from_args(args), mu=args.mu,
            closed=args.closed, run_in_m=args.run_in_m, energy=bool(getattr(args, "energy", False)),
            energy_kwh=getattr(args, "energy_kwh", None), time_s=getattr(args, "time_s", None),
            faults=tuple(getattr(args, "fault", ()) or ()),
        )
    except mintime.MinTimeError as exc:
        if str(exc).startswith("fault:") and getattr(args, "_parser", None) is not None:
            args._parser.error(f"--{exc}")      # a usage error: exit 2
        raise
    if getattr(args, "v0_kmh", None) is not None:  # (loads the track: a bad one fails here, as it would below)
        refuse_v0_on_lap(args, sc.is_closed())
    return sc


def _road(scenario: dict) -> object:
    """What identifies the road of a run's scenario: the track (a name, or a file's content digest,
    so the same file under another path is the same road) and the solved run-in before it."""
    files = scenario.get("file_sha256") if isinstance(scenario.get("file_sha256"), dict) else {}
    track = ("file", files["track"]) if files.get("track") else scenario.get("track")
    return (track, float(scenario.get("run_in_m") or 0.0))


def different_road(run_scenario: dict, scenario: dict) -> str | None:
    """Why a saved run is not from the road of ``scenario`` (None: the same road, or unknown)."""
    if not isinstance(run_scenario, dict) or run_scenario.get("track") is None:
        return None
    try:
        mine, theirs = _road(scenario), _road(run_scenario)
    except (TypeError, ValueError):
        return "its scenario does not say which road it is on in a readable way"
    if mine[0] != theirs[0]:
        return f"the run is on {_track_label(run_scenario.get('track'))}, not {_track_label(scenario.get('track'))}"
    if mine[1] != theirs[1]:
        return f"the run has a {theirs[1]:g} m run-in, not {mine[1]:g} m"
    return None


def _track_label(track: object) -> str:
    if isinstance(track, dict):
        return str(track.get("name", "a generated track"))
    return str(track)


def run(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    from core import mintime  # imports casadi
    from core.trajectory import Trajectory

    scenario = scenario_from_args(args)
    cliutil.check_run_output(args._parser, args.out, force=args.force, out=out)
    warm = Trajectory.load(args.warm_start) if args.warm_start else None
    if warm is not None:
        reason = different_road(warm.scenario, scenario.to_dict())
        if reason:
            raise cliutil.CliError(f"--warm-start {args.warm_start}: {reason}; a warm start must come from the same road")
    prob = mintime.MinTimeProblem(scenario)  # bad input fails here, before any solve
    hit = None if args.no_cache else mintime.load_cached(scenario)  # a bad entry is no hit: re-solved
    cached = hit is not None
    t0 = time.monotonic()
    # SIGINT / SIGTERM set `cancel` (IPOPT stops at its next iteration); leaving the block then
    # raises cliutil.Cancelled, so nothing is saved (exit 130 / 143, app.cli.main)
    with cliutil.cancellable() as cancel, cliutil.progress(f"solving {scenario.label()}", enabled=not args.json) as bar:
        if hit is not None:
            traj = hit
        elif args.no_cache:
            traj = prob.solve(progress=bar, cancel=cancel, warm_start=warm, max_wall_s=args.max_wall_s)
        else:
            traj = mintime.solve(scenario, progress=bar, cancel=cancel, warm_start=warm, max_wall_s=args.max_wall_s)
    st = traj.stats
    fields = {
        "status": st.status, "message": st.message, "label": traj.label, "track": scenario.track_name,
        "manoeuvre_time_s": traj.duration_s, "solve_wall_s": st.wall_s, "elapsed_s": time.monotonic() - t0,
        "iterations": st.iterations, "n_variables": st.n_variables, "n_constraints": st.n_constraints,
        "n_steps": st.extra.get("n_steps"), "ds_m": st.extra.get("ds_m"), "closed": st.extra.get("closed"),
        "cached": cached, "max_friction_use": st.extra.get("max_friction_use"),
    }
    # starts the wall-time limit stopped (a solved result may come from an earlier start: a causal
    # solve's from-optimal run, say, while its point-mass start was cut off)
    stopped = [a["label"] for a in st.extra.get("attempts", []) if a.get("status") == "timeout"]
    fields["starts_stopped_by_wall_limit"] = stopped
    if scenario.energy_active:  # net battery energy, regenerated energy and losses of the run
        fields.update({k: st.extra.get(k) for k in ("energy_kwh", "regen_kwh", "losses_kwh", "traction_kwh", "brake_kwh")})
        fields.update(energy_budget_kwh=scenario.energy_kwh, time_bound_s=scenario.time_s)
    if args.out and st.status in mintime.OK_STATUSES:
        fields["out"] = str(traj.save(args.out, force=args.force))
    if st.status not in mintime.OK_STATUSES:
        msg = f"solve of {scenario.label()} ended {st.status}: {st.message or 'no message'}"
        if args.json:
            cliutil.emit_json({"ok": False, "error": msg, **fields})
        print(f"{cliutil.PROG}: error: {msg}", file=sys.stderr)
        return cliutil.EXIT_INTERRUPTED if st.status == "cancelled" else cliutil.EXIT_FAILURE
    text = (f"{scenario.label()}: {traj.duration_s:.3f} s ({st.status}{', cached' if cached else ''}; "
            f"{st.iterations} iterations, {st.wall_s:.2f} s, {st.n_variables} variables)")
    if scenario.energy_active and fields.get("energy_kwh") is not None:
        text += (f"\nenergy {fields['energy_kwh']:.4f} kWh net from the battery (regenerated {fields['regen_kwh']:.4f}, "
                 f"losses {fields['losses_kwh']:.4f} kWh)")
    if stopped:
        text += (f"\nthe wall-time limit stopped {len(stopped)} of the solver's starts ({', '.join(stopped)}): "
                 "the result is the best of the others; a longer --max-wall-s may find a faster one")
    if "out" in fields:
        text += f"\nsaved {fields['out']}"
    out.result(fields, text=text)
    return cliutil.EXIT_OK
