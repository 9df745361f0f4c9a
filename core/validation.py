"""The one validation helper for numbers in parameters, options and files.

A *number* is a real, finite int or float (numpy scalars included); ``bool`` is refused (in
Python ``True == 1``, and a flag where a quantity belongs is a mistake), so are strings, NaN and
infinities. Each check raises the caller's own error class (a ``ValueError`` subclass of its
module: ``ParameterError``, ``TrackError``, ``MinTimeError``, ...) with a one-line message that
names the field::

    from core.validation import check_positive
    check_positive(self.ds_m, "ds_m", MinTimeError)   # "ds_m must be a positive number, got -1"
"""
from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def is_number(value: Any) -> bool:
    """True for a finite real number that is not a bool (``int``, ``float``, numpy scalars); an
    integer beyond the float range (a TOML or JSON integer of 400 digits) is not one (its float
    conversion raised OverflowError, a traceback out of a vehicle file's check)."""
    if not isinstance(value, numbers.Real) or isinstance(value, (bool, np.bool_)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` for a message, cut to about ``limit`` characters (``'99999999999999...9999 (400
    characters)'``), so a huge value read from a file keeps the message to one readable line."""
    r = repr(value)
    return r if len(r) <= limit else f"{r[:limit - 16]}...{r[-4:]} ({len(r)} characters)"


def is_positive(value: Any) -> bool:
    """True for a number (:func:`is_number`) above zero."""
    return is_number(value) and float(value) > 0


def check_number(value: Any, name: str, error: type[ValueError] = ValueError, *, lo: float | None = None,
                 hi: float | None = None, lo_open: bool = False, what: str = "a number") -> float:
    """``float(value)`` if it is a number (:func:`is_number`) within the bounds, else raise ``error``.

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        Its name in the message (with any prefix, e.g. ``"options.tol"`` or ``"hairpin: radius_m"``).
    error : type
        The exception class raised (a ``ValueError`` subclass).
    lo, hi : float, optional
        Inclusive bounds (``lo`` exclusive with ``lo_open``).
    what : str
        How the message calls a valid value (``"a number"``, ``"a positive number of metres"``).
    """
    ok = is_number(value)
    if ok:
        v = float(value)
        ok = (lo is None or (v > lo if lo_open else v >= lo)) and (hi is None or v <= hi)
    if not ok:
        raise error(f"{name} must be {what}, got {shown(value)}")
    return v


def check_positive(value: Any, name: str, error: type[ValueError] = ValueError, *, unit: str = "") -> float:
    """``float(value)`` if it is a number above zero, else ``error("NAME must be a positive number[ of UNIT], got V")``."""
    return check_number(value, name, error, lo=0.0, lo_open=True,
                        what="a positive number" + (f" of {unit}" if unit else ""))


def check_nonnegative(value: Any, name: str, error: type[ValueError] = ValueError) -> float:
    """``float(value)`` if it is a number >= 0, else ``error("NAME must be a number >= 0, got V")``."""
    return check_number(value, name, error, lo=0.0, what="a number >= 0")


__all__ = ["check_nonnegative", "check_number", "check_positive", "is_number", "is_positive", "shown"]
