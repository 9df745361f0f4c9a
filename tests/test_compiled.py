"""Compiled block functions (core.compiled): the same numbers as CasADi's SX interpreter, built
once and reused, and a solve that never fails for lack of a compiler or because of a bad cache."""
from __future__ import annotations

import logging

import casadi as ca
import numpy as np
import pytest

from core import compiled
from core.mintime import MinTimeProblem, Scenario
from core.mintime.problem import clear_transcription_cache

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler on this machine")


@pytest.fixture(autouse=True)
def _own_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.DIR_ENV, str(tmp_path / "compiled"))
    compiled._WARNED.clear()


def _step_hessian() -> tuple[ca.Function, list]:
    """The hairpin step's Lagrangian Hessian (the largest block function) and random inputs."""
    tr = MinTimeProblem(Scenario(track="hairpin", ds_m=5.0, limits="motors", energy=True)).transcription
    b = tr.blocks[1]
    u, p, d = ca.SX.sym("u", b.index.shape[0]), ca.SX.sym("p", tr.nlp_p_size), ca.SX.sym("d", b.data.shape[0])
    lg = ca.SX.sym("lg", b.n_g)
    g, f = b.fn(u, p, d)
    h, _ = ca.hessian(f + ca.dot(lg, g), u)
    fn = ca.Function("test_step_hess", [u, p, d, lg], [h])
    rng = np.random.default_rng(3)
    args = [rng.normal(size=b.index.shape[0]), rng.uniform(0.5, 2.0, tr.nlp_p_size), b.data[:, 5], rng.normal(size=b.n_g)]
    return fn, args


@needs_cc
def test_compiled_function_gives_bitwise_the_interpreters_numbers_and_is_built_once(monkeypatch):
    fn, args = _step_hessian()
    builds = []
    real_build = compiled._build
    monkeypatch.setattr(compiled, "_build", lambda *a: (builds.append(a), real_build(*a)))
    c1 = compiled.compile_function(fn)
    assert c1 is not fn and len(builds) == 1
    np.testing.assert_array_equal(np.asarray(c1(*args)), np.asarray(fn(*args)))  # bitwise, no -ffast-math
    c2 = compiled.compile_function(fn)  # from the cache: no second build
    assert len(builds) == 1
    np.testing.assert_array_equal(np.asarray(c2(*args)), np.asarray(fn(*args)))
    libs = list(compiled.compiled_dir().iterdir())
    assert [p.name for p in libs] == [compiled.library_path(fn, compiled.compiler()).name]  # no temporary left


@needs_cc
def test_a_damaged_library_in_the_cache_is_rebuilt(caplog):
    fn, args = _step_hessian()
    path = compiled.library_path(fn, compiled.compiler())
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a shared library")
    with caplog.at_level(logging.WARNING, logger="core.compiled"):
        c = compiled.compile_function(fn)
    assert c is not fn and "does not load; rebuilding" in caplog.text
    np.testing.assert_array_equal(np.asarray(c(*args)), np.asarray(fn(*args)))


@needs_cc
def test_a_truncated_library_in_the_cache_is_rebuilt_not_loaded(caplog):
    """Found by a user walkthrough: compiled libraries cut to their first 3000 bytes made `solve
    --track hairpin --ds 10` (TORQUELAB_COMPILE=on) die of SIGBUS, exit 135 with no message: dlopen
    maps the short file and the process touches the missing pages."""
    fn, args = _step_hessian()
    cc = compiled.compiler()
    path = compiled.library_path(fn, cc)
    compiled._build(compiled.source(fn), cc, path)  # built, not loaded: this process never maps it
    whole = path.read_bytes()
    assert not compiled.truncated(path)
    path.write_bytes(whole[:3000])
    assert compiled.truncated(path)
    with caplog.at_level(logging.WARNING, logger="core.compiled"):
        c = compiled.compile_function(fn)  # in this process: a SIGBUS would kill the test run
    assert c is not fn and "does not load; rebuilding" in caplog.text
    assert not compiled.truncated(path) and path.stat().st_size == len(whole)
    np.testing.assert_array_equal(np.asarray(c(*args)), np.asarray(fn(*args)))
    other = path.with_name("copy.so")  # (not the loaded file: cutting that one would kill this process)
    for cut in (10, 63, len(whole) - 1):  # ELF header, program headers, the last byte of the section headers
        other.write_bytes(whole[:cut])
        assert compiled.truncated(other), cut
    other.write_bytes(b"not a shared library")
    assert not compiled.truncated(other)  # not ELF: dlopen refuses it (the test above)


def test_without_a_compiler_the_interpreted_function_is_used(monkeypatch, caplog):
    fn, _ = _step_hessian()
    monkeypatch.setenv("CC", "no-such-compiler-torquelab")
    with caplog.at_level(logging.INFO, logger="core.compiled"):
        assert compiled.compile_function(fn) is fn
        assert compiled.compile_function(fn) is fn
    assert caplog.text.count("no C compiler") == 1  # one warning per reason


def test_a_failing_compiler_leaves_no_file_and_falls_back(monkeypatch, tmp_path, caplog):
    fn, _ = _step_hessian()
    monkeypatch.setenv("CC", "false")  # exits 1 without output
    with caplog.at_level(logging.WARNING, logger="core.compiled"):
        assert compiled.compile_function(fn) is fn
    assert "false exit 1" in caplog.text
    d = compiled.compiled_dir()
    assert not d.exists() or list(d.iterdir()) == []


@pytest.mark.parametrize("value, expect", [("", "auto"), ("auto", "auto"), ("ON", "on"), ("1", "on"), ("off", "off"),
                                           ("no", "off")])
def test_mode_values(monkeypatch, value, expect):
    monkeypatch.setenv(compiled.ENV, value)
    assert compiled.mode() == expect


