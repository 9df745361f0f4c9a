"""The issue-13 summary table of docs/benchmarks.md, read from the sections the benchmark scripts wrote.

    .venv/bin/python benchmarks/issue13.py [--write]

Run it after ``benchmarks/allocation.py``, ``mintime.py``, ``dashboard.py`` and ``closedloop.py``
with ``--write``: it measures nothing itself, it quotes their old/new figures and ratios (each
measured in one run of its script) against issue 13's goals, between the markers of the table.
``tests/test_benchmarks_page.py`` checks that the table on the page is the one this script makes.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _docsection import write_section  # noqa: E402

PAGE = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- issue13-table:begin -->", "<!-- issue13-table:end -->"
SECTIONS = {"allocation": ("<!-- allocation:begin -->", "<!-- allocation:end -->"),
            "mintime": ("<!-- mintime:begin -->", "<!-- mintime:end -->"),
            "dashboard": ("<!-- dashboard:begin -->", "<!-- dashboard:end -->"),
            "closedloop": ("<!-- closedloop:begin -->", "<!-- closedloop:end -->")}


class SummaryError(ValueError):
    """A generated section is missing or lacks a figure the summary quotes."""


def _section(page: str, name: str) -> str:
    b, e = SECTIONS[name]
    if b not in page or e not in page:
        raise SummaryError(f"docs/benchmarks.md has no {name} section: run benchmarks/{name}.py --write")
    return page.split(b, 1)[1].split(e, 1)[0]


def _find(pattern: str, text: str, what: str) -> re.Match:
    m = re.search(pattern, text)
    if m is None:
        raise SummaryError(f"docs/benchmarks.md: {what} not found")
    return m


def table(page: str) -> str:
    """The markdown table (with its markers) from the page's generated sections."""
    al, mt, da, cl = (_section(page, n) for n in ("allocation", "mintime", "dashboard", "closedloop"))
    rows = []
    for label, key, goal in (("QP(12) median per `allocate()` call (worst case)", "qp12 (daqp)", 20.0),
                             ("QP(6) median per call", "qp6 (daqp)", 20.0),
                             ("PINV+QP median per call", "pinv-qp (daqp)", 20.0),
                             ("exact circle median per call (cuts on DAQP vs old Clarabel)", "socp (cuts vs old Clarabel)", 100.0)):
        m = _find(rf"\* {re.escape(key)}: old ([\d.]+) us, new ([\d.]+) us, ratio ([\d.]+)", al, key)
        o, n, r = m.groups()
        rows.append((label, f"{o} us", f"{n} us", r, f"<= {goal:g} us: " + ("met" if float(n) <= goal else "**not met**")))
    for label, case, goal in (("hairpin 5 m cold", "hairpin-5", 0.05), ("Monaco 900 m at 2.5 m cold", "monaco900-2.5", 1.0),
                              ("Norisring 3 m cold", "norisring-3", 3.0)):
        m = _find(rf"\| {re.escape(case)} \| cold \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", mt, f"mintime {case} cold")
        o, n, r = m.groups()
        rows.append((label, f"{o} s", f"{n} s", r, f"<= {goal:g} s: " + ("met" if float(n) <= goal else "**not met**")))
    m = _find(r"whole `Session.render`[^|]*\| ([\d.]+) ms median, ([\d.]+) ms p95", da, "dashboard Session.render p95")
    p95 = m.group(2)
    rows.append(("dashboard frame p95 (`Session.render`, one browser playing, cursor on)", "-", f"{p95} ms", "-",
                 "<= 5 ms: " + ("met" if float(p95) <= 5.0 else "**not met**")))
    m = re.search(r"the browser on the other core[^|]*\| ([\d.]+) ms median, ([\d.]+) ms p95", da)
    if m:
        p95 = m.group(2)
        rows.append(("the same, the browser on the other core (not sharing the server's)", "-", f"{p95} ms", "-",
                     "<= 5 ms: " + ("met" if float(p95) <= 5.0 else "**not met**")))
    c = dict(re.findall(r"\| (old|new) \| ([\d.]+) \|", cl))
    if set(c) != {"old", "new"}:
        raise SummaryError("docs/benchmarks.md: closed-loop old/new rates not found")
    rows.append(("closed loop, QP(12), design plant", f"{c['old']} sim-s/s", f"{c['new']} sim-s/s",
                 f"{float(c['new']) / float(c['old']):.2f}", ">= 20: " + ("met" if float(c["new"]) >= 20 else "**not met**")))
    out = [BEGIN, "| goal (issue 13) | old | new | ratio new/old | goal |", "|---|---|---|---|---|"]
    out += [f"| {a} | {b} | {n} | {r} | {g} |" for a, b, n, r, g in rows]
    return "\n".join(out + [END]) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="replace the table in docs/benchmarks.md")
    a = ap.parse_args()
    try:
        t = table(PAGE.read_text())
    except SummaryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(t)
    if a.write:
        write_section(PAGE, t, BEGIN, END)
        print("wrote the issue-13 table of docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
