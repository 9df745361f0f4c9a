"""Named blocks of a flat vector (a plant state, an input vector, a playback row).

One place for index bookkeeping, so code reads ``x[STATE["omega"]]`` and ``x[STATE.index("psi")]``
instead of ``x[3:7]`` and ``x[9]``::

    STATE = VectorLayout((("vx", 1), ("vy", 1), ("r", 1), ("omega", 4), ("x", 1), ("y", 1), ("psi", 1)))
    STATE["omega"]            # slice(3, 7)
    STATE.index("psi")        # 9
    STATE.span("vx", "r")     # slice(0, 3): the blocks from vx to r
    STATE.element_names       # ('vx', 'vy', 'r', 'omega_fl', ..., 'omega_rr', 'x', 'y', 'psi')
"""
from __future__ import annotations

from .trajectory import WHEELS


class VectorLayout:
    """Named, contiguous blocks of a flat vector, in order.

    Parameters
    ----------
    blocks : tuple of (str, int)
        Block names and lengths, in vector order. Names are unique, lengths >= 1.
    """

    def __init__(self, blocks: tuple[tuple[str, int], ...]):
        self.blocks = tuple((str(name), int(n)) for name, n in blocks)
        """Block names and lengths, in order."""
        self._slices: dict[str, slice] = {}
        i = 0
        for name, n in self.blocks:
            if name in self._slices or n < 1:
                raise ValueError(f"layout block {name!r}: duplicate name or length {n} < 1")
            self._slices[name] = slice(i, i + n)
            i += n
        self.size = i
        """Length of the whole vector."""

    def __getitem__(self, name: str) -> slice:
        """The slice of block ``name``."""
        return self._slices[name]

    def index(self, name: str) -> int:
        """The position of a one-element block."""
        sl = self._slices[name]
        if sl.stop - sl.start != 1:
            raise KeyError(f"{name} is a block of {sl.stop - sl.start}, not one entry")
        return sl.start

    def span(self, first: str, last: str) -> slice:
        """The slice from the start of block ``first`` to the end of block ``last`` (inclusive)."""
        a, b = self._slices[first], self._slices[last]
        if b.stop <= a.start:
            raise KeyError(f"block {last!r} comes before {first!r}")
        return slice(a.start, b.stop)

    @property
    def names(self) -> tuple[str, ...]:
        """The block names, in order."""
        return tuple(n for n, _ in self.blocks)

    @property
    def element_names(self) -> tuple[str, ...]:
        """One name per entry: the block name for one-element blocks, ``name_fl`` ... ``name_rr``
        for four-element (per-wheel) blocks, ``name0``, ``name1``, ... otherwise."""
        out: list[str] = []
        for name, n in self.blocks:
            if n == 1:
                out.append(name)
            elif n == len(WHEELS):
                out += [f"{name}_{w}" for w in WHEELS]
            else:
                out += [f"{name}{i}" for i in range(n)]
        return tuple(out)

    def __repr__(self) -> str:
        return f"VectorLayout({', '.join(f'{n}:{k}' for n, k in self.blocks)})"


__all__ = ["VectorLayout"]
