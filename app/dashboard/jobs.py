"""Solve jobs off the UI: a queue, one long-lived worker process, progress and cancel.

The :class:`JobRunner` owns a thread that feeds queued :class:`Job` s one at a time to the
worker (:mod:`app.dashboard.worker`) and reads its JSON-line events. Every state change is
reported through the ``on_change(job)`` callback (from the runner's thread), which the
dashboard uses to update progress bars in every browser. Cancel asks the worker politely
(its cancel hook is polled at every IPOPT iteration) and kills it after a grace period.
"""
from __future__ import annotations

import itertools
import json
import logging
import math
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from app.dashboard.solvejob import SolveRequest

log = logging.getLogger(__name__)

QUEUED, RUNNING, DONE, FAILED, CANCELLED = "queued", "running", "done", "failed", "cancelled"
_FINAL = (DONE, FAILED, CANCELLED)


@dataclass
class Job:
    """One solve and its live state."""

    id: int
    request: SolveRequest
    owner: int | None
    """Client id that asked for it (None: the server, e.g. the start-up example)."""
    state: str = QUEUED
    iteration: int = 0
    objective: float = float("nan")
    infeasibility: float = float("nan")
    message: str = ""
    result_path: str | None = None
    status: str = ""
    """The solver's outcome (``solved``, ``acceptable``, ``infeasible``, ...) when done."""
    t_submit: float = field(default_factory=time.time)
    t_start: float = 0.0
    t_end: float = 0.0
    cancel_requested: bool = False
    inf0: float = float("nan")
    stage: str = ""
    """The solver's current stage (``start 1/2 ...``, ``causal eps 0.2``)."""
    solver_fraction: float = float("nan")
    """The solver's own progress estimate, when it gives one."""

    @property
    def final(self) -> bool:
        return self.state in _FINAL

    @property
    def fraction(self) -> float:
        """A progress estimate in [0, 1): primal infeasibility on a log scale towards 1e-8,
        blended with the iteration count (IPOPT gives no total in advance)."""
        if self.state == DONE:
            return 1.0
        if self.state != RUNNING:
            return 0.0
        if math.isfinite(self.solver_fraction):
            return float(min(0.99, max(0.0, self.solver_fraction)))
        it = 1.0 - 1.0 / (1.0 + self.iteration / 40.0)
        f = 0.0
        if math.isfinite(self.inf0) and math.isfinite(self.infeasibility) and self.inf0 > 1e-8:
            f = math.log10(self.inf0 / max(self.infeasibility, 1e-8)) / math.log10(self.inf0 / 1e-8)
        return float(min(0.97, max(it, min(max(f, 0.0), 1.0) * 0.95)))

    def summary(self) -> str:
        if self.state == QUEUED:
            return f"queued: {self.request.label}"
        if self.state == RUNNING:
            obj = f", objective {self.objective:.3f}" if math.isfinite(self.objective) else ""
            inf = f", infeasibility {self.infeasibility:.1e}" if math.isfinite(self.infeasibility) else ""
            stage = f" ({self.stage})" if self.stage else ""
            return f"solving {self.request.label}{stage}: iteration {self.iteration}{obj}{inf}"
        took = f" in {self.t_end - self.t_start:.1f} s" if self.t_start else ""
        if self.state == DONE:
            note = f" ({self.message})" if self.message and self.status not in ("solved", "simulated") else ""
            return f"{self.status or 'done'}{took}: {self.request.label}{note}"
        if self.state == CANCELLED:
            return f"cancelled: {self.request.label}"
        return f"failed: {self.message}"


