"""``torquelab serve``: start the viser dashboard (``app.dashboard.serve``)."""
from __future__ import annotations

import argparse

from app import cliutil


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "serve",
        help="start the interactive dashboard (viser) in the browser",
        description=(
            "Start the TorqueLab dashboard: pick a track, powertrain and allocator, solve or simulate,\n"
            "and play the run back in 3D with plots. Open http://HOST:PORT/ in a browser.\n"
            "Stop it with Ctrl-C."
        ),
        examples=[
            "torquelab serve                       # http://127.0.0.1:8080/",
            "torquelab serve --port 8090",
            "torquelab serve --host 0.0.0.0         # reachable from other machines (as in Docker)",
            "torquelab serve --example hairpin      # open with an example run loaded",
        ],
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s)")
    p.add_argument("--port", type=cliutil.port_number, default=8080, help="port to listen on (default: %(default)s)")
    ex = p.add_mutually_exclusive_group()
    ex.add_argument("--example", metavar="NAME_OR_PATH",
                    help="the example run to load at start: a bundled example's name, a .npz run or a directory "
                         "of runs, e.g. from `torquelab pareto --save-runs DIR` (default: the bundled hairpin runs)")
    ex.add_argument("--no-example", action="store_true", help="start with no run loaded")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also accept pages of this origin (scheme://host[:port], e.g. a reverse proxy's "
                        "https://lab.example.com); repeatable. Default: only the dashboard's own page")
    p.add_argument("--allow-remote-rerun", action="store_true",
                   help="let the 'Stream to Rerun' box connect to viewers on other machines (default: loopback only)")
    p.set_defaults(func=run, _parser=p)


def run(args: argparse.Namespace) -> int:
    from app import dashboard  # imports viser
    from app.dashboard.guard import GuardError, normalise_origin

    for origin in args.allow_origin:
        try:
            normalise_origin(origin)
        except GuardError as exc:
            args._parser.error(f"--allow-origin: {exc}")
    cliutil.SIGNALS.fast_exit = False  # the dashboard's temporary directory and worker are cleaned up on the way out
    try:
        dashboard.serve(host=args.host, port=args.port, example=False if args.no_example else args.example,
                        allowed_origins=tuple(args.allow_origin), allow_remote_rerun=args.allow_remote_rerun)
    except KeyboardInterrupt:
        print("torquelab serve: stopped", flush=True)
    return cliutil.EXIT_OK
