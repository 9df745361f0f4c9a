"""The dashboard's solver process: ``python -m app.dashboard.worker``.

The dashboard never solves in its own process: IPOPT holds the GIL for long stretches and
would freeze every browser's playback. It keeps one long-lived worker (casadi imported once)
and talks to it in JSON lines.

Parent -> worker (stdin)::

    {"cmd": "solve", "job": 3, "request": {...SolveRequest fields...}, "out": "/dir/job3.npz"}
    {"cmd": "cancel", "job": 3}
    {"cmd": "quit"}

``"kind"`` in a solve message (default ``"solve"``): ``"study"`` runs a
:class:`~app.dashboard.solvejob.StudyRequest` sweep (its directory in the request, one
``{"event": "case", "job": 3, "row": {...}}`` per results-table row before ``done``), and
``"sensitivity"`` a :class:`~app.dashboard.solvejob.SensitivityRequest` (a run with the
sensitivity channels saved to ``out``).

Worker -> parent (stdout)::

    {"event": "ready"}
    {"event": "progress", "job": 3, "stage": "start 1/2", "iteration": 12, "objective": 9.8,
     "infeasibility": 1e-3, "fraction": 0.4}
    {"event": "done", "job": 3, "path": "/dir/job3.npz", "status": "solved", "message": "..."}
    {"event": "error", "job": 3, "message": "one readable line"}

Cancellation: at every IPOPT iteration the progress callback polls stdin (non-blocking) and
sets the solver's cancel event when a cancel arrives, or when stdin is closed (the dashboard is
gone: nobody to solve for); a worker that does not answer within a grace period is killed and
restarted by the parent.
"""
from __future__ import annotations

import json
import os
import select
import signal
import sys
import threading
import traceback
from typing import Any


class _StdinLines:
    """Line reader over fd 0 that can be polled without blocking (select + os.read)."""

    def __init__(self, fd: int = 0) -> None:
        self.fd = fd
        self.buf = b""
        self.eof = False

    def _fill(self, timeout: float | None) -> None:
        if self.eof:
            return
        r, _, _ = select.select([self.fd], [], [], timeout)
        if r:
            chunk = os.read(self.fd, 65536)
            if not chunk:
                self.eof = True
            self.buf += chunk

    def poll(self) -> list[dict]:
        """Messages available right now."""
        self._fill(0.0)
        return self._split()

    def wait(self) -> list[dict]:
        """Block until at least one message (or EOF)."""
        while True:
            msgs = self._split()
            if msgs or self.eof:
                return msgs
            self._fill(None)

    def _split(self) -> list[dict]:
        out = []
        while b"\n" in self.buf:
            line, self.buf = self.buf.split(b"\n", 1)
            line = line.strip()
            if line:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
        return out


def _send(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=True) + "\n")
    sys.stdout.flush()


NICE_INCREMENT = 19
"""How much lower the worker's CPU priority is than the dashboard's (``os.nice``, relative to the
niceness it inherits, capped at 19 by the system; lowering one's own priority needs no
privilege). A solve fills the machine's cores (IPOPT and its BLAS threads) while the dashboard's
process draws every browser's playback at 30 Hz: at the same priority a frame waited for a CPU
behind the solve. Probes of 2026-12-24 (vm, 2 cores; a Norisring solve on the server's core, the
browser on the other, about 122 frames per run, two runs each): ``Session.render`` p95 6.1 and
6.8 ms with the solve at the server's priority, 5.5-6.1 ms at +10 (median 2.2-2.3 ms), 2.4 and
2.5 ms at +19 (median 1.6-2.0 ms); ``benchmarks/dashboard.py`` measures the shipped value against
the server's priority in the same run. The solve still gets every cycle the dashboard does not use
(an idle machine solves as fast); other work at normal priority on the same machine comes first."""


def _lower_priority() -> None:
    nice = getattr(os, "nice", None)
    if nice is not None:
        try:
            nice(NICE_INCREMENT)
        except OSError:  # pragma: no cover - refused by the platform: solve at the dashboard's priority
            pass


