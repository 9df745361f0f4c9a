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
import re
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
ANYONE = object()
"""``JobRunner.cancel(job_id, by=ANYONE)``: the server itself (tests, shutdown), not a browser."""


class JobPermissionError(ValueError):
    """A browser tried to cancel a job it did not submit."""


def stage_words(stage: str) -> str:
    """A solver stage label (``"point mass 0.90 mu"``, ``"from optimal, eps 0.25"``) in the user's words."""
    s = stage.strip()
    retry = " (retry)" in s
    s = s.replace(" (retry)", "")
    s = re.sub(r"^optimal: ", "", s)
    eps = re.search(r", eps ([0-9.eE+-]+)$", s)
    base = s[:eps.start()] if eps else s
    m = re.match(r"point mass ([0-9.]+) mu$", base)
    if m:
        out = f"optimal allocation, starting from a speed guess at {float(m.group(1)):.2f} × μ"
    elif base == "from optimal":
        out = "causal allocation from the optimal run"
    elif base == "from point mass":
        out = "causal allocation from a speed guess"
    elif base == "continuation":
        out = "causal allocation, gradual tightening"
    elif base == "speed guess within the budget":  # core.mintime.problem.MinTimeProblem.BUDGET_GUESS_LABEL
        out = "optimal allocation, starting from a speed guess within the energy budget"
    elif base == "warm start":
        out = "starting from the previous run"
    elif re.match(r"from the (least energy|minimum time) run$", base):  # after a bound check (core.mintime.problem)
        out = "starting from the " + base[len("from the "):].replace("least energy", "least-energy").replace(
            "minimum time", "minimum-time")
    elif base.startswith("closed loop"):
        name = base.split(",", 1)[1].strip() if "," in base else ""
        out = f"closed-loop simulation ({name} allocator)" if name else "closed-loop simulation"
    else:
        out = base
    if eps and base in ("from optimal", "from point mass", "continuation"):
        out += f" (smoothing {float(eps.group(1)):g})"
    return out + (", second try" if retry else "")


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
    objective_unit: str = "s"
    """Unit of :attr:`objective` (the solver's objective at its current iterate): ``"s"``, or
    ``"kWh"`` in a minimum-energy stage (a time bound, a budget's least-energy check)."""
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
    stage_number: int = 0
    """Which solver stage is running (1, 2, ...; 0: not reported)."""
    n_stages: int = 0
    """How many stages the solver plans (0: not reported)."""
    watchers: set = field(default_factory=set)
    """Client ids that joined this job (asked for the identical request while it ran); they see
    its progress and result but cannot cancel it."""
    rows: list = field(default_factory=list)
    """A sweep (``request.kind == "study"``): the results-table rows received so far, in arrival order."""
    _fraction_seen: float = 0.0

    @property
    def final(self) -> bool:
        return self.state in _FINAL

    def concerns(self, client_id: int | None) -> bool:
        """Whether browser ``client_id`` submitted or joined this job."""
        return client_id is not None and (client_id == self.owner or client_id in self.watchers)

    @property
    def fraction(self) -> float:
        """A progress estimate in [0, 1] that never decreases while the job runs (a new solver
        stage restarts IPOPT's iteration count, the bar does not run back)."""
        if self.state == DONE:
            return 1.0
        if self.state != RUNNING:
            return self._fraction_seen if self.final else 0.0
        f = self._raw_fraction()
        self._fraction_seen = max(self._fraction_seen, f)
        return self._fraction_seen

    def _raw_fraction(self) -> float:
        """The solver's estimate, else primal infeasibility on a log scale towards 1e-8 blended
        with the iteration count (IPOPT gives no total in advance)."""
        if math.isfinite(self.solver_fraction):
            return float(min(0.99, max(0.0, self.solver_fraction)))
        it = 1.0 - 1.0 / (1.0 + self.iteration / 40.0)
        f = 0.0
        if math.isfinite(self.inf0) and math.isfinite(self.infeasibility) and self.inf0 > 1e-8:
            f = math.log10(self.inf0 / max(self.infeasibility, 1e-8)) / math.log10(self.inf0 / 1e-8)
        return float(min(0.97, max(it, min(max(f, 0.0), 1.0) * 0.95)))

    def stage_text(self) -> str:
        """``stage 2 of 3: causal allocation from the optimal run`` (empty before the first report)."""
        if not self.stage:
            return ""
        words = stage_words(self.stage)
        if self.stage_number and self.n_stages > 1:
            return f"stage {self.stage_number} of {self.n_stages}: {words}"
        return words

    def summary(self) -> str:
        if self.state == QUEUED:
            return f"queued: {self.request.label}"
        if self.state == RUNNING:
            what = "simulating" if self.request.closed_loop else "solving"
            stage = self.stage_text()
            if self.request.closed_loop:
                return f"{what} {self.request.label}: {100 * self.fraction:.0f} %"
            obj = ""  # the objective at the current iterate (not the time elapsed)
            if math.isfinite(self.objective):
                obj = (f", current estimate {self.objective:.4f} kWh of battery energy" if self.objective_unit == "kWh"
                       else f", current estimate {self.objective:.3f} s of manoeuvre time")
            return f"{what} {self.request.label}" + (f" · {stage}" if stage else "") + \
                f" · iteration {self.iteration}{obj}"
        took = f" in {self.t_end - self.t_start:.1f} s" if self.t_start else ""
        if self.state == DONE:
            note = f" ({self.message})" if self.message and self.status not in ("solved", "simulated") else ""
            return f"{self.status or 'done'}{took}: {self.request.label}{note}"
        if self.state == CANCELLED:
            return f"cancelled: {self.request.label}"
        return f"failed: {self._user_track_name(self.message)}"

    def _user_track_name(self, text: str) -> str:
        """``text`` with an upload's stored file name (``86745e63bd-oval``, from the core's messages)
        replaced by the name the user gave it (``oval.csv``)."""
        label, track = getattr(self.request, "track_label", ""), str(getattr(self.request, "track", ""))
        stem = Path(track).stem if label and track else ""
        return text.replace(stem, label) if stem and stem != label else text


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

    def cancel(self, job_id: int, by: object = ANYONE) -> bool:
        """Cancel job ``job_id``; ``by`` is the client id asking (only the job's owner may: a
        browser that merely joined the identical job cannot cancel it for the other). Returns
        whether a cancel was requested; raises :class:`JobPermissionError` for someone else's job."""
        with self._lock:
            job = self.jobs.get(job_id)
            if job is None or job.final:
                return False
            if by is not ANYONE and by != job.owner:
                raise JobPermissionError(f"job {job_id} belongs to another browser: only its owner can cancel it")
            job.cancel_requested = True
            running = job.state == RUNNING
        if running:
            self._write({"cmd": "cancel", "job": job_id})
        else:
            job.state = CANCELLED
            job.t_end = time.time()
            self._notify(job)
        return True

    def join(self, request: SolveRequest, client_id: int) -> Job | None:
        """The queued or running job of an identical request, with ``client_id`` added to its
        watchers (it will see its progress and result), or None."""
        with self._lock:
            for j in self.jobs.values():
                if not j.final and j.request.key == request.key:
                    if client_id != j.owner:
                        j.watchers.add(client_id)
                    return j
        return None

    def jobs_ahead(self, job: Job) -> int:
        """How many queued or running jobs will run before ``job`` (0 when it runs)."""
        with self._lock:
            if job.final or job.state == RUNNING:
                return 0
            return sum(1 for j in self.jobs.values() if not j.final and j.id < job.id)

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
    def _ensure_worker(self) -> subprocess.Popen | None:
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                return self._proc
            if self._stop.is_set():  # stopped (a prestart that ran after stop()): no worker that nobody stops
                return None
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
            except Exception:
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
        except Exception:  # a GUI error must not kill the runner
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
            except Exception as exc:
                log.exception("job %s crashed the runner", job.id)
                job.state, job.message, job.t_end = FAILED, f"internal error ({type(exc).__name__}; see the server log)", time.time()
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
        job_kind = getattr(job.request, "kind", "solve")  # solve | study | sensitivity (app.dashboard.worker)
        if not self._write({"cmd": "solve", "job": job.id, "kind": job_kind, "request": job.request.to_dict(), "out": str(out)}):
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
                job.objective_unit = "kWh" if ev.get("objective_unit") == "kWh" else "s"
                job.infeasibility = float(ev.get("infeasibility", float("nan")))
                job.stage = str(ev.get("stage", ""))
                job.solver_fraction = float(ev.get("fraction", float("nan")))
                job.stage_number = int(ev.get("stage_number", 0) or 0)
                job.n_stages = int(ev.get("n_stages", 0) or 0)
                if not math.isfinite(job.inf0) and math.isfinite(job.infeasibility):
                    job.inf0 = max(job.infeasibility, 1e-6)
                now = time.time()
                if now - last_notify > 0.1:
                    last_notify = now
                    self._notify(job)
            elif kind == "case":  # a sweep's case finished: its results-table row
                if isinstance(ev.get("row"), dict):
                    job.rows.append(ev["row"])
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
