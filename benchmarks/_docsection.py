"""Shared by the benchmarks: write one section of ``docs/benchmarks.md`` in place, between its
markers, and name the machine's processor."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The processor's model name (from /proc/cpuinfo on Linux, else what ``platform`` says)."""
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or ""


def write_section(path: Path, block: str, begin: str, end: str) -> None:
    """Replace the text from ``begin`` to ``end`` in ``path`` by ``block`` (which carries both
    markers), or append it; the file is replaced atomically."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        post = rest.split(end, 1)[1].lstrip("\n")
        text = pre + block + ("\n" + post if post else "")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
