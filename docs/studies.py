"""Run the bundled studies (assets/studies/*.toml) and write their reports for docs/studies.md.

    .venv/bin/python docs/studies.py [--only powertrains,...] [--workers 2]

For each study: a fresh run on a local pool (``core.study.run_study``), then
``docs/studies/<name>.csv`` (the results table) and ``docs/studies/<name>.html`` (the report of
``torquelab study report``, loading plotly.js from the CDN to keep the file small), and the
"Bundled studies" section of docs/studies.md between its markers (its figures are read back
from the CSV files by ``tests/test_study_docs.py``).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.study_report import load_results, ranking, write_report  # noqa: E402
from core.study.run import TABLE_NAME, run_study  # noqa: E402
from core.study.spec import load_study  # noqa: E402

BEGIN, END = "<!-- bundled:begin -->", "<!-- bundled:end -->"
OUT = ROOT / "docs" / "studies"


def headline(name: str, axes: list[str], rows: list[dict]) -> str:
    """The one-line summary of a study's results (also what the docs test recomputes)."""
    rk = ranking(axes, rows)
    n_ok = sum(1 for r in rows if r.get("ok"))
    if not rk:
        return f"{name}: 0/{len(rows)} cases solved"
    best, worst = rk[0], rk[-1]

    def desc(r):
        return ", ".join(f"{a}={r[a]:g}" if isinstance(r[a], float) else f"{a}={r[a]}" for a in axes)

    warm = [r for r in rows if r.get("warm_from") is not None]
    checked = [r for r in rows if r.get("cold_time_s") is not None]
    worse = [r for r in checked if "cold start kept" in (r.get("message") or "")]
    tail = ""
    if checked:
        tail = f"; {len(warm)} warm-started, cold-checked {len(checked)}: cold faster in {len(worse)}"
    elif warm:
        tail = f"; {len(warm)} warm-started"
    return (f"{name}: {n_ok}/{len(rows)} cases solved; fastest {best['time_s']:.3f} s ({desc(best)}), "
            f"slowest {worst['time_s']:.3f} s ({desc(worst)}){tail}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated study names")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    files = sorted((ROOT / "assets" / "studies").glob("*.toml"))
    only = set(args.only.split(",")) if args.only else None
    OUT.mkdir(parents=True, exist_ok=True)
    for f in files:
        st = load_study(f)
        if only and st.name not in only:
            continue
        with tempfile.TemporaryDirectory() as td:
            t0 = time.perf_counter()
            res = run_study(st, Path(td) / st.name, executor="pool", workers=args.workers)
            print(f"{st.name}: {res.n_ok}/{res.n_cases} in {time.perf_counter() - t0:.0f} s", flush=True)
            write_report(res.directory, OUT / f"{st.name}.html", plotlyjs="cdn")
            shutil.copyfile(res.directory / TABLE_NAME, OUT / f"{st.name}.csv")
            shutil.copyfile(res.directory / "study.json", OUT / f"{st.name}.json")
    lines = [BEGIN, "## Bundled studies", "",
             f"*Written by `docs/studies.py` ({platform.node()}, {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} UTC, "
             f"load {'/'.join(f'{x:.1f}' for x in os.getloadavg())}); each report is `torquelab study report` of a fresh run.*", ""]
    for f in files:
        st = load_study(f)
        csv = OUT / f"{st.name}.csv"
        if not csv.exists():
            continue
        d = Path(tempfile.mkdtemp())
        shutil.copyfile(csv, d / TABLE_NAME)
        shutil.copyfile(OUT / f"{st.name}.json", d / "study.json")
        _, axes, rows = load_results(d)
        shutil.rmtree(d)
        lines += [f"* [`{f.relative_to(ROOT)}`](../{f.relative_to(ROOT)}): {st.description} "
                  f"Report: [studies/{st.name}.html](studies/{st.name}.html), table: [studies/{st.name}.csv](studies/{st.name}.csv).",
                  f"  - {headline(st.name, axes, rows)}"]
    lines += ["", END]
    md = ROOT / "docs" / "studies.md"
    text = md.read_text()
    pre, rest = text.split(BEGIN, 1)
    post = rest.split(END, 1)[1]
    tmp = md.with_suffix(".md.tmp")
    tmp.write_text(pre + "\n".join(lines) + post)
    os.replace(tmp, md)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
