"""Run files and caches are validated, never trusted (issue #15, item 4 and 5 of Deliver).

Every case here is one that used to be accepted: a sidecar that belongs to another npz, NaN
times, an npz without its JSON, wrong types in the JSON, an entry copied under another
scenario's name; and on the writing side: a foreign file in the sidecar's place, special
files, empty names, an npz left without its JSON.
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import circle_trajectory

from core.trajectory import FORMAT, Trajectory, TrajectoryError, check_output, scenario_hash


@pytest.fixture()
def run(tmp_path) -> Path:
    traj = circle_trajectory(speed_mps=10.0, n=41)
    traj = Trajectory(samples=dict(traj.samples), scenario={"kind": "test", "track": "circle"},
                      stats=traj.stats, label="circle")
    return traj.save(tmp_path / "run.npz")


def _edit_sidecar(npz: Path, fn) -> None:
    j = npz.with_suffix(".json")
    meta = json.loads(j.read_text())
    out = fn(meta)
    j.write_text(json.dumps(meta if out is None else out))


def test_roundtrip_carries_format_hash_and_digest(run):
    meta = json.loads(run.with_suffix(".json").read_text())
    assert meta["format"] == FORMAT and meta["format_version"] == 2
    assert meta["scenario_hash"] == scenario_hash(meta["scenario"])
    assert len(meta["npz_sha256"]) == 64
    back = Trajectory.load(run)
    assert back.label == "circle" and back.n_samples == 41


def test_npz_without_sidecar_is_refused(run):
    run.with_suffix(".json").unlink()
    with pytest.raises(TrajectoryError, match="sidecar run.json is missing"):
        Trajectory.load(run)


def test_sidecar_of_another_npz_is_refused(run, tmp_path):
    other = circle_trajectory(speed_mps=12.0, n=41).save(tmp_path / "other.npz")
    shutil.copy(other.with_suffix(".json"), run.with_suffix(".json"))
    with pytest.raises(TrajectoryError, match="npz_sha256"):
        Trajectory.load(run)


@pytest.mark.parametrize("edit, field", [
    (lambda m: [1, 2, 3], "JSON object"),
    (lambda m: m.update(label=7), "'label'"),
    (lambda m: m.update(scenario=[1]), "'scenario'"),
    (lambda m: m.update(stats="solved"), "'stats'"),
    (lambda m: m["stats"].update(iterations="many"), "stats.iterations"),
    (lambda m: m["stats"].update(status="great"), "stats.status"),
    (lambda m: m.update(format="someone-else/1"), "unknown format"),
    (lambda m: m["scenario"].update(track="hairpin"), "scenario_hash"),
    (lambda m: m.update(n_samples=3), "n_samples"),
])
def test_sidecar_with_wrong_fields_names_the_field(run, edit, field):
    _edit_sidecar(run, edit)
    with pytest.raises(TrajectoryError, match=field) as ei:
        Trajectory.load(run)
    assert "\n" not in str(ei.value) and "run." in str(ei.value)


def _rewrite_npz(npz: Path, change) -> None:
    """Change the arrays and keep the sidecar's digest in step (a file that is otherwise sound)."""
    with np.load(npz) as z:
        samples = {k: z[k] for k in z.files}
    change(samples)
    np.savez_compressed(npz, **samples)
    import hashlib
    _edit_sidecar(npz, lambda m: m.update(npz_sha256=hashlib.sha256(npz.read_bytes()).hexdigest()))


def test_nan_times_are_refused(run):
    _rewrite_npz(run, lambda s: s["t_s"].__setitem__(5, np.nan))
    with pytest.raises(TrajectoryError, match="'t_s' is not finite"):
        Trajectory.load(run)


def test_string_arrays_are_refused(run):
    _rewrite_npz(run, lambda s: s.__setitem__("x_m", np.array(["a"] * 41)))
    with pytest.raises(TrajectoryError, match="'x_m' holds"):
        Trajectory.load(run)


def test_directory_and_missing_files(tmp_path):
    (tmp_path / "d.npz").mkdir()
    with pytest.raises(TrajectoryError, match="is a directory"):
        Trajectory.load(tmp_path / "d.npz")
    with pytest.raises(TrajectoryError, match="not found"):
        Trajectory.load(tmp_path / "nothing.npz")


