"""The minimum-time problem (core.mintime): bad input, statuses, result fields, physics invariants."""
import threading

import numpy as np
import pytest

from core.mintime import MinTimeError, MinTimeProblem, Scenario, SolveOptions, SolveProgress, solve
from core.params import VEHICLES_DIR, load_vehicle
from core.track import TrackError, make_corner
from core.trajectory import SCALAR_FIELDS, WHEEL_FIELDS, Trajectory

P = load_vehicle("mintime2014")


@pytest.fixture(scope="module")
def hairpin():
    """Hairpin at 100 km/h, 5 m Euler steps (the paper's grid), optimal allocation."""
    return MinTimeProblem(Scenario(track="hairpin", v0_kmh=100.0, ds_m=5.0)).solve()


# ---- bad input --------------------------------------------------------------------------
def test_unknown_powertrain_allocation_limits_scheme_are_clear_errors():
    with pytest.raises(MinTimeError, match="unknown powertrain 'hover'"):
        Scenario(powertrain="hover")
    with pytest.raises(MinTimeError, match="not supported"):
        Scenario(powertrain="4wim-4ws-indep")
    with pytest.raises(MinTimeError, match="unknown allocation"):
        Scenario(allocation="best")
    with pytest.raises(MinTimeError, match="unknown limit set"):
        Scenario(limits="none")
    with pytest.raises(MinTimeError, match="unknown scheme"):
        Scenario(scheme="rk4")
    with pytest.raises(TrackError, match="unknown track"):
        MinTimeProblem(Scenario(track="nowhere"))


def test_step_longer_than_track_and_track_shorter_than_two_steps():
    with pytest.raises(MinTimeError, match="longer than the track"):
        MinTimeProblem(Scenario(track="hairpin", ds_m=300.0))
    with pytest.raises(MinTimeError, match="shorter than two steps"):
        MinTimeProblem(Scenario(track="hairpin", ds_m=150.0))
    short = make_corner(10.0, straight_m=0.0)  # 3.5 m of road
    with pytest.raises(MinTimeError, match="shorter than two steps"):
        MinTimeProblem(Scenario(track=short, ds_m=2.5))


def test_step_too_fine_and_run_in_longer_than_the_loop_are_clear_errors():
    """Impossible grids fail fast with a message instead of exhausting memory in the NLP build."""
    from core.mintime.grid import MAX_STEPS

    with pytest.raises(MinTimeError, match=f"gives 2028319 steps on 'hairpin' .* more than {MAX_STEPS}"):
        MinTimeProblem(Scenario(track="hairpin", ds_m=1e-4))
    with pytest.raises(MinTimeError, match="run_in_m = 1e\\+07 m is longer than the rest of the loop 'monaco'"):
        MinTimeProblem(Scenario(track="monaco-last900", ds_m=5.0, v0_kmh=None, run_in_m=1e7))
    MinTimeProblem(Scenario(track="monaco-last900", ds_m=5.0, v0_kmh=None, run_in_m=2000.0))  # fits the loop


def test_open_track_cannot_be_a_lap():
    with pytest.raises(MinTimeError, match="open"):
        MinTimeProblem(Scenario(track="hairpin", closed=True))


def test_infeasible_entry_speed_is_a_status_not_an_exception():
    traj = MinTimeProblem(Scenario(track="hairpin", v0_kmh=250.0, ds_m=5.0,
                                   options=SolveOptions(guess_mu_scales=(1.0,), max_iter=300))).solve()
    assert traj.stats.status in ("infeasible", "failed")
    assert traj.stats.message


# ---- result -------------------------------------------------------------------------------
def test_result_has_every_field_and_solver_stats(hairpin):
    assert hairpin.stats.status == "solved"
    for k in SCALAR_FIELDS:
        assert hairpin[k].shape == (hairpin.n_samples,), k
    for k in WHEEL_FIELDS:
        assert hairpin[k].shape == (hairpin.n_samples, 4), k
    st = hairpin.stats
    assert st.n_variables > 0 and st.n_constraints > 0 and st.iterations > 0 and st.wall_s > 0
    assert st.objective == pytest.approx(hairpin.duration_s, rel=1e-9)
    assert np.all(np.diff(hairpin["t_s"]) > 0)
    assert hairpin["speed_mps"][0] == pytest.approx(100 / 3.6, rel=1e-6)