def main() -> int:
    # Ctrl-C in the terminal of `torquelab serve` / `make serve` reaches the whole process group, this
    # worker too: the dashboard stops it (a "quit" line, then a kill), so the signal is not ours to
    # act on (it was a KeyboardInterrupt traceback in the server log, found by a user walkthrough)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _lower_priority()
    # The solver (or casadi) may print: keep our protocol on a private copy of stdout.
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = proto
    from app.dashboard import solvejob  # import casadi and the model once, up front

    solvejob.warm_up()
    reader = _StdinLines()
    _send({"event": "ready"})
    pending: list[dict] = []
    while True:
        msgs = pending or reader.wait()
        pending = []
        if not msgs and reader.eof:
            return 0
        for i, msg in enumerate(msgs):
            cmd = msg.get("cmd")
            if cmd == "quit":
                return 0
            if cmd != "solve":
                continue
            job = msg.get("job")
            cancel = threading.Event()

            def poll_cancel(job: Any = job, cancel: threading.Event = cancel, pending: list = pending) -> None:
                for m in reader.poll():
                    if m.get("cmd") == "cancel" and m.get("job") == job:
                        cancel.set()
                    elif m.get("cmd") == "quit":
                        cancel.set()
                        pending.append(m)
                    elif m.get("cmd") == "solve":
                        pending.append(m)
                if reader.eof:  # the dashboard is gone (its end of our stdin closed): nobody to solve for
                    cancel.set()

            def progress(p: Any, job: Any = job) -> None:
                poll_cancel()
                _send({"event": "progress", "job": job, "stage": str(getattr(p, "stage", "")),
                       "iteration": int(getattr(p, "iteration", 0)),
                       "objective": float(getattr(p, "objective", float("nan"))),
                       "infeasibility": float(getattr(p, "infeasibility", float("nan"))),
                       "fraction": float(getattr(p, "fraction", float("nan"))),
                       "stage_number": int(getattr(p, "stage_number", 0)),
                       "n_stages": int(getattr(p, "n_stages", 0)),
                       "objective_unit": str(getattr(p, "objective_unit", "s"))})

            def on_case(row: dict, job: Any = job) -> None:
                poll_cancel()
                _send({"event": "case", "job": job, "row": row})

            try:
                poll_cancel()
                kind = msg.get("kind", "solve")
                if kind == "study":  # a sweep (the Study tab): one "case" event per results-table row
                    res = solvejob.run_study(msg.get("request", {}), progress=progress, cancel=cancel, on_case=on_case)
                    _send({"event": "done", "job": job, **res, "cancelled": cancel.is_set()})
                else:
                    if kind == "sensitivity":
                        traj = solvejob.run_sensitivity(msg.get("request", {}), out=msg["out"], progress=progress,
                                                        cancel=cancel)
                    else:
                        traj = solvejob.run(msg.get("request", {}), progress=progress, cancel=cancel)
                    path = traj.save(msg["out"])
                    _send({"event": "done", "job": job, "path": str(path), "status": traj.stats.status,
                           "message": traj.stats.message, "cancelled": cancel.is_set()})
            except solvejob.Cancelled:
                _send({"event": "error", "job": job, "message": "cancelled", "cancelled": True})
            except Exception as exc:  # reported to the GUI as one line
                mod = (type(exc).__module__ or "").split(".")[0]
                expected = isinstance(exc, ValueError) and mod in ("core", "app")  # the project's one-line errors
                if expected:
                    one_line = " ".join(str(exc).split())[:300] or type(exc).__name__
                else:  # a bug or a library's text: details in the server log (stderr below), not the GUI
                    one_line = f"internal error in the solver ({type(exc).__name__}; see the server log)"
                _send({"event": "error", "job": job, "message": one_line,
                       "cancelled": cancel.is_set()})
                if expected:  # a refused input (a budget below the least energy): one line, no traceback
                    print(f"torquelab worker: job {job}: {one_line}", file=sys.stderr, flush=True)
                else:
                    traceback.print_exc(file=sys.stderr)
            pending.extend(msgs[i + 1:])
            break


def _quiet_exit_on_closed_pipe() -> int:
    """The dashboard closed our stdout (stopped, killed, or gone while we started): there is nobody
    to report to. Point the protocol stream at /dev/null so that the interpreter's final flush does
    not raise again, and exit without a traceback."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except BrokenPipeError:
        code = _quiet_exit_on_closed_pipe()
    sys.exit(code)
