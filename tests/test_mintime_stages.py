"""The minimum-time NLP in FATROP's stage form (core.mintime.stages): the same NLP, the same optimum."""
import casadi as ca
import numpy as np
import pytest

from core.mintime import MinTimeError, MinTimeProblem, Scenario
from core.mintime.blocks import BlockNLP, flat_nlp
from core.mintime.stages import FATROP_STATUS, StageNLP, check_structure

HAIRPIN = dict(track="hairpin", ds_m=5.0, v0_kmh=100.0)


@pytest.fixture(scope="module")
def stage():
    prob = MinTimeProblem(Scenario(**HAIRPIN))
    return prob, StageNLP(prob.transcription)


def test_laps_trapezoidal_and_energy_have_no_stage_form():
    with pytest.raises(MinTimeError, match="open manoeuvre: a periodic lap"):
        check_structure(MinTimeProblem(Scenario(track="norisring", ds_m=10.0)).structure)
    with pytest.raises(MinTimeError, match="euler scheme"):
        check_structure(MinTimeProblem(Scenario(**HAIRPIN, scheme="trapezoidal")).structure)
    with pytest.raises(MinTimeError, match="energy model"):
        check_structure(MinTimeProblem(Scenario(**HAIRPIN, limits="motors", energy=True)).structure)


def test_stage_vector_round_trip_and_step_changes(stage):
    prob, sn = stage
    z = prob._pack(prob.point_mass_guess())
    zs = sn.to_stage(z)
    assert zs.size == sn.n_variables
    np.testing.assert_array_equal(sn.from_stage(zs), z)
    # the inputs of stage k include the change of every steer and slip to node k + 1
    at, nxt, cur = sn._inc
    np.testing.assert_allclose(zs[at], z[nxt] - z[cur])


