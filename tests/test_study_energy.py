"""The energy columns of a study's results table (core/study/table.py, run.py; app/study_report.py).

Real studies on the hairpin at 5 m through the study engine (``run_study``, serial): each energy
cell is the saved trajectory's ``stats.extra`` figure; an ``energy_kwh`` axis (the budget) has its
own column beside the energy used; cases without the energy model, and runs that did not solve
or complete, have empty cells; a table written before these columns resumes.
"""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from core.study.run import run_study
from core.study.spec import study_from_dict
from core.study.table import read_table
from core.trajectory import Trajectory

ROOT = Path(__file__).resolve().parent.parent
ENERGY = ("energy_kwh", "regen_kwh", "losses_kwh")
BUDGETS = {  # a binding budget (0.12 kWh) and a loose one (0.2 kWh; the minimum time uses ~0.150), then no energy model
    "name": "budgets", "base": {"track": "hairpin", "limits": "motors", "ds_m": 5.0},
    "axes": {"energy_kwh": [0.12, 0.2]}, "cases": [{"energy": False}],
}
LEGACY_RESULTS = ["status", "ok", "time_s", "iterations", "wall_s", "worker", "rss_mb", "scenario_hash", "trajectory",
                  "warm_from", "cold_time_s", "cold_iterations", "d_time_d_mu", "d_time_d_mass_kg",
                  "d_time_d_motor_power_max_w", "message"]
"""The result columns as the version before the energy columns wrote them (spelt out, not derived)."""


@pytest.fixture(scope="module")
def budgets(tmp_path_factory):
    d = tmp_path_factory.mktemp("budgets") / "s"
    res = run_study(study_from_dict(BUDGETS), d, executor="serial")
    assert res.ok, read_table(res.table_path)[1]
    return d


