"""Bounded work for every input (issue #15, Deliver 1 and 9): the track loaders check the raw
points before any fit, and property tests of the track, vehicle and run loaders: a valid object
or one of the project's error types, within a time and memory bound."""
from __future__ import annotations

import json
import math
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.params import ParameterError, VehicleParams, load_vehicle
from core.track import Track, TrackError, load_track
from core.trajectory import Trajectory, TrajectoryError

MEMORY_BOUND_B = 1 << 30
"""1 GB: what any input of at most 1 MB may cost (the issue's bound)."""
TIME_BOUND_S = 10.0


def _circle_csv(path: Path, radius_m: float, n: int = 60) -> Path:
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    lines = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"] + [f"{radius_m * math.cos(t)!r},{radius_m * math.sin(t)!r},5,5"
                                                       for t in th]
    path.write_text("\n".join(lines) + "\n")
    return path


def _bounded(fn):
    """Run fn(); return (result or exception, seconds, peak traced bytes)."""
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        out = fn()
    except Exception as exc:
        out = exc
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, dt, peak


# -- the cases of the issue -------------------------------------------------------------------
@pytest.mark.parametrize("radius_m, needle", [
    (1e6, "km long, more than 30 km"),       # 2 KB, used to grow past 5 GB
    (1e6 * 1e9, "coordinates up to"),        # used to end in a numpy allocation traceback
    (1e300, "coordinates up to"),
])
def test_a_tiny_file_cannot_ask_for_unbounded_work(tmp_path, radius_m, needle):
    f = _circle_csv(tmp_path / "big.csv", radius_m)
    assert f.stat().st_size < 5000
    out, dt, peak = _bounded(lambda: load_track(f))
    assert isinstance(out, TrackError) and needle in str(out), out
    assert peak < 50 << 20  # refused before anything is allocated for it


def test_geojson_points_too_close_and_nesting_too_deep(tmp_path):
    g = tmp_path / "tiny.geojson"
    g.write_text(json.dumps({"type": "LineString", "coordinates": [[7.0 + i * 1e-9, 43.0] for i in range(10)]}))
    with pytest.raises(TrackError, match="apart"):
        load_track(g)
    d = tmp_path / "deep.geojson"
    d.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(TrackError, match="nested too deeply"):
        load_track(d)
    d.write_text('{"type": "FeatureCollection", "features": [' * 3000 + "]}" * 3000)
    with pytest.raises(TrackError, match="nested too deeply"):
        load_track(d)


def test_a_directory_as_a_track_says_so(tmp_path, monkeypatch):
    (tmp_path / "t.csv").mkdir()
    with pytest.raises(TrackError, match="is a directory"):
        load_track(tmp_path / "t.csv")
    # without a track suffix too: a path, or a bare name that is not a track but a directory here
    (tmp_path / "laps").mkdir()
    monkeypatch.chdir(tmp_path)
    for name in (str(tmp_path / "laps"), "laps", "laps/"):
        with pytest.raises(TrackError, match="is a directory, not a track file"):
            load_track(name)
    with pytest.raises(TrackError, match="unknown track 'nowhere'"):
        load_track("nowhere")


def test_a_directory_as_a_vehicle_says_so(tmp_path, monkeypatch):
    from core.params import ParameterError, load_vehicle

    (tmp_path / "cars").mkdir()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError, match="is a directory, not a vehicle file"):
        load_vehicle("cars")
    with pytest.raises(ParameterError, match="unknown vehicle 'nocar'"):
        load_vehicle("nocar")


def test_serve_example_refuses_the_big_circle_at_once(tmp_path):
    from app.dashboard import DashboardError, resolve_example

    f = _circle_csv(tmp_path / "R1e6.csv", 1e6)
    with pytest.raises(DashboardError, match="more than 30 km"):
        resolve_example(str(f))


# -- property tests ---------------------------------------------------------------------------
_num = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30),
                 st.floats(-2000, 2000), st.floats(0.1, 20))
_csv_line = st.one_of(
    st.lists(_num, min_size=1, max_size=5).map(lambda xs: ",".join(repr(x) for x in xs)),
    st.text(max_size=30).map(lambda t: t.replace("\n", " ")),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=st.sampled_from(["# x_m,y_m,w_tr_right_m,w_tr_left_m", "x,y", ""]),
       lines=st.lists(_csv_line, max_size=40),
       circle=st.one_of(st.none(), st.tuples(st.floats(1.0, 1e9), st.integers(4, 80))))