def test_explicit_step_satisfies_the_transcriptions_euler_rows(stage):
    """At random nodes, node k + 1 = F_k(x_k, u_k) zeroes the velocity, heading and yaw-rate rows of
    ocp.py's step, and its position rows are the tangential residual along node k + 1's tangent."""
    prob, sn = stage
    tr = prob.transcription
    L = tr.layout
    rng = np.random.default_rng(3)
    p = tr.parameters(prob.params, 0.25, 0.1)
    names = tr.step_rows
    for _ in range(5):
        x = rng.uniform(-1, 1, sn.nx) + np.r_[0, 0, 2.5, 0, 0, np.zeros(sn.nx - 5)]  # v_x about 25 m/s
        u = rng.uniform(-1, 1, sn.nu)
        u[-1] = rng.uniform(0.5, 2.0)  # dt
        geo = np.array([5.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
        F, tau = (np.asarray(v).ravel() for v in sn.step_next(x, u, p, geo))
        S = [L.index[n] for n in ("n", "xi", "vx", "vy", "r")] + L.steer + L.kappa
        C = [i for i in range(len(L)) if i not in S]
        wk, wj = np.zeros(len(L)), np.zeros(len(L))
        wk[S], wk[C] = x, u[:len(C)]
        wj[S] = F
        rows = np.asarray(tr.step(np.r_[wk, wj, u[-1]], p, geo)[0]).ravel()
        for name in ("velocity", "heading", "yaw_rate"):
            np.testing.assert_allclose(rows[[i for i, n in enumerate(names) if n == name]], 0.0, atol=1e-12)
        pos = rows[[i for i, n in enumerate(names) if n == "position"]]
        np.testing.assert_allclose(pos, tau[0] * np.array([np.cos(geo[2]), np.sin(geo[2])]), atol=1e-12)


def test_block_derivatives_of_the_fatrop_form_match_casadis(stage):
    """FATROP's whole Hessian and the Lagrangian's gradient, assembled per block, equal CasADi's
    derivatives of the flat NLP at a random point."""
    prob, sn = stage
    tr = prob.transcription
    bn = BlockNLP(sn.n_variables, sn.blocks, sn.p_size, form="fatrop")
    fl = flat_nlp(sn.n_variables, sn.blocks, sn.p_size)
    lf, lg = ca.SX.sym("lf"), ca.SX.sym("lg", fl["g"].numel())
    H, grad = ca.hessian(lf * fl["f"] + ca.dot(lg, fl["g"]), fl["x"])
    ref = ca.Function("ref", [fl["x"], fl["p"], lf, lg], [grad, H, ca.jacobian(fl["g"], fl["x"])])
    rng = np.random.default_rng(1)
    z = sn.to_stage(prob._pack(prob.point_mass_guess())) + 0.01 * rng.standard_normal(sn.n_variables)
    p = tr.parameters(prob.params, 0.25, 0.1)
    lam = rng.standard_normal(sn.n_constraints)
    g_ref, h_ref, j_ref = ref(z, p, 0.7, lam)
    g_blk, h_blk = bn.options["nlp_hess_l"](z, p, 0.7, lam)
    _, j_blk = bn.options["nlp_jac_g"](z, p)
    np.testing.assert_allclose(np.asarray(g_blk).ravel(), np.asarray(g_ref).ravel(), atol=1e-9)
    np.testing.assert_allclose(ca.DM(h_blk).full(), ca.DM(h_ref).full(), atol=1e-9)
    np.testing.assert_allclose(ca.DM(j_blk).full(), ca.DM(j_ref).full(), atol=1e-12)
    assert ca.DM(h_blk).sparsity().is_symmetric()


def test_fatrop_finds_the_ipopt_optimum_on_the_hairpin(stage):
    """FATROP on the stage form: IPOPT's manoeuvre time to the solver tolerance (1e-4 s), the same
    sensitivity d T / d mu (lam_p, 1 %), status solved."""
    prob, sn = stage
    tr = prob.transcription
    ref = prob.solve()
    opt = prob.scenario.options
    solver = sn.solver(opt.tol, opt.acceptable_tol, opt.max_iter, 0)
    lbx, ubx = sn.bounds(*prob._bounds())
    lbg, ubg = sn.gbounds(*prob._gbounds())
    p = tr.parameters(prob.params, opt.gamma0_eps, opt.smoothing_weight)
    sol = solver(x0=np.clip(sn.to_stage(prob._pack(prob.point_mass_guess())), lbx, ubx), p=p, lbx=lbx, ubx=ubx,
                 lbg=lbg, ubg=ubg)
    assert FATROP_STATUS.get(int(solver.stats()["return_status"])) == "solved"
    z = sn.from_stage(np.asarray(sol["x"]).ravel())
    t_man, _ = tr.time_and_penalty(z, p)
    assert ref.stats.status == "solved"
    assert abs(t_man - ref.stats.objective) < 1e-4
    d_mu = -float(np.asarray(sol["lam_p"]).ravel()[0])
    assert d_mu == pytest.approx(ref.stats.extra["d_objective_d_param"]["mu"], rel=1e-2)


def test_threaded_maps_give_the_same_derivatives(stage):
    """``BlockNLP(threads=2)`` (CasADi ``map(n, "thread", 2)``, measured in issue 13 and not used by
    default) evaluates the same constraint Jacobian and Hessian as the serial maps."""
    prob, _ = stage
    tr = prob.transcription
    serial = BlockNLP(tr.n_variables, tr.blocks, tr.nlp_p_size)
    threaded = BlockNLP(tr.n_variables, tr.blocks, tr.nlp_p_size, threads=2)
    z = prob._pack(prob.point_mass_guess())
    p = tr.parameters(prob.params, 0.25, 0.1)
    lam = np.random.default_rng(2).standard_normal(serial.n_g)
    for name, args in (("jac_g", (z, p)), ("hess_lag", (z, p, 1.0, lam))):
        a, b = serial.options[name](*args), threaded.options[name](*args)
        a, b = (a if isinstance(a, (list, tuple)) else [a]), (b if isinstance(b, (list, tuple)) else [b])
        for x, y in zip(a, b):
            np.testing.assert_array_equal(ca.DM(x).full(), ca.DM(y).full())
