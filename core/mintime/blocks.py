"""A block-structured NLP with derivatives assembled from per-block derivatives.

A transcribed optimal control problem is a sum of small, identical pieces: the path
constraints of one node and the dynamics of one step, each depending on a handful of
decision variables. :class:`BlockNLP` takes each piece once as an SX function
``fn(u, p) -> (g, f)`` of its local variables u, with an index matrix telling where u sits in
the global decision vector for every instance, and builds

* the constraint vector and the objective (MX: the pieces mapped over their instances),
* the objective gradient, the constraint Jacobian and the upper triangle of the Lagrangian
  Hessian for IPOPT (``grad_f``, ``jac_g``, ``hess_lag`` options of ``casadi.nlpsol``):
  CasADi differentiates each piece symbolically once (SX, small), the derivatives are mapped
  over the instances, and their nonzeros are scattered into the global sparse matrices by
  constant sparse matrices.

Building then costs about the same for 40 nodes as for 4000, and evaluating costs what the
SX derivative code of the pieces costs, so neither the symbolic differentiation of one large
SX graph (slow to build) nor MX automatic differentiation through maps (slow to evaluate) is
paid for.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sps

from core import compiled


@dataclass(frozen=True)
class Block:
    """One kind of piece: ``fn(u, p, d) -> (g, f)`` and where its local variables sit."""

    name: str
    """Label of the piece kind (shown in timings and errors)."""
    fn: ca.Function
    """SX function of the local variables u (n_local), the parameters p and the instance data d:
    (g (n_g), f scalar)."""
    index: np.ndarray
    """Global index of each local variable for each instance, shape (n_local, n_instances)."""
    data: np.ndarray
    """Constant data of each instance (e.g. the step geometry), shape (n_data, n_instances)."""

    @property
    def n_instances(self) -> int:
        return int(self.index.shape[1])

    @property
    def n_g(self) -> int:
        return int(self.fn.size1_out(0))


def _csc_positions(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
    """Sparsity of the union of (row, col) entries and the CCS position of each entry."""
    m = sps.coo_matrix((np.ones(rows.size), (rows, cols)), shape=shape).tocsc()
    m.sum_duplicates()
    m.sort_indices()
    sp = ca.Sparsity(shape[0], shape[1], m.indptr.astype(int).tolist(), m.indices.astype(int).tolist())
    # position of every (row, col) in the CCS nonzeros
    key = cols.astype(np.int64) * shape[0] + rows
    ccs_key = np.repeat(np.arange(shape[1]), np.diff(m.indptr)).astype(np.int64) * shape[0] + m.indices
    pos = np.searchsorted(ccs_key, key)
    return sp, pos


FORMS = ("ipopt", "fatrop")
"""Derivative layouts :class:`BlockNLP` builds: IPOPT's (the upper triangle of the Lagrangian
Hessian) or FATROP's (the whole symmetric Hessian, with the Lagrangian's gradient first)."""


class BlockNLP:
    """An NLP sum of blocks; ``nlp`` and ``options`` go straight to ``casadi.nlpsol``.

    ``form`` is ``ipopt`` (``grad_f`` gives (f, grad f), ``hess_lag`` the upper triangle of the
    Lagrangian Hessian) or ``fatrop`` (``grad_f`` gives grad f alone, ``hess_lag`` gives the
    Lagrangian's gradient and its whole symmetric Hessian, as CasADi's FATROP interface reads
    them). ``threads`` > 1 evaluates each block's instances with ``map(n, "thread", threads)``.
    """

    def __init__(self, n_x: int, blocks: list[Block], p_size: int, form: str = "ipopt", threads: int = 1):
        if form not in FORMS:
            raise ValueError(f"unknown derivative form {form!r}; use one of {', '.join(FORMS)}")
        full = form == "fatrop"

        def mapped(fn: ca.Function, n: int) -> ca.Function:
            return fn.map(n, "thread", threads) if threads > 1 else fn.map(n)

        self.n_x = n_x
        self.blocks = blocks
        x = ca.MX.sym("x", n_x)
        p = ca.MX.sym("p", p_size)
        lam_f = ca.MX.sym("lam_f")
        n_g = sum(b.n_g * b.n_instances for b in blocks)
        lam_g = ca.MX.sym("lam_g", n_g)

        g_parts, f_total, grad_terms = [], 0, []
        jac_rows, jac_cols, jac_vals = [], [], []
        hes_rows, hes_cols, hes_vals = [], [], []
        lag_terms = []
        g_off = 0
        for b in blocks:
            n_loc, n_inst, ng = b.index.shape[0], b.n_instances, b.n_g
            idx = b.index.ravel(order="F").tolist()
            U = ca.reshape(x[idx], n_loc, n_inst)
            D = ca.DM(b.data)
            # local symbolic derivatives, once per block kind (SX)
            u = ca.SX.sym("u", n_loc)
            ps = ca.SX.sym("p", p_size)
            ds_ = ca.SX.sym("d", b.data.shape[0])
            lg = ca.SX.sym("lam_g", ng)
            lf = ca.SX.sym("lam_f")
            gl, fl = b.fn(u, ps, ds_)
            J = ca.jacobian(gl, u)
            gf = ca.gradient(fl, u)
            H, g_lag = ca.hessian(lf * fl + ca.dot(lg, gl), u)
            jr, jc = J.sparsity().get_triplet()
            hr, hc = H.sparsity().get_triplet()
            jr, jc, hr, hc = (np.asarray(a, dtype=np.int64) for a in (jr, jc, hr, hc))
            fj = ca.Function(f"{b.name}_jac", [u, ps, ds_], [_nonzeros(J)])
            fg = ca.Function(f"{b.name}_grad", [u, ps, ds_], [gf])
            fh = ca.Function(f"{b.name}_hess", [u, ps, ds_, lf, lg], [_nonzeros(H), g_lag] if full else [_nonzeros(H)])
            if compiled.wanted(n_inst):  # C instead of CasADi's SX interpreter (core/compiled.py)
                # (the derivatives only: the values stay SX, which CasADi differentiates again for
                # the parameter multipliers, nlp_grad; a loaded library has no derivatives)
                fj, fg, fh = (compiled.compile_function(f) for f in (fj, fg, fh))
            # values and objective
            G, F = mapped(b.fn, n_inst)(U, p, D)
            g_parts.append(ca.vec(G))
            f_total = f_total + ca.sum2(F)
            # objective gradient: scatter-add local gradients
            GF = mapped(fg, n_inst)(U, p, D)
            A = sps.coo_matrix((np.ones(n_loc * n_inst), (b.index.ravel(order="F"), np.arange(n_loc * n_inst))),
                               shape=(n_x, n_loc * n_inst)).tocsc()
            grad_terms.append(ca.mtimes(_dm(A), ca.vec(GF)))
            # constraint Jacobian: each (instance, local nz) is its own global entry
            if jr.size:
                inst = np.repeat(np.arange(n_inst), jr.size)
                jac_rows.append(g_off + inst * ng + np.tile(jr, n_inst))
                jac_cols.append(b.index[np.tile(jc, n_inst), inst])
                jac_vals.append(ca.vec(mapped(fj, n_inst)(U, p, D)))
            # Lagrangian Hessian: keep the entries in the global upper triangle (IPOPT) or all of
            # them (FATROP), sum duplicates; FATROP also takes the Lagrangian's gradient
            LG = ca.reshape(lam_g[g_off:g_off + ng * n_inst], ng, n_inst)
            hv = mapped(fh, n_inst)(U, p, D, lam_f, LG)
            HV = hv[0] if full else hv
            if full:
                lag_terms.append(ca.mtimes(_dm(A), ca.vec(hv[1])))
            if hr.size:
                inst = np.repeat(np.arange(n_inst), hr.size)
                gr = b.index[np.tile(hr, n_inst), inst]
                gc = b.index[np.tile(hc, n_inst), inst]
                keep = np.ones(gr.size, bool) if full else gr <= gc
                hes_rows.append(gr[keep])
                hes_cols.append(gc[keep])
                hes_vals.append((ca.vec(HV), np.flatnonzero(keep)))
            g_off += ng * n_inst
        self.n_g = g_off
        g = ca.vertcat(*g_parts)
        grad_f = sum(grad_terms[1:], grad_terms[0])

        # assemble the Jacobian (a permutation of the block nonzeros)
        rows, cols = np.concatenate(jac_rows), np.concatenate(jac_cols)
        sp_j, pos = _csc_positions(rows, cols, (n_g, n_x))
        perm = np.empty(pos.size, dtype=np.int64)
        perm[pos] = np.arange(pos.size)
        jac_nz = ca.vertcat(*jac_vals)[perm.tolist()]
        jac = ca.MX(sp_j, jac_nz)

        # assemble the Hessian (its upper triangle or all of it: sum of the block contributions)
        rows, cols = np.concatenate(hes_rows), np.concatenate(hes_cols)
        sp_h, pos = _csc_positions(rows, cols, (n_x, n_x))
        hz, off = 0, 0
        for vals, keep in hes_vals:
            S = sps.coo_matrix((np.ones(keep.size), (pos[off:off + keep.size], keep)),
                               shape=(sp_h.nnz(), vals.numel())).tocsc()
            hz = hz + ca.mtimes(_dm(S), vals)
            off += keep.size
        hess = ca.MX(sp_h, hz)

        self.x, self.p = x, p
        self.f, self.g = f_total, g
        self.nlp = {"x": x, "p": p, "f": f_total, "g": g}
        self.hessian_sparsity = sp_h
        if full:
            grad_lag = sum(lag_terms[1:], lag_terms[0])
            # FATROP's interface takes them through the function cache, by name; the objective's
            # gradient is left to CasADi's reverse mode (one sweep; a cached nlp_grad_f gave FATROP
            # wrong gradients in CasADi 3.8.2: 30 iterations to another point instead of 18)
            self.options = {
                "nlp_jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
                "nlp_hess_l": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [grad_lag, hess],
                                          ["x", "p", "lam_f", "lam_g"], ["grad_gamma_x", "hess_gamma_x_x"]),
            }
            return
        self.options = {
            "grad_f": ca.Function("nlp_grad_f", [x, p], [f_total, grad_f], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        }


def _nonzeros(m: ca.SX) -> ca.SX:
    """The structural nonzeros of an SX matrix as a column, in CCS order."""
    return ca.vertcat(*m.nonzeros()) if m.nnz() else ca.SX(0, 1)


def flat_nlp(n_x: int, blocks: list[Block], p_size: int) -> dict:
    """The same NLP as one flat SX graph (CasADi differentiates it whole): a cross-check."""
    x = ca.SX.sym("x", n_x)
    p = ca.SX.sym("p", p_size)
    g_parts, f = [], 0
    for b in blocks:
        U = ca.reshape(x[b.index.ravel(order="F").tolist()], b.index.shape[0], b.n_instances)
        G, F = b.fn.map(b.n_instances)(U, p, ca.DM(b.data))
        g_parts.append(ca.vec(G))
        f = f + ca.sum2(F)
    return {"x": x, "p": p, "f": f, "g": ca.vertcat(*g_parts)}


def _dm(m: sps.spmatrix) -> ca.DM:
    """A scipy sparse matrix as a CasADi DM (CCS)."""
    m = sps.csc_matrix(m)
    m.sort_indices()
    sp = ca.Sparsity(m.shape[0], m.shape[1], m.indptr.astype(int).tolist(), m.indices.astype(int).tolist())
    return ca.DM(sp, m.data.tolist())
