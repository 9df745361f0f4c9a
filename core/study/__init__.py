"""Studies: applications that run many scenarios (sweeps, evaluations, sensitivities).

Each study is an application of the solvers and allocators, so this package may import
``core.mintime``, ``core.closedloop`` and ``core.allocation``; none of those import it.
"""