def test_expect_hash(run):
    with pytest.raises(TrajectoryError, match="not 0000"):
        Trajectory.load(run, expect_hash="0000000000000000")


# -- writing -------------------------------------------------------------------------------
def test_foreign_sidecar_is_not_replaced(tmp_path):
    mine = tmp_path / "results.json"
    mine.write_text('{"my": "data"}')
    traj = circle_trajectory(speed_mps=10.0, n=41)
    with pytest.raises(TrajectoryError, match="not written by TorqueLab"):
        traj.save(tmp_path / "results.npz")
    assert mine.read_text() == '{"my": "data"}' and not (tmp_path / "results.npz").exists()
    traj.save(tmp_path / "results.npz", force=True)
    assert Trajectory.load(tmp_path / "results.npz").n_samples == 41


def test_own_output_is_replaced_and_reported(run):
    chk = check_output(run)
    assert set(chk.replaces) == {run, run.with_suffix(".json")}
    Trajectory.load(run).save(run)


@pytest.mark.parametrize("name, needle", [
    ("", "empty"), ("   ", "empty"), ("results.json", "ends in .npz"), ("/dev/null", "special file"),
    # a bare '.npz' (or 'runs/.npz') has no suffix for pathlib: `solve --out .npz` wrote the hidden
    # files .npz.npz and .npz.json (found by a user walkthrough)
    (".npz", "output name is empty"), ("runs/.npz", "output name is empty"),
])
def test_bad_output_names(name, needle):
    with pytest.raises(TrajectoryError, match=needle):
        check_output(name)


def test_directory_in_the_sidecars_place_leaves_nothing(tmp_path):
    (tmp_path / "run.json").mkdir()
    with pytest.raises(TrajectoryError, match="directory"):
        circle_trajectory(speed_mps=10.0, n=41).save(tmp_path / "run.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]


def test_failed_sidecar_rename_removes_the_npz(tmp_path, monkeypatch):
    """A crash (here: a full disk) at the sidecar leaves no npz behind, and no temporary file."""
    real = os.replace

    def replace(src, dst):
        if str(dst).endswith(".json"):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError):
        circle_trajectory(speed_mps=10.0, n=41).save(tmp_path / "run.npz")
    assert list(tmp_path.iterdir()) == []