def test_bad_mode_is_one_line_naming_the_variable(monkeypatch):
    monkeypatch.setenv(compiled.ENV, "fast")
    with pytest.raises(compiled.CompileSettingError, match=r"TORQUELAB_COMPILE='fast': use auto, on or off"):
        compiled.wanted(1000)


def test_auto_compiles_large_blocks_only(monkeypatch):
    monkeypatch.setenv(compiled.ENV, "auto")
    assert compiled.wanted(compiled.MIN_INSTANCES) and not compiled.wanted(compiled.MIN_INSTANCES - 1)
    monkeypatch.setenv(compiled.ENV, "on")
    assert compiled.wanted(1)
    monkeypatch.setenv(compiled.ENV, "off")
    assert not compiled.wanted(10**6)


@needs_cc
@pytest.mark.parametrize("energy_kwh", [None, 0.1])
def test_a_solve_with_compiled_functions_is_the_interpreted_solve(monkeypatch, energy_kwh):
    """Same iterations and the same manoeuvre time and energy, to the last digit (hairpin, 5 m)."""
    sc = Scenario(track="hairpin", ds_m=5.0, limits="motors", energy_kwh=energy_kwh)
    out = {}
    for m in ("off", "on"):
        monkeypatch.setenv(compiled.ENV, m)
        clear_transcription_cache()  # the setting is read when a process first builds an NLP
        t = MinTimeProblem(sc).solve()
        out[m] = (t.stats.status, t.stats.iterations, t.duration_s, t.stats.extra.get("energy_kwh"))
    clear_transcription_cache()
    assert out["on"] == out["off"]
    assert len(list(compiled.compiled_dir().glob("*.so"))) >= 3  # path and step: jac, grad, hess


def test_a_bad_setting_is_refused_before_any_solve_and_caches_nothing(monkeypatch, tmp_path):
    """TORQUELAB_COMPILE=fast was read only when the first NLP was built: every start ended 'failed'
    and the run was reported as a failed solve ("solve of ... ended failed: building the NLP
    failed: ..."). It is bad input, refused with the problem's other checks, before anything runs."""
    from core.mintime import solve

    monkeypatch.setenv("TORQUELAB_CACHE", str(tmp_path / "results"))
    clear_transcription_cache()
    sc = Scenario(track="hairpin", ds_m=5.0)
    monkeypatch.setenv(compiled.ENV, "fast")
    for attempt in (lambda: MinTimeProblem(sc), lambda: solve(sc)):
        with pytest.raises(compiled.CompileSettingError, match=r"^TORQUELAB_COMPILE='fast': use auto, on or off$"):
            attempt()
    # set after the problem was made: still the setting's error, not a failed start
    monkeypatch.setenv(compiled.ENV, "off")
    prob = MinTimeProblem(sc)
    monkeypatch.setenv(compiled.ENV, "fast")
    with pytest.raises(compiled.CompileSettingError, match="TORQUELAB_COMPILE='fast'"):
        prob.solve()
    clear_transcription_cache()
    assert not (tmp_path / "results").exists() or not list((tmp_path / "results").glob("mintime-*"))


def test_a_bad_setting_is_a_one_line_cli_error_naming_the_variable(tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "TORQUELAB_CACHE": str(tmp_path / "cache"), compiled.ENV: "fast"}
    out = tmp_path / "run.npz"
    r = subprocess.run([sys.executable, "-m", "app.cli", "solve", "--track", "hairpin", "--json", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=root, env=env)
    msg = "TORQUELAB_COMPILE='fast': use auto, on or off"
    assert r.returncode == 1 and r.stderr.strip().splitlines() == [f"torquelab: error: {msg}"], r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"ok": False, "status": "error", "error": msg}
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_a_bad_setting_stops_a_study_before_its_directory_is_made(monkeypatch, tmp_path):
    """(each case's solve refused it: the study wrote a directory of error rows, one per case)"""
    from core.study.run import run_study
    from core.study.spec import study_from_dict

    study = study_from_dict({"base": {"track": "hairpin", "ds_m": 10.0}, "axes": {"mu": [0.8, 1.0]}})
    monkeypatch.setenv(compiled.ENV, "fast")
    with pytest.raises(compiled.CompileSettingError, match="TORQUELAB_COMPILE='fast'"):
        run_study(study, tmp_path / "study", executor="serial")
    assert not (tmp_path / "study").exists()


@needs_cc
def test_a_killed_builds_temporary_is_removed_by_the_next_build_and_never_loaded():
    import os
    import time

    fn, args = _step_hessian()
    d = compiled.compiled_dir()
    d.mkdir(parents=True)
    old = d / f".{compiled.library_path(fn, compiled.compiler()).name}.1.1.tmp"
    fresh = d / ".other.so.2.2.tmp"  # another process's build in progress: left alone
    for p in (old, fresh):
        p.write_bytes(b"half a library")
    past = time.time() - 2 * compiled.STALE_TMP_S
    os.utime(old, (past, past))
    c = compiled.compile_function(fn)
    np.testing.assert_array_equal(np.asarray(c(*args)), np.asarray(fn(*args)))
    assert not old.exists() and fresh.exists()


@needs_cc
def test_an_unusable_directory_falls_back_with_one_warning_naming_it(monkeypatch, tmp_path, caplog):
    fn, args = _step_hessian()
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(compiled.DIR_ENV, str(blocker / "compiled"))
    with caplog.at_level(logging.WARNING, logger="core.compiled"):
        assert compiled.compile_function(fn) is fn
    assert "test_step_hess" in caplog.text and "a-file" in caplog.text
    assert len(caplog.records) == 1 and "\n" not in caplog.records[0].getMessage()
