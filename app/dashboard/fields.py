"""GUI number fields that refuse a bad value visibly instead of clamping it.

A :class:`CheckedNumber` is a viser number input without viser's own min/max (which would
clamp silently in the browser) and a message line right under it. A value outside the valid
range (or not a number) is refused: the box keeps what the user typed (to
:data:`TYPED_DECIMALS` decimals, whatever the step of its arrows), the line under it says
what is wrong and gives the range, and :attr:`CheckedNumber.value` keeps the last valid value
while :attr:`CheckedNumber.error` is set (the Solve button refuses to run then). A box emptied
or holding text that is not a number, which viser's box never sends, is refused the same way
when it loses the focus (the browser reports it: :func:`number_left`).
"""
from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable
from typing import Any

TYPED_DECIMALS = 6
"""Decimals a number box keeps as typed. (viser derives a box's precision from its step, and its
browser widget rounds what is typed to it: with a step of 0.01 kWh a budget of 0.001 became 0
and 0.015 became 0.01 without a word.)"""


def range_text(lo: float, hi: float, unit: str = "", lo_open: bool = False) -> str:
    """A valid range in words: ``5 to 300 km/h``, ``0 (excluded) to 2`` (``lo`` itself refused)."""
    return f"{lo:g}{' (excluded)' if lo_open else ''} to {hi:g} {unit}".rstrip()


def esc(s: str) -> str:
    """Escape text for viser markdown/HTML."""
    return str(s).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def error_md(msg: str) -> str:
    """A one-line error in red with a warning sign."""
    return f'<span style="color:#c0392b">⚠ {esc(msg)}</span>'


_BY_ID: weakref.WeakValueDictionary[str, CheckedNumber] = weakref.WeakValueDictionary()
_BY_ID_LOCK = threading.Lock()


def number_left(element_id: str, text: str) -> bool:
    """The browser's report that the number box ``element_id`` (viser's element uuid, the input's
    id) lost the focus holding ``text`` (:mod:`app.dashboard.browser`): the box's field checks it
    (:meth:`CheckedNumber.typed`). False if no field has that id."""
    with _BY_ID_LOCK:
        field = _BY_ID.get(str(element_id))
    if field is None:
        return False
    field.typed(text)
    return True


class CheckedNumber:
    """A number input with a valid range ``[lo, hi]`` and a visible refusal.

    Parameters
    ----------
    gui : viser GUI API (``client.gui``)
    label : str
        The field's label (also used in the message).
    initial, lo, hi, step : float
        Initial value, valid range (inclusive), step of the arrows.
    unit : str
        Unit for the message (``"km/h"``).
    lo_open : bool
        ``lo`` itself is refused (a friction coefficient: above 0).
    on_change : callable, optional
        Called with the new value when a valid value is entered.
    """

    def __init__(self, gui, label: str, initial: float, lo: float, hi: float, step: float, unit: str = "", *,
                 lo_open: bool = False, hint: str | None = None,
                 on_change: Callable[[float], None] | None = None) -> None:
        self.label, self.lo, self.hi, self.unit, self.lo_open = label, float(lo), float(hi), unit, bool(lo_open)
        self._value = float(initial)
        self.error: str | None = None
        self.on_change = on_change
        rng = f"valid: {self.range_text}"
        # (never viser's slider: the box beside its track clamps to the track's ends when it loses
        # the focus and sends that, so a friction of 5 became 1.5, its refusal went and Solve ran with 1.5)
        self.handle = gui.add_number(label, initial, step=step, hint=(f"{hint} ({rng})" if hint else rng))
        if hasattr(self.handle, "precision"):  # (viser 1.x: a prop of the number input)
            self.handle.precision = max(int(self.handle.precision), TYPED_DECIMALS)
        self.msg = gui.add_markdown("", visible=False)
        self.handle.on_update(self._on_update)
        uuid = getattr(getattr(self.handle, "_impl", None), "uuid", None)
        if uuid is not None:
            with _BY_ID_LOCK:
                _BY_ID[str(uuid)] = self

    @property
    def range_text(self) -> str:
        """The valid range in words (:func:`range_text`)."""
        return range_text(self.lo, self.hi, self.unit, self.lo_open)

    @property
    def value(self) -> float:
        """The last valid value."""
        return self._value

    @property
    def disabled(self) -> bool:
        return bool(self.handle.disabled)

    @disabled.setter
    def disabled(self, v: bool) -> None:
        self.handle.disabled = v

    def check(self, raw: Any) -> str | None:
        """The refusal message for ``raw``, or None when it is valid."""
        try:
            v = float(raw)
        except (TypeError, ValueError):
            return f"{self.label}: {raw!r} is not a number"
        if not math.isfinite(v):
            return f"{self.label}: {raw!r} is not a number"
        if not ((v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi):
            u = f" {self.unit}" if self.unit else ""
            return f"{self.label}: {v:g}{u} refused, valid range {self.range_text}"
        return None

    def set_range(self, lo: float, hi: float, lo_open: bool = False) -> None:
        self.lo, self.hi, self.lo_open = float(lo), float(hi), bool(lo_open)

    def _on_update(self, event) -> None:
        if event is not None and getattr(event, "client", 1) is None:
            return
        self.submit(self.handle.value)

    def submit(self, raw: Any) -> bool:
        """Validate ``raw`` (as if typed): accept it or show the refusal. Returns whether accepted."""
        err = self.check(raw)
        self.error = err
        if err is not None:
            self.msg.content = error_md(err)
            self.msg.visible = True
            return False
        self.msg.visible = False
        self.msg.content = ""
        self._value = float(raw)
        if self.on_change is not None:
            self.on_change(self._value)
        return True

    def typed(self, text: str) -> None:
        """What the box shows as it loses the focus (the browser reports it). viser's number box
        sends nothing for an emptied box or text that is not a number, so without this the server
        kept the last valid value while the box was empty, and Solve used it without a word. Such
        a box is refused like a bad value; a number is checked as if entered (a refusal shown
        for it, or the box emptied before, goes once it is valid, even if it is the value kept)."""
        t = str(text).strip()
        try:
            v = float(t)
        except ValueError:
            v = float("nan")
        if not math.isfinite(v):
            what = "the box is empty" if not t else f"{t[:40]!r} is not a number"
            self.error = f"{self.label}: {what}: type a number from {self.range_text}"
            self.msg.content = error_md(self.error)
            self.msg.visible = True
            return
        if self.error is not None or v != self._value:
            self.submit(v)

    def set(self, v: float) -> None:
        """Set a valid value from the program (clears a refusal)."""
        self._value = float(v)
        self.error = None
        self.msg.visible = False
        self.handle.value = float(v)
