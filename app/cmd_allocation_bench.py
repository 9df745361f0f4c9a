"""``torquelab allocation-bench``: one allocator along a lap, the safety paper's Figs 5-6 numbers.

Runs an online allocator (``core.allocation``) open loop along the reference F* and speed of a
closed lap (the Norisring minimum-time lap by default) in one of the paper's three cases and
reports the mean and maximum allocation errors (F_x, F_y, M_z as % of the case's largest |F*_k|,
F_x and F_y also as % of m g) and the per-call compute time. The allocator bounds each wheel's drive
force as the paper does (``core.study.allocation_norisring.PAPER_DRIVE_BOUND``, eq A4).
"""
from __future__ import annotations

import argparse
import re

from app import cliutil

CASES = ("normal", "limit", "unfeasible")

#: The allocator names ``core.allocation.make_allocator`` takes (``ALLOCATOR_NAMES`` there; any
#: ``qpN`` with N >= 3 too). Repeated here so that building the parser imports no solver;
#: tests/test_allocation_eval.py checks the two lists agree.
ALLOCATORS = ("pinv-qp", "qp6", "qp12", "socp", "causal")
MAX_POLYGON_SIDES = 1000
"""core.allocation.model.MAX_POLYGON_SIDES, repeated for the same reason (tests/test_allocation_eval.py)."""


def allocator_name(text: str) -> str:
    """argparse type: an allocator name (a bad one is a usage error, exit status 2)."""
    m = re.fullmatch(r"qp(\d+)", text)
    if text in ALLOCATORS or (m and 3 <= int(m.group(1)) <= MAX_POLYGON_SIDES):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown allocator {text!r}; choose one of: {', '.join(ALLOCATORS)} (or qpN, 3 <= N <= {MAX_POLYGON_SIDES})")


def register(subparsers) -> None:
    p = cliutil.add_command(
        subparsers, "allocation-bench", help="evaluate a force allocator along a lap (safety paper Figs 5-6)",
        description=(
            "Run one online force allocator open loop along the reference F* = [Fx, Fy, Mz] and speed of a "
            "closed lap in one of the safety paper's cases: 'limit' (the minimum-time lap), 'normal' (the same "
            "path driven slower, accelerations under 0.5 g) or 'unfeasible' (1.5 times the minimum-time forces). "
            "Reports mean and max allocation errors (percent of the case's largest |F*| component; Fx, Fy also "
            "in percent of m g) and the per-call solve time. The minimum-time lap is solved once by core.mintime "
            "and cached (about a minute the first time)."),
        examples=[
            "torquelab allocation-bench --track norisring --case limit --allocator qp12",
            "torquelab allocation-bench --case unfeasible --allocator pinv-qp --json",
            "torquelab allocation-bench --case normal --allocator socp --reference pointmass",
            "torquelab allocation-bench --case limit --allocator qp6 --backend osqp --polygon circumscribed",
        ],
    )
    p.add_argument("--track", default="norisring", help="closed track name (default norisring)")
    p.add_argument("--case", choices=CASES, default="limit", help="test case (default limit)")
    p.add_argument("--allocator", type=allocator_name, default="qp12", metavar="NAME",
                   help="pinv-qp, qp6, qp12, qpN (any N >= 3), socp or causal (default qp12)")
    p.add_argument("--backend", choices=("daqp", "osqp"), default=None,
                   help="QP solver for pinv-qp and qpN (default: the library default, daqp)")
    p.add_argument("--polygon", choices=("inscribed", "circumscribed"), default="inscribed",
                   help="friction polygon of qpN (default inscribed)")
    p.add_argument("--reference", choices=("mintime", "pointmass"), default="mintime",
                   help="where F* comes from: the minimum-time lap (default) or a quasi-steady point-mass lap")
    p.add_argument("--vehicle", default="safety2014", help="vehicle preset or TOML file (default safety2014)")
    p.add_argument("--limits", choices=("motors", "friction"), default="motors",
                   help="motor limits of the lap and the allocator (default motors: 777 N m, 36 kW)")
    p.add_argument("--ds-m", type=cliutil.positive_float, default=3.0, help="lap grid step in m (default 3)")
    p.add_argument("--no-cache", action="store_true", help="solve the minimum-time lap again, ignoring the cache")
    cliutil.add_json_flag(p)
    p.set_defaults(func=run, _parser=p)


