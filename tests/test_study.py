"""Studies (core/study: spec, table, runner; app/cmd_study.py; app/study_report.py)."""
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import free_port

from core.study.run import chains, run_case, run_study
from core.study.spec import StudyError, load_study, study_from_dict
from core.study.table import ResultsTable, TableError, columns, compact, read_table

ROOT = Path(__file__).resolve().parent.parent

SMALL = {  # 4 cases, 2 chains of 2 along mu: a few seconds serially
    "name": "small", "continuation": "warm", "base": {"track": "hairpin", "limits": "motors"},
    "axes": {"powertrain": ["4wim-2ws", "axle-diff"], "mu": [0.9, 1.0]},
}


def _write(tmp_path, data, name="s.toml"):
    lines = []
    for k in ("name", "kind", "continuation"):
        if k in data:
            lines.append(f"{k} = {json.dumps(data[k])}")
    for table in ("base", "axes"):
        if table in data:
            lines.append(f"[{table}]")
            for k, v in data[table].items():
                lines.append(f"{json.dumps(k)} = {json.dumps(v)}")
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


# ---- spec ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("data, msg", [
    ({"axes": {"mu_typo": [1.0]}}, "axis 'mu_typo': no such mintime scenario field"),
    ({"axes": {"mu": []}}, "axis 'mu' is empty"),
    ({"axes": {"mu": ["high"]}}, "axis 'mu': value 'high' has the wrong type"),
    ({"axes": {"energy_kwh": [float("nan")]}}, "axis 'energy_kwh': value nan is not a finite number"),
    ({"axes": {"energy_kwh": [float("inf")]}}, "axis 'energy_kwh': value inf is not a finite number"),
    ({"base": {"energy": False}, "axes": {"energy_kwh": [0.2]}},
     "energy = false with energy_kwh = 0.2: a budget or a time bound needs the energy model; drop energy = false"),
    ({"base": {"energy": False, "time_s": 9.5}, "axes": {"mu": [1.0]}}, "energy = false with time_s = 9.5"),
    ({"axes": {"vehicle.wings": [1.0]}}, "axis 'vehicle.wings': no such vehicle parameter"),
    ({"axes": {"vehicle.mass_kg": ["heavy"]}}, "axis 'vehicle.mass_kg': expected a number"),
    ({"axes": {"mu": 1.0}}, "axis 'mu': expected a list"),
    ({"axes": {"mu": [3.0]}}, "case 0 (mu=3.0): mu must lie in (0, 2]"),
    ({"axes": {"vehicle.mass_kg": [-5.0]}}, "case 0 (vehicle.mass_kg=-5.0): mass_kg must be positive"),
    ({"axes": {"track": ["nowhere"]}}, "case 0 (track='nowhere'): unknown track"),
    ({"axes": {"mu": [1.0, 1.0]}}, "cases 0 and 1 are the same scenario"),
    ({}, "a study needs [axes] or [[cases]]"),
    ({"axes": {"mu": [1.0]}, "continuation": "lukewarm"}, "continuation must be one of"),
])
def test_bad_studies_fail_before_running_with_one_line(data, msg):
    with pytest.raises(StudyError) as e:
        study_from_dict({"name": "bad", **data}).build_cases()
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_bad_files(tmp_path):
    with pytest.raises(StudyError, match="no such study file"):
        load_study(tmp_path / "none.toml")
    (tmp_path / "b.toml").write_text("name = [\n")
    with pytest.raises(StudyError, match="invalid TOML"):
        load_study(tmp_path / "b.toml")
    (tmp_path / "c.toml").write_text("name = 'x'\nsweep = 1\n[axes]\nmu = [1.0]\n")
    with pytest.raises(StudyError, match="unknown key 'sweep'"):
        load_study(tmp_path / "c.toml")


def test_grid_aliases_vehicle_axes_and_chains():
    st = study_from_dict({"name": "g", "base": {"track": "hairpin", "vehicle": {"cog_height_m": 0.5}},
                          "axes": {"powertrain": ["4wim-2ws", "axle-diff"], "mass": [1000, 1200], "mu": [0.8, 1.0, 0.9]}})
    cases = st.build_cases()
    assert len(cases) == 12 and st.axis_names == ["powertrain", "vehicle.mass_kg", "mu"]
    assert cases[0].scenario.vehicle.mass_kg == 1000.0 and cases[0].scenario.vehicle.cog_height_m == 0.5
    ch = chains(st, cases)
    assert len(ch) == 4 and all([c.value("mu") for c in g] == [0.8, 0.9, 1.0] for g in ch)
    assert st.continuation == "check"  # the default: warm and cold, the faster kept
    cold = study_from_dict({**st.to_dict(), "continuation": "cold", "base": {"track": "hairpin"},
                            "axes": {"mu": [0.8, 1.0]}, "cases": []})
    assert [len(g) for g in chains(cold, cold.build_cases())] == [1, 1]