class JobRunner:
    """A queue of solve jobs run one at a time in a worker subprocess."""

    def __init__(self, on_change: Callable[[Job], None], workdir: str | Path, *,
                 worker_cmd: list[str] | None = None, cancel_grace_s: float = 3.0,
                 env: dict[str, str] | None = None) -> None:
        self.on_change = on_change
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.worker_cmd = worker_cmd or [sys.executable, "-m", "app.dashboard.worker"]
        self.cancel_grace_s = cancel_grace_s
        self.env = env
        self._ids = itertools.count(1)
        self._queue: queue.Queue[Job | None] = queue.Queue()
        self._lock = threading.Lock()
        self.jobs: dict[int, Job] = {}
        self.current: Job | None = None
        self._proc: subprocess.Popen | None = None
        self._events: queue.Queue[dict | None] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="torquelab-jobs", daemon=True)
        self._thread.start()

    # public --------------------------------------------------------------------------
    def submit(self, request: SolveRequest, owner: int | None = None) -> Job:
        job = Job(id=next(self._ids), request=request, owner=owner)
        with self._lock:
            self.jobs[job.id] = job
        self._queue.put(job)
        self._notify(job)
        return job

    def cancel(self, job_id: int) -> None:
        with self._lock:
            job = self.jobs.get(job_id)
            if job is None or job.final:
                return
            job.cancel_requested = True
            running = job.state == RUNNING
        if running:
            self._write({"cmd": "cancel", "job": job_id})
        else:
            job.state = CANCELLED
            job.t_end = time.time()
            self._notify(job)

    def active(self) -> list[Job]:
        """Queued and running jobs, oldest first."""
        with self._lock:
            return [j for j in self.jobs.values() if not j.final]

    def prestart(self) -> None:
        """Start the worker now (it imports casadi once) rather than on the first job."""
        threading.Thread(target=self._ensure_worker, daemon=True).start()

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)
        self._kill_worker(polite=True)
        self._thread.join(timeout=5)

    # worker process ------------------------------------------------------------------
    def _ensure_worker(self) -> subprocess.Popen:
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                return self._proc
            env = dict(os.environ if self.env is None else self.env)
            root = str(Path(__file__).resolve().parents[2])
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
            proc = subprocess.Popen(self.worker_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=None, env=env, cwd=root, text=True, bufsize=1)
            self._proc = proc
            self._events = queue.Queue()
            events = self._events
        threading.Thread(target=self._read_events, args=(proc, events), daemon=True).start()
        return proc

    def _read_events(self, proc: subprocess.Popen, events: queue.Queue) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            line = line.strip()
            if not line:
                continue
            try:
                events.put(json.loads(line))
            except json.JSONDecodeError:
                log.debug("worker: %s", line)
        events.put(None)  # EOF: the worker died

    def _write(self, msg: dict) -> bool:
        proc = self._proc
        if proc is None or proc.poll() is not None or proc.stdin is None:
            return False
        try:
            proc.stdin.write(json.dumps(msg) + "\n")
            proc.stdin.flush()
            return True
        except (BrokenPipeError, OSError, ValueError):
            return False

    def _kill_worker(self, polite: bool = False) -> None:
        with self._lock:
            proc, self._proc = self._proc, None
        if proc is None:
            return
        if polite and proc.poll() is None:
            try:
                proc.stdin.write('{"cmd": "quit"}\n')  # type: ignore[union-attr]
                proc.stdin.flush()  # type: ignore[union-attr]
                proc.wait(timeout=2)
            except Exception:  # noqa: BLE001
                pass
        if proc.poll() is None:
            proc.kill()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    # the loop ------------------------------------------------------------------------
    def _notify(self, job: Job) -> None:
        try:
            self.on_change(job)
        except Exception:  # noqa: BLE001 - a GUI error must not kill the runner
            log.exception("job listener failed")

    def _loop(self) -> None:
        while not self._stop.is_set():
            job = self._queue.get()
            if job is None:
                return
            if job.final:
                continue
            try:
                self._run(job)
            except Exception as exc:  # noqa: BLE001
                log.exception("job %s crashed the runner", job.id)
                job.state, job.message, job.t_end = FAILED, f"internal error: {exc}", time.time()
                self._notify(job)

    def _run(self, job: Job) -> None:
        proc = self._ensure_worker()
        events = self._events
        out = self.workdir / f"job{job.id}.npz"
        with self._lock:
            job.state, job.t_start = RUNNING, time.time()
            self.current = job
        self._notify(job)
        # wait for "ready" is implicit: stdin is buffered by the pipe until the worker reads it
        if not self._write({"cmd": "solve", "job": job.id, "request": job.request.to_dict(), "out": str(out)}):
            self._finish(job, FAILED, "the solver process could not be started")
            return
        if job.cancel_requested:
            self._write({"cmd": "cancel", "job": job.id})
        deadline = None
        last_notify = 0.0
        while True:
            if job.cancel_requested and deadline is None:
                deadline = time.time() + self.cancel_grace_s
            if deadline is not None and time.time() > deadline:
                # the solver did not answer the cancel hook: kill it, a fresh worker comes next time
                self._kill_worker()
                self._finish(job, CANCELLED, "cancelled (solver process restarted)")
                return
            try:
                ev = events.get(timeout=0.2)
            except queue.Empty:
                continue
            if ev is None:
                if job.cancel_requested:
                    self._finish(job, CANCELLED, "cancelled")
                else:
                    self._finish(job, FAILED, "the solver process died (see the server log)")
                with self._lock:
                    if self._proc is proc:
                        self._proc = None
                return
            if ev.get("job") not in (None, job.id):
                continue
            kind = ev.get("event")
            if kind == "progress":
                job.iteration = int(ev.get("iteration", 0))
                job.objective = float(ev.get("objective", float("nan")))
                job.infeasibility = float(ev.get("infeasibility", float("nan")))
                job.stage = str(ev.get("stage", ""))
                job.solver_fraction = float(ev.get("fraction", float("nan")))
                if not math.isfinite(job.inf0) and math.isfinite(job.infeasibility):
                    job.inf0 = max(job.infeasibility, 1e-6)
                now = time.time()
                if now - last_notify > 0.1:
                    last_notify = now
                    self._notify(job)
            elif kind == "done":
                job.result_path = ev.get("path")
                job.status = str(ev.get("status", ""))
                state = CANCELLED if (job.cancel_requested and job.status == "cancelled") else DONE
                self._finish(job, state, str(ev.get("message", "")))
                return
            elif kind == "error":
                state = CANCELLED if job.cancel_requested else FAILED
                self._finish(job, state, str(ev.get("message", "unknown error")))
                return

    def _finish(self, job: Job, state: str, message: str) -> None:
        with self._lock:
            job.state, job.message, job.t_end = state, message, time.time()
            if self.current is job:
                self.current = None
        self._notify(job)

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until no job is queued or running (for tests and benchmarks)."""
        end = time.time() + timeout
        while time.time() < end:
            if not self.active():
                return True
            time.sleep(0.05)
        return False
