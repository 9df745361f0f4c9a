"""The code before a change, next to the code after it, for same-run benchmark ratios.

The machine the benchmarks run on is shared, so an absolute timing says little; a ratio of the old
and the new code measured in the same run (interleaved) says how much a change bought. This module
extracts ``core/`` and ``assets/`` of a git revision (default :data:`BASELINE_REF`, main before
issue 13's performance work) from this checkout's history into a temporary directory, once per
revision:

* :func:`baseline_core` imports that ``core`` in this process under another package name
  (``tl_baseline_<sha>``), for benchmarks of code whose modules import each other relatively
  (core.allocation): old and new objects then run side by side, interleaved call by call or lap by lap;
* :func:`baseline_tree` gives a directory to put first on ``PYTHONPATH`` of a subprocess that imports
  ``core`` as it was (for core.mintime, whose modules import ``core.`` absolutely).
"""
from __future__ import annotations

import importlib
import io
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

BASELINE_REF = "1adb6a3"
"""main before issue 13 (allocator fast path, cutting-plane circle, NLP options): the figures of the
issue ("today 36-42 us", "~300 us", "6.9 s") were measured on this code."""


def resolve(ref: str) -> str:
    """The full commit hash of ``ref`` (a clear error if this checkout does not have it)."""
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{ref}^{{commit}}"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"baseline revision {ref!r} not found in {ROOT} (a shallow clone? pass another revision)")
    return r.stdout.strip()


def _extract(sha: str, dest: Path, core_name: str, paths: tuple[str, ...] = ("core", "assets")) -> None:
    tmp = Path(tempfile.mkdtemp(prefix=dest.name + ".", dir=dest.parent))
    data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", sha, *paths],
                          capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        tf.extractall(tmp, filter="data")
    if core_name != "core":
        (tmp / "core").rename(tmp / core_name)
    try:
        tmp.rename(dest)
    except OSError:            # another run extracted it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)


def baseline_tree(ref: str = BASELINE_REF, app: bool = False) -> Path:
    """A directory holding ``core/`` and ``assets/`` of ``ref`` (and ``app/`` with ``app``: the
    dashboard as it was), extracted once, kept in the temp dir."""
    sha = resolve(ref)
    dest = Path(tempfile.gettempdir()) / f"torquelab-baseline-{'app-' if app else ''}{sha[:12]}"
    if not dest.exists():
        _extract(sha, dest, "core", ("core", "assets", "app") if app else ("core", "assets"))
    return dest


def baseline_core(ref: str = BASELINE_REF):
    """``core`` of ``ref`` imported in this process as the package ``tl_baseline_<sha>``."""
    sha = resolve(ref)
    name = f"tl_baseline_{sha[:12]}"
    dest = Path(tempfile.gettempdir()) / f"torquelab-baseline-pkg-{sha[:12]}"
    if not dest.exists():
        _extract(sha, dest, name)
    if str(dest) not in sys.path:
        sys.path.append(str(dest))
    return importlib.import_module(name), sha[:12]
