"""docs/benchmarks.md: every benchmark script's section is on the page, dated, with its machine's load,
and the issue-13 summary table is the one benchmarks/issue13.py makes from those sections."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import load_script

ROOT = Path(__file__).resolve().parent.parent
PAGE = (ROOT / "docs" / "benchmarks.md").read_text()


def _issue13():
    return load_script(ROOT / "benchmarks" / "issue13.py")


def _sections() -> dict[str, str]:
    out = {}
    for script in sorted((ROOT / "benchmarks").glob("[!_]*.py")):
        if "--write" not in script.read_text():  # prints only (e.g. signals.py)
            continue
        m = re.search(r'BEGIN, END = "(<!-- [\w-]+:begin -->)", "(<!-- [\w-]+:end -->)"', script.read_text())
        assert m, f"{script.name} names no section markers"
        begin, end = m.groups()
        assert begin in PAGE and end in PAGE, f"{script.name}: section {begin} missing from docs/benchmarks.md"
        out[script.stem] = PAGE.split(begin, 1)[1].split(end, 1)[0]
    return out


def test_every_section_is_dated_with_its_load():
    for name, text in _sections().items():
        if name == "issue13":  # a summary of the others, measured by none
            continue
        assert re.search(r"Measured (on )?.*20\d\d-\d\d-\d\d", text), f"{name}: no measurement date"
        assert "load average" in text, f"{name}: no load average"


def test_issue13_table_is_made_from_the_sections():
    mod = _issue13()
    assert mod.table(PAGE) in PAGE


def test_issue13_table_follows_a_changed_figure():
    mod = _issue13()
    b, e = mod.SECTIONS["closedloop"]
    cl = PAGE.split(b, 1)[1].split(e, 1)[0]
    new = re.search(r"\| new \| ([\d.]+) \|", cl).group(1)
    changed = PAGE.replace(cl, cl.replace(f"| new | {new} |", "| new | 1.00 |"))
    t = mod.table(changed)
    assert t != mod.table(PAGE) and "1.00 sim-s/s" in t and ">= 20: **not met**" in t
    with pytest.raises(mod.SummaryError, match="no mintime section"):
        mod.table(PAGE.replace("<!-- mintime:begin -->", ""))


def test_study_benchmark_names_the_case_a_slower_schedule_spent_on():
    """benchmarks/study.py explains a parallel round with more IPOPT iterations than the executor's
    quickest: the case whose iterations differ most, warm-started or cold in each round."""
    mod = load_script(ROOT / "benchmarks" / "study.py")

    def rows(warm42: bool) -> list[dict]:
        base = [{"case": c, "iterations": 20, "warm_from": c - 1, "powertrain": "axle-diff", "allocation": "causal",
                 "mu": 0.5 + 0.1 * (c - 40)} for c in (40, 41, 42, 43)]
        base[0]["warm_from"] = None
        base[2].update(iterations=999 if warm42 else 104, warm_from=41 if warm42 else None)
        return base

    quick = {"iterations_all": [884, 1779], "rows_all": [rows(False), rows(True)]}
    notes = mod._schedule_notes({"pool-2": quick, "dask-2": {"iterations_all": [884], "rows_all": [rows(False)]}})
    text = " ".join(notes)
    assert "pool-2 round 2: 1779 IPOPT iterations against 884 in round 1" in text
    assert "case 42 (axle-diff, causal, mu 0.7): 999 iterations warm-started from case 41 against 104 cold (+895" in text
    assert "dask-2" not in text
    assert mod._schedule_notes({"pool-2": {"iterations_all": [5, 5], "rows_all": [rows(False), rows(False)]},
                                "dask-2": {"iterations_all": [5], "rows_all": [rows(False)]}}) == []


@pytest.mark.parametrize("script, flag", [("study.py", "--rounds"), ("energy.py", "--reps"), ("compiled.py", "--reps")])
def test_benchmark_repetition_flags_refuse_zero_with_one_line(script, flag):
    """A count of 0 is a usage error naming the flag, before anything is measured or written."""
    import subprocess
    import sys

    before = PAGE
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), flag, "0", "--write"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert f"{flag} must be a positive integer, got 0" in res.stderr.strip().splitlines()[-1]
    assert (ROOT / "docs" / "benchmarks.md").read_text() == before


def test_compiled_section_shows_the_same_solves_and_a_gain():
    """benchmarks/compiled.py: the compiled solves took the interpreter's iterations to the same
    manoeuvre times, and with the functions built each lap took less wall time than interpreted."""
    text = _sections()["compiled"]
    assert "Same iterations and manoeuvre times in all three runs of each case: yes." in text
    rows = [ln.split("|")[1:-1] for ln in text.splitlines() if ln.startswith("| norisring")]
    assert len(rows) == 6
    for case in {r[0].strip() for r in rows}:
        by_run = {r[1].strip(): float(r[3]) for r in rows if r[0].strip() == case}  # wall / interpreted
        assert by_run["interpreted"] == 1.0 and by_run["compiled"] < 1.0, (case, by_run)


def test_bounds_section_headlines():
    """benchmarks/bounds.py: this code refuses the four bounds no run meets with the figure and
    solves the far budgets (the causal one within it); every case of the baseline code is on the page beside it."""
    sec = _sections()["bounds"]
    rows = [ln.split(" | ") for ln in sec.splitlines() if ln.startswith("| ") and " | this checkout | " in ln]
    assert len(rows) == 6
    answers = {r[0].lstrip("| "): r[3] for r in rows}
    for case in ("hairpin, time bound 8.5 s", "hairpin causal, time bound 9.2 s", "norisring 10 m, budget 0.05 kWh",
                 "norisring 10 m causal, budget 0.05 kWh"):
        assert re.match(r"refused: .* below the (minimum time|least energy) found .*: [0-9.]+ (s|kWh)", answers[case])
    assert "causal motors" in answers["norisring 10 m causal, budget 0.05 kWh"]  # worded for the causal scenario
    assert answers["norisring 10 m, budget 0.3 kWh"].startswith("solved: ")
    m = re.match(r"solved: [0-9.]+ s, ([0-9.]+) kWh", answers["norisring 10 m causal, budget 1.2 kWh"])
    assert m and float(m.group(1)) <= 1.2 + 5e-5
    assert len([ln for ln in sec.splitlines() if ln.startswith("| ") and "---" not in ln]) == 1 + 12  # header + both codes


def test_a_baseline_revision_that_is_not_there_is_refused_in_one_line():
    """``--before REF`` / ``--baseline REF`` of the benchmark scripts: a revision this checkout does
    not have is one line naming it, before anything is extracted or timed."""
    base = load_script(ROOT / "benchmarks" / "_baseline.py")
    with pytest.raises(SystemExit) as exc:
        base.resolve("no-such-revision-0000")
    msg = str(exc.value)
    assert "'no-such-revision-0000' not found" in msg and "\n" not in msg
    assert base.resolve("HEAD") == base.resolve("HEAD~0") and len(base.resolve("HEAD")) == 40


def test_energy_section_headlines():
    """benchmarks/energy.py: the binding-budget lap used at most its budget (0.9 of the unconstrained
    use) and was no faster than the unconstrained lap; the summary's ratios and verdicts are those of
    the table's rows, the goal judged against the unconstrained lap (the energy model without a budget)."""
    sec = _sections()["energy"]
    rows = {r[2].strip(): r for r in (ln.split("|")[1:-1] for ln in sec.splitlines())
            if len(r) > 3 and r[0].strip() == "norisring-3" and r[1].strip() in ("this", "this checkout")}
    base, free = rows["baseline (no energy model)"], rows["energy model, no budget"]
    (label, bud), = [(k, v) for k, v in rows.items() if k.startswith("budget 0.9 E_0")]
    col = {"wall": 3, "cpu": 5, "it": 7, "lap": 10, "energy": 11, "status": 13}
    assert all(r[col["status"]].strip() == "solved" for r in (base, free, bud))
    budget = float(re.search(r"= ([0-9.]+) kWh", label).group(1))
    assert budget == pytest.approx(0.9 * float(free[col["energy"]]), abs=1e-4)
    assert float(bud[col["energy"]]) <= budget + 1e-4
    assert float(bud[col["lap"]]) >= float(free[col["lap"]])  # a tighter budget never gives a shorter lap
    m = re.search(r"Binding budget against the unconstrained lap .*?: wall x(\d+\.\d+) \((met|NOT met)\), "
                  r"CPU x(\d+\.\d+), iterations x(\d+\.\d+) \((met|NOT met)\)\. The same run against the lap without "
                  r"the energy model \(what the energy model costs, not the goal\): wall x(\d+\.\d+), CPU x(\d+\.\d+), "
                  r"iterations x(\d+\.\d+)", sec)
    assert m, "no goal line in the energy section"
    for (wall, cpu, its), ref in (((m[1], m[3], m[4]), free), ((m[6], m[7], m[8]), base)):
        for fig, k in ((wall, "wall"), (cpu, "cpu"), (its, "it")):
            assert float(fig) == pytest.approx(float(bud[col[k]]) / float(ref[col[k]]), rel=0.01, abs=0.006), (k, fig)
    assert m[2] == ("met" if float(m[1]) <= 1.5 else "NOT met") and m[5] == ("met" if float(m[4]) <= 1.5 else "NOT met")
    front = [ln for ln in sec.splitlines() if ln.startswith("| hairpin-5 ")]
    assert len(front) == 1 and "(10/10 solved, monotone: True)" in front[0]
