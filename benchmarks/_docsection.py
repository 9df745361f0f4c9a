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


def machine_use(load_start: float, load_end: float | None = None) -> str:
    """How busy the machine was, from the 1-minute load averages read before and after a run:
    "otherwise idle" when the start was below 1.5 (a benchmark's own processes add up to the
    cores' number), else "shared with other jobs", followed by the figures."""
    end = "" if load_end is None else f", {load_end:.1f} at the end"
    kind = "otherwise idle" if load_start < 1.5 else "shared with other jobs"
    return f"{kind} (load average {load_start:.1f} at the start{end})"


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
