"""The minimum-time NLP in stage order, for FATROP (CasADi's structure-exploiting interior-point solver).

FATROP solves an optimal control problem of the form

    min  sum_k L_k(x_k, u_k)   s.t.   x_{k+1} - F_k(x_k, u_k) = 0,   lb_k <= g_k(x_k, u_k) <= ub_k

with the decision vector in stage order [x_0, u_0, x_1, u_1, ..., x_K, u_K] and the constraints
in the order [x_1 - F_0, g_0, x_2 - F_1, g_1, ..., g_K]; its Newton step is a Riccati recursion
over the stages instead of a sparse factorisation of the whole KKT matrix. The transcription of
:mod:`core.mintime.ocp` (named blocks, implicit steps) is rewritten here into that form, for
open manoeuvres under forward Euler, as the same NLP in other coordinates:

* **states** x_k: the node's n, xi, v_x, v_y, r, the steers and the four slips; **inputs** u_k:
  a_x, a_y, M_z (and u_T for the causal rule), the change of each steer and slip over the step,
  and the step time dt_k (the last node has no step: a_x, a_y, M_z (u_T) only). The smoothing
  term of the objective couples the steers and slips of neighbouring nodes, which a stage cost
  cannot; with them as states and their changes as inputs it is a cost of one stage (a linear
  change of variables);
* **steps** solved for node k + 1 (the Euler rows of ``ocp.py`` are explicit in it):
  xi_{k+1} = xi_k - dtheta_k + dt r_k, v_{k+1} = R(-dt r_k) (v_k + dt a_k),
  r_{k+1} = r_k + dt M_z,k / I_z; the two position rows are rotated into node k + 1's frame (an
  orthogonal combination: the same feasible set), whose normal component gives n_{k+1} and whose
  tangential component is a constraint of stage k alone (it fixes dt_k);
* every other row of a step (the motor power at the step's mean speed) reads node k + 1's states
  through F_k, so it is a constraint of stage k too; the last node's motor power
  (``Transcription.last_power``) is a constraint of the last stage.

Closed laps do not fit: their last step ends on node 0 (x_N = x_0), a coupling of the last stage
with the first that the Riccati recursion has no place for. Carrying a copy of x_0 along the
horizon (s_{k+1} = s_k, x_N = s_N) would make it fit at twice the states per stage (about four to
eight times the recursion's cost per stage); that is not done, laps stay on IPOPT. The trapezoidal
scheme and the energy model do not fit either (a trapezoidal step reads node k + 1's inputs; the
battery energy of a lap has its own variable): both stay on IPOPT.

Measured (``benchmarks/mintime.py --fatrop``, issue 13, CasADi 3.8.2): FATROP reaches IPOPT's
manoeuvre times to 1e-5 s with status solved, and its search directions (the Riccati recursion)
cost about a quarter of IPOPT's own time per solve (Monaco's last 900 m at 2.5 m: 0.42 s against
1.82 s), but it is not faster cold, so it is not a solver option: CasADi's FATROP interface takes
time quadratic in the number of stages to build its solver (0.05 s for 42 stages, 0.25 s for 102,
0.9 s for 204, 2-7 s for 501 on this machine, against 0.02-0.08 s for IPOPT's), FATROP needs more
iterations (hairpin 5 m: 18 against 12, 1 m: 27 against 17, Monaco: 32 against 30), and its
interface calls no iteration callback (no progress, cancel or wall-time limit during a solve) and
takes no multipliers for a warm start. This module stays for that measurement.
"""
from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .blocks import Block, BlockNLP
from .scenario import MinTimeError

DYNAMICS_ROWS = ("position", "velocity", "heading", "yaw_rate")
"""Rows of ``Transcription.step`` that the explicit step F_k replaces."""
FATROP_STATUS = {0: "solved"}
"""FATROP's return flags that are a success (anything else is ``failed``)."""


def check_structure(st) -> None:
    """Raise :class:`MinTimeError` (one line) if the NLP of ``st`` has no FATROP form."""
    if st.grid.closed:
        raise MinTimeError("solver fatrop needs an open manoeuvre: a periodic lap couples its last step to its first "
                           "node; use solver ipopt")
    if st.scheme != "euler":
        raise MinTimeError("solver fatrop needs the euler scheme (a trapezoidal step reads the next node's inputs); "
                           "use solver ipopt")
    if st.energy is not None:
        raise MinTimeError("solver fatrop does not take the energy model; use solver ipopt")


def _rot(angle, v):
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1])