def _raw(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_energy_cells_are_each_trajectory_s_and_the_budget_axis_has_its_own_column(budgets):
    header, rows = read_table(budgets / "results.csv")
    assert header.count("energy_kwh") == 1 and header[1] == "axis:energy_kwh"
    i = header.index("iterations")
    assert header[i + 1:i + 4] == list(ENERGY)
    tight, loose, plain = rows
    for r in (tight, loose):
        ex = Trajectory.load(budgets / r["trajectory"]).stats.extra
        assert ex.get("objective", "time") == "time"
        for c in ENERGY:
            assert r[c] == ex[c]  # the same figure as the solve's --json, to the last digit
        assert r["energy_kwh"] > 0 and r["regen_kwh"] > 0 and r["losses_kwh"] > 0
    assert loose["warm_from"] == 0  # the loose budget's case was warm-started (and cold-checked)
    assert tight["axis:energy_kwh"] == 0.12 and loose["axis:energy_kwh"] == 0.2
    # the binding budget is used up; the loose one is not (the minimum time needs ~0.150 kWh)
    assert tight["energy_kwh"] == pytest.approx(0.12, rel=1e-3) and tight["energy_kwh"] <= 0.12 * (1 + 1e-6)
    assert 0.13 < loose["energy_kwh"] < 0.19
    assert tight["time_s"] > loose["time_s"]
    # the case without the energy model: solved, its energy cells (and the budget) empty
    assert plain["ok"] and plain["time_s"] > 0
    assert all(plain[c] is None for c in (*ENERGY, "axis:energy_kwh"))
    raw = _raw(budgets / "results.csv")
    assert [raw[2][c] for c in ENERGY] == ["", "", ""] and raw[0]["axis:energy_kwh"] == "0.12"


def test_a_run_that_did_not_solve_has_empty_energy_cells(tmp_path):
    """An energy run stopped by its iteration limit carries energy figures; the table does not show them."""
    st = study_from_dict({"name": "bad", "base": {"track": "hairpin", "ds_m": 5.0, "energy": True,
                                                  "options": {"max_iter": 3}}, "axes": {"mu": [1.0]}})
    res = run_study(st, tmp_path / "b", executor="serial")
    (row,) = read_table(res.table_path)[1]
    assert not row["ok"] and row["status"] == "failed"
    assert Trajectory.load(tmp_path / "b" / row["trajectory"]).stats.extra.get("energy_kwh") is not None
    assert all(row[c] is None for c in ENERGY)


def test_a_closed_loop_study_has_the_closed_loop_s_energy(tmp_path):
    """core.closedloop accounts the energy on a vehicle with [energy]: a completed run has it, one
    stopped early (2 s of the DLC: not completed) has none in the table although its run has."""
    st = study_from_dict({"name": "cl", "kind": "closedloop", "base": {"speed_kmh": 60.0},
                          "axes": {"duration_s": [2.0, 30.0]}})
    res = run_study(st, tmp_path / "c", executor="serial")
    short, full = read_table(res.table_path)[1]
    assert full["ok"] and full["status"] == "completed"
    ex = Trajectory.load(tmp_path / "c" / full["trajectory"]).stats.extra
    assert all(full[c] == ex[c] for c in ENERGY) and full["energy_kwh"] > 0
    assert not short["ok"]
    assert Trajectory.load(tmp_path / "c" / short["trajectory"]).stats.extra["energy_kwh"] > 0
    assert all(short[c] is None for c in ENERGY)


def test_a_closed_loop_study_case_with_cones_hit_is_not_ok_and_has_no_time(tmp_path):
    """A dlc case at 60 km/h on mu 0.35 (estimate 1.0) with 26 cones hit was 'completed', ok, with
    its 8.40 s in time_s (torquelab simulate exits 1 on it, the dashboard shows it failed); a
    case that stopped early had its time in time_s too (found by a user walkthrough)."""
    st = study_from_dict({"name": "cl", "kind": "closedloop",
                          "base": {"speed_kmh": 60.0, "mu_estimate": 1.0},
                          "axes": {"mu_true": [0.35, 1.0]}})
    res = run_study(st, tmp_path / "c", executor="serial")
    low, high = read_table(res.table_path)[1]
    assert (low["status"], low["ok"], low["time_s"]) == ("cones_hit", False, None)
    assert low["message"].startswith("26 cones hit or passed on the wrong side (cone margin -0.83 m); completed:")
    assert (high["status"], high["ok"], high["time_s"]) == ("completed", True, pytest.approx(8.40))
    short = run_study(study_from_dict({"name": "cl2", "kind": "closedloop", "base": {"speed_kmh": 60.0},
                                       "axes": {"duration_s": [2.0]}}), tmp_path / "d", executor="serial")
    row = read_table(short.table_path)[1][0]
    assert row["status"] == "timeout" and row["time_s"] is None


def test_a_table_of_the_previous_version_resumes_with_the_energy_columns(budgets, tmp_path):
    """results.csv written before the energy columns (its budget axis then named ``energy_kwh``):
    the rerun keeps its rows and budgets, rewrites it with today's columns, and the resumed case
    (whose row was lost; its trajectory is in runs/) gets its energy cells."""
    import shutil

    d = tmp_path / "old"
    shutil.copytree(budgets, d)
    new = _raw(d / "results.csv")
    old_header = ["case", "energy_kwh", "energy", *LEGACY_RESULTS]
    with open(d / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(old_header)
        for r in (new[0], new[2]):  # case 1's row lost
            w.writerow([r["axis:energy_kwh"] if c == "energy_kwh" else r[c] for c in old_header])
    hdr, rows = read_table(d / "results.csv")  # read as today's table (the report, the dashboard)
    assert hdr[1] == "axis:energy_kwh" and [r["axis:energy_kwh"] for r in rows] == [0.12, None]
    assert all(r[c] is None for r in rows for c in ENERGY)

    res = run_study(study_from_dict(BUDGETS), d, executor="serial")
    assert res.ok and res.n_run == 1
    header, rows = read_table(d / "results.csv")
    assert header == list(_raw_header(budgets / "results.csv"))
    assert (d / "results.csv").read_text().splitlines()[0] == ",".join(header)  # the file itself, rewritten
    assert [r["case"] for r in rows] == [0, 1, 2]
    assert [r["axis:energy_kwh"] for r in rows] == [0.12, 0.2, None]
    assert rows[0]["ok"] and rows[0]["energy_kwh"] is None  # the old row: no energy cells
    ex = Trajectory.load(d / rows[1]["trajectory"]).stats.extra
    assert all(rows[1][c] == ex[c] for c in ENERGY) and rows[1]["energy_kwh"] < 0.2


def _raw_header(path):
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


def test_the_report_shows_energy_as_results_beside_the_times(budgets, tmp_path):
    from app.study_report import figures, load_results, ranking, write_report

    _, axes, rows = load_results(budgets)
    assert axes == ["axis:energy_kwh", "energy"]
    figs = figures(axes, rows)  # bars: the plain case has no budget, so no axis is numeric throughout
    assert [f.layout.title.text for f in figs] == ["manoeuvre time per case", "battery energy per case"]
    (trace,) = figs[1].data  # the two budget cases (the plain case has no energy)
    assert list(trace.y) == [rows[0]["energy_kwh"], rows[1]["energy_kwh"]] and list(trace.x)[0].startswith("0.12")
    # the budget cases alone: the energy used against the budget
    figs = figures(axes, rows[:2])
    # the budget axis in words and its unit, not its column name "axis:energy_kwh"
    assert [f.layout.title.text for f in figs] == ["manoeuvre time against energy budget",
                                                   "battery energy against energy budget"]
    assert [f.layout.xaxis.title.text for f in figs] == ["energy budget, kWh"] * 2
    (trace,) = figs[1].data
    assert trace.hovertemplate.startswith("energy budget %{x} kWh<br>")
    assert list(trace.x) == [0.12, 0.2] and list(trace.y) == [rows[0]["energy_kwh"], rows[1]["energy_kwh"]]
    rank = ranking(axes, rows)
    assert [r["case"] for r in rank][-1] == 0  # the binding budget is the slowest
    assert {r["case"]: r["energy_kwh"] for r in rank} == {0: rows[0]["energy_kwh"], 1: rows[1]["energy_kwh"], 2: None}
    html = write_report(budgets, tmp_path / "r.html", plotlyjs="cdn").read_text()
    assert "battery energy per case" in html and "<th>regen_kwh</th>" in html

    r = subprocess.run([sys.executable, "-m", "app.cli", "study", "report", str(budgets), "--html", str(tmp_path / "c.html")],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    head, *lines = r.stdout.splitlines()
    assert head.split() == ["case", "axis:energy_kwh", "energy", "status", "time_s", *ENERGY, "iterations", "warm_from",
                            "wall_s"]
    assert f"{rows[0]['energy_kwh']:.4f}" in lines[0]


def test_a_report_without_energy_cases_has_no_energy_figures(budgets, tmp_path):
    """The plain case alone (a study of it): no energy figure, no energy columns in the ranking table."""
    from app.study_report import figures, load_results, write_report

    d = tmp_path / "plain"
    d.mkdir()
    raw = _raw(budgets / "results.csv")
    with open(d / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(raw[0]), lineterminator="\n")
        w.writeheader()
        w.writerow(raw[2])
    (d / "study.json").write_text(json.dumps({"study": {"name": "plain"}}))
    _, axes, rows = load_results(d)
    assert [f.layout.title.text for f in figures(axes, rows)] == ["manoeuvre time per case"]
    html = write_report(d, plotlyjs="cdn").read_text()
    assert "battery energy" not in html and "<th>energy_kwh</th>" not in html


def test_every_result_column_is_in_the_docs_column_list():
    from core.study.table import RESULT_COLUMNS

    md = (ROOT / "docs" / "studies.md").read_text()
    listed = md.split("`results.csv` columns:", 1)[1].split("**CSV, not Parquet**", 1)[0]
    assert [c for c in RESULT_COLUMNS if f"`{c}`" not in listed] == []


def test_a_bound_no_run_can_meet_is_a_refused_row(tmp_path):
    """A case whose time bound is below the minimum time is 'refused' with the solver's one line
    (as `torquelab solve --json` says), not an 'error' with an exception's class name."""
    from core.study.run import run_study
    from core.study.spec import Axis, Study
    from core.study.table import read_table

    st = Study(name="refused", base=(("track", "hairpin"), ("ds_m", 5.0), ("limits", "motors")),
               axes=(Axis("time_s", (8.5, 9.3)),), continuation="cold")
    res = run_study(st, tmp_path / "s", executor="serial")
    assert not res.ok
    _, rows = read_table(tmp_path / "s" / "results.csv")
    low, ok = rows
    assert low["status"] == "refused" and low["ok"] is False
    assert low["message"].startswith("time bound 8.5 s is below the minimum time found for hairpin")
    assert ok["status"] in ("solved", "acceptable") and ok["energy_kwh"] is not None


def test_a_time_bound_study_is_ranked_by_energy(tmp_path):
    """Minimum-energy cases (a time_s axis) are ranked by the energy they minimised, not by their
    time, which is the bound itself; the report says so."""
    from app.study_report import load_results, ranking, write_report
    from core.study.run import run_study
    from core.study.spec import Axis, Study

    st = Study(name="bounds", base=(("track", "hairpin"), ("ds_m", 5.0), ("limits", "motors")),
               axes=(Axis("time_s", (9.3, 9.8)),), continuation="cold")
    assert run_study(st, tmp_path / "s", executor="serial").ok
    meta, axes, rows = load_results(tmp_path / "s")
    rank = ranking(axes, rows, meta)
    assert [r["objective"] for r in rank] == ["energy", "energy"]
    # the looser bound needs less energy: it comes first, though its time is the longer
    assert [r["axis:time_s"] for r in rank] == [9.8, 9.3] and rank[0]["energy_kwh"] < rank[1]["energy_kwh"]
    assert rank[0]["gap_kwh"] == 0.0 and rank[1]["gap_kwh"] == rank[1]["energy_kwh"] - rank[0]["energy_kwh"]
    assert rank[0]["gap_s"] is None
    html = write_report(tmp_path / "s", tmp_path / "r.html", plotlyjs="cdn").read_text()
    assert "then minimum-energy cases (a time bound) by energy" in html and "<th>gap_kwh</th>" in html