def test_bundled_studies_are_valid():
    for p in sorted((ROOT / "assets" / "studies").glob("*.toml")):
        st = load_study(p)
        assert st.build_cases(), p.name
    pt = load_study(ROOT / "assets" / "studies" / "powertrains.toml")
    assert len(pt.build_cases()) == 18


# ---- table --------------------------------------------------------------------------------------
def test_table_appends_whole_rows_drops_a_torn_one_and_compacts(tmp_path):
    hdr = columns(["mu"])
    t = ResultsTable(tmp_path / "r.csv", hdr)
    t.append({"case": 1, "mu": 0.9, "status": "failed", "ok": False, "message": "a, \"quoted\"\nmessage"})
    t.append({"case": 0, "mu": 0.8, "status": "solved", "ok": True, "time_s": 9.5, "iterations": 12})
    t.append({"case": 1, "mu": 0.9, "status": "solved", "ok": True, "time_s": 9.25})
    with open(t.path, "a") as fh:  # a crash in the middle of a row
        fh.write("2,1.0,solv")
    t2 = ResultsTable(t.path, hdr)  # reopening cuts the torn row
    assert len(t2.rows()) == 3 and t.path.read_text().endswith("\n")
    _, rows = read_table(t.path)
    assert [r["case"] for r in rows] == [0, 1] and rows[1]["time_s"] == 9.25 and rows[0]["iterations"] == 12
    assert rows[0]["mu"] == 0.8 and rows[0]["ok"] is True
    compact(t2)
    assert len(t2.rows()) == 2
    with pytest.raises(TableError, match="not this study's"):
        ResultsTable(t.path, columns(["mass"]))
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(TableError, match="not a study results table"):
        read_table(tmp_path / "x.csv")
    # a field over csv's limit of 131072 characters: the table's error, not a traceback (`study run`
    # and `study report` ended in '_csv.Error: field larger than field limit'; found by a user walkthrough)
    (tmp_path / "long.csv").write_text("case,mu\n0," + "9" * 200_000 + "\n")
    with pytest.raises(TableError, match=r"long.csv: line 2: field larger than field limit"):
        read_table(tmp_path / "long.csv")
    (tmp_path / "long.csv").write_text("c" * 200_000 + ",mu\n")
    with pytest.raises(TableError, match=r"long.csv: not a study results table \(field larger"):
        ResultsTable(tmp_path / "long.csv", hdr)


# ---- running ------------------------------------------------------------------------------------
def _cmp(rows_a, rows_b, tol=1e-4):
    assert [r["case"] for r in rows_a] == [r["case"] for r in rows_b]
    for a, b in zip(rows_a, rows_b):
        assert (a["status"], a["ok"], a["scenario_hash"]) == (b["status"], b["ok"], b["scenario_hash"])
        assert a["time_s"] == pytest.approx(b["time_s"], abs=tol)


def test_a_time_bound_axis_keeps_its_bound_and_the_time_found_apart(tmp_path):
    """An axis named like a result column (``time_s``: the time bound of minimum-energy cases) has
    the column ``axis:time_s``: the header names ``time_s`` once, the row keeps the bound and the
    time found; a refused bound is a refused row with no time; no d_time_* for minimum energy."""
    st = study_from_dict({"name": "bounds", "base": {"track": "hairpin", "limits": "motors", "ds_m": 10.0},
                          "axes": {"time_s": [9.0, 10.5]}})
    res = run_study(st, tmp_path / "t", executor="serial")
    header, rows = read_table(res.table_path)
    assert header.count("time_s") == 1 and header[1] == "axis:time_s"
    refused, ok = rows
    assert refused["axis:time_s"] == 9.0 and refused["status"] == "refused" and refused["time_s"] is None
    assert "below the minimum time found" in refused["message"]
    assert ok["axis:time_s"] == 10.5 and ok["ok"] and ok["time_s"] == pytest.approx(10.5, rel=1e-6)
    assert ok["d_time_d_mu"] is None and "_objective" not in ok