class StageNLP:
    """The NLP of a :class:`~core.mintime.ocp.Transcription` in FATROP's stage form.

    ``to_stage`` and ``from_stage`` map a scaled decision vector of the transcription to this
    form and back; ``bounds`` and ``gbounds`` map its variable and constraint bounds; ``solver``
    builds the FATROP solver (its derivatives assembled per block, :class:`BlockNLP`).
    """

    def __init__(self, tr):
        st = tr.st
        check_structure(st)
        g = st.grid
        L = tr.layout
        N, M = g.n_nodes, g.n_steps
        nw = len(L)
        blk = tr.vars.block("w")
        wsc = blk.scale[:, 0]
        dt_ref = float(tr.vars.block("dt").scale[0, 0])
        S = [L.index[n] for n in ("n", "xi", "vx", "vy", "r")] + L.steer + L.kappa
        C = [i for i in range(nw) if i not in S]
        R = L.steer + L.kappa  # states whose change per step is an input
        nx, nc, nd = len(S), len(C), len(R)
        nu = nc + nd + 1
        self.nx, self.nu, self.nc = nx, nu, nc

        xs, us, xn = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("x_next", nx)
        pp = ca.SX.sym("p", tr.nlp_p_size)
        geo = ca.SX.sym("geometry", 3)
        iz = pp[4]  # NLP_PARAMETERS: mu, eps, weight, mass, yaw inertia, ...

        def node_column(x, c):
            w = [ca.SX(0)] * nw
            for j, i in enumerate(S):
                w[i] = x[j]
            for j, i in enumerate(C):
                w[i] = c[j] if c is not None else ca.SX(0)
            return ca.vertcat(*w)

        # ---- the explicit Euler step of node k (ocp.py "the dynamics of one step") -------------
        wk = node_column(xs, us[:nc])
        a = {name: wsc[i] * wk[i] for name, i in L.index.items()}
        h = dt_ref * us[nc + nd]
        d_t, d_n, dth = geo[0], geo[1], geo[2]
        vk = ca.vertcat(a["vx"], a["vy"])
        move = h * _rot(a["xi"], vk)
        nxt = {
            "n": -ca.sin(dth) * (move[0] - d_t) + ca.cos(dth) * (move[1] + a["n"] - d_n),
            "xi": a["xi"] - dth + h * a["r"],
            "r": a["r"] + h * a["mz"] / iz,
        }
        v_next = _rot(-h * a["r"], vk + h * ca.vertcat(a["ax"], a["ay"]))
        nxt["vx"], nxt["vy"] = v_next[0], v_next[1]
        for j, i in enumerate(R):
            nxt[L.rows[i]] = wsc[i] * (wk[i] + us[nc + j])
        F = ca.vertcat(*[nxt[L.rows[i]] / wsc[i] for i in S])
        tangent = (ca.cos(dth) * (d_t - move[0]) + ca.sin(dth) * (d_n - a["n"] - move[1])) / g.ds_m
        self.step_next = ca.Function("step_next", [xs, us, pp, geo], [F, tangent])
        srows, f_step = tr.step(ca.vertcat(wk, node_column(F, None), us[nc + nd]), pp, geo)
        other = [i for i, name in enumerate(tr.step_rows) if name not in DYNAMICS_ROWS]
        prow, f_path = tr.path(wk, pp, ca.SX(0, 1))
        stage = ca.Function("stage", [ca.vertcat(xs, us, xn), pp, geo],
                            [ca.vertcat(xn - F, prow, srows[other], tangent), f_step + f_path])
        ul = ca.SX.sym("u_last", nc)
        prow_l, f_l = tr.path(node_column(xs, ul), pp, ca.SX(0, 1))
        n_last = 0
        if tr.last_power is not None:  # the motor power at the last node (no step after it checks it)
            plast, _ = tr.last_power(node_column(xs, ul), pp, ca.SX(0, 1))
            n_last = plast.numel()
            prow_l = ca.vertcat(prow_l, plast)
        last = ca.Function("last", [ca.vertcat(xs, ul), pp, ca.SX.sym("d", 0)], [prow_l, f_l])

        # ---- the stage-ordered decision vector and its map to the transcription's -----------------
        off = np.arange(N) * (nx + nu)
        self.n_variables = int((N - 1) * (nx + nu) + nx + nc)
        idx_w, idx_dt = blk.indices(), tr.vars.block("dt").indices()[0]
        orig = np.full(self.n_variables, -1, dtype=np.int64)
        inc_at, inc_next, inc_cur = [], [], []
        for k in range(N):
            o = off[k]
            orig[o:o + nx] = idx_w[S, k]
            orig[o + nx:o + nx + nc] = idx_w[C, k]
            if k < N - 1:
                inc_at += list(range(o + nx + nc, o + nx + nc + nd))
                inc_next += list(idx_w[R, k + 1])
                inc_cur += list(idx_w[R, k])
                orig[o + nx + nc + nd] = idx_dt[k]
        self._orig = orig
        self._has = orig >= 0
        self._inc = (np.array(inc_at), np.array(inc_next), np.array(inc_cur))
        self._n_original = tr.n_variables
        idx_stage = np.concatenate([off[:-1, None] + np.arange(nx + nu)[None, :],
                                    off[1:, None] + np.arange(nx)[None, :]], axis=1).T
        idx_last = (off[-1] + np.arange(nx + nc))[:, None]
        geom = np.vstack([g.step_dt_m, g.step_dn_m, g.step_dtheta_rad])
        self.blocks = [Block("stage", stage, idx_stage, geom), Block("last", last, idx_last, np.zeros((0, 1)))]
        self.p_size = tr.nlp_p_size

        # ---- constraint rows: where each one's bounds come from in the transcription ---------------
        npath, nstep = len(tr.path_rows), len(tr.step_rows)
        g_orig = []
        for k in range(M):
            g_orig += [-1] * nx + list(k * npath + np.arange(npath)) + list(N * npath + k * nstep + np.array(other, int))
            g_orig.append(-1)
        g_orig += list((N - 1) * npath + np.arange(npath))
        if n_last:
            g_orig += list(tr.last_power_row + np.arange(n_last))
        self._g_orig = np.asarray(g_orig, dtype=np.int64)
        self.n_constraints = int(self._g_orig.size)
        ng = int(stage.size1_out(0)) - nx
        self.dims = {"N": N - 1, "nx": [nx] * N, "nu": [nu] * (N - 1) + [nc], "ng": [ng] * (N - 1) + [npath + n_last]}
        self._nlp: BlockNLP | None = None
        self._solvers: dict[tuple, ca.Function] = {}
        self.build_s = 0.0

    # -- maps ------------------------------------------------------------------------------
    def to_stage(self, z: np.ndarray) -> np.ndarray:
        """The stage-ordered vector of a scaled decision vector of the transcription."""
        z = np.asarray(z, float).ravel()
        out = np.zeros(self.n_variables)
        out[self._has] = z[self._orig[self._has]]
        at, nxt, cur = self._inc
        out[at] = z[nxt] - z[cur]
        return out

    def from_stage(self, zs: np.ndarray) -> np.ndarray:
        """The transcription's scaled decision vector of a stage-ordered one."""
        out = np.zeros(self._n_original)
        out[self._orig[self._has]] = np.asarray(zs, float).ravel()[self._has]
        return out

    def bounds(self, lbx: np.ndarray, ubx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stage-ordered variable bounds from the transcription's (the changes are free)."""
        lo, hi = np.full(self.n_variables, -np.inf), np.full(self.n_variables, np.inf)
        lo[self._has], hi[self._has] = lbx[self._orig[self._has]], ubx[self._orig[self._has]]
        return lo, hi

    def gbounds(self, lbg: np.ndarray, ubg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stage-ordered constraint bounds from the transcription's (the steps are equalities)."""
        keep = self._g_orig >= 0
        lo, hi = np.zeros(self.n_constraints), np.zeros(self.n_constraints)
        lo[keep], hi[keep] = lbg[self._g_orig[keep]], ubg[self._g_orig[keep]]
        return lo, hi

    # -- solver ------------------------------------------------------------------------------
    def solver(self, tol: float, acceptable_tol: float, max_iter: int, print_level: int) -> ca.Function:
        """The FATROP solver (built on first use; one per iteration limit and print level)."""
        key = (tol, acceptable_tol, max_iter, print_level)
        if key not in self._solvers:
            t0 = time.perf_counter()
            if self._nlp is None:
                self._nlp = BlockNLP(self.n_variables, self.blocks, self.p_size, form="fatrop")
            self._solvers[key] = ca.nlpsol("mintime_fatrop", "fatrop", self._nlp.nlp, {
                "structure_detection": "manual", **self.dims, "print_time": False, "error_on_fail": False,
                "fatrop": {"tol": tol, "tol_acceptable": acceptable_tol, "acceptable_iter": 10,  # as IPOPT's
                           "max_iter": max_iter, "print_level": print_level},
                "cache": self._nlp.options,
            })
            self.build_s += time.perf_counter() - t0
        return self._solvers[key]
