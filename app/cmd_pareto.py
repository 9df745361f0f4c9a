"""``torquelab pareto``: the time-energy Pareto front of a manoeuvre or lap (:mod:`core.study.pareto`).

Epsilon-constraint method: the minimum-time run, the least energy within ``--slow-factor`` times
its time, and ``--points`` budgets between, each a minimum-time solve warm-started from its
neighbour; one front per configuration (``--fronts``: optimal and causal allocation, axle motors
with open differentials) on one plotly chart (``--html``); ``--save-runs DIR`` keeps every run
(``torquelab serve --example DIR`` shows them, with the front in the Plots tab). ``--json`` ends stdout with one JSON
object holding every front's points. Exit 1 if any front has no solved point beyond its first.
``--check`` / ``--no-check``: also solve each budget from the scenario's own default starts and
keep the faster run (default: on for the causal and axle-diff fronts, off for optimal;
core.study.pareto.check_by_default).
"""
from __future__ import annotations

import argparse
import re
import sys

from app import cliutil
from app.cmd_solve import V0_DEFAULT_KMH, V0_RANGE_KMH, refuse_v0_on_lap, v0_from_args, v0_speed

FRONT_NAMES = ("optimal", "causal", "axle-diff")


def _fronts(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in FRONT_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown front {bad[0] if bad else text!r}; choose from {', '.join(FRONT_NAMES)}")
    twice = [n for i, n in enumerate(names) if n in names[:i]]
    if twice:  # the same front solved twice, its runs saved over each other
        raise argparse.ArgumentTypeError(f"front {twice[0]!r} named twice")
    return names


def _points(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [2, 50], got {text!r}") from None
    if not 2 <= n <= 50:
        raise argparse.ArgumentTypeError(f"must be in [2, 50], got {text!r}")
    return n


def _slow(text: str) -> float:
    v = cliutil.positive_float(text)
    if not 1.0 < v <= 5.0:
        raise argparse.ArgumentTypeError(f"must be in (1, 5], got {text!r}")
    return v


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "pareto",
        help="time against energy: the Pareto front of a manoeuvre or lap (energy model)",
        description=(
            "Minimum time subject to a range of energy budgets (epsilon-constraint method), from the\n"
            "unconstrained minimum-time run down to the least energy within --slow-factor times its time;\n"
            "optimal and causal allocation and axle motors on one chart. Needs a vehicle with [energy]."
        ),
        examples=[
            "torquelab pareto --track hairpin --points 6 --html hairpin-front.html",
            "torquelab pareto --track norisring --ds 5 --points 10 --fronts optimal,axle-diff --json",
        ],
    )
    p.add_argument("--track", required=True, metavar="NAME|FILE", help="track name or file (.csv, .geojson)")
    p.add_argument("--points", type=_points, default=10, metavar="N", help="points per front, both ends included (default: 10)")
    p.add_argument("--fronts", type=_fronts, default=FRONT_NAMES, metavar="LIST",
                   help="comma-separated: optimal, causal, axle-diff (default: all three)")
    p.add_argument("--slow-factor", type=_slow, default=1.3, metavar="F",
                   help="slow end: least energy within F x the minimum time (default: 1.3)")
    p.add_argument("--ds", "--ds-m", dest="ds_m", type=cliutil.positive_float, default=5.0, metavar="M",
                   help="step along the centre line, m (default: %(default)s)")
    p.add_argument("--scheme", default="euler", choices=("euler", "trapezoidal"), help="transcription (default: euler)")
    p.add_argument("--limits", default="motors", choices=("friction", "motors"), help="limit set (default: motors)")
    p.add_argument("--vehicle", default="mintime2014", metavar="NAME|TOML", help="vehicle preset or TOML (default: %(default)s)")
    p.add_argument("--v0-kmh", type=v0_speed, default=None, metavar="KMH",
                   help=f"speed at the start of an open manoeuvre, {V0_RANGE_KMH[0]:g}-{V0_RANGE_KMH[1]:g} km/h "
                        f"(default: {V0_DEFAULT_KMH:g}; refused for a closed lap)")
    p.add_argument("--check", action=argparse.BooleanOptionalAction, default=None,
                   help="also solve each budget from the scenario's own default starts (a plain `torquelab solve`) "
                        "and keep the faster run, the next point's start: the warm-started chain finds local "
                        "optima (default: on for causal and axle-diff, whose chains were up to 40 and 8 ms slower "
                        "than plain solves on the hairpin, off for optimal; one more solve per budget: hairpin at "
                        "5 m, 4 points 4.7 -> 11.0 s causal, 2.7 -> 4.0 s axle-diff, 2.6 -> 3.8 s optimal; "
                        "10 points 6.1 -> 23.2 s, 3.7 -> 8.3 s, 3.7 -> 8.0 s; one-off probes, 2026-12-24, 2 shared cores)")
    p.add_argument("--max-wall-s", type=cliutil.positive_float, metavar="S", help="wall-time limit per front")
    p.add_argument("--html", metavar="FILE.html", help="write the front chart (self-contained HTML)")
    p.add_argument("--save-runs", metavar="DIR",
                   help="save every run of the fronts in DIR (FRONT-NN.npz + .json; `torquelab serve --example DIR` "
                        "shows them with their front); an earlier front's runs there are removed at the start, a "
                        "directory holding other files is refused")
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


def run(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    if args.html is not None and not str(args.html).lower().endswith(".html"):
        args._parser.error(f"--html must name a .html file, got {args.html!r}")  # exit 2 (+ the JSON line)
    if args.html is not None:  # checked before the fronts are solved, not when the chart is written after them
        from pathlib import Path

        html = Path(args.html)
        anc = html.parent
        while not anc.exists() and anc != anc.parent:  # the missing folders are created
            anc = anc.parent
        if html.exists() and not html.is_file():
            args._parser.error(f"--html {args.html!r}: is a {'directory' if html.is_dir() else 'special file'}, "
                               "not a place for the chart")
        if not anc.is_dir():
            args._parser.error(f"--html {args.html!r}: {anc} is a file, not a folder")
    from core import mintime
    from core.study.pareto import pareto_fronts

    base = mintime.Scenario(track=args.track, vehicle=args.vehicle, limits=args.limits, ds_m=args.ds_m,
                            scheme=args.scheme, v0_kmh=v0_from_args(args), energy=True)
    grid = mintime.MinTimeProblem(base).grid  # bad input (track, vehicle without [energy]) fails here
    closed = grid.closed
    refuse_v0_on_lap(args, closed)
    save = staging = None
    if args.save_runs is not None:
        import tempfile
        from pathlib import Path

        from core.trajectory import TEMP_NAME_CHARS

        save_dir = Path(args.save_runs)
        if save_dir.exists() and not save_dir.is_dir():
            args._parser.error(f"--save-runs must name a directory, got {args.save_runs!r}")
        earlier = _earlier_runs(save_dir, args._parser)
        save_dir.parent.mkdir(parents=True, exist_ok=True)
        # the runs go to a directory beside DIR and move into it once every front is done: a
        # signal or an error on the way leaves DIR as it was (an earlier front whole, no half front)
        staging = Path(tempfile.mkdtemp(prefix=f".{save_dir.name[:TEMP_NAME_CHARS]}.", suffix=".tmp",
                                        dir=save_dir.parent))

        def save(front: str, index: int, traj) -> None:
            traj.save(staging / f"{front}-{index:02d}.npz")

    try:
        # SIGINT / SIGTERM set `cancel`: the running solve stops at its next IPOPT iteration, no run is
        # saved after it; leaving the block raises cliutil.Cancelled (exit 130 / 143, app.cli.main)
        with cliutil.cancellable() as cancel, cliutil.progress(f"pareto {base.track_name}", enabled=not args.json) as bar:
            fronts = pareto_fronts(base, names=args.fronts, n_points=args.points, slow_factor=args.slow_factor,
                                   progress=bar, max_wall_s=args.max_wall_s, on_run=save, cancel=cancel,
                                   check=args.check)
        if staging is not None:
            with cliutil.cancellable(polls=True):  # a signal now: the moves finish first (milliseconds)
                _install_runs(staging, save_dir, earlier, out)
    finally:
        if staging is not None:
            import shutil

            shutil.rmtree(staging, ignore_errors=True)
    data = [f.to_dict() for f in fronts]
    # ds_m: the grid's step, as `solve --json` reports it (the road's length over a whole number of
    # steps: 4.993 m for --ds 5 on the hairpin); ds_requested_m: the option
    fields = {"track": base.track_name, "ds_m": grid.ds_m, "ds_requested_m": args.ds_m, "limits": args.limits, "fronts": data,
              "total_wall_s": sum(f.wall_s for f in fronts)}
    if args.html:
        from app.energy_plots import write_pareto_html

        fields["html"] = str(write_pareto_html(data, args.html, title=pareto_title(args, base.track_name, closed, grid.ds_m),
                                               y_title="lap time (s)" if closed else "manoeuvre time (s)"))
    failed = [f for f in fronts if len(f.solved) < 2]
    lines = []
    for f in fronts:
        lines.append(front_line(f, args.max_wall_s))
        lines.append(f"  {_check_text(f)}")
    if "html" in fields:
        lines.append(f"saved {fields['html']}")
    if args.save_runs is not None:
        fields["runs_dir"] = str(args.save_runs)
        lines.append(f"runs saved in {args.save_runs} (torquelab serve --example {args.save_runs})")
    if failed:
        msg = "no front for " + "; ".join(f"{f.name} ({failure_reason(f)})" for f in failed)
        if args.json:
            cliutil.emit_json({"ok": False, "error": msg, **fields})
        print("\n".join(lines), file=sys.stderr)
        print(f"{cliutil.PROG}: error: {msg}", file=sys.stderr)
        return cliutil.EXIT_FAILURE
    out.result(fields, text="\n".join(lines))
    return cliutil.EXIT_OK


def pareto_title(args: argparse.Namespace, track: str, closed: bool, ds_m: float | None = None) -> str:
    """The chart's title: what is plotted and of which scenario (the track alone did not say the
    step, the limits, the entry speed or the vehicle the fronts are of); ``ds_m`` is the grid's
    step (default: the requested one)."""
    ds_m = args.ds_m if ds_m is None else ds_m
    what = "Minimum lap time" if closed else "Minimum manoeuvre time"
    start = "closed lap" if closed else f"{v0_from_args(args):g} km/h at the start"
    return (f"{what} against net battery energy: {track}, {ds_m:.4g} m {args.scheme} steps, "
            f"{ {'motors': 'motor limits'}.get(args.limits, f'{args.limits} limits')}, "
            f"{start}, vehicle {args.vehicle}")


def front_line(front, max_wall_s: float | None = None) -> str:
    """A front's line: its solved points of the ``--points`` asked for, and why any were not
    solved (a budget stopped by the wall-time limit is not a point of the front: a front cut
    short covers only its fast part and must say so)."""
    pts = ", ".join(f"{p.energy_kwh:.4f} kWh {p.time_s:.3f} s" for p in front.solved)
    asked = front.extra.get("points_requested", len(front.points))
    line = (f"{front.name}: {len(front.solved)}/{asked} points solved in {front.wall_s:.1f} s"
            f"{'' if front.monotone else ' (NOT monotone)'}: {pts}")
    gone = front.extra.get("not_solved")
    if gone:
        n = gone["budgets"]
        why = gone["reason"]
        if why == "wall-time limit" and max_wall_s is not None:
            why = f"the wall-time limit (--max-wall-s {max_wall_s:g}) was reached"
        line += f"; {n} budget{'s' if n != 1 else ''} not solved: {why}"
    return line


def failure_reason(front) -> str:
    """Which solve of a front with fewer than 2 solved points did not give a point, with its status."""
    from core.mintime import OK_STATUSES

    first = front.points[0] if front.points else None
    if first is None or not first.ok:
        return f"the minimum-time run ended {first.status if first else 'without a run'}"
    slow = front.extra.get("slow_run")
    if slow is not None and slow.get("status") not in OK_STATUSES:
        return f"the least-energy run within {front.slow_time_s:.3f} s ended {slow.get('status')}"
    if slow is not None and not front.minimum_energy_kwh < first.energy_kwh:
        return (f"the least energy within {front.slow_time_s:.3f} s ({front.minimum_energy_kwh:.4f} kWh) is not below "
                f"the fast end's {first.energy_kwh:.4f} kWh: no budget between")
    gone = front.extra.get("not_solved")
    if len(front.points) < 2 and gone:
        return f"no budget solved: {gone['reason']}"
    bad = sorted({p.status for p in front.points[1:] if not p.ok})
    return f"no budget solved ({', '.join(bad) or 'none run'})"


def _check_text(front) -> str:
    """What the check did for a front (or, without it, what its points are)."""
    from app.energy_plots import gain_text

    c = front.extra.get("check") or {}
    if not c.get("enabled"):
        return ("unchecked: the budgets are local optima of a warm-started chain (each from its neighbour); "
                "--check re-solves each from the default starts")
    if not c["checked"]:
        return "check: no budget point checked"
    n = f"{c['checked']} budget point{'s' if c['checked'] != 1 else ''}"
    if not c["improved"]:
        return f"check: {n} re-solved from the default starts, none faster"
    gains = "; ".join(f"{q['budget_kwh']:.4f} kWh: {q['time_s']:.3f} s, "
                      + ("the chain's run did not solve" if q["gain_s"] is None else f"{gain_text(q['gain_s'])} faster")
                      for q in c["improved_points"])
    return (f"check: {n} re-solved from the default starts, {c['improved']} faster "
            f"than the warm-started chain ({gains}); the faster runs kept, each the next point's start")


SAVED_RUN = re.compile(r"^(?:[a-z0-9-]+)-\d{2}\.(?:npz|json)$")
"""The name of a run ``--save-runs`` writes (``optimal-03.npz`` and its ``.json``)."""


def _install_runs(staging, save_dir, earlier, out) -> None:
    """Move the new front's runs from ``staging`` into ``save_dir``, the earlier front's files
    (``earlier``) removed first, none left beside the new ones; each npz before its sidecar."""
    import os

    save_dir.mkdir(exist_ok=True)
    for f in earlier:
        f.unlink(missing_ok=True)
    if earlier:
        out.info(f"replaced the {len(earlier)} files of an earlier front in {save_dir}")
    for f in sorted(staging.iterdir(), key=lambda f: (f.stem, f.suffix != ".npz")):
        os.replace(f, save_dir / f.name)


def _earlier_runs(save_dir, parser) -> list:
    """The files of an earlier front in ``save_dir`` (to be replaced); a directory holding anything
    else is refused (a usage error naming one of those files): the runs never overwrite or mix
    with other files."""
    if not save_dir.is_dir():
        return []
    files = sorted(save_dir.iterdir())
    other = [f for f in files if not (f.is_file() and SAVED_RUN.match(f.name))]
    if other:
        parser.error(f"--save-runs {str(save_dir)!r} holds other files ({other[0].name}"
                     f"{f' and {len(other) - 1} more' if len(other) > 1 else ''}): name a new or empty directory")
    return files
