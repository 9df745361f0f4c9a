"""``torquelab solve`` energy options and ``torquelab pareto`` (app/cmd_pareto.py, core/study/pareto.py)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def cli(*argv, tmp_path, timeout=600):
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


def _plain_vehicle(tmp_path) -> Path:
    """The mintime2014 preset without its [energy] section."""
    src = (ROOT / "assets" / "vehicles" / "mintime2014.toml").read_text()
    f = tmp_path / "plain.toml"
    f.write_text(src.split("\n[energy]")[0] + "\n")
    return f


@pytest.mark.parametrize("argv,match", [
    (["solve", "--track", "hairpin", "--energy-kwh", "0"], "--energy-kwh: must be positive"),
    (["solve", "--track", "hairpin", "--energy-kwh", "-1"], "--energy-kwh: must be positive"),
    (["solve", "--track", "hairpin", "--energy-kwh", "1", "--time-s", "9"], "not allowed with argument"),
    (["pareto", "--track", "hairpin", "--points", "1"], "--points: must be in [2, 50]"),
    (["pareto", "--track", "hairpin", "--fronts", "optimal,warp"], "unknown front 'warp'"),
    (["pareto", "--track", "hairpin", "--slow-factor", "0.9"], "--slow-factor: must be in (1, 5]"),
    # a start speed on a periodic lap was ignored without a word
    (["solve", "--track", "norisring", "--v0-kmh", "80"], "--v0-kmh 80.0: a closed lap is periodic and has no start speed"),
    (["pareto", "--track", "norisring", "--v0-kmh", "80"], "--v0-kmh 80.0: a closed lap is periodic and has no start speed"),
    (["record", "--track", "norisring", "--v0-kmh", "free", "-o", "x.rrd"], "--v0-kmh free: a closed lap is periodic"),
    (["sensitivity", "--track", "norisring", "--v0-kmh", "90", "--param", "mass"], "--v0-kmh 90.0: a closed lap is periodic"),
])
def test_usage_errors(tmp_path, argv, match):
    r = cli(*argv, tmp_path=tmp_path)
    assert r.returncode == 2 and match in r.stderr


def test_start_speed_default_and_open_laps():
    """--v0-kmh: 100 km/h when not given, None for 'free', accepted on a closed track solved as an
    open manoeuvre (--open), and a closed lap without it is a lap."""
    from app.cli import build_parser
    from app.cmd_solve import scenario_from_args

    parser, _ = build_parser()
    sc = lambda *argv: scenario_from_args(parser.parse_args(["solve", *argv]))  # noqa: E731
    assert sc("--track", "hairpin").v0_kmh == 100.0
    assert sc("--track", "hairpin", "--v0-kmh", "free").v0_kmh is None
    assert sc("--track", "hairpin", "--v0-kmh", "72").v0_kmh == 72.0
    opened = sc("--track", "norisring", "--open", "--v0-kmh", "80")
    assert opened.v0_kmh == 80.0 and not opened.is_closed()
    assert sc("--track", "norisring").is_closed()


def test_vehicle_without_energy_section(tmp_path):
    veh = _plain_vehicle(tmp_path)
    for argv in (["solve", "--track", "hairpin", "--vehicle", str(veh), "--energy-kwh", "0.1"],
                 ["pareto", "--track", "hairpin", "--vehicle", str(veh)]):
        r = cli(*argv, tmp_path=tmp_path)
        assert r.returncode == 1
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith("torquelab: error: vehicle 'mintime2014' has no [energy] section")
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


def test_solve_budget_json(tmp_path):
    r = cli("solve", "--track", "hairpin", "--limits", "motors", "--energy-kwh", "0.1", "--json", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] and doc["energy_budget_kwh"] == 0.1
    assert doc["energy_kwh"] <= 0.1 * (1 + 1e-6) and doc["regen_kwh"] > 0 and doc["losses_kwh"] > 0
    assert doc["manoeuvre_time_s"] > 9.13  # slower than the unconstrained 9.128 s (it used 0.150 kWh)


def test_a_time_bound_below_the_minimum_is_one_line_and_nothing_cached(tmp_path):
    """--time-s below any run's time: exit 1, one line naming the minimum time found, ``ok`` false
    in the JSON line, nothing in the cache."""
    r = cli("solve", "--track", "hairpin", "--limits", "motors", "--time-s", "8.5", "--json", tmp_path=tmp_path,
            timeout=120)
    assert r.returncode == 1
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] is False and doc["status"] == "refused"
    assert doc["error"].startswith("time bound 8.5 s is below the minimum time found for hairpin")
    assert r.stderr.strip().splitlines()[-1] == f"torquelab: error: {doc['error']}"
    assert "Infeasible" not in r.stdout + r.stderr
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


@pytest.mark.slow
def test_pareto_hairpin_front(tmp_path):
    html = tmp_path / "front.html"
    r = cli("pareto", "--track", "hairpin", "--points", "3", "--fronts", "optimal,axle-diff", "--json",
            "--html", str(html), tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    # ds_m is the grid's step, as `solve --json` gives it (it was the option's 5.0)
    from core.mintime import MinTimeProblem, Scenario

    step = MinTimeProblem(Scenario(track="hairpin", ds_m=5.0, limits="motors", energy=True)).grid.ds_m
    assert step != 5.0 and doc["ds_m"] == pytest.approx(step) and doc["ds_requested_m"] == 5.0
    fronts = {f["name"]: f for f in doc["fronts"]}
    for f in fronts.values():
        pts = [p for p in f["points"] if p["ok"]]
        assert len(pts) == 3 and f["monotone"]
        for p in pts[1:]:
            assert p["energy_kwh"] <= p["budget_kwh"] * (1 + 1e-6)
        assert pts[-1]["time_s"] > pts[0]["time_s"]
    # at the fast end torque vectoring is faster than the axle motors
    assert fronts["optimal"]["points"][0]["time_s"] < fronts["axle-diff"]["points"][0]["time_s"]
    text = html.read_text()
    assert "optimal" in text and "axle-diff" in text and "plotly" in text


@pytest.mark.slow
def test_pareto_check_in_the_json_and_the_text(tmp_path):
    """The causal front is checked by default (each budget also solved from the default starts, the
    faster run kept), the optimal one not; the JSON records both, the text says what the check did
    or that the unchecked points are local optima of a warm-started chain."""
    r = cli("pareto", "--track", "hairpin", "--points", "3", "--fronts", "causal,optimal", "--json", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    fronts = {f["name"]: f for f in json.loads(r.stdout.strip().splitlines()[-1])["fronts"]}
    c = fronts["causal"]
    assert c["check"]["enabled"] and c["check"]["checked"] == 2
    assert c["check"]["improved"] == sum(p["start"] == "default" for p in c["points"])
    for p in c["points"][1:]:
        assert p["ok"] and p["default_status"] in ("solved", "acceptable") and p["start"] in ("neighbour", "default")
        assert p["time_s"] <= min(p["default_time_s"], p["neighbour_time_s"]) * (1 + 1e-6)
    o = fronts["optimal"]
    assert o["check"] == {"enabled": False} and all(p["default_time_s"] is None for p in o["points"])
    text = cli("pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal", tmp_path=tmp_path)
    assert text.returncode == 0, text.stderr
    assert "local optima of a warm-started chain" in text.stdout and "--check re-solves" in text.stdout
    checked = cli("pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal", "--check",
                  "--json", tmp_path=tmp_path)
    assert checked.returncode == 0, checked.stderr
    f = json.loads(checked.stdout.strip().splitlines()[-1])["fronts"][0]
    assert f["check"]["enabled"] and f["check"]["checked"] == 1 and f["points"][1]["default_time_s"] > 0


def _front(points, **extra):
    from core.study.pareto import FrontPoint, ParetoFront

    pts = tuple(FrontPoint(b, t, e, 0.1, 0.02, st, 20, 0.5) for b, t, e, st in points)
    return ParetoFront("optimal", "hairpin", pts, extra.pop("e_low", -0.08), 11.87, 3.0, extra)


def test_pareto_text_counts_the_points_asked_for_and_says_why_some_are_missing():
    """A front cut short by --max-wall-s printed '4/4 points solved' for --points 8 (the budgets
    the limit stopped were not counted), and a front that failed named no run ('the minimum-time
    or the minimum-energy solve failed')."""
    from app.cmd_pareto import failure_reason, front_line

    cut = _front([(None, 9.128, 0.1231, "solved"), (0.1058, 9.149, 0.1058, "solved")], points_requested=8,
                 not_solved={"budgets": 6, "reason": "wall-time limit"}, slow_run={"status": "solved"})
    line = front_line(cut, max_wall_s=4.0)
    assert line.startswith("optimal: 2/8 points solved in 3.0 s: 0.1231 kWh 9.128 s, 0.1058 kWh 9.149 s")
    assert line.endswith("; 6 budgets not solved: the wall-time limit (--max-wall-s 4) was reached")
    whole = _front([(None, 9.128, 0.1231, "solved"), (0.0025, 9.555, 0.0025, "solved")], points_requested=2,
                   slow_run={"status": "solved"})
    assert front_line(whole) == "optimal: 2/2 points solved in 3.0 s: 0.1231 kWh 9.128 s, 0.0025 kWh 9.555 s"
    slow = _front([(None, 9.331, 0.1012, "solved")], points_requested=3, e_low=float("nan"),
                  slow_run={"status": "timeout"})
    assert failure_reason(slow) == "the least-energy run within 11.870 s ended timeout"
    fast = _front([(None, 9.1, float("nan"), "infeasible")], points_requested=3)
    assert failure_reason(fast) == "the minimum-time run ended infeasible"
    budgets = _front([(None, 9.128, 0.1231, "solved"), (0.06, 9.3, 0.07, "failed")], points_requested=2,
                     slow_run={"status": "solved"})
    assert failure_reason(budgets) == "no budget solved (failed)"


def test_pareto_figure_draws_only_solved_points():
    from app.energy_plots import pareto_figure

    fronts = [{"name": "optimal", "points": [{"ok": True, "energy_kwh": 0.2, "time_s": 9.0},
                                             {"ok": False, "energy_kwh": 0.1, "time_s": 8.0},
                                             {"ok": True, "energy_kwh": 0.1, "time_s": 9.5}]}]
    fig = pareto_figure(fronts)
    assert len(fig.data) == 1
    assert list(fig.data[0].x) == [0.1, 0.2] and list(fig.data[0].y) == [9.5, 9.0]


def test_pareto_chart_says_what_it_plots_of_which_scenario_and_names_the_cars():
    """The chart's title named only the track ('Pareto fronts: hairpin'), its y axis 'time (s)',
    and its legend 'optimal' beside 'axle-diff' (both are optimal allocation: the first is the
    four-motor car)."""
    import argparse

    from app.cmd_pareto import pareto_title
    from app.energy_plots import pareto_figure

    args = argparse.Namespace(ds_m=5.0, scheme="euler", limits="motors", v0_kmh=100.0, vehicle="mintime2014")
    assert pareto_title(args, "hairpin", closed=False) == (
        "Minimum manoeuvre time against net battery energy: hairpin, 5 m euler steps, motor limits, "
        "100 km/h at the start, vehicle mintime2014")
    lap = pareto_title(argparse.Namespace(**{**vars(args), "limits": "friction"}), "norisring", closed=True)
    assert lap.startswith("Minimum lap time against net battery energy: norisring, 5 m euler steps, friction limits, "
                          "closed lap") and "km/h" not in lap
    pt = [{"ok": True, "energy_kwh": 0.1, "time_s": 9.0}]
    fig = pareto_figure([{"name": n, "points": pt} for n in ("optimal", "causal", "axle-diff")],
                        title=lap, y_title="lap time (s)")
    assert [t.name for t in fig.data] == ["4WIM+2WS, optimal allocation", "4WIM+2WS, causal (γ) allocation",
                                          "axle motors, open differentials"]
    assert [t.meta["front"] for t in fig.data] == ["optimal", "causal", "axle-diff"]
    assert fig.layout.title.text.startswith("Minimum lap time against net battery energy: norisring")
    assert "budgets that did not solve are not drawn" in fig.layout.title.text
    assert fig.layout.yaxis.title.text == "lap time (s)" and fig.layout.xaxis.title.text == "net battery energy (kWh)"


def test_recording_logs_energy_channels(tmp_path):
    """An energy-model run's battery energy, regeneration and losses are Rerun series (kWh)."""
    import numpy as np
    import rerun.chunk as rc
    from helpers import circle_track, circle_trajectory

    from app.recording import record_trajectory
    from core.trajectory import Trajectory

    run = circle_trajectory(speed_mps=12.0, radius_m=30.0, n=51)
    n = run.n_samples
    ramp = np.linspace(0.0, 3.6e6, n)
    samples = {**run.samples, "battery_energy_j": ramp, "regen_energy_j": np.tile(ramp[:, None] / 8, (1, 4)),
               "loss_energy_j": np.tile(ramp[:, None] / 40, (1, 4))}
    path = record_trajectory(Trajectory(samples=samples, scenario=run.scenario, label="energy"), tmp_path / "e.rrd",
                             track=circle_track(30.0))
    store = rc.RrdReader(path).store()
    entities = {c.entity_path for c in store.stream().to_chunks()}
    assert {"/plots/energy/battery", "/plots/energy/regen", "/plots/energy/losses"} <= entities


def test_save_runs_must_name_a_directory(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    r = cli("pareto", "--track", "hairpin", "--save-runs", str(f), tmp_path=tmp_path)
    assert r.returncode == 2 and "--save-runs must name a directory" in r.stderr
    assert f.read_text() == "x"


@pytest.mark.parametrize("argv,match", [
    (["pareto", "--track", "hairpin", "--html", "out.txt"], "--html must name a .html file, got 'out.txt'"),
    (["pareto", "--track", "hairpin", "--fronts", "optimal,optimal"], "front 'optimal' named twice"),
    (["sensitivity", "--track", "hairpin", "--limits", "motors", "--time-s", "9.5", "--param", "mass"],
     "sensitivities are of the minimum time"),
    (["sensitivity", "--track", "hairpin", "--param", "warp"], "has no NLP sensitivity"),
])
def test_usage_errors_end_with_their_json_line(tmp_path, argv, match):
    """Checked before any solve: exit 2, the message on stderr and in the JSON line (status usage)."""
    r = cli(*argv, "--json", tmp_path=tmp_path)
    assert r.returncode == 2 and match in r.stderr, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc == {"ok": False, "status": "usage", "error": doc["error"]} and match in doc["error"]
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


def test_save_runs_never_overwrites_other_files_and_replaces_an_earlier_front(tmp_path):
    """--save-runs refuses a directory holding anything but an earlier front's runs (before any
    solve); an earlier front's runs are replaced, none left beside the new ones."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("precious")
    r = cli("pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal", "--save-runs",
            str(mine), "--json", tmp_path=tmp_path)
    assert r.returncode == 2 and "holds other files (notes.txt)" in r.stderr
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    runs = tmp_path / "runs"
    runs.mkdir()
    for stale in ("optimal-07.npz", "optimal-07.json", "axle-diff-00.npz"):  # an earlier, longer front
        (runs / stale).write_bytes(b"old")
    r = cli("pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal", "--save-runs",
            str(runs), "--json", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in runs.glob("*.npz")) == ["optimal-00.npz", "optimal-01.npz", "optimal-02.npz"]
    assert not (runs / "optimal-07.json").exists()


@pytest.mark.parametrize("name, match", [("", "the recording file name is empty"), ("run.txt", "must end in .rrd"),
                                         ("missing/run.rrd", "does not exist")])
def test_a_bad_recording_name_is_a_usage_error_before_the_solve(tmp_path, name, match):
    """record -o: exit 2 and the usage JSON line, nothing solved (nothing cached) and no file."""
    r = cli("record", "--track", "hairpin", "--ds", "10", "-o", name, "--json", tmp_path=tmp_path)
    assert r.returncode == 2 and match in r.stderr, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "usage"
    assert "solving" not in r.stderr and not list(tmp_path.rglob("*.npz")) and not list(tmp_path.rglob("*.rrd"))


def test_record_json_reports_the_runs_energy(tmp_path):
    """record --json of an energy run carries its energy figures, as solve --json does."""
    rrd = tmp_path / "e.rrd"
    r = cli("record", "--track", "hairpin", "--ds", "10", "--limits", "motors", "--energy-kwh", "0.1", "-o", str(rrd),
            "--json", tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] and doc["energy_kwh"] <= 0.1 * (1 + 1e-6) and doc["regen_kwh"] > 0 and doc["losses_kwh"] > 0
    assert rrd.exists() and doc["path"] == str(rrd)
    # the whole account, as solve --json gives it: net = traction + losses - regenerated
    assert doc["brake_kwh"] > 0 and doc["energy_kwh"] == pytest.approx(
        doc["traction_kwh"] + doc["losses_kwh"] - doc["regen_kwh"], rel=1e-6)


def test_recording_a_run_that_did_not_complete_says_so(tmp_path):
    """record --from of a failed run writes the recording, and its line says the run did not
    complete (it read "wrote x.rrd (42 samples, 9.173 s, ...)" as if 9.173 s were a manoeuvre time)."""
    import dataclasses

    from helpers import circle_trajectory

    run = circle_trajectory(speed_mps=12.0, radius_m=30.0, n=41)
    bad = dataclasses.replace(run, stats=dataclasses.replace(run.stats, status="infeasible",
                                                             message="Infeasible_Problem_Detected"))
    bad.save(tmp_path / "bad.npz")
    r = cli("record", "--from", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "bad.rrd"), tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "(status infeasible): not a completed run" in r.stdout, r.stdout
    r = cli("record", "--from", str(tmp_path / "bad.npz"), "-o", str(tmp_path / "bad.rrd"), "--json", tmp_path=tmp_path)
    assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "infeasible"


@pytest.mark.parametrize("stop", ["signal", "error"])
def test_save_runs_stopped_midway_keeps_the_earlier_front_and_writes_nothing(tmp_path, monkeypatch, capsys, stop):
    """A pareto --save-runs stopped after some of its runs (Ctrl-C, an error) leaves DIR as it was.
    Found by a user walkthrough: Ctrl-C 8 s into a 3-point hairpin front deleted the 24 files of
    the earlier front at once and left 12 of the new one in DIR (exit 130), a half front that
    ``serve --example DIR`` showed as a whole."""
    import signal

    from helpers import circle_trajectory

    import core.study.pareto as pareto
    from app import cli as app_cli
    from app.cliutil import Cancelled
    from core.mintime import MinTimeError

    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    runs = tmp_path / "runs"
    runs.mkdir()
    for name in ("optimal-00.npz", "optimal-00.json", "optimal-01.npz", "optimal-01.json"):
        (runs / name).write_bytes(b"earlier front")

    def stopped_midway(base, *, on_run, **kw):
        for i in range(2):
            on_run("optimal", i, circle_trajectory(speed_mps=10.0, n=21))
        if stop == "signal":
            raise Cancelled(signal.SIGINT)
        raise MinTimeError("the third point failed")

    monkeypatch.setattr(pareto, "pareto_fronts", stopped_midway)
    rc = app_cli.main(["pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal",
                       "--save-runs", str(runs), "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == (130 if stop == "signal" else 1) and doc["ok"] is False
    assert sorted(p.name for p in runs.iterdir()) == ["optimal-00.json", "optimal-00.npz", "optimal-01.json",
                                                      "optimal-01.npz"]
    assert all(p.read_bytes() == b"earlier front" for p in runs.iterdir())
    assert [p.name for p in tmp_path.iterdir() if p.name != "cache"] == ["runs"]  # no staging directory left


def test_an_html_name_that_cannot_be_written_is_a_usage_error_before_the_fronts(tmp_path):
    """`pareto --html d.html` with d.html a directory solved every front and then failed with 'Is a
    directory: .d.html.7732fa5d994d.tmp -> d.html' (exit 1, the fronts lost); now exit 2 at once, as
    for a name under a file (found by a user walkthrough)."""
    (tmp_path / "d.html").mkdir()
    (tmp_path / "f.txt").write_text("x")
    for name, match in ((tmp_path / "d.html", "is a directory, not a place for the chart"),
                        (tmp_path / "f.txt" / "x.html", "f.txt is a file, not a folder")):
        r = cli("pareto", "--track", "hairpin", "--ds", "10", "--points", "2", "--fronts", "optimal", "--html",
                str(name), "--json", tmp_path=tmp_path)
        assert r.returncode == 2 and match in r.stderr, r.stderr
        assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "usage"
        assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))  # nothing solved