@pytest.mark.slow
def test_serial_run_resume_retry_and_warm_starts(tmp_path):
    st = study_from_dict(SMALL)
    res = run_study(st, tmp_path / "s", executor="serial")
    assert res.ok and res.n_run == 4
    _, rows = read_table(res.table_path)
    assert [r["warm_from"] for r in rows] == [None, 0, None, 2]  # along mu, from the solved neighbour
    assert all(r["ok"] and (tmp_path / "s" / r["trajectory"]).exists() for r in rows)
    assert rows[1]["time_s"] < rows[0]["time_s"]  # more friction, faster
    # a rerun finds every case in the table: nothing runs
    again = run_study(st, tmp_path / "s", executor="serial")
    assert again.ok and again.n_run == 0
    # the table lost: every case comes from the result cache, and no iteration is counted as run now
    # (study run --json's "iterations" summed the cached cases' iterations)
    res.table_path.unlink()
    cached = run_study(st, tmp_path / "s", executor="serial")
    assert cached.ok and cached.n_run == 4 and cached.iterations == 0 < res.iterations
    assert all(r["message"] == "from the result cache" for r in read_table(cached.table_path)[1])
    # another study in the same directory is refused
    with pytest.raises(StudyError, match="holds another study"):
        run_study(study_from_dict({**SMALL, "axes": {"mu": [0.7]}}), tmp_path / "s", executor="serial")
    # a failing case (iteration limit) is skipped on rerun unless retry_failed
    bad = study_from_dict({"name": "bad", "base": {"track": "hairpin", "options": {"max_iter": 2}}, "axes": {"mu": [1.0]}})
    r1 = run_study(bad, tmp_path / "b", executor="serial")
    assert not r1.ok and r1.n_failed == 1
    assert read_table(r1.table_path)[1][0]["status"] == "failed"
    assert run_study(bad, tmp_path / "b", executor="serial").n_run == 0
    r3 = run_study(bad, tmp_path / "b", executor="serial", retry_failed=True)
    assert r3.n_run == 1 and len(read_table(r3.table_path)[1]) == 1  # one row per case after the retry


def test_a_case_solved_on_retry_leaves_no_failed_file_beside_its_result(tmp_path):
    """A case that timed out, then solved with --retry-failed, kept its mintime-<hash>.failed.npz and
    .failed.json next to its result in DIR/runs (found by a user walkthrough)."""
    st = study_from_dict({"name": "retry", "base": {"track": "hairpin", "ds_m": 10.0}, "axes": {"mu": [1.0]}})
    first = run_study(st, tmp_path / "r", executor="serial", max_case_wall_s=0.01)
    assert not first.ok
    runs = tmp_path / "r" / "runs"
    assert sorted(p.suffix for p in runs.glob("*.failed.*")) == [".json", ".npz"]
    again = run_study(st, tmp_path / "r", executor="serial", retry_failed=True)
    assert again.ok and again.n_run == 1
    assert not list(runs.glob("*.failed.*")), sorted(p.name for p in runs.iterdir())
    assert (tmp_path / "r" / read_table(again.table_path)[1][0]["trajectory"]).exists()


@pytest.mark.slow
def test_two_threads_in_one_process_give_the_serial_results(tmp_path):
    """docs/pitfalls.md "Studies on several workers": one cached transcription per structure, one callback."""
    cases = study_from_dict(SMALL).build_cases()
    serial = [run_case({"case": c.index, "kind": "mintime", "scenario": c.scenario, "dir": str(tmp_path / "a"),
                        "mode": "cold"}) for c in cases]
    out: dict[int, dict] = {}

    def work(cs):
        for c in cs:
            out[c.index] = run_case({"case": c.index, "kind": "mintime", "scenario": c.scenario,
                                     "dir": str(tmp_path / "b"), "mode": "cold"})

    th = [threading.Thread(target=work, args=(cases[i::2],)) for i in range(2)]
    for t in th:
        t.start()
    for t in th:
        t.join()
    for s in serial:
        b = out[s["case"]]
        assert b["status"] == s["status"] == "solved" and b["time_s"] == pytest.approx(s["time_s"], rel=1e-9)


@pytest.mark.slow
def test_pool_of_two_gives_the_serial_table(tmp_path):
    st = study_from_dict(SMALL)
    a = run_study(st, tmp_path / "serial", executor="serial")
    b = run_study(st, tmp_path / "pool", executor="pool", workers=2)
    assert a.ok and b.ok
    # a case that the idle worker takes from the other's chain starts cold, and whether one is taken
    # depends on which worker finishes first: warm and cold starts of these cases reach local optima
    # up to 7 ms apart (axle-diff mu 1.0: 9.4339 s cold, 9.4410 s warm), so the tables agree to 20 ms
    _cmp(sorted(read_table(a.table_path)[1], key=lambda r: r["case"]),
         sorted(read_table(b.table_path)[1], key=lambda r: r["case"]), tol=0.02)
    assert len({r["worker"] for r in read_table(b.table_path)[1]}) == 2