def test_files_get_the_umask_mode_and_import_leaves_the_umask(tmp_path):
    code = ("import os, threading; os.umask(0o027); seen = []\n"
            "def watch():\n"
            "    for _ in range(2000): seen.append(os.umask(0o027))\n"
            "t = threading.Thread(target=watch); t.start(); import core.trajectory; t.join()\n"
            "print(sorted(set(seen)))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent)
    assert res.stdout.strip() == str([0o027]), res.stderr
    old = os.umask(0o027)
    try:
        p = circle_trajectory(speed_mps=10.0, n=41).save(tmp_path / "run.npz")
    finally:
        os.umask(old)
    for f in (p, p.with_suffix(".json")):
        assert stat.S_IMODE(f.stat().st_mode) == 0o640


# -- the result cache ------------------------------------------------------------------------
def _solve_json(capsys, *argv) -> dict:
    from app import cli

    rc = cli.main(["solve", "--track", "hairpin", "--ds", "5", "--json", *argv])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (rc == 0) == doc["ok"], doc
    return doc


@pytest.fixture()
def cache(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("TORQUELAB_CACHE", str(d))
    return d


def _entry(cache: Path, **scenario) -> Path:
    from core import mintime

    return mintime.cache_path(mintime.Scenario(track="hairpin", ds_m=5.0, **scenario), cache)


def test_bad_cache_entries_are_resolved_and_reported_uncached(cache, capsys):
    first = _solve_json(capsys)
    assert first["ok"] and not first["cached"]
    entry = _entry(cache)
    assert _solve_json(capsys)["cached"]
    for spoil in (lambda: _rewrite_npz(entry, lambda s: s["t_s"].__setitem__(slice(None), np.nan)),
                  lambda: entry.with_suffix(".json").write_text("[1, 2, 3]"),
                  lambda: _edit_sidecar(entry, lambda m: m.update(label=7)),
                  lambda: entry.with_suffix(".json").unlink()):
        spoil()
        doc = _solve_json(capsys)
        assert doc["ok"] and doc["cached"] is False and doc["manoeuvre_time_s"] == pytest.approx(
            first["manoeuvre_time_s"], rel=1e-9)
        assert _solve_json(capsys)["cached"]  # the entry was replaced by a sound one


def test_entry_copied_under_another_scenarios_name_is_not_served(cache, capsys):
    from core import mintime

    _solve_json(capsys)
    src, dst = _entry(cache), _entry(cache, mu=0.8)
    for a, b in ((src, dst), (src.with_suffix(".json"), dst.with_suffix(".json"))):
        shutil.copy(a, b)
    assert mintime.load_cached(mintime.Scenario(track="hairpin", ds_m=5.0, mu=0.8), cache) is None


def test_dashboard_cache_skips_bad_entries_with_a_log_line(tmp_path, caplog):
    from app.dashboard.runs import RunStore

    good = RunStore(tmp_path)
    for v in (10.0, 11.0, 12.0):
        t = circle_trajectory(speed_mps=v, n=41)
        good.add(Trajectory(samples=dict(t.samples), scenario={"v": v}, stats=t.stats, label=f"v{v}"))
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 3
    files[0].with_suffix(".json").write_text('{"format": "torquelab-trajectory/2", "label": 7}')
    shutil.copy(files[1], tmp_path / "0123456789abcdef.npz")  # copied under another name
    shutil.copy(files[1].with_suffix(".json"), tmp_path / "0123456789abcdef.json")
    store = RunStore(tmp_path)
    with caplog.at_level("WARNING"):
        assert store.load_cache() == 2
    assert sum("skipping cached run" in r.getMessage() for r in caplog.records) == 2


def test_a_run_with_starts_stopped_by_the_wall_limit_is_neither_cached_nor_served(cache, monkeypatch):
    """Found by a user walkthrough: `solve --track hairpin --allocation causal --limits motors
    --max-wall-s 1.4` ended solved with its point-mass start stopped by the limit, and the same solve
    without a limit then answered from the cache ('"cached": true', the stopped start still listed):
    the longer limit that 'may find a faster run' was never tried."""
    from dataclasses import replace

    from core import mintime
    from core.mintime import api

    sc = mintime.Scenario(track="hairpin", ds_m=5.0)
    t = circle_trajectory(speed_mps=10.0, n=41)
    attempts = [{"label": "from optimal", "status": "solved"}, {"label": "from point mass", "status": "timeout"}]
    run = Trajectory(samples=dict(t.samples), scenario=sc.to_dict(), label="hairpin",
                     stats=replace(t.stats, status="solved", extra={"attempts": attempts}))
    calls = []

    def fake_solve(self, **kw):
        calls.append(kw.get("max_wall_s"))
        return run

    monkeypatch.setattr(api.MinTimeProblem, "solve", fake_solve)
    assert mintime.solve(sc, max_wall_s=1.4).stats.status == "solved"
    assert not mintime.cache_path(sc, cache).exists()  # not written
    run.save(mintime.cache_path(sc, cache))  # an entry written by an earlier version
    assert mintime.load_cached(sc, cache) is None  # not served
    mintime.solve(sc)
    assert calls == [1.4, None]
    whole = replace(run, stats=replace(run.stats, extra={"attempts": attempts[:1]}))
    whole.save(mintime.cache_path(sc, cache), force=True)
    assert mintime.load_cached(sc, cache) is not None  # a run no limit stopped is served


def test_a_long_file_name_that_fits_is_written(tmp_path):
    """A 245-character name fits a file system's 255 bytes, but its temporary name beside it
    ('.NAME.HEX.tmp') did not: `solve --out` and `record -o` failed after the work with 'File name
    too long: .yyy...' (found by a user walkthrough)."""
    from app.recording import record_trajectory

    run = circle_trajectory(speed_mps=10.0, n=21)
    name = "y" * 245
    p = run.save(tmp_path / f"{name}.npz")
    assert Trajectory.load(p).n_samples == 21 and p.with_suffix(".json").exists()
    rrd = record_trajectory(run, tmp_path / f"{name}.rrd")
    assert Path(rrd).stat().st_size > 0
    assert sorted(f.suffix for f in tmp_path.iterdir()) == [".json", ".npz", ".rrd"]  # no temporary file left
