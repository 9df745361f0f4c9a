"""``torquelab solve`` (app/cmd_solve.py)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def solve_cli(*argv, tmp_path, timeout=300):
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    return subprocess.run([sys.executable, "-m", "app.cli", "solve", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


def test_json_last_line_and_out_file(tmp_path):
    out = tmp_path / "hp.npz"
    r = solve_cli("--track", "hairpin", "--ds", "5", "--json", "--out", str(out), tmp_path=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    for key in ("status", "manoeuvre_time_s", "solve_wall_s", "iterations", "n_variables"):
        assert key in doc
    assert doc["ok"] and doc["status"] == "solved" and doc["n_variables"] > 0 and not doc["cached"]
    assert 8.0 < doc["manoeuvre_time_s"] < 10.0
    assert out.exists() and out.with_suffix(".json").exists()
    # second call: from the cache
    r2 = solve_cli("--track", "hairpin", "--ds", "5", "--json", tmp_path=tmp_path)
    doc2 = json.loads(r2.stdout.strip().splitlines()[-1])
    assert doc2["cached"] and doc2["manoeuvre_time_s"] == pytest.approx(doc["manoeuvre_time_s"], rel=1e-12)


def test_bad_input_gives_one_line_errors(tmp_path):
    r = solve_cli("--track", "hairpin", "--powertrain", "warp", tmp_path=tmp_path)
    assert r.returncode == 2
    r = solve_cli("--track", "hairpin", "--ds", "500", tmp_path=tmp_path)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1].startswith("torquelab: error: step ds_m = 500 m is longer than the track")
    r = solve_cli("--track", "nowhere", tmp_path=tmp_path)
    assert r.returncode == 1 and "unknown track" in r.stderr


def test_infeasible_scenario_reports_its_status(tmp_path):
    r = solve_cli("--track", "hairpin", "--v0-kmh", "250", "--json", "--no-cache", tmp_path=tmp_path)
    assert r.returncode == 1
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] is False and doc["status"] in ("infeasible", "failed")
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


def test_solve_and_record_share_the_scenario_options():
    """One definition (cmd_solve.add_scenario_arguments): both commands parse a scenario alike."""
    from app import cli, cmd_solve

    parser, _ = cli.build_parser()
    argv = ["--track", "monaco-last900", "--powertrain", "axle-diff", "--allocation", "causal", "--ds", "2.5",
            "--scheme", "trapezoidal", "--v0-kmh", "free", "--limits", "motors", "--vehicle", "safety2014",
            "--mu", "0.9", "--open", "--run-in-m", "350"]
    solved = parser.parse_args(["solve", *argv])
    recorded = parser.parse_args(["record", *argv, "-o", "x.rrd"])
    for name in ("track", *cmd_solve.SCENARIO_DESTS):
        assert getattr(solved, name) == getattr(recorded, name), name
    assert solved.v0_kmh == "free" and cmd_solve.v0_from_args(solved) is None and solved.ds_m == 2.5 and solved.closed is False
    assert cmd_solve.scenario_from_args(solved) == cmd_solve.scenario_from_args(recorded)


def _bad_files(tmp: Path) -> dict[str, Path]:
    files = {
        "csv": ("bad.csv", "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,5\nfoo,bar,1,1\n"),
        "short_csv": ("short.csv", "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,5,5\n20,0,5,5\n"),
        "geojson": ("bad.geojson", '{"type": "Feature"}'),
        "toml": ("bad.toml", "mass_kg = \n"),
        "toml_value": ("neg.toml", "mass_kg = -3\n"),
        "toml_key": ("key.toml", "wingspan_m = 3\n"),
        "npz": ("junk.npz", "not an npz\n"),
    }
    out = {}
    for key, (name, text) in files.items():
        out[key] = tmp / name
        out[key].write_text(text)
    return out


@pytest.mark.parametrize("case, argv, needle", [
    ("csv", ["--track", "{csv}"], "expected 4 columns"),
    ("short_csv", ["--track", "{short_csv}"], "need at least 4"),
    ("geojson", ["--track", "{geojson}"], "LineString"),
    ("toml", ["--track", "hairpin", "--vehicle", "{toml}"], "not valid TOML"),
    ("toml_value", ["--track", "hairpin", "--vehicle", "{toml_value}"], "mass_kg must be positive"),
    ("toml_key", ["--track", "hairpin", "--vehicle", "{toml_key}"], "wingspan_m"),
    ("npz", ["--track", "hairpin", "--warm-start", "{npz}"], "not a trajectory"),
    ("short_track", ["--track", "hairpin", "--ds", "150"], "shorter than two steps"),
    ("fine_grid", ["--track", "hairpin", "--ds", "0.0001"], "more than 20000"),
    ("run_in", ["--track", "monaco-last900", "--v0-kmh", "free", "--run-in-m", "1e7"], "longer than the rest"),
    ("timeout", ["--track", "hairpin", "--max-wall-s", "0.000001", "--no-cache"], "ended timeout"),
])
def test_bad_files_and_impossible_parameters_are_one_line_errors(case, argv, needle, tmp_path):
    files = _bad_files(tmp_path)
    out = tmp_path / "run.npz"
    argv = [a.format(**files) for a in argv]
    r = solve_cli(*argv, "--out", str(out), tmp_path=tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torquelab: error: ") and needle in lines[0], r.stderr
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert not list(tmp_path.glob("*.tmp*")) and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("command", ["solve", "record"])
@pytest.mark.parametrize("mu", ["3", "2.0001", "0", "-1"])
def test_mu_outside_its_range_is_a_usage_error_naming_the_range(command, mu, tmp_path):
    """'--mu 3' was refused by the scenario as a failed run (exit 1, "status": "error", the message
    naming 'mu', not the option) while '--mu 0' was a usage error (exit 2) whose message gave no range:
    both are refused while parsing now, naming the option and (0, 2], before any track is loaded."""
    argv = ["--track", "hairpin", "--mu", mu, "--json"] + (["-o", str(tmp_path / "x.rrd")] if command == "record" else [])
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "app.cli", command, *argv], capture_output=True, text=True,
                       timeout=120, cwd=ROOT, env=env)
    assert r.returncode == 2, (r.stdout, r.stderr)
    msg = f"argument --mu: must lie in (0, 2], got '{mu}'"
    assert r.stderr.strip().splitlines()[-1] == f"torquelab {command}: error: {msg}", r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc == {"ok": False, "status": "usage", "error": msg}
    assert not (tmp_path / "cache").exists() and not (tmp_path / "x.rrd").exists()


@pytest.mark.parametrize("command", ["solve", "pareto"])
@pytest.mark.parametrize("v0", ["1000", "3.5", "-1"])
def test_v0_outside_its_range_is_a_usage_error_naming_the_range(command, v0, tmp_path):
    """'--v0-kmh 1000' was refused by the scenario as a failed run (exit 1) while '--v0-kmh -1' was a
    usage error without the range: both are usage errors now, naming the option and [3.6, 500] km/h."""
    from app import cmd_solve
    from core.params import V0_RANGE_KMH

    assert cmd_solve.V0_RANGE_KMH == V0_RANGE_KMH  # the CLI's copy of the scenario's range
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "app.cli", command, "--track", "hairpin", "--v0-kmh", v0, "--json"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert r.returncode == 2, (r.stdout, r.stderr)
    alt = " or be 'free'" if command == "solve" else ""
    msg = f"argument --v0-kmh: must lie in [3.6, 500] km/h{alt}, got '{v0}'"
    assert r.stderr.strip().splitlines()[-1] == f"torquelab {command}: error: {msg}", r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"ok": False, "status": "usage", "error": msg}
    assert not (tmp_path / "cache").exists()


def test_mu_at_the_top_of_its_range_solves(tmp_path):
    """The largest legal friction (2) is a solve like any other, not a refusal or a failure."""
    r = solve_cli("--track", "hairpin", "--mu", "2", "--json", tmp_path=tmp_path)
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and doc["ok"] and doc["status"] == "solved", r.stderr
    assert doc["max_friction_use"] == pytest.approx(1.0, abs=1e-3)


def test_infeasible_solve_writes_no_out_file(tmp_path):
    out = tmp_path / "run.npz"
    r = solve_cli("--track", "hairpin", "--v0-kmh", "250", "--no-cache", "--out", str(out), tmp_path=tmp_path)
    assert r.returncode == 1 and "ended infeasible" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_the_starts_the_wall_time_limit_stopped_are_named(tmp_path, monkeypatch, capsys):
    """A result whose record says the wall-time limit stopped one of its starts (a 'solved' causal
    result may come from the optimal reference while the point-mass start was cut off): the JSON
    line names that start and the text says so; a result without one names none. Deterministic:
    the second call's solve returns the first one's run, its record edited (such a run is not
    served from the cache: tests/test_robust_files.py)."""
    from dataclasses import replace

    from app import cli
    from core.mintime import MinTimeProblem
    from core.trajectory import Trajectory

    args = ("--track", "hairpin", "--allocation", "causal", "--ds", "5")
    r = solve_cli(*args, "--json", tmp_path=tmp_path)
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and doc["ok"] and doc["starts_stopped_by_wall_limit"] == []
    (entry,) = (tmp_path / "cache").glob("mintime-*.npz")
    traj = Trajectory.load(entry)
    att = [dict(a) for a in traj.stats.extra["attempts"]]
    assert att[-1]["label"] == "from point mass, eps 0.25"
    att[-1]["status"] = "timeout"
    traj = replace(traj, stats=replace(traj.stats, extra={**traj.stats.extra, "attempts": att}))
    monkeypatch.setattr(MinTimeProblem, "solve", lambda self, **kw: traj)
    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "cache"))
    rc = cli.main(["solve", *args, "--max-wall-s", "60", "--no-cache", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and doc["ok"] and not doc["cached"]
    assert doc["starts_stopped_by_wall_limit"] == ["from point mass, eps 0.25"]
    assert cli.main(["solve", *args, "--max-wall-s", "60", "--no-cache"]) == 0
    text = capsys.readouterr().out
    assert "the wall-time limit stopped 1 of the solver's starts (from point mass, eps 0.25)" in text
