"""Motion control for the closed-loop manoeuvres (safety paper sections 3-4).

* :mod:`.reference`: a path-following generalised speed reference v_r = [v_x,r, v_y,r, psi_dot_r]
  and its derivative from a track's centre line and a speed profile (eq 13);
* :mod:`.sliding`: the sliding-mode speed controller with conditional integrators, with the
  feedforward F_r (eq 14) and the input-output linearisation (eq 16), eqs (14)-(26).

The closed loop itself (plant, allocator, rates) is :mod:`core.closedloop`.
"""
from .reference import (
                        POLICIES,
                        PathFollowingReference,
                        ReferenceOptions,
                        ReferenceSample,
                        SpeedProfile,
                        TrackTable,
                        point_mass_profile,
)
from .sliding import (
                        CHANNELS,
                        ControlError,
                        ControlOutput,
                        SlidingModeController,
                        law,
                        linear_regime,
                        lipschitz_eps_bound,
                        reaching_margin,
                        sat,
)

__all__ = [
    "CHANNELS", "ControlError", "ControlOutput", "POLICIES", "PathFollowingReference", "ReferenceOptions",
    "ReferenceSample", "SlidingModeController", "SpeedProfile", "TrackTable", "law", "linear_regime", "lipschitz_eps_bound",
    "point_mass_profile", "reaching_margin", "sat",
]
