"""``torquelab study run|report``: parameter studies (:mod:`core.study`) and their HTML report.

``study run STUDY.toml --out DIR`` runs every case of the study (serial, a local process pool
or Dask), writing ``DIR/results.csv`` row by row; a rerun resumes (finished and failed cases
are skipped, failed ones retried with ``--retry-failed``). SIGINT / SIGTERM stop the running
cases at once (exit 130 / 143): the finished rows stay, a rerun resumes. ``study report DIR`` prints the
table and writes ``DIR/report.html``. See ``docs/studies.md``.
"""
from __future__ import annotations

import argparse
import sys

from app import cliutil


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "study", help="run a parameter study (sweeps, grids) and report it",
        description=(
            "A study is a base scenario plus axes (any scenario field or vehicle parameter) written as a\n"
            "TOML file (docs/studies.md). 'run' solves every case and writes one table row per case;\n"
            "'report' prints the table and writes a self-contained HTML report."
        ),
        examples=[
            "torquelab study run assets/studies/powertrains.toml --workers 2 --out runs/powertrains",
            "torquelab study run assets/studies/hairpin-friction.toml --scheduler tcp://127.0.0.1:8786 --out runs/hf",
            "torquelab study run assets/studies/hairpin-friction.toml --out runs/hf --retry-failed --json",
            "torquelab study report runs/powertrains",
        ],
    )
    sub = p.add_subparsers(dest="study_command", metavar="ACTION")
    r = sub.add_parser("run", help="run a study", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run every case of STUDY.toml not yet in DIR/results.csv.")
    r.add_argument("study", metavar="STUDY.toml", help="the study file")
    r.add_argument("--out", required=True, metavar="DIR", help="study directory (results.csv, runs/, report.html)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--scheduler", metavar="ADDR", help="a Dask scheduler, e.g. tcp://127.0.0.1:8786")
    g.add_argument("--executor", choices=("serial", "pool", "dask"), default=None,
                   help="serial (this process), pool (local processes, default) or dask (a LocalCluster)")
    r.add_argument("--workers", type=cliutil.positive_int, metavar="N",
                   help="worker processes of the pool or of a LocalCluster (default: the number of cores)")
    r.add_argument("--retry-failed", action="store_true", help="run again the cases whose row is a failure")
    r.add_argument("--case-timeout", type=cliutil.positive_float, metavar="S", help="wall-time limit per case, s")
    r.add_argument("--no-worker-timeout", type=cliutil.positive_float, default=300.0, metavar="S",
                   help="with --scheduler: stop once the scheduler has had no worker this long, s (default: %(default)g)")
    cliutil.add_json_flag(r)
    rep = sub.add_parser("report", help="print a study's table and write its HTML report",
                         formatter_class=argparse.RawDescriptionHelpFormatter,
                         description="Print DIR/results.csv (or --json) and write DIR/report.html.")
    rep.add_argument("dir", metavar="DIR", help="a study directory")
    rep.add_argument("--html", metavar="PATH", help="where to write the report (default: DIR/report.html)")
    rep.add_argument("--plotlyjs", choices=("inline", "cdn"), default="inline",
                     help="embed plotly.js (self-contained, default) or load it from the CDN (small file)")
    cliutil.add_json_flag(rep)
    p.set_defaults(func=run, _usage=p.format_usage)


def run(args: argparse.Namespace) -> int:
    """Dispatch ``study run`` / ``study report`` (no action: a usage error)."""
    if args.study_command == "run":
        return run_study_command(args)
    if args.study_command == "report":
        return report(args)
    sys.stderr.write(args._usage())
    print(f"{cliutil.PROG}: error: study needs an action: run or report", file=sys.stderr)
    return cliutil.EXIT_USAGE


def run_study_command(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    from core.study.run import run_study
    from core.study.spec import load_study

    study = load_study(args.study)
    executor = args.executor or "pool"
    bar = cliutil.progress(f"study {study.name}", enabled=not args.json)

    def progress(p) -> None:
        bar.update(p.fraction, p.message)

    # SIGINT / SIGTERM set `cancel`: run_study kills the running cases, keeps every finished row and
    # returns; leaving the block raises cliutil.Cancelled (exit 130 / 143, app.cli.main)
    with cliutil.cancellable(polls=True) as cancel, bar:  # run_study polls `cancel` 10 times a second
        res = run_study(study, args.out, executor=executor, workers=args.workers, scheduler=args.scheduler,
                        retry_failed=args.retry_failed, max_case_wall_s=args.case_timeout, progress=progress,
                        cancel=cancel, no_worker_timeout_s=args.no_worker_timeout)
    fields = {
        "study": study.name, "dir": str(res.directory), "table": str(res.table_path), "cases": res.n_cases,
        "run": res.n_run, "solved": res.n_ok, "failed": res.n_failed, "wall_s": res.wall_s, "executor": res.executor,
        "iterations": res.iterations,
    }
    text = (f"study {study.name}: {res.n_ok}/{res.n_cases} cases solved, {res.n_failed} failed "
            f"({res.n_run} run now in {res.wall_s:.1f} s on {res.executor}); table {res.table_path}")
    if not res.ok:
        if args.json:
            cliutil.emit_json({"ok": False, **fields, "error": f"{res.n_failed} of {res.n_cases} cases failed"})
        print(f"{cliutil.PROG}: error: {text}", file=sys.stderr)
        return cliutil.EXIT_FAILURE
    out.result(fields, text)
    return cliutil.EXIT_OK


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4f}"
    return "" if v is None else str(v)


def report(args: argparse.Namespace) -> int:
    out = cliutil.Output(args)
    from pathlib import Path

    from app.study_report import has_energy, load_results, ranking, write_report
    from core.study.table import ENERGY_COLUMNS

    d = Path(args.dir)
    if not d.is_dir():
        raise cliutil.CliError(f"{d}: no such study directory")
    meta, axes, rows = load_results(d)
    path = write_report(d, args.html, plotlyjs=args.plotlyjs)
    cols = ["case", *axes, "status", "time_s", *(ENERGY_COLUMNS if has_energy(rows) else ()), "iterations", "warm_from",
            "wall_s"]
    if args.json:
        out.result({"study": meta.get("name"), "dir": str(d), "report": str(path), "axes": axes, "rows": rows,
                    "ranking": ranking(axes, rows, meta)})
        return cliutil.EXIT_OK
    widths = [max(len(c), *(len(_fmt(r.get(c))) for r in rows)) if rows else len(c) for c in cols]
    lines = ["  ".join(c.rjust(w) for c, w in zip(cols, widths))]
    lines += ["  ".join(_fmt(r.get(c)).rjust(w) for c, w in zip(cols, widths)) for r in rows]
    n_ok = sum(1 for r in rows if r.get("ok"))
    lines.append(f"{n_ok}/{len(rows)} cases solved; report {path}")
    out.result({}, "\n".join(lines))
    return cliutil.EXIT_OK