def test_property_csv_loader_gives_a_track_or_a_track_error(tmp_path_factory, header, lines, circle):
    f = tmp_path_factory.mktemp("csv") / "t.csv"
    if circle is not None:
        _circle_csv(f, *circle)
        text = f.read_text()
        f.write_text(text + "\n".join(lines) if lines and header == "" else text)
    else:
        f.write_text("\n".join([header, *lines]) + "\n")
    out, dt, peak = _bounded(lambda: load_track(f))
    assert isinstance(out, (Track, TrackError)), repr(out)
    assert dt < TIME_BOUND_S and peak < MEMORY_BOUND_B


_json = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=False), st.integers(), st.text(max_size=8)),
    lambda children: st.one_of(st.lists(children, max_size=6), st.dictionaries(st.text(max_size=8), children,
                                                                                 max_size=6)),
    max_leaves=60,
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=st.one_of(
    _json,
    st.lists(st.tuples(st.floats(-200, 200), st.floats(-100, 100)), max_size=30).map(
        lambda c: {"type": "LineString", "coordinates": [list(p) for p in c]}),
    st.lists(st.tuples(st.floats(7.41, 7.43), st.floats(43.73, 43.75)), min_size=4, max_size=30).map(
        lambda c: {"type": "Feature", "properties": {}, "geometry": {"type": "LineString",
                                                                     "coordinates": [list(p) for p in c]}}),
))
def test_property_geojson_loader_gives_a_track_or_a_track_error(tmp_path_factory, doc):
    f = tmp_path_factory.mktemp("gj") / "t.geojson"
    f.write_text(json.dumps(doc))
    out, dt, peak = _bounded(lambda: load_track(f, width_m=8.0))
    assert isinstance(out, (Track, TrackError)), repr(out)
    assert dt < TIME_BOUND_S and peak < MEMORY_BOUND_B


_FIELDS = [f for f in VehicleParams.__dataclass_fields__ if f != "controller"] + ["base", "max_steer_deg", "nope"]
_toml_value = st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=32), st.integers(-10**6, 10**6),
                        st.booleans(), st.sampled_from(['"safety2014"', '"mintime2014"', '"x"', "[1, 2]"]))


def _toml(d: dict) -> str:
    out = []
    for k, v in d.items():
        if isinstance(v, bool):
            out.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, str):
            out.append(f"{k} = {v}")
        else:
            out.append(f"{k} = {v!r}")
    return "\n".join(out) + "\n"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(d=st.dictionaries(st.sampled_from(_FIELDS), _toml_value, max_size=12), garbage=st.text(max_size=20))
def test_property_vehicle_loader_gives_params_or_a_parameter_error(tmp_path_factory, d, garbage):
    f = tmp_path_factory.mktemp("veh") / "car.toml"
    text = _toml(d)
    f.write_text(text + garbage if garbage.startswith("#") is False and len(garbage) % 3 == 0 else text)
    out, dt, peak = _bounded(lambda: load_vehicle(f))
    assert isinstance(out, (VehicleParams, ParameterError)), repr(out)
    assert dt < TIME_BOUND_S and peak < MEMORY_BOUND_B


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    from helpers import circle_trajectory

    return circle_trajectory(speed_mps=10.0, n=41).save(tmp_path_factory.mktemp("run") / "run.npz")


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sidecar=st.one_of(_json, st.text(max_size=50)), keep_meta=st.booleans(),
       arrays=st.dictionaries(st.sampled_from(["t_s", "s_m", "x_m", "speed_mps", "fz_n", "junk"]),
                              st.one_of(st.lists(st.floats(), max_size=50), st.lists(st.text(max_size=3), max_size=5)),
                              max_size=3))