def _worker_threads_env():
    return os.environ.get("OPENBLAS_NUM_THREADS"), os.environ.get("OMP_NUM_THREADS"), len(os.listdir("/proc/self/task"))


def test_pool_workers_run_one_blas_thread_and_are_gone_after_the_study(tmp_path):
    """A pool worker starts with one BLAS/OpenMP thread (two workers on two cores would otherwise run
    four OpenBLAS threads), this process's environment is left as it was, and every worker process has
    exited when the study returns (a slot with nothing left lets its worker go early)."""
    import multiprocessing

    from core.study.run import WORKER_ENV, PoolExecutor

    before = {k: os.environ.get(k) for k in WORKER_ENV}
    ex = PoolExecutor(2)
    try:
        got = [ex._pools[i].submit(_worker_threads_env).result(timeout=60) for i in range(2)]
    finally:
        ex.close()
    assert all(g[:2] == ("1", "1") for g in got), got
    assert all(g[2] == 1 for g in got), got  # numpy and CasADi imported (warm-up), still one thread
    assert {k: os.environ.get(k) for k in WORKER_ENV} == before
    assert not multiprocessing.active_children()
    res = run_study(study_from_dict(SMALL), tmp_path / "pool", executor="pool", workers=2)
    assert res.ok and res.n_run == 4
    assert not multiprocessing.active_children()


def test_close_waits_for_the_workers_of_restarted_slots_too():
    """A restarted slot (its pool broken: a worker died) leaves its former pool's worker behind; close()
    waits for it as for the others, so no worker process outlives the executor."""
    import multiprocessing
    import time

    from core.study.run import PoolExecutor

    ex = PoolExecutor(1)
    try:
        ex._pools[0].submit(os.getpid).result(timeout=60)  # the worker is up
        ex._pools[0].submit(time.sleep, 4.0)  # ... and busy when its slot is restarted
        time.sleep(0.5)
        ex.restart(0)
    finally:
        ex.close()
    assert not multiprocessing.active_children()


@pytest.mark.slow
def test_one_long_chain_is_split_across_two_workers(tmp_path):
    """Fewer chains than slots: the idle worker takes the upper half of the chain (its first case
    cold), so both workers solve, and each case's optimum is the
    serial one (warm and cold both solved: continuation check)."""
    st = study_from_dict({"name": "one-chain", "continuation": "check",
                          "base": {"track": "hairpin", "limits": "motors", "ds_m": 10.0},
                          "axes": {"mu": [0.8, 0.9, 1.0, 1.1, 1.2]}})
    assert len(chains(st, st.build_cases())) == 1
    a = run_study(st, tmp_path / "serial", executor="serial")
    b = run_study(st, tmp_path / "pool", executor="pool", workers=2)
    assert a.ok and b.ok and b.n_run == 5
    ra = sorted(read_table(a.table_path)[1], key=lambda r: r["case"])
    rb = sorted(read_table(b.table_path)[1], key=lambda r: r["case"])
    assert len({r["worker"] for r in rb}) == 2  # the chain was split
    _cmp(ra, rb, tol=0.02)  # a taken half starts cold: local optima a few ms apart (test_pool_of_two)
    # a warm start comes only from the case just below on the chain (a taken half starts cold; how
    # many halves are taken depends on which worker finishes first)
    assert all(r["warm_from"] is None or r["warm_from"] == r["case"] - 1 for r in rb)
    assert any(r["warm_from"] is not None for r in rb)  # continuation still works within each half


