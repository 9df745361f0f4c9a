"""``torquelab record``: write a run to a Rerun recording, or stream it to a Rerun viewer.

Two sources: ``--from RUN.npz`` converts a saved :class:`~core.trajectory.Trajectory`;
``--track NAME`` (without ``--from``) solves the minimum-time manoeuvre first
(``core.mintime``). Three destinations: ``-o FILE.rrd`` (headless, atomic write),
``--spawn`` (start a local viewer) and ``--connect [URL]`` (a running viewer).
"""
from __future__ import annotations

import argparse

from app import cliutil, cmd_solve

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
_SOLVE_OPTIONS = (*cmd_solve.SCENARIO_DESTS, "no_cache", "save", "force")


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "record",
        help="write a run to a Rerun .rrd file or stream it to a Rerun viewer",
        description=(
            "Record a run for the Rerun viewer: the track, the racing line coloured by speed, the car\n"
            "with per-wheel friction circles and force arrows, and plots of speed, torques, friction\n"
            "use, allocation ratios and steer (and, for a run of the energy model, its energy along the\n"
            "run, per wheel and in total, and the battery's state of energy), on a `time` and a\n"
            "`distance` timeline.\n"
            "The run is either a saved trajectory (--from) or solved here (--track ...)."
        ),
        examples=[
            "torquelab record --from runs/hairpin.npz -o hairpin.rrd",
            "torquelab record --from runs/hairpin.npz --track hairpin -o hairpin.rrd --json",
            "torquelab record --track hairpin --powertrain 4wim-2ws --allocation optimal -o hairpin.rrd",
            "torquelab record --from runs/hairpin.npz --spawn",
            f"torquelab record --from runs/hairpin.npz --connect {DEFAULT_CONNECT_URL}",
            "rerun hairpin.rrd    # open the file in the viewer",
        ],
    )
    src = p.add_argument_group("source: a saved run, or a scenario to solve (core.mintime.Scenario)")
    src.add_argument("--from", dest="from_path", metavar="RUN.npz",
                     help="a saved trajectory (core.trajectory.Trajectory.save) to convert")
    src.add_argument("--track", metavar="NAME",
                     help="track to solve on; with --from, the track to draw (default: the run's own, if it loads)")
    cmd_solve.add_scenario_arguments(src)
    src.add_argument("--no-cache", action="store_true", help="solve even if a cached result exists")
    src.add_argument("--save", metavar="RUN.npz", type=cliutil.run_file_name,
                     help="also save the solved trajectory: RUN.npz and its RUN.json sidecar")
    cliutil.add_force_flag(src)
    dst = p.add_argument_group("destination (exactly one)")
    dst_x = dst.add_mutually_exclusive_group(required=True)
    dst_x.add_argument("-o", "--output", metavar="FILE.rrd", help="write a recording file (no viewer needed)")
    dst_x.add_argument("--spawn", action="store_true", help="start a local Rerun viewer and stream to it")
    dst_x.add_argument("--connect", nargs="?", const=DEFAULT_CONNECT_URL, metavar="URL",
                       help=f"stream to a running viewer (default URL: {DEFAULT_CONNECT_URL})")
    look = p.add_argument_group("appearance")
    look.add_argument("--force-scale", type=cliutil.positive_float, metavar="M_PER_N",
                      help="metres of arrow per newton (default: a static wheel load draws a 0.6 m circle)")
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


