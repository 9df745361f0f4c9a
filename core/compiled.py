"""Compiled block functions: CasADi SX functions as C, built once per machine and reused.

The minimum-time NLP evaluates a few small SX functions (one node's path rows, one step's
dynamics, their Jacobians and Lagrangian Hessians: :mod:`core.mintime.blocks`) over hundreds of
nodes at every IPOPT iteration. CasADi's SX virtual machine interprets them; ``perf`` on the
Norisring energy lap at 3 m put 30 % of the process's CPU time in ``SXFunction::eval``. The same
functions generated as C (``casadi.CodeGenerator``), compiled with the system's C compiler and
loaded back (``casadi.external``) evaluate four to five times faster (a one-off probe,
2026-12-24: the energy lap's step Hessian over 780 nodes 42.3 -> 9.2 ms, its Jacobian 16.3 -> 3.9
ms; whole solves: ``benchmarks/compiled.py``) with bitwise the same results (the generated code performs the interpreter's operations in its order; no
``-ffast-math``).

A compiled function is cached as ``<name>-<hash>.so`` in :func:`compiled_dir`, keyed by the
SHA-256 of its C source, the compiler command and CasADi's version, so a structure is compiled
once per machine (2-4 s for a lap's six functions: ``benchmarks/compiled.py``) and every later solve loads it in milliseconds.
The library is written under a temporary name and renamed into place, so a concurrent or
interrupted build never leaves a half-written file that another process could load.

Whether to compile is :envvar:`TORQUELAB_COMPILE` (:data:`ENV`): ``auto`` (default) compiles the
functions of blocks mapped over at least :data:`MIN_INSTANCES` instances (where the saving
outweighs a first compile), ``on`` every block's, ``off`` none; any other value is a
:class:`CompileSettingError`, raised by :class:`core.mintime.MinTimeProblem`, ``run_study`` and
the dashboard's start (``app.dashboard.Dashboard``) before anything runs. Without a working compiler, or
when a build or a load fails, the interpreted function is used (said once per reason: a warning
for a failure, an info line for a machine without a compiler, such as a slim container), so a
solve never fails for lack of a compiler.
"""
from __future__ import annotations

import hashlib
import logging
import os
import shutil
import struct
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import casadi as ca

from core.paths import cache_dir

log = logging.getLogger(__name__)

ENV = "TORQUELAB_COMPILE"
"""Environment variable: ``auto`` (default), ``on`` or ``off`` (see the module docstring). Read when a
process builds an NLP's solver; the NLPs a process keeps (``core.mintime.problem``) keep theirs."""
DIR_ENV = "TORQUELAB_COMPILED_DIR"
"""Environment variable naming the directory of compiled functions (default :func:`compiled_dir`)."""
MIN_INSTANCES = 400
"""``auto``: compile a block's functions when it is mapped over at least this many instances
(the Norisring at 3 m has 780 nodes, at 5 m 468; the hairpin at 5 m 36)."""
CC_FLAGS = ("-O1", "-shared", "-fPIC")
"""Compiler flags. -O1 compiles the largest block Hessian (5600 operations) in under a second;
no flag that changes floating-point results (no -ffast-math, no -march)."""
BUILD_TIMEOUT_S = 120.0
"""A compiler run taking longer than this is abandoned (the interpreted function is used)."""

_LOCK = threading.Lock()
_WARNED: set[str] = set()


class CompileSettingError(ValueError):
    """A bad :data:`ENV` value."""


def mode() -> str:
    """``auto``, ``on`` or ``off`` from :data:`ENV` (``1``/``0``, ``yes``/``no`` also accepted)."""
    v = os.environ.get(ENV, "auto").strip().lower() or "auto"
    aliases = {"1": "on", "yes": "on", "true": "on", "0": "off", "no": "off", "false": "off"}
    v = aliases.get(v, v)
    if v not in ("auto", "on", "off"):
        raise CompileSettingError(f"{ENV}={os.environ.get(ENV)!r}: use auto, on or off")
    return v


def wanted(n_instances: int) -> bool:
    """Whether a block mapped over ``n_instances`` instances gets compiled functions."""
    m = mode()
    return m == "on" or (m == "auto" and n_instances >= MIN_INSTANCES)


def compiled_dir() -> Path:
    """``$TORQUELAB_COMPILED_DIR``, else ``compiled/`` in the result cache (:func:`core.paths.cache_dir`)."""
    env = os.environ.get(DIR_ENV)
    return Path(env) if env else cache_dir() / "compiled"