def test_friction_circle_and_road_are_respected(hairpin):
    assert np.max(hairpin["friction_use"]) <= 1.0 + 1e-6
    assert np.max(hairpin["friction_use"]) > 0.99  # the minimum-time car uses the grip
    # the CoG stays within the road (eq 19): distance to the centre line <= half width
    from core.track import load_track

    trk = load_track("hairpin")
    s, n = trk.project(hairpin["x_m"], hairpin["y_m"])
    assert np.all(np.abs(n) <= 5.0 + 1e-3)
    np.testing.assert_allclose(n, hairpin["n_m"], atol=1e-3)


def test_cancel_and_timeout_are_statuses():
    ev = threading.Event()
    ev.set()
    traj = MinTimeProblem(Scenario(track="hairpin", ds_m=5.0)).solve(cancel=ev)
    assert traj.stats.status == "cancelled"
    traj = MinTimeProblem(Scenario(track="hairpin", ds_m=5.0)).solve(max_wall_s=0.0)
    assert traj.stats.status == "timeout"
    assert traj.stats.message.startswith("wall-time limit of 0 s reached (last attempt: ")  # the limit's words


def test_progress_reports_iterations():
    seen = []
    MinTimeProblem(Scenario(track="hairpin", ds_m=5.0)).solve(progress=seen.append)
    assert len(seen) > 3
    assert [p.iteration for p in seen[:3]] == [1, 2, 3]
    assert seen[-1].infeasibility < 1e-5
    assert all(0 <= p.fraction <= 1 for p in seen)


def test_cache_roundtrip(tmp_path):
    sc = Scenario(track="hairpin", ds_m=5.0)
    a = solve(sc, cache_directory=tmp_path)
    files = list(tmp_path.glob("mintime-*.npz"))
    assert len(files) == 1
    b = solve(sc, cache_directory=tmp_path)
    assert b.duration_s == pytest.approx(a.duration_s, rel=1e-12)
    assert Trajectory.load(files[0]).stats.status == "solved"


def _ellipse_csv(path, a_m, b_m):
    th = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    rows = np.c_[a_m * np.cos(th), b_m * np.sin(th), np.full(80, 5.0), np.full(80, 5.0)]
    np.savetxt(path, rows, delimiter=",", header="x_m,y_m,w_tr_right_m,w_tr_left_m")


def test_cache_key_follows_the_content_of_track_and_vehicle_files(tmp_path):
    """An edited track or vehicle file is a new scenario: the cache never returns the old result."""
    from core.mintime import cache_path

    track = tmp_path / "ellipse.csv"
    _ellipse_csv(track, 60.0, 40.0)
    veh = tmp_path / "car.toml"
    veh.write_text((VEHICLES_DIR / "mintime2014.toml").read_text())
    sc = Scenario(track=str(track), vehicle=str(veh), ds_m=5.0)
    key0 = cache_path(sc, tmp_path)
    assert sc.to_dict()["track"] == str(track) and set(sc.to_dict()["file_sha256"]) == {"track", "vehicle"}
    a = solve(sc, cache_directory=tmp_path / "cache")
    assert a.stats.status == "solved"
    _ellipse_csv(track, 30.0, 20.0)  # same path, half the size
    assert cache_path(sc, tmp_path) != key0
    b = solve(sc, cache_directory=tmp_path / "cache")
    assert b.stats.status == "solved" and b.duration_s < 0.8 * a.duration_s
    key1 = cache_path(sc, tmp_path)
    veh.write_text(veh.read_text() + "\n# a comment changes the file\n")
    assert cache_path(sc, tmp_path) != key1
    # bundled names hash as before (no file digest)
    assert "file_sha256" not in Scenario(track="hairpin").to_dict()


