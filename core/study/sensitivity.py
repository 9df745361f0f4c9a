"""Lap-time sensitivities from the NLP: d(time)/d(parameter) without re-solving, and where on the road.

The vehicle parameters of :data:`core.mintime.ocp.VEHICLE_NLP_PARAMETERS` and the friction mu
enter the minimum-time NLP as CasADi parameters ``p``. At the optimum, IPOPT's (CasADi's)
``lam_p`` is MINUS the derivative of the optimal objective with respect to p (docs/pitfalls.md
"Sensitivities"; the envelope theorem: dJ*/dp = dL/dp at the primal-dual solution), so one solve
gives every derivative. The objective is the manoeuvre time plus the small smoothing penalty
(``SolveOptions.smoothing_weight``, about 0.1 % of the time): the derivative is of that sum;
central finite differences of the manoeuvre time agree within a few 0.1 % on the hairpin and
the Norisring (``tests/test_sensitivity.py``).

**Where on the road.** dL/dp is a sum over the NLP's blocks (the model at each node, the
dynamics of each step), so the same derivative split per node says where the time is won or
lost: for mu, the sensitivity of the time to the *local* friction (the tyre forces of node k
with their multipliers), ``d_time_d_mu_local`` (s per unit mu at that node; the sum over the
nodes is the global d time / d mu), next to the time density dt/ds of the solution.

The derivative is of the solved local optimum; near an active-set change (a motor limit just
becoming active) it jumps, so compare with finite differences at a step that does not cross one.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .spec import ALIASES, StudyError, canonical_name

ENGINEERING = {
    "mu": (0.01, "ms per 0.01 mu"),
    "vehicle.mass_kg": (10.0, "ms per 10 kg"),
    "vehicle.motor_power_max_w": (1000.0, "ms per kW per motor"),
    "vehicle.motor_torque_max_nm": (10.0, "ms per 10 N m per motor"),
    "vehicle.cog_height_m": (0.01, "ms per cm of CoG height"),
    "vehicle.yaw_inertia_kgm2": (100.0, "ms per 100 kg m^2"),
    "vehicle.tyre_b": (0.1, "ms per 0.1 of B"),
    "vehicle.tyre_c": (0.01, "ms per 0.01 of C"),
    "vehicle.rolling_resistance": (0.001, "ms per 0.001 of f_r"),
    "vehicle.drag_coeff_x": (0.01, "ms per 0.01 of C_x"),
    "vehicle.drag_coeff_y": (0.1, "ms per 0.1 of C_y"),
}
"""Per parameter: the engineering step and its label (the derivative times the step, in ms)."""


def supported_parameters() -> list[str]:
    """Names ``sensitivity`` accepts (study axis names; the aliases of :data:`core.study.spec.ALIASES` too)."""
    from core.mintime.ocp import VEHICLE_NLP_PARAMETERS

    return ["mu", *(f"vehicle.{n}" for n in VEHICLE_NLP_PARAMETERS)]


def _nlp_name(name: str) -> str:
    """The NLP parameter of a study name (``vehicle.mass_kg`` -> ``mass_kg``, ``mu`` -> ``mu``)."""
    c = canonical_name(name)
    if c not in supported_parameters():
        alias = ", ".join(f"{k}={v}" for k, v in ALIASES.items())
        raise StudyError(f"parameter {name!r} has no NLP sensitivity; use one of {', '.join(supported_parameters())} "
                         f"(aliases: {alias})")
    return c[len("vehicle."):] if c.startswith("vehicle.") else c


def parse_parameters(text: str | list[str]) -> list[str]:
    """Names from ``mass,mu,power`` (or a list), checked; duplicates removed, order kept."""
    names = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    if not names:
        raise StudyError("no parameter given (e.g. --param mass,mu,power)")
    out: list[str] = []
    for n in names:
        _nlp_name(n)
        if n not in out:
            out.append(n)
    return out


@dataclass(frozen=True)
class SensitivityResult:
    """Derivatives of the minimum time at the optimum of one scenario."""

    scenario: dict
    """The scenario (``Scenario.to_dict``)."""
    status: str
    """Solver status of the optimum (the derivatives exist only for ``solved``/``acceptable``)."""
    time_s: float
    """Manoeuvre time of the optimum, s."""
    d_time_d_param: dict[str, float]
    """Each parameter name as given, in seconds per SI unit of that parameter (from lam_p)."""
    engineering: dict[str, tuple[float, str]]
    """Each name as given: (value in ms per engineering step, the step's label)."""
    s_m: np.ndarray
    """Distance of each sample of the result (the timed nodes; a lap adds the closing one), m."""
    time_density_spm: np.ndarray
    """dt/ds of the solution at each sample (the step that starts there; the last repeats), s/m."""
    d_time_d_mu_local: np.ndarray
    """Sensitivity of the time to the friction at each node (s per unit of mu, per node; a lap's closing
    sample 0): it sums to d time/d mu."""
    trajectory: Any
    """The solved :class:`~core.trajectory.Trajectory`."""
    solve_s: float
    """Wall time of the solve, s."""
    analysis_s: float
    """Wall time of the per-node decomposition (lam_p itself comes with the solve), s."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Cross-checks: ``lam_p_sum_error`` (the per-node sum against lam_p)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status, "time_s": self.time_s, "d_time_d_param": dict(self.d_time_d_param),
            "engineering": {k: {"ms": v, "per": u} for k, (v, u) in self.engineering.items()},
            "solve_s": self.solve_s, "analysis_s": self.analysis_s, **self.extra,
        }


def local_contributions(problem, z: np.ndarray, lam_g: np.ndarray, pval: np.ndarray) -> np.ndarray:
    """d(Lagrangian)/dp split per node: shape (n_p, N); column k = the path block of node k plus
    the step block starting there. The sum over k is dL/dp = -lam_p."""
    import casadi as ca

    tr = problem.transcription
    N = problem.grid.n_nodes
    total = np.zeros((len(pval), N))
    off = 0
    z = np.asarray(z).ravel()
    for b in tr.blocks:
        n_loc, n_inst = b.index.shape
        ng = b.n_g
        u = ca.SX.sym("u", n_loc)
        p = ca.SX.sym("p", len(pval))
        d = ca.SX.sym("d", b.data.shape[0])
        lg = ca.SX.sym("lg", ng)
        g, f = b.fn(u, p, d)
        dl = ca.Function("dl", [u, p, d, lg], [ca.gradient(f + ca.dot(lg, g), p)])
        U = z[b.index]
        LG = np.asarray(lam_g[off:off + ng * n_inst]).reshape((ng, n_inst), order="F")
        vals = np.asarray(dl.map(n_inst)(U, pval, b.data, LG))
        off += ng * n_inst
        if b.name == "path":
            total += vals
        else:  # step k starts at node k
            total[:, :n_inst] += vals
    return total


def sensitivities(scenario, params: list[str], *, warm_start=None, max_wall_s: float | None = None,
                  progress=None, cancel=None) -> SensitivityResult:
    """Solve ``scenario`` and return d(time)/d(param) for each name of ``params`` (see the module doc).

    ``warm_start``, ``max_wall_s``, ``progress`` and ``cancel`` go to
    :meth:`core.mintime.MinTimeProblem.solve` (a cancelled solve is a result with status ``cancelled``).

    Raises :class:`~core.study.spec.StudyError` for a name without an NLP parameter, or for a
    scenario with a time bound (``time_s``: its objective is the energy, its time the bound); a
    solve that does not succeed gives a result with that status and NaN derivatives.
    """
    from core.mintime import OK_STATUSES, MinTimeProblem
    from core.mintime.ocp import NLP_PARAMETERS
    from core.mintime.problem import nlp_solution

    names = parse_parameters(params)
    if scenario.objective != "time":
        raise StudyError("sensitivities are of the minimum time, and a time bound (--time-s) makes the run minimise "
                         "energy at that time instead; leave out the time bound (an energy budget, --energy-kwh, is fine)")
    prob = MinTimeProblem(scenario)
    t0 = time.monotonic()
    traj = prob.solve(warm_start=warm_start, max_wall_s=max_wall_s, progress=progress, cancel=cancel)
    solve_s = time.monotonic() - t0
    st = traj.stats
    ok = st.status in OK_STATUSES
    g = prob.grid
    k0 = g.timed_from
    s_nodes = np.asarray(traj.samples["s_m"], float)  # the timed nodes (a closed lap: and the closing one)
    if not ok:
        nan = {n: float("nan") for n in names}
        return SensitivityResult(scenario.to_dict(), st.status, float("nan"), nan, {}, s_nodes,
                                 np.full(s_nodes.size, np.nan), np.full(s_nodes.size, np.nan), traj, solve_s, 0.0)
    dobj = st.extra["d_objective_d_param"]
    d = {n: float(dobj[_nlp_name(n)]) for n in names}
    eng = {}
    for n in names:
        step, label = ENGINEERING.get(canonical_name(n), (1.0, "ms per unit"))
        eng[n] = (1e3 * d[n] * step, label)
    t1 = time.monotonic()
    sol = nlp_solution(traj)
    extra: dict[str, Any] = {}
    if sol is not None:
        z, _lam_x, lam_g = sol
        eps = float(st.extra.get("gamma0_eps", scenario.options.gamma0_eps))
        pval = prob.transcription.parameters(prob.params, eps, scenario.options.smoothing_weight)
        contrib = local_contributions(prob, z, lam_g, pval)
        i_mu = NLP_PARAMETERS.index("mu")
        local = contrib[i_mu, k0:]
        if local.size < s_nodes.size:  # the closing sample of a lap is node 0 again (counted there)
            local = np.concatenate([local, np.zeros(s_nodes.size - local.size)])
        total = float(contrib[i_mu].sum())
        extra["lam_p_sum_error"] = abs(total - dobj["mu"]) / max(abs(dobj["mu"]), 1e-12)
        if k0:
            extra["run_in_share_of_d_time_d_mu"] = float(contrib[i_mu, :k0].sum()) / total if total else 0.0
    else:
        local = np.full(s_nodes.size, np.nan)
    analysis_s = time.monotonic() - t1
    t = np.asarray(traj.samples["t_s"], float)
    steps = np.diff(t) / np.maximum(np.diff(s_nodes), 1e-12)
    dens = np.concatenate([steps, steps[-1:]])  # the step that starts at each sample (the last repeats)
    return SensitivityResult(scenario.to_dict(), st.status, float(st.extra["manoeuvre_time_s"]), d, eng, s_nodes,
                             dens, local, traj, solve_s, analysis_s, extra)