def run(args) -> int:
    out = cliutil.Output(args)
    parser: argparse.ArgumentParser = args._parser
    is_qp = args.allocator == "pinv-qp" or args.allocator.startswith("qp")
    if args.backend is not None and not is_qp:
        parser.error(f"--backend applies to pinv-qp and qpN, not {args.allocator}")
    if args.polygon != "inscribed" and not args.allocator.startswith("qp"):
        parser.error(f"--polygon applies to qpN, not {args.allocator}")
    from core.allocation import AllocationError, make_allocator
    from core.params import load_vehicle
    from core.study.allocation_norisring import PAPER_DRIVE_BOUND, evaluate, lap_reference, make_case

    params = load_vehicle(args.vehicle)
    options = {"limits": args.limits, "drive_bound": PAPER_DRIVE_BOUND}
    if args.backend is not None:
        options["backend"] = args.backend
    if args.polygon != "inscribed":
        options["polygon"] = args.polygon
    try:
        alloc = make_allocator(args.allocator, params, **options)
    except AllocationError as exc:
        raise cliutil.CliError(str(exc)) from None
    # SIGINT / SIGTERM: the lap's solve stops at its next IPOPT iteration (exit 130 / 143)
    with cliutil.cancellable() as cancel, cliutil.progress("reference lap", enabled=not args.json) as bar:
        ref = lap_reference(params, track=args.track, source=args.reference, ds_m=args.ds_m, limits=args.limits,
                            progress=bar, cache=not args.no_cache, cancel=cancel)
    case = make_case(ref, args.case, params)
    with cliutil.progress(f"{args.allocator} {args.case}", total=case.n_samples, enabled=not args.json) as bar:
        res = evaluate(alloc, case, invert=True, progress=lambda i, n: bar.update(i))
    s = res.summary
    fields = {
        "track": args.track, "case": args.case, "allocator": alloc.name, "backend": res.backend,
        "reference": ref.source, "reference_label": ref.label, "lap_time_s": ref.info.get("lap_time_s"),
        "n_samples": s["n_samples"], "mean_error": s["mean_error"], "max_error": s["max_error"],
        "mean_error_mg": s["mean_error_mg"], "max_error_mg": s["max_error_mg"],
        "solve_us_median": s["solve_us_median"], "solve_us_p99": s["solve_us_p99"],
        "solve_us_mean": s["solve_us_mean"], "solve_us_max": s["solve_us_max"],
        "status_counts": s["status_counts"], "max_friction_use": s["max_friction_use"],
        "error_units": "percent of the case's largest |F*| component (mean_error_mg: percent of m g)",
        "allocator_options": alloc.describe(),
    }
    me, mx = s["mean_error"], s["max_error"]
    text = "\n".join([
        f"{alloc.name} ({res.backend}) on {ref.label}, case {args.case}: {s['n_samples']} samples",
        "  error, % of max|F*_k|   Fx      Fy      Mz",
        f"    mean               {me['fx']:6.2f}  {me['fy']:6.2f}  {me['mz']:6.2f}",
        f"    max                {mx['fx']:6.2f}  {mx['fy']:6.2f}  {mx['mz']:6.2f}",
        "  error, % of m g      Fx      Fy",
        f"    mean               {s['mean_error_mg']['fx']:6.2f}  {s['mean_error_mg']['fy']:6.2f}",
        f"    max                {s['max_error_mg']['fx']:6.2f}  {s['max_error_mg']['fy']:6.2f}",
        f"  solve time: median {s['solve_us_median']:.0f} us, p99 {s['solve_us_p99']:.0f} us, "
        f"mean {s['solve_us_mean']:.0f} us, max {s['solve_us_max']:.0f} us",
        f"  statuses: {', '.join(f'{k} {v}' for k, v in s['status_counts'].items())}; "
        f"max friction use {s['max_friction_use']:.4f}",
    ])
    out.result(fields, text=text)
    return 0