def test_warm_start_from_another_grid_reaches_the_same_optimum(hairpin):
    prob = MinTimeProblem(Scenario(track="hairpin", v0_kmh=100.0, ds_m=2.5))
    cold = prob.solve()
    warm = prob.solve(warm_start=hairpin)
    assert warm.stats.status == "solved" and warm.stats.extra["attempts"][0]["label"] == "warm start"
    assert warm.duration_s == pytest.approx(cold.duration_s, rel=1e-4)


@pytest.mark.parametrize("powertrain", ["4wim-4ws", "axle-diff"])
def test_causal_rule_with_the_other_powertrains(powertrain):
    traj = MinTimeProblem(Scenario(track="hairpin", ds_m=10.0, powertrain=powertrain, allocation="causal")).solve()
    assert traj.stats.status == "solved"
    t = traj["torque_nm"]
    if powertrain == "axle-diff":  # open differentials: equal torques per axle, gamma1 = gamma2 = 1/2
        np.testing.assert_allclose(t[:, 0], t[:, 1], atol=1e-3)
        np.testing.assert_allclose(traj["gamma1"], 0.5)
    np.testing.assert_allclose(t.sum(axis=1), traj["u_t_nm"], atol=1e-6)
    np.testing.assert_allclose(t[:, 0] + t[:, 1], traj["u_t_nm"] * traj["gamma0"], atol=0.5)


def test_cancel_during_the_solve_stops_at_the_next_iteration():
    ev = threading.Event()
    seen = []

    def progress(info):
        seen.append(info.iteration)
        if info.iteration == 3:
            ev.set()

    traj = MinTimeProblem(Scenario(track="hairpin", ds_m=2.5)).solve(progress=progress, cancel=ev)
    assert traj.stats.status == "cancelled"
    assert max(seen) == 3 and traj.stats.iterations <= 4
    assert traj.n_samples > 2  # the last iterate is still returned


def test_progress_bar_signature_gets_fraction_and_message():
    calls = []
    MinTimeProblem(Scenario(track="hairpin", ds_m=10.0)).solve(progress=lambda frac, msg: calls.append((frac, msg)))
    assert calls and all(0 <= f <= 1 for f, _ in calls)
    assert "it 1," in calls[0][1]
    # a one-argument hook with a bound default (``def progress(p, job=job)``, as the dashboard worker
    # writes it) gets the SolveProgress report, not (fraction, message)
    reports = []

    def hook(p, sink=reports):
        sink.append(p)

    MinTimeProblem(Scenario(track="hairpin", ds_m=10.0)).solve(progress=hook)
    assert reports and all(isinstance(r, SolveProgress) for r in reports) and reports[-1].iteration > 0


def test_iteration_limit_is_the_failed_status_with_ipopts_message(tmp_path):
    """A solver that stops short (IPOPT's Maximum_Iterations_Exceeded) is ``failed``, not an exception."""
    sc = Scenario(track="hairpin", ds_m=5.0, options=SolveOptions(guess_mu_scales=(1.0,), max_iter=2))
    traj = MinTimeProblem(sc).solve()
    assert traj.stats.status == "failed"
    assert "Maximum_Iterations_Exceeded" in traj.stats.message
    assert solve(sc, cache_directory=tmp_path).stats.status == "failed"
    assert not list(tmp_path.iterdir())  # a failed solve is never cached


def test_iteration_limit_is_per_problem_not_per_shared_transcription():
    """Problems that share a transcription keep their own max_iter (a low limit does not leak)."""
    short = Scenario(track="corner-90", ds_m=5.0, options=SolveOptions(guess_mu_scales=(1.0,), max_iter=2))
    assert MinTimeProblem(short).solve().stats.status == "failed"
    full = MinTimeProblem(Scenario(track="corner-90", ds_m=5.0, options=SolveOptions(guess_mu_scales=(1.0,))))
    assert full.transcription is MinTimeProblem(short).transcription  # shared NLP, own solver options
    assert full.solve().stats.status == "solved"
