"""Numeric evaluation of CasADi functions without per-call conversions.

Calling a ``casadi.Function`` with numpy arguments builds a ``DM`` per argument and per result
and converts each result back (``np.asarray(DM)``): tens of microseconds per call, more than the
evaluation of a small model function itself. :class:`BufferedFunction` evaluates through
CasADi's function buffer instead, with fixed numpy arrays for the inputs and outputs (the
allocators' :class:`core.allocation.model.CompiledFn` does the same for their problem data).
"""
from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """``f(*args) -> tuple of 1-D arrays`` for a ``casadi.Function`` with dense inputs.

    Outputs with structural zeros are densified once (a wrapper function), so every result has
    the full length of its output (column-major, like ``np.asarray(DM).ravel(order="F")`` for
    matrices). Results are fresh copies; the instance is not thread-safe (one per thread).
    """

    def __init__(self, fn: ca.Function):
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"{fn.name()}: input {fn.name_in(i)} is sparse; BufferedFunction needs dense inputs")
        if not all(fn.sparsity_out(i).is_dense() for i in range(fn.n_out())):
            args = fn.mx_in()
            res = fn.call(args)
            fn = ca.Function(fn.name() + "_dense", args, [ca.densify(r) for r in res],
                             fn.name_in(), fn.name_out())
        self.fn = fn
        buf, ev = fn.buffer()
        self._in = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self._in):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            buf.set_res(i, memoryview(a))
        self._buf, self._ev = buf, ev
        self.names_out = fn.name_out()

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.fn.name()} takes {len(self._in)} arguments, got {len(args)}")
        for b, a in zip(self._in, args, strict=True):
            b[:] = np.ravel(a, order="F") if np.ndim(a) > 1 else a
        self._ev()
        return tuple(o.copy() for o in self._out)
