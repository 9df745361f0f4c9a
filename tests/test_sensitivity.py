"""Lap-time sensitivities from IPOPT's lam_p (core/study/sensitivity.py, app/cmd_sensitivity.py)
against central finite differences of two re-solves."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.mintime import MinTimeProblem, Scenario
from core.params import load_vehicle
from core.study.sensitivity import parse_parameters, sensitivities
from core.study.spec import StudyError

ROOT = Path(__file__).resolve().parent.parent
BASE = load_vehicle("mintime2014")


def _perturbed(sc: Scenario, name: str, value: float) -> Scenario:
    if name == "mu":
        return sc.replace(mu=value)
    field = name.split(".", 1)[1]
    return sc.replace(vehicle=BASE.replace(**{field: value}))


def _central_difference(sc, name, value, h, warm):
    times = []
    for v in (value + h, value - h):
        t = MinTimeProblem(_perturbed(sc, name, v)).solve(warm_start=warm)
        assert t.stats.status == "solved"
        times.append(t.stats.extra["manoeuvre_time_s"])
    return (times[0] - times[1]) / (2 * h)


# (parameter, central-difference step): steps that keep the active set (no motor limit appears or goes)
HAIRPIN = [("mu", 0.01), ("vehicle.mass_kg", 20.0), ("vehicle.motor_power_max_w", 1000.0), ("vehicle.cog_height_m", 0.02)]
LAP = [("mu", 0.01), ("vehicle.motor_power_max_w", 1000.0)]


@pytest.mark.slow
@pytest.mark.parametrize("track, ds_m, params", [("hairpin", 5.0, HAIRPIN), ("norisring", 10.0, LAP)])
def test_lam_p_matches_central_differences_within_3_percent(track, ds_m, params):
    sc = Scenario(track=track, vehicle=BASE, limits="motors", ds_m=ds_m, mu=1.0)
    res = sensitivities(sc, [p for p, _ in params])
    assert res.status == "solved"
    base = MinTimeProblem(sc).solve()  # the warm start of the re-solves (exact duals, same process)
    for name, h in params:
        value = 1.0 if name == "mu" else getattr(BASE, name.split(".", 1)[1])
        fd = _central_difference(sc, name, value, h, base)
        d = res.d_time_d_param[name]
        assert d == pytest.approx(fd, rel=0.03), f"{track} {name}: lam_p {d:.6g}, central difference {fd:.6g}"
    # signs a racing engineer expects: more grip and power are faster, more mass is slower
    assert res.d_time_d_param["mu"] < 0 and res.d_time_d_param["vehicle.motor_power_max_w"] < 0
    # the per-node split of d time / d mu sums to lam_p's, and the time density integrates to the time
    assert res.extra["lam_p_sum_error"] < 1e-9
    assert np.nansum(res.d_time_d_mu_local) == pytest.approx(res.d_time_d_param["mu"], rel=1e-9)
    assert np.sum(res.time_density_spm[:-1] * np.diff(res.s_m)) == pytest.approx(res.time_s, rel=1e-3)


def test_parameter_names_and_errors():
    assert parse_parameters("mass,mu,power,torque,h_cog,mass") == ["mass", "mu", "power", "torque", "h_cog"]
    assert parse_parameters(["vehicle.mass_kg"]) == ["vehicle.mass_kg"]
    with pytest.raises(StudyError, match="parameter 'vehicle.cog_to_front_m' has no NLP sensitivity"):
        parse_parameters("vehicle.cog_to_front_m")
    with pytest.raises(StudyError, match="no parameter given"):
        parse_parameters(" , ")


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "app.cli", "sensitivity", *argv], capture_output=True, text=True,
                          timeout=600, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_cli_json_maps_names_as_given_to_seconds_per_si_unit(tmp_path):
    r = _cli("--track", "hairpin", "--limits", "motors", "--param", "mass,vehicle.motor_power_max_w,mu", "--json",
             "--out", str(tmp_path / "s.npz"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["ok"] and set(doc["d_time_d_param"]) == {"mass", "vehicle.motor_power_max_w", "mu"}
    assert 1e-4 < doc["d_time_d_param"]["mass"] < 1e-3  # s/kg: a few ms per 10 kg on the hairpin
    assert doc["engineering"]["vehicle.motor_power_max_w"]["per"] == "ms per kW per motor"
    from core.trajectory import Trajectory

    t = Trajectory.load(tmp_path / "s.npz")
    assert np.nansum(t.samples["d_time_d_mu_local"]) == pytest.approx(doc["d_time_d_param"]["mu"], rel=1e-6)
    r = _cli("--track", "hairpin", "--param", "wings")
    assert r.returncode == 2 and "parameter 'wings' has no NLP sensitivity" in r.stderr


def test_cli_says_a_motor_rating_has_no_effect_under_friction_limits(tmp_path):
    """Under --limits friction the motor power's and torque's sensitivities are exactly zero; the
    text printed '+0.000 ms per kW per motor' as if it were a finding about the car."""
    env_cache = {"TORQUELAB_CACHE": str(tmp_path / "cache")}
    run = lambda *a: subprocess.run([sys.executable, "-m", "app.cli", "sensitivity", *a], capture_output=True,  # noqa: E731
                                    text=True, timeout=600, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), **env_cache})
    r = run("--track", "hairpin", "--ds", "10", "--param", "mass,power,torque")
    assert r.returncode == 0, r.stderr
    lines = {ln.split()[0]: ln for ln in r.stdout.splitlines() if ln.startswith("  ")}
    for n in ("power", "torque"):
        assert "+0.000" in lines[n] and lines[n].endswith("(no motor limits in this run: --limits motors)")
    assert "no motor limits" not in lines["mass"]
    doc = json.loads(run("--track", "hairpin", "--ds", "10", "--param", "mass,power", "--json").stdout.splitlines()[-1])
    assert doc["not_in_problem"] == ["power"]
    doc = json.loads(run("--track", "hairpin", "--ds", "10", "--limits", "motors", "--param", "power", "--json")
                     .stdout.splitlines()[-1])
    assert doc["not_in_problem"] == [] and doc["d_time_d_param"]["power"] != 0.0


def test_sensitivity_channels_are_logged_to_rerun(tmp_path):
    pytest.importorskip("rerun")
    import rerun.chunk as rc
    from helpers import circle_track, circle_trajectory

    from app.recording import record_trajectory
    from core.trajectory import Trajectory

    run = circle_trajectory(speed_mps=12.0, radius_m=30.0, n=51)
    n = len(run["s_m"])
    dens, local = np.linspace(0.05, 0.1, n), np.sin(np.linspace(0, 3, n))
    traj = Trajectory(samples={**run.samples, "time_density_spm": dens, "d_time_d_mu_local": local},
                      scenario=run.scenario, stats=run.stats, label=run.label)
    path = record_trajectory(traj, tmp_path / "s.rrd", track=circle_track(30.0))
    store = rc.RrdReader(path).store()
    for entity, want in (("/plots/sensitivity/time_density", dens), ("/plots/sensitivity/d_time_d_mu_local", local)):
        chunks = store.stream().filter(content=entity, is_static=False).to_chunks()
        assert len(chunks) == 1, entity
        col = chunks[0].to_record_batch().column("Scalars:scalars")
        np.testing.assert_array_equal(np.asarray(col.flatten(), dtype=float), want)
    # a run without the channels has none of these entities
    plain = record_trajectory(run, tmp_path / "p.rrd", track=circle_track(30.0))
    assert not rc.RrdReader(plain).store().stream().filter(content="/plots/sensitivity/time_density").to_chunks()
