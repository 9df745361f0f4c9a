"""Reference allocations on the Norisring cases, for the regression test of the allocators' fast path.

    PYTHONPATH=. .venv/bin/python tests/allocation_reference.py     # writes tests/data/allocation_norisring.npz

The file holds the inputs (F*, v_x, v_y, yaw rate, mu) of every third sample of the ``limit`` and
``unfeasible`` cases of core.study.allocation_norisring (closed minimum-time Norisring lap at 3 m,
motor limits) and the per-wheel forces and statuses that QP(12), QP(6) and PINV+QP (DAQP) gave
for them at the commit recorded in the file (1adb6a3, before the per-call work was cut down), with
the loads from (F - R(v)) / m (``include_resistance=True``, the default then).
tests/test_allocation_fastpath.py checks that the allocators still give the same forces (1e-6 N)
and statuses. The inputs are stored, so the test does not depend on the minimum-time solver.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "data" / "allocation_norisring.npz"
ALLOCATORS = ("qp12", "qp6", "pinv-qp")
CASES = ("limit", "unfeasible")
STRIDE = 3


def main() -> int:
    sys.path.insert(0, str(ROOT))
    from core.allocation import make_allocator
    from core.params import load_vehicle
    from core.study.allocation_norisring import lap_reference, make_case

    p = load_vehicle("safety2014")
    ref = lap_reference(p, source="mintime")
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, check=True).stdout.strip()
    data = {"commit": np.array(commit), "label": np.array(ref.label)}
    for case_name in CASES:
        case = make_case(ref, case_name, p)
        idx = np.arange(0, case.n_samples, STRIDE)
        data[f"{case_name}/fstar"] = case.fstar[idx]
        data[f"{case_name}/state"] = np.column_stack([case.vx_mps[idx], case.vy_mps[idx], case.yaw_rate_radps[idx],
                                                      np.full(idx.size, case.mu)])
        for name in ALLOCATORS:
            alloc = make_allocator(name, p, include_resistance=True)
            res = [alloc.allocate(case.fstar[i], case.state(i), invert=False) for i in idx]
            data[f"{case_name}/{name}/f_xy"] = np.array([a.f_xy for a in res])
            data[f"{case_name}/{name}/status"] = np.array([a.status for a in res])
    np.savez_compressed(OUT, **data)
    print(f"wrote {OUT.relative_to(ROOT)} ({OUT.stat().st_size} bytes) at {commit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