def run(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    parser: argparse.ArgumentParser = args._parser
    if not args.from_path and not args.track:
        parser.error("give --from RUN.npz (convert a saved run) or --track NAME (solve, then record)")
    if args.from_path:
        solve_only = [f"--{name.replace('_', '-')}" for name in _SOLVE_OPTIONS
                      if getattr(args, name) != parser.get_default(name)]
        if solve_only:
            parser.error(f"{', '.join(solve_only)}: only for a solve (--track without --from)")

    from app import recording  # imports rerun
    from app.outcome import outcome_of
    from core.trajectory import Trajectory

    if args.output is not None:  # a bad name is a usage error (exit 2), before a long solve
        if not str(args.output).strip():
            parser.error("-o/--output: the recording file name is empty")
        try:
            recording.check_output_path(args.output)
        except recording.RecordingError as exc:
            parser.error(f"-o/--output: {exc}")
    cliutil.check_run_output(parser, args.save, force=args.force, out=out, option="--save")
    if args.from_path:
        traj = Trajectory.load(args.from_path)
        track = _track_for(traj, args.track, out)
        source = str(args.from_path)
    else:
        traj, track = _solve(args, out)
        source = f"solve on {args.track}"

    opts = dict(track=track, force_scale_m_per_n=args.force_scale)
    fields = {
        "source": source,
        "label": traj.label,
        "samples": traj.n_samples,
        "duration_s": traj.duration_s,
        "distance_m": float(traj["s_m"][-1] - traj["s_m"][0]),
        "track_drawn": track is not None,
        "status": traj.stats.status,
    }
    ex = traj.stats.extra if isinstance(traj.stats.extra, dict) else {}
    # a run of the energy model: the account `torquelab solve --json` gives
    fields.update({k: ex[k] for k in ("energy_kwh", "regen_kwh", "losses_kwh", "traction_kwh", "brake_kwh") if k in ex})
    o = outcome_of(traj)
    fields["outcome"] = o.kind   # completed, spun, left_road, failed (a dlc with cones hit), cancelled
    # a run that did not complete is recorded, but its time is no manoeuvre time
    why = "" if o.completed else f"; {o.badge} (status {traj.stats.status}): not a completed run"
    if args.output:
        with cliutil.progress("recording", enabled=not args.json) as bar:
            path = recording.record_trajectory(traj, args.output, progress=bar, **opts)
        size = path.stat().st_size
        out.result({**fields, "path": str(path), "bytes": size},
                   text=f"wrote {path} ({traj.n_samples} samples, {traj.duration_s:.3f} s, {size / 1024:.0f} KiB{why})")
    else:
        rec = recording.stream_trajectory(traj, spawn=args.spawn, connect_url=args.connect, **opts)
        target = "a new Rerun viewer" if args.spawn else args.connect
        rec.disconnect()
        out.result({**fields, "streamed_to": "spawn" if args.spawn else args.connect},
                   text=f"streamed {traj.n_samples} samples ({traj.duration_s:.3f} s{why}) to {target}")
    return cliutil.EXIT_OK


def _track_name(scenario: dict) -> str | None:
    t = scenario.get("track") if isinstance(scenario, dict) else None
    if isinstance(t, str):
        return t
    if isinstance(t, dict):
        for key in ("name", "id", "source"):
            if isinstance(t.get(key), str):
                return t[key]
    return None


def _track_for(traj, explicit: str | None, out: cliutil.Output):
    """The track to draw with a converted run: the one asked for, else the run's own if it loads."""
    own = _track_name(traj.scenario)
    if explicit and own and not _same_track(explicit, own):
        raise cliutil.CliError(f"--track {explicit}: the run is on {own}; it would be drawn on the wrong road "
                               f"(leave --track out to draw its own)")
    name = explicit or own
    if not name:
        return None
    from core.track import load_track

    try:
        return load_track(name)
    except ValueError as exc:
        if explicit:
            raise
        out.warn(f"track {name!r} of the run not drawn ({cliutil.error_message(exc)})")
        return None


def _same_track(a: str, b: str) -> bool:
    """Two track names, or two track files with the same content."""
    if a == b:
        return True
    import hashlib
    from pathlib import Path

    try:
        pa, pb = Path(a), Path(b)
        if pa.is_file() and pb.is_file():
            return hashlib.sha256(pa.read_bytes()).digest() == hashlib.sha256(pb.read_bytes()).digest()
    except OSError:
        pass
    return False


def _solve(args: argparse.Namespace, out: cliutil.Output):
    """Solve the minimum-time manoeuvre the options describe; return (trajectory, track)."""
    from core import mintime  # imports casadi

    scenario = cmd_solve.scenario_from_args(args)
    track = scenario.track_obj()
    with cliutil.cancellable() as cancel, cliutil.progress(f"solving {scenario.label()}", enabled=not args.json) as bar:
        traj = mintime.solve(scenario, progress=bar, cancel=cancel, cache=not args.no_cache)
    if traj.stats.status not in mintime.OK_STATUSES:
        raise cliutil.CliError(f"solve of {scenario.label()} ended {traj.stats.status}: "
                               f"{traj.stats.message or 'no message'}", status=traj.stats.status)
    out.info(f"solved {scenario.label()}: {traj.duration_s:.3f} s "
             f"({traj.stats.status}, {traj.stats.iterations} iterations, {traj.stats.wall_s:.1f} s)")
    if args.save:
        out.info(f"saved {traj.save(args.save, force=args.force)}")
    return traj, track