@pytest.mark.slow
def test_dask_scheduler_two_workers_one_killed_mid_study(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1; one is killed once the
    first rows are in: the study completes with every case once, and the table matches the serial one."""
    dask = Path(sys.executable).parent / "dask"
    st = study_from_dict({**SMALL, "axes": {"powertrain": ["4wim-2ws", "axle-diff"], "mu": [0.8, 0.9, 1.0]}})
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        workers = [subprocess.Popen([str(dask), "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                     "--host", "127.0.0.1", "--name", f"w{i}"], env=env, cwd=ROOT,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(2)]
        procs += workers
        from core.study.run import DaskExecutor

        t_end = time.monotonic() + 60
        ex = None
        while time.monotonic() < t_end:
            try:
                ex = DaskExecutor(addr, connect_timeout_s=5)
                if ex.n_slots == 2:
                    break
                ex.close()
                ex = None
            except StudyError:
                pass
            time.sleep(1)
        assert ex is not None and ex.n_slots == 2
        killed = []

        def progress(p):
            if p.done >= 2 and not killed:
                workers[0].kill()
                killed.append(p.done)

        try:
            res = run_study(st, tmp_path / "dask", executor_obj=ex, progress=progress)
        finally:
            ex.close()
        assert killed and killed[0] < res.n_cases
        assert res.ok and res.n_run == 6
        rows = read_table(res.table_path)[1]
        lines = res.table_path.read_text().strip().splitlines()
        assert len(lines) == 1 + 6  # no row duplicated or lost
        ref = run_study(st, tmp_path / "serial", executor="serial")
        _cmp(read_table(ref.table_path)[1], rows, tol=0.02)  # taken halves start cold (test_pool_of_two)
    finally:
        for p in procs[::-1]:
            p.kill()
            p.wait(timeout=30)


# ---- command line -------------------------------------------------------------------------------
def _cli(*argv, timeout=600):
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_cli_run_and_report(tmp_path):
    p = _write(tmp_path, {**SMALL, "axes": {"mu": [0.9, 1.0]}})
    r = _cli("study", "run", str(p), "--executor", "serial", "--out", str(tmp_path / "o"), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] and doc["cases"] == doc["solved"] == 2 and doc["failed"] == 0
    r = _cli("study", "report", str(tmp_path / "o"), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    assert [x["case"] for x in rep["ranking"]] == [1, 0] and rep["axes"] == ["mu"]
    html = (tmp_path / "o" / "report.html").read_text()
    assert "manoeuvre time against mu" in html and "plotly" in html and "<script src=" not in html
    r = _cli("study", "report", str(tmp_path / "o"))
    assert r.returncode == 0 and "2/2 cases solved" in r.stdout


def test_cli_errors_are_one_line(tmp_path):
    p = _write(tmp_path, {"name": "x", "axes": {"muu": [1.0]}})
    r = _cli("study", "run", str(p), "--out", str(tmp_path / "o"))
    assert r.returncode == 1 and r.stderr.strip().splitlines()[-1].startswith("torquelab: error: axis 'muu'")
    assert not (tmp_path / "o").exists()  # nothing written before the study is valid
    r = _cli("study", "report", str(tmp_path / "none"))
    assert r.returncode == 1 and "no such study directory" in r.stderr
    r = _cli("study", "run", str(p))
    assert r.returncode == 2


def test_a_pool_whose_second_worker_cannot_start_leaves_no_first_worker(monkeypatch):
    """PoolExecutor(2) whose second worker fails to start: the error comes out and the first worker,
    already started, is gone with it."""
    import multiprocessing

    from core.study.run import PoolExecutor

    real, calls = PoolExecutor._new, []

    def flaky(self):
        calls.append(1)
        if len(calls) == 2:
            raise OSError("no more processes")
        return real(self)

    monkeypatch.setattr(PoolExecutor, "_new", flaky)
    with pytest.raises(OSError, match="no more processes"):
        PoolExecutor(2)
    assert len(calls) == 2
    assert not multiprocessing.active_children()


def test_an_energy_study_of_a_vehicle_without_energy_is_refused_before_running(tmp_path):
    """Budgets swept on a vehicle without [energy]: one line before any case runs (each case failed
    on it, one by one)."""
    src = (Path(__file__).resolve().parents[1] / "assets" / "vehicles" / "mintime2014.toml").read_text()
    plain = tmp_path / "plain.toml"
    plain.write_text(src.split("\n[energy]")[0] + "\n")
    st = study_from_dict({"name": "e", "base": {"track": "hairpin", "vehicle": str(plain)}, "axes": {"energy_kwh": [0.1, 0.05]}})
    with pytest.raises(StudyError, match=r"case 0: vehicle .* has no \[energy\] section"):
        run_study(st, tmp_path / "s", executor="serial")
    assert not (tmp_path / "s" / "results.csv").exists()


def test_an_explicit_case_shows_the_base_value_of_an_axis_it_leaves_out(tmp_path):
    """[[cases]] that set different names: each row shows every axis, the base's value where the
    case does not set it (a blank cell read as "unknown"; found by a user walkthrough)."""
    from core.study.spec import Study
    from core.study.table import read_table

    st = Study(name="explicit", base=(("track", "hairpin"), ("ds_m", 10.0), ("v0_kmh", 100.0)),
               cases=((("mu", 0.8),), (("mu", 0.9), ("v0_kmh", 80.0))), continuation="cold")
    assert run_study(st, tmp_path / "s", executor="serial").ok
    header, rows = read_table(tmp_path / "s" / "results.csv")
    assert header[1:3] == ["mu", "v0_kmh"]
    assert [(r["mu"], r["v0_kmh"]) for r in rows] == [(0.8, 100.0), (0.9, 80.0)]


def test_a_pool_starts_no_more_workers_than_cases_to_run(tmp_path):
    """``study run --workers 6`` of a one-case study started six worker processes (each importing the
    solver: 440 MB after 4 s and growing; --workers 100 would start a hundred) for one case; a rerun
    with every case done started them all again for none (found by a user walkthrough)."""
    import multiprocessing

    st = study_from_dict({**SMALL, "axes": {"mu": [0.9]}, "base": {"track": "hairpin", "ds_m": 10.0}})
    res = run_study(st, tmp_path / "s", executor="pool", workers=6)
    assert res.ok and res.n_run == 1 and res.executor == "process pool of 1"
    again = run_study(st, tmp_path / "s", executor="pool", workers=6)
    assert again.ok and again.n_run == 0 and again.executor == "process pool of 1"
    assert not multiprocessing.active_children()


def test_the_report_ranks_only_finite_times(tmp_path):
    """A results row with ok true and a time of nan (a table edited or damaged by hand) was ranked
    first by `study report` ("rank": 1, "time_s": null) and an infinite one ranked (found by a user
    walkthrough)."""
    from app.study_report import ranking

    rows = [{"case": 0, "mu": 0.7, "ok": True, "time_s": float("nan")},
            {"case": 1, "mu": 0.8, "ok": True, "time_s": 9.5},
            {"case": 2, "mu": 0.9, "ok": True, "time_s": float("inf")},
            {"case": 3, "mu": 1.0, "ok": True, "time_s": 9.2}]
    assert [(r["rank"], r["case"]) for r in ranking(["mu"], rows)] == [(1, 3), (2, 1)]


@pytest.mark.parametrize("out", ["file", "/dev/null"])
def test_an_output_that_is_not_a_directory_is_named(tmp_path, out):
    """`study run s.toml --out /dev/null` said 'torquelab: error: File exists: /dev/null' (found by a
    user walkthrough)."""
    st = study_from_dict({**SMALL, "axes": {"mu": [0.9]}})
    path = tmp_path / out if out == "file" else Path(out)
    if out == "file":
        path.write_text("mine")
    with pytest.raises(StudyError, match=r"is a (file|special file), not a study directory"):
        run_study(st, path, executor="serial")
    if out == "file":
        assert path.read_text() == "mine"


def test_a_local_dask_cluster_says_nothing_when_port_8787_is_taken():
    """`study run --executor dask` printed distributed's 'UserWarning: Port 8787 is already in use.
    Perhaps you already have a cluster running?' (four lines on stderr) when another cluster held
    the port (found by a user walkthrough): the LocalCluster has no dashboard, its HTTP server
    takes a free port."""
    pytest.importorskip("distributed")
    import socket
    import warnings

    from core.study.run import DaskExecutor

    sock = socket.socket()
    try:
        try:
            sock.bind(("127.0.0.1", 8787))
            sock.listen()
        except OSError:  # taken already: the case under test
            pass
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ex = DaskExecutor(workers=1)
            ex.close()
    finally:
        sock.close()
    assert not [w for w in caught if "already in use" in str(w.message)], [str(w.message) for w in caught]


def test_a_scheduler_address_that_is_no_dask_scheduler_is_a_one_line_error_in_bounded_time():
    """`--scheduler` at a port that accepts connections but never answers Dask's handshake (the
    dashboard's HTTP port, a proxy) made `Client(addr)` wait for ever; one that answers HTTP made Dask
    read a frame of exabytes (a MemoryError traceback); a malformed address was a ValueError traceback."""
    import socket

    from core.study.run import DaskExecutor

    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(4)
    talker = socket.socket()
    talker.bind(("127.0.0.1", 0))
    talker.listen(4)

    def answer_http():
        while True:
            try:
                conn, _ = talker.accept()
            except OSError:
                return
            conn.recv(1024)
            conn.sendall(b"HTTP/1.1 400 Bad Request\r\nconnection: close\r\ncontent-length: 0\r\n\r\n")

    threading.Thread(target=answer_http, daemon=True).start()
    try:
        for addr, words in [(f"tcp://127.0.0.1:{silent.getsockname()[1]}", "no Dask handshake within 3 s"),
                            (f"tcp://127.0.0.1:{talker.getsockname()[1]}", "does not answer as a Dask scheduler"),
                            ("http://127.0.0.1:8786", "unknown address scheme 'http'"),
                            ("bogus", "missing port number")]:
            t0 = time.monotonic()
            with pytest.raises(StudyError, match=words) as err:
                DaskExecutor(addr, connect_timeout_s=1.0)
            assert time.monotonic() - t0 < 15 and "\n" not in str(err.value)
    finally:
        silent.close()
        talker.close()


def test_a_scheduler_that_cannot_be_reached_leaves_no_study_directory(tmp_path):
    """The scheduler was checked after the output directory was prepared: a failed connect left
    study.json and an empty results.csv, and a rerun with an edited study file was then refused
    as 'holds another study' though nothing had run (found by a user walkthrough)."""
    st = study_from_dict({**SMALL, "axes": {"mu": [0.9]}, "base": {"track": "hairpin", "ds_m": 10.0}})
    out = tmp_path / "study"
    with pytest.raises(StudyError, match="missing port number"):
        run_study(st, out, scheduler="bogus")
    assert not out.exists()


def test_a_second_run_into_the_same_directory_at_once_is_refused(tmp_path):
    """Two `study run`s into one directory at once both ran every case, and one's end-of-run
    rewrite of the table could drop a row the other appended (found by a user walkthrough)."""
    import fcntl

    from core.study.run import LOCK_NAME

    st = study_from_dict({**SMALL, "axes": {"mu": [0.9]}, "base": {"track": "hairpin", "ds_m": 10.0}})
    out = tmp_path / "study"
    out.mkdir()
    with open(out / LOCK_NAME, "w") as held:  # what a running `study run` holds
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(StudyError, match="another `torquelab study run` is writing to this directory"):
            run_study(st, out, executor="serial")
    assert not (out / "study.json").exists()
    res = run_study(st, out, executor="serial")  # once released, it runs (and releases it again)
    assert res.n_ok == 1
    assert run_study(st, out, executor="serial").n_ok == 1


def test_a_study_refused_before_it_ran_leaves_no_directory(tmp_path):
    st = study_from_dict({**SMALL, "axes": {"mu": [0.9]}, "base": {"track": "hairpin", "ds_m": 10.0,
                                                                   "energy_kwh": 0.1, "energy": False}})
    out = tmp_path / "new" / "study"
    with pytest.raises(StudyError):
        run_study(st, out, executor="serial")
    assert not (tmp_path / "new").exists()


def _dask_study_with_a_row(tmp_path, name: str, *extra: str):
    """A causal hairpin study of 8 cases run by `study run --scheduler` on a scheduler and one
    worker (real processes): (the runner, its out dir, the cluster's processes), once the table
    has its first row (or the runner ended)."""
    p = _write(tmp_path, {"name": name, "continuation": "cold", "base": {"track": "hairpin", "ds_m": 10.0,
                                                                        "allocation": "causal"},
                          "axes": {"mu": [0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3]}})
    addr, procs = _dask_cluster(1)
    out = tmp_path / "o"
    try:
        run = subprocess.Popen([sys.executable, "-m", "app.cli", "study", "run", str(p), "--scheduler", addr,
                                "--out", str(out), *extra], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    except BaseException:
        for q in procs[::-1]:
            q.kill()
        raise
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end and run.poll() is None:
        if (out / "results.csv").is_file() and len((out / "results.csv").read_text().splitlines()) >= 2:
            break
        time.sleep(0.1)
    return run, out, addr, procs


def test_a_scheduler_left_without_workers_stops_with_a_one_line_error(tmp_path):
    """Every worker gone (SLURM jobs past their walltime): the runner waited for ever, silently
    (found by a user walkthrough); now it stops after --no-worker-timeout, exit 1, rows kept."""
    run, out, addr, procs = _dask_study_with_a_row(tmp_path, "orphan", "--no-worker-timeout", "3")
    try:
        for q in procs[:0:-1]:  # the workers, not the scheduler
            q.kill()
            q.wait(timeout=30)
        t_kill = time.monotonic()
        _, err = run.communicate(timeout=90)
        waited = time.monotonic() - t_kill
    finally:
        for q in procs[::-1]:
            q.kill()
            q.wait(timeout=30)
    assert run.returncode == 1, err
    assert err.strip().splitlines()[-1] == (
        f"torquelab: error: the Dask scheduler '{addr}' has had no worker for 3 s; the finished cases keep their "
        "rows: start workers and rerun the same command to resume"), err
    assert waited < 60
    rows = read_table(out / "results.csv")[1]
    assert 1 <= len(rows) < 8 and all(r["ok"] for r in rows)


def _dask_cluster(n_workers: int):
    """A `dask scheduler` and n `dask worker --nthreads 1` processes on 127.0.0.1 (importing this
    checkout): (address, [scheduler, *workers]); kill them in reverse order."""
    dask = Path(sys.executable).parent / "dask"
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    procs += [subprocess.Popen([str(dask), "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                "--host", "127.0.0.1", "--name", f"w{i}"], env=env, cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(n_workers)]
    from distributed import Client

    t_end = time.monotonic() + 90
    while time.monotonic() < t_end:
        try:
            with Client(addr, timeout=5) as c:
                if len(c.scheduler_info().get("workers", {})) == n_workers:
                    return addr, procs
        except OSError:
            pass
        time.sleep(1)
    for p in procs[::-1]:
        p.kill()
    raise AssertionError("the Dask cluster did not start")


@pytest.mark.slow
def test_a_scheduler_lost_mid_study_is_a_one_line_error_and_the_rerun_resumes(tmp_path):
    """The scheduler killed while cases run: `study run` printed distributed's FuturesCancelledError
    traceback (and the cancelled reconnect's); now one line, exit 1, the finished rows kept."""
    run, out, addr, procs = _dask_study_with_a_row(tmp_path, "lost")
    try:
        procs[0].kill()  # the scheduler
        _, err = run.communicate(timeout=60)
    finally:
        for q in procs[::-1]:
            q.kill()
            q.wait(timeout=30)
    assert run.returncode == 1, err
    assert "Traceback" not in err and err.strip().splitlines() == [
        f"torquelab: error: lost the connection to the Dask scheduler '{addr}'; the finished cases keep their rows: "
        "rerun the same command to resume"]
    rows = read_table(out / "results.csv")[1]
    assert 1 <= len(rows) < 8 and all(r["ok"] for r in rows)


@pytest.mark.slow
def test_a_scheduler_lost_between_two_cases_is_the_same_one_line_error_and_the_rerun_runs_the_rest(tmp_path, capfd):
    """The scheduler gone and the client reconnecting by the time the runner submits the next case
    (the kill landing as a row is written: under load): the next case was queued on the
    reconnecting client, outside the futures it cancelled, so it waited for ever until the client gave
    up after 20 s ('Failed to reconnect') and `distributed.wait` raised a 'No clients found'
    traceback; a case cancelled between two waits got an error row (FutureCancelledError) that a
    rerun skips. Now the one error at once, no row but the finished ones, and a rerun runs the rest."""
    from core.study.run import DaskExecutor, SchedulerLost

    st = study_from_dict({"name": "lost2", "continuation": "cold",
                          "base": {"track": "hairpin", "ds_m": 10.0, "allocation": "causal"},
                          "axes": {"mu": [0.8, 0.9, 1.0]}})
    addr, procs = _dask_cluster(1)
    try:
        ex = DaskExecutor(addr, connect_timeout_s=5)
        seen = []

        def progress(p):  # after the first row is in, before the next case is submitted
            if p.done >= 1 and not seen:
                procs[0].kill()
                procs[0].wait(timeout=30)
                t_end = time.monotonic() + 30
                while ex.client.status == "running" and time.monotonic() < t_end:
                    time.sleep(0.05)
                seen.append(ex.client.status)

        t0 = time.monotonic()
        try:
            with pytest.raises(SchedulerLost) as info:
                run_study(st, tmp_path / "o", executor_obj=ex, progress=progress)
        finally:
            ex.close()
        assert seen and seen[0] != "running"
        assert time.monotonic() - t0 < 60
    finally:
        for q in procs[::-1]:
            q.kill()
            q.wait(timeout=30)
    assert str(info.value) == (f"lost the connection to the Dask scheduler '{addr}'; the finished cases keep their "
                               "rows: rerun the same command to resume")
    assert "Traceback" not in capfd.readouterr().err
    rows = read_table(tmp_path / "o" / "results.csv")[1]
    assert [r["case"] for r in rows] == [0] and rows[0]["ok"]
    res = run_study(st, tmp_path / "o", executor="serial")  # the rerun (on another executor here)
    assert res.ok and res.n_run == 2 and res.n_ok == 3