def compiler() -> str | None:
    """The C compiler: ``$CC``, else ``cc`` or ``gcc`` on the PATH; None without one."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc")


def _warn_once(reason: str, level: int = logging.WARNING) -> None:
    with _LOCK:
        if reason in _WARNED:
            return
        _WARNED.add(reason)
    log.log(level, "block functions interpreted (not compiled): %s", reason)


def source(fn: ca.Function) -> str:
    """The C source of ``fn`` (CasADi's code generator, no header, no main)."""
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    cg.add(fn)
    return cg.dump()


def library_path(fn: ca.Function, cc: str, src: str | None = None) -> Path:
    """Where the compiled ``fn`` is cached: its name and the hash of source, compiler and CasADi."""
    src = source(fn) if src is None else src
    key = hashlib.sha256("\0".join([src, cc, *CC_FLAGS, ca.__version__]).encode()).hexdigest()[:20]
    return compiled_dir() / f"{fn.name()}-{key}.so"


STALE_TMP_S = 3600.0
"""A temporary library older than this (a build killed before its rename) is removed by the next build."""


def _remove_stale(directory: Path) -> None:
    """Remove temporaries of builds that were killed (never loaded: they are not named like a library)."""
    now = time.time()
    for tmp in directory.glob(".*.tmp"):
        try:
            if now - tmp.stat().st_mtime > STALE_TMP_S:
                tmp.unlink()
        except OSError:
            pass


def _build(src: str, cc: str, target: Path) -> None:
    """Compile ``src`` into ``target`` (written under a temporary name, then renamed into place)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(target.parent)
    with tempfile.TemporaryDirectory(prefix="torquelab-cc-") as tmp:
        c_file = Path(tmp) / "fn.c"
        c_file.write_text(src)
        out = target.parent / f".{target.name}.{os.getpid()}.{threading.get_ident()}.tmp"
        try:
            r = subprocess.run([cc, *CC_FLAGS, str(c_file), "-o", str(out), "-lm"], capture_output=True, text=True,
                               timeout=BUILD_TIMEOUT_S)
            if r.returncode != 0:
                first = (r.stderr.strip().splitlines() or ["no message"])[0]
                raise RuntimeError(f"{Path(cc).name} exit {r.returncode}: {first[:200]}")
            os.replace(out, target)
        finally:
            out.unlink(missing_ok=True)


def truncated(path: Path) -> bool:
    """Whether an ELF library ends before its own headers say it does (a file cut short: copied or
    written in part). ``dlopen`` maps such a file and the process dies of SIGBUS when it touches the
    missing pages: a hairpin solve exited 135 with no message. A file that is not ELF is left to
    ``dlopen`` (it refuses it with an error)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
            size = os.fstat(fh.fileno()).st_size
            if len(head) < 52 or head[:4] != b"\x7fELF" or head[4] not in (1, 2) or head[5] not in (1, 2):
                return head[:4] == b"\x7fELF"  # an ELF file too short for its own header
            end = "<" if head[5] == 1 else ">"
            if head[4] == 2:  # 64-bit
                if len(head) < 64:
                    return True
                phoff, shoff = struct.unpack_from(end + "QQ", head, 32)
                phsize, phnum, shsize, shnum = struct.unpack_from(end + "HHHH", head, 54)
                ph_fmt, ph_off, ph_filesz = end + "IIQQQQQQ", 2, 5
            else:
                phoff, shoff = struct.unpack_from(end + "II", head, 28)
                phsize, phnum, shsize, shnum = struct.unpack_from(end + "HHHH", head, 42)
                ph_fmt, ph_off, ph_filesz = end + "IIIIIIII", 1, 4
            if phoff + phnum * phsize > size or shoff + shnum * shsize > size:
                return True
            fh.seek(phoff)
            for _ in range(phnum):
                rec = fh.read(phsize)
                if len(rec) < struct.calcsize(ph_fmt):
                    return True
                ph = struct.unpack_from(ph_fmt, rec)
                if ph[0] == 1 and ph[ph_off] + ph[ph_filesz] > size:  # PT_LOAD past the end
                    return True
    except (OSError, struct.error):
        return True
    return False


def compile_function(fn: ca.Function) -> ca.Function:
    """``fn`` compiled and loaded (from the cache when built before); ``fn`` itself when that fails.

    The returned function has ``fn``'s name, inputs and outputs (``casadi.external``)."""
    cc = compiler()
    if cc is None:
        # (an expected setting, e.g. a slim container: said once, not as a warning)
        _warn_once("no C compiler (cc, gcc or $CC) on the PATH", logging.INFO)
        return fn
    try:
        src = source(fn)
        path = library_path(fn, cc, src)
        for attempt in (0, 1):
            if not path.exists():
                _build(src, cc, path)
            try:
                if truncated(path):
                    raise RuntimeError("the file is cut short of its ELF headers")
                return ca.external(fn.name(), str(path))
            except RuntimeError as exc:  # an unreadable library (not one of ours, a damaged disk)
                if attempt:
                    raise RuntimeError(f"{path.name} does not load: {' '.join(str(exc).split())[:200]}") from exc
                log.warning("compiled function %s does not load; rebuilding it", path)
                path.unlink(missing_ok=True)
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        _warn_once(f"{fn.name()}: {' '.join(str(exc).split())[:300]}")
    return fn