def test_property_run_loader_gives_a_trajectory_or_a_trajectory_error(tmp_path_factory, good_run, sidecar,
                                                                     keep_meta, arrays):
    import shutil

    d = tmp_path_factory.mktemp("bad")
    npz, js = d / "r.npz", d / "r.json"
    if arrays:
        with np.load(good_run) as z:
            samples = {k: z[k] for k in z.files}
        samples.update({k: np.array(v) for k, v in arrays.items()})
        np.savez(npz, **samples)
    else:
        shutil.copy(good_run, npz)
    if keep_meta:
        meta = json.loads(good_run.with_suffix(".json").read_text())
        if isinstance(sidecar, dict):
            meta.update(sidecar)
        js.write_text(json.dumps(meta))
    else:
        js.write_text(json.dumps(sidecar) if not isinstance(sidecar, str) else sidecar)
    out, dt, peak = _bounded(lambda: Trajectory.load(npz))
    assert isinstance(out, (Trajectory, TrajectoryError)), repr(out)
    assert dt < TIME_BOUND_S and peak < MEMORY_BOUND_B


# -- numbers too long for Python's int ---------------------------------------------------------
HUGE_INT = "1" + "0" * 5000  # json and tomllib refuse more than 4300 digits (sys.get_int_max_str_digits) with a ValueError


def _sidecar_with_a_huge_int(tmp_path: Path) -> Path:
    from helpers import circle_trajectory

    p = circle_trajectory(speed_mps=10.0, n=21).save(tmp_path / "run.npz")
    j = p.with_suffix(".json")
    j.write_text(j.read_text().replace('"format_version": 2', f'"format_version": {HUGE_INT}'))
    return p


@pytest.mark.parametrize("kind", ["geojson", "sidecar", "vehicle", "plant", "study", "study-dir"])
def test_an_integer_beyond_pythons_digit_limit_is_the_loaders_error(tmp_path, kind):
    """Found by a user walkthrough: a 5001-digit integer in a GeoJSON track, a run's sidecar, a
    vehicle or study TOML ended `solve`, `record --from`, `study run` in a traceback ('ValueError:
    Exceeds the limit (4300 digits) for integer string conversion'), with no JSON line under
    --json; in a plant TOML argparse's 'invalid _plant_arg value'; a cache entry so edited stopped
    the solve instead of being solved again. So did a study directory's study.json holding a list
    or nesting 100 000 deep, in `study run` and `study report`."""
    from core.plant import PlantError, load_plant
    from core.study.spec import StudyError, load_study, study_from_dict

    if kind == "geojson":
        f = tmp_path / "t.geojson"
        f.write_text('{"type": "LineString", "coordinates": [[' + HUGE_INT + ', 2], [3, 4]]}')
        with pytest.raises(TrackError, match="t.geojson: invalid JSON .*4300 digits"):
            load_track(str(f))
    elif kind == "sidecar":
        with pytest.raises(TrajectoryError, match="run.json: invalid JSON .*4300 digits"):
            Trajectory.load(_sidecar_with_a_huge_int(tmp_path))
    elif kind == "vehicle":
        f = tmp_path / "car.toml"
        f.write_text(f'base = "safety2014"\nmass_kg = {HUGE_INT}\n')
        with pytest.raises(ParameterError, match="car.toml: not valid TOML .*4300 digits"):
            load_vehicle(f)
    elif kind == "plant":
        f = tmp_path / "p.toml"
        f.write_text(f'name = "p"\n[sensors]\nseed = {HUGE_INT}\n')
        with pytest.raises(PlantError, match="p.toml: not valid TOML .*4300 digits"):
            load_plant(f)
    elif kind == "study":
        f = tmp_path / "s.toml"
        f.write_text(f'name = "s"\n[base]\ntrack = "hairpin"\n[axes]\nmu = [{HUGE_INT}]\n')
        with pytest.raises(StudyError, match="s.toml: invalid TOML .*4300 digits"):
            load_study(f)
    else:
        from app.study_report import load_results
        from core.study.run import run_study

        st = study_from_dict({"name": "s", "base": {"track": "hairpin", "ds_m": 10.0}, "axes": {"mu": [0.9]}})
        d = tmp_path / "out"
        d.mkdir()
        (d / "results.csv").write_text("case,mu\n")
        for text in (HUGE_INT, "[1]", "[" * 100_000 + "]" * 100_000, '{"study": [1]}'):
            (d / "study.json").write_text(text)
            with pytest.raises(StudyError, match="study.json: unreadable|holds another study"):
                run_study(st, d, executor="serial")
            assert load_results(d)[0] == {}
