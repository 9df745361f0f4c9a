"""Which motor faults a minimum-time run takes: the rules of ``core.mintime.Scenario.faults``, once.

They live here, not in :mod:`core.mintime`, so the dashboard process can check a request against
them without importing the OCP package (``tests/test_dashboard_jobs.py``: no solver in that
process); :class:`core.mintime.Scenario` calls :func:`mintime_faults` for its own validation.
"""
from __future__ import annotations

from .faults import FaultError, FaultSchedule, parse_fault

MINTIME_FAULT_SYNTAX = "WHEEL:lost or WHEEL:derated:F"
"""What a minimum-time fault is written as (no time: it holds for the whole run)."""


def mintime_faults(faults, *, allocation: str, limits: str, powertrain: str, error: type[Exception] = ValueError,
                   limits_choice: str = "--limits motors") -> tuple[str, ...]:
    """The faults of a minimum-time run, normalised (``rl:lost``, ``fr:derated:0.5``), or ``error``
    with a one-line message: a fault time, a stuck motor, the causal allocation, limits other than
    ``motors`` and axle motors are refused. ``limits_choice`` is how the caller's user picks the
    motor limits (the CLI's ``--limits motors``, the dashboard's ``Limits 'motors'``)."""
    if isinstance(faults, str):
        faults = (faults,)
    try:
        parsed = FaultSchedule(tuple(parse_fault(f, need_time=False) for f in faults))
    except FaultError as exc:
        raise error(f"fault: {exc}") from None
    if not parsed.faults:
        return ()
    if any(f.kind == "stuck" for f in parsed.faults):
        raise error("fault: a stuck motor is a closed-loop fault (torquelab simulate --fault); "
                    "the minimum-time run takes lost or derated:F")
    if allocation == "causal":
        raise error("fault: the causal gamma rule (eqs 22-26) has no way to redistribute around a faulty "
                    "motor; use the optimal allocation")
    if limits != "motors":
        raise error(f"fault: a motor fault scales the motor limits; use {limits_choice}")
    if powertrain == "axle-diff":
        raise error("fault: the axle-diff powertrain has axle motors, not wheel motors")
    return tuple(f.spec(with_time=False) for f in parsed.faults)


__all__ = ["MINTIME_FAULT_SYNTAX", "mintime_faults"]
