"""Online force allocation (safety paper section 5) behind one interface.

    alloc = make_allocator("qp12", load_vehicle("safety2014"))
    a = alloc.allocate([fx, fy, mz], VehicleState(vx_mps=30.0, vy_mps=0.0, yaw_rate_radps=0.2, mu=1.0))
    a.fx_n, a.fy_n, a.residual, a.status, a.torque_nm, a.steer_rad

Allocators: ``pinv-qp`` (Algorithm 1), ``qpN`` for any N from 3 to 1000 (Algorithm 2; ``qp6``, ``qp12``),
``socp`` (the exact friction circle: Clarabel, the reference, or ``backend="cuts"``, cutting planes on
DAQP, :mod:`.circle_cuts`) and ``causal`` (the mintime paper's gamma rule).
"""
from __future__ import annotations

import re

from ..params import VehicleParams
from .base import Allocator
from .inversion import TyreInverter, invert_forces
from .model import AllocationModel, friction_polygon
from .pinv import PinvQP
from .polytope import PolytopeQP
from .socp import SocpAllocator
from .types import STATUSES, Allocation, AllocationError, VehicleState, WheelCommands

ALLOCATOR_NAMES = ("pinv-qp", "qp6", "qp12", "socp", "causal")
"""The named allocators (any ``qpN`` with 3 <= N <= 1000 is accepted too)."""

DEFAULT_BACKEND = "daqp"
"""QP backend chosen by benchmarks/allocation.py (accuracy and speed; see docs/benchmarks.md)."""


def make_allocator(name: str, params: VehicleParams, **options) -> Allocator:
    """An allocator by name: ``pinv-qp``, ``qpN`` (3 <= N <= 1000), ``socp`` or ``causal``.

    Options are passed to the allocator's constructor (``limits``, ``q_weights``, ``backend``,
    ``polygon``, ``include_resistance``, ``solver_settings``, ...).
    """
    if name == "pinv-qp":
        options.setdefault("backend", DEFAULT_BACKEND)
        return PinvQP(params, **options)
    m = re.fullmatch(r"qp(\d+)", name)
    if m:
        options.setdefault("backend", DEFAULT_BACKEND)
        return PolytopeQP(params, n_sides=int(m.group(1)), **options)
    if name == "socp":
        backend = options.pop("backend", "clarabel")
        if backend == "cuts":
            from .circle_cuts import CircleCutsAllocator

            return CircleCutsAllocator(params, **options)
        if backend != "clarabel":
            raise AllocationError(f"unknown SOCP backend {backend!r}; choose 'clarabel' (the reference) or 'cuts'")
        return SocpAllocator(params, **options)
    if name == "causal":
        from .online_causal import CausalAllocator

        return CausalAllocator(params, **options)
    raise AllocationError(f"unknown allocator {name!r}; choose one of: {', '.join(ALLOCATOR_NAMES)} (or qpN)")


__all__ = [
    "ALLOCATOR_NAMES", "Allocation", "AllocationError", "AllocationModel", "Allocator", "PinvQP", "PolytopeQP",
    "STATUSES", "SocpAllocator", "TyreInverter", "VehicleState", "WheelCommands", "friction_polygon",
    "invert_forces", "make_allocator",
]
