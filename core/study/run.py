"""Running a study: cases mapped to an executor (serial, local processes or Dask), one table row each.

One code path (:func:`run_study`) drives every executor. The executor only offers *slots*
(a process of the pool, a Dask worker, or this process) that run :func:`run_case` on plain
data (a scenario dataclass and paths) and return plain data (a row); every worker builds and
caches its own NLP (docs/pitfalls.md "Studies on several workers").

**Continuation.** Cases that differ only in the last numeric axis form a chain, sorted by that
value. Chains are queued longest first; a chain is run case after case in one slot, each case
warm-started from its solved neighbour, and a slot with nothing queued takes the upper half of the
not-yet-started cases of the longest chain another slot holds (its first case starts cold: its
neighbour is the case being solved), so few long chains still use every slot: in the same process the warm start is exact (IPOPT's primal and dual solution of the
neighbour, ``core.mintime``'s in-process duals); if the case lands on another worker (a Dask
worker died) it starts from the neighbour's saved trajectory, interpolated. Chains run in
parallel in the slots. ``continuation = "check"`` also solves each warm-started case cold and
keeps the faster solved one (both times are in the table).

**Results.** A case's trajectory is saved in ``DIR/runs`` under the name of the existing
result cache (``core.mintime.cache_path``), so a rerun finds it; its row is appended to
``DIR/results.csv`` by this process as soon as the case's future completes (one row per case:
a task rerun after a worker died is collected once). A rerun skips cases with a row (finished
or failed) and retries failed ones only with ``retry_failed``.

**Cancel.** ``run_study(cancel=event)`` starts no case once the event is set (it looks ten
times a second); in process (the serial executor, as the dashboard's worker runs a sweep) the
running solve stops at its next IPOPT iteration too; the running cases of a process pool are
stopped at once (its worker processes killed), those of Dask cancelled (a ``LocalCluster`` of
this run has its worker processes killed; a remote worker finishes its case, whose row is
dropped). Every row of a case that finished before stays in the table (appended whole, then the
table compacted atomically), and the temporary files of a killed worker are removed from
``DIR/runs``. A case stopped that way gets no row, so a rerun of the study runs it.

**A lost scheduler.** A Dask scheduler gone mid-study stops it with one :class:`SchedulerLost`
line whatever the moment it goes (see :class:`DaskExecutor`); the cases it held get no row.

**Thread safety.** The transcription cached per structure holds one iteration callback, so two
solves of one structure in two threads of one process would overwrite each other's hooks: every
solve in :func:`run_case` holds a process-wide lock (a Dask worker with several threads then runs
one case at a time; start workers with ``--nthreads 1``).
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import re
import signal
import socket
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor
from concurrent.futures import wait as _cf_wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.energy import BoundError

from .spec import Case, Study, StudyError
from .table import ENERGY_COLUMNS, ResultsTable, axis_column, columns, compact

EXECUTORS = ("serial", "pool", "dask")
"""``serial``: this process; ``pool``: local worker processes (default, one per core);
``dask``: a ``distributed.Client`` (a scheduler address, or a ``LocalCluster`` it starts)."""

RUNS_DIR = "runs"
TABLE_NAME = "results.csv"
STUDY_NAME = "study.json"
MAX_TASK_RETRIES = 2
"""A case whose worker process died is submitted again this many times before it counts as an error."""

_SOLVE_LOCK = threading.Lock()
_MEMO: OrderedDict[str, Any] = OrderedDict()
"""Trajectories this process solved (path -> Trajectory): keeps their exact duals alive for warm starts."""
_MEMO_SIZE = 16
POLL_S = 0.1
"""How often the runner looks at its futures and the cancel event, s."""
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The environment a pool worker starts with: one BLAS/OpenMP thread per process (n workers on n
cores; numpy's and CasADi's OpenBLAS would otherwise start a thread per core in every worker).
Dask's nanny gives its workers the same (``distributed.nanny.pre-spawn-environ``)."""
_ENV_LOCK = threading.Lock()


# -----------------------------------------------------------------------------------------
# One case (runs on a worker)
# -----------------------------------------------------------------------------------------
def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def _load_warm(path: Path):
    from core.trajectory import Trajectory, TrajectoryError

    key = str(path.resolve())
    hit = _MEMO.get(key)
    if hit is not None:
        return hit
    try:
        return Trajectory.load(path)
    except (TrajectoryError, OSError):
        return None


def _remember(path: Path, traj) -> None:
    _MEMO[str(path.resolve())] = traj
    _MEMO.move_to_end(str(path.resolve()))
    while len(_MEMO) > _MEMO_SIZE:
        _MEMO.popitem(last=False)


def _energy_fields(extra: dict[str, Any], ok: bool) -> dict[str, Any]:
    """The :data:`~core.study.table.ENERGY_COLUMNS` cells of a run from its ``stats.extra`` (None for a
    run without the energy model and for one that did not solve or complete)."""
    return {k: float(extra[k]) if ok and extra.get(k) is not None else None for k in ENERGY_COLUMNS}


def _mintime_fields(traj) -> dict[str, Any]:
    from core.mintime import OK_STATUSES

    st = traj.stats
    ok = st.status in OK_STATUSES
    # lam_p is of the objective: the time's derivatives only when the time was minimised (a time
    # bound minimises energy: no d_time_* then, the time is the bound)
    d = st.extra.get("d_objective_d_param", {}) if ok and st.extra.get("objective", "time") == "time" else {}
    energy = st.extra.get("objective", "time") == "energy"
    t = float(st.extra.get("manoeuvre_time_s", traj.duration_s)) if ok else None
    return {
        # what the case minimised (the check continuation keeps the better of warm and cold by it;
        # not a column): the time, or for a time bound the battery energy
        "_objective": (float(st.extra.get("energy_kwh", math.nan)) if energy else t) if ok else None,
        "status": st.status, "ok": ok, "time_s": t,
        "iterations": int(st.iterations), **_energy_fields(st.extra, ok), "wall_s": float(st.wall_s),
        "message": st.message, "d_time_d_mu": d.get("mu"), "d_time_d_mass_kg": d.get("mass_kg"),
        "d_time_d_motor_power_max_w": d.get("motor_power_max_w"),
    }


def _peak_rss_mb() -> float | None:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    except (ImportError, OSError):
        return None


def run_case(task: dict[str, Any], *, progress: Callable[[Any], None] | None = None,
             cancel: threading.Event | None = None) -> dict[str, Any]:
    """Run one case and return its row (without the axis values). Plain data in and out.

    ``task``: ``case`` (index), ``kind``, ``scenario`` (the dataclass), ``dir`` (the study
    directory), ``warm_path`` (the neighbour's trajectory relative to ``dir``, or None),
    ``warm_from`` (its case index), ``mode`` (``warm``/``cold``/``check``), ``max_wall_s``.
    ``progress`` and ``cancel`` (in-process runs only: :class:`SerialExecutor`) go to
    :meth:`core.mintime.MinTimeProblem.solve`: IPOPT's iterations are reported, and a set
    ``cancel`` stops the solve (its row then has status ``cancelled``).
    """
    from core.trajectory import scenario_hash

    root = Path(task["dir"])
    runs = root / RUNS_DIR
    runs.mkdir(parents=True, exist_ok=True)
    sc = task["scenario"]
    h = scenario_hash(sc.to_dict())
    row: dict[str, Any] = {"case": task["case"], "scenario_hash": h, "worker": _worker_name()}
    with _SOLVE_LOCK:
        row.update(_solve_case(task, root, runs, sc, h, progress, cancel))
        row.pop("_objective", None)  # the check's criterion, not a column
        row["rss_mb"] = _peak_rss_mb()
    return row


def _solve_case(task: dict[str, Any], root: Path, runs: Path, sc, h: str, progress=None, cancel=None) -> dict[str, Any]:
    from core.trajectory import Trajectory, TrajectoryError

    row: dict[str, Any] = {}
    if task["kind"] == "closedloop":
        from core.closedloop import run_outcome, simulate

        path = runs / f"closedloop-{h}.npz"
        t0 = time.monotonic()
        traj = simulate(sc)
        traj.save(path)
        ex = traj.stats.extra
        status, message = run_outcome(ex) or traj.stats.status, traj.stats.message
        hits = ex.get("cone_hits")
        if status == "cones_hit":   # ISO 3888-1: no valid double lane change (as torquelab simulate)
            message = (f"{hits} cones hit or passed on the wrong side (cone margin {ex['min_cone_margin_m']:+.2f} m); "
                       f"{message}")
        ok = status == "completed"
        row.update(status=status, ok=ok,
                   time_s=float(ex.get("manoeuvre_time_s", traj.duration_s)) if ok else None,   # as a failed solve's
                   iterations=int(traj.stats.iterations),
                   **_energy_fields(ex, ok),  # the closed loop accounts the energy on a vehicle with [energy]
                   wall_s=time.monotonic() - t0, message=message, trajectory=str(path.relative_to(root)))
        return row
    from core.mintime import MinTimeProblem, cache_path

    path = cache_path(sc, runs)
    if path.exists():  # the result cache: a case finished before (its row may have been lost)
        try:
            traj = Trajectory.load(path)
            fields = _mintime_fields(traj)
            if fields["ok"]:
                row.update(fields, trajectory=str(path.relative_to(root)), message=FROM_CACHE)
                return row
        except TrajectoryError:
            pass
    warm = None
    if task.get("warm_path") and task.get("mode") in ("warm", "check"):
        warm = _load_warm(root / task["warm_path"])
    traj = MinTimeProblem(sc).solve(warm_start=warm, max_wall_s=task.get("max_wall_s"), progress=progress, cancel=cancel)
    fields = _mintime_fields(traj)
    row["warm_from"] = task.get("warm_from") if warm is not None else None
    if task.get("mode") == "check" and warm is not None:
        cold = MinTimeProblem(sc).solve(max_wall_s=task.get("max_wall_s"), progress=progress, cancel=cancel)
        cf = _mintime_fields(cold)
        if cf["status"] == "cancelled":  # the check stopped: the case did not finish (no file, no row)
            row.update(cf)
            return row
        row.update(cold_time_s=cf["time_s"], cold_iterations=cf["iterations"])
        if cf["ok"] and (not fields["ok"] or cf["_objective"] < fields["_objective"] - 1e-6 * abs(cf["_objective"])):
            traj, fields = cold, cf  # the warm start found a worse local optimum: keep the cold one
            row["warm_from"] = None
            worse = "used more energy" if traj.stats.extra.get("objective") == "energy" else "was slower"
            fields["message"] = f"{cf['message']} (cold start kept: the warm start {worse})"
    row.update(fields)
    if fields["ok"]:
        traj.save(path)
        _remember(path, traj)
        row["trajectory"] = str(path.relative_to(root))
        for stale in (path.with_name(path.stem + ".failed.npz"), path.with_name(path.stem + ".failed.json")):
            stale.unlink(missing_ok=True)  # an earlier failure of this case (--retry-failed): no longer its result
    elif fields["status"] != "cancelled":  # kept for inspection, under a name the cache never reads
        # (a cancelled case is no result: no row, no file; a rerun runs it, docs/studies.md)
        failed = path.with_name(path.stem + ".failed.npz")
        traj.save(failed)
        row["trajectory"] = str(failed.relative_to(root))
    return row


# -----------------------------------------------------------------------------------------
# Executors: slots that run run_case
# -----------------------------------------------------------------------------------------
class SerialExecutor:
    """Every case in this process, one after the other (``progress`` and ``cancel``: see :func:`run_case`)."""

    name = "serial"

    def __init__(self, progress: Callable[[Any], None] | None = None, cancel: threading.Event | None = None) -> None:
        self.n_slots = 1
        self.progress = progress
        self.cancel = cancel

    def submit(self, slot: int, task: dict) -> Future:
        f: Future = Future()
        try:
            f.set_result(run_case(task, progress=self.progress, cancel=self.cancel))
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # becomes the case's error row
            f.set_exception(exc)
        return f

    def wait(self, futures, timeout_s: float = POLL_S) -> set:
        return {f for f in futures if f.done()}

    def result(self, future: Future) -> dict:
        return future.result()

    def restart(self, slot: int) -> None:
        pass

    def release(self, slot: int) -> None:
        pass

    def abort(self, futures=()) -> None:
        pass  # the case runs in this thread: it has returned (or stopped at its cancel) already

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return "serial (in process)"


def _pool_worker_init() -> None:
    """A pool worker ignores SIGINT: a Ctrl-C in the terminal reaches the whole process group, and
    the runner, not each worker, decides what stops (it kills the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm_worker() -> None:
    """A pool worker's first task: import the solvers (what every case needs first)."""
    import core.mintime
    import core.trajectory  # noqa: F401


class PoolExecutor:
    """Local worker processes, one single-process pool per slot (a chain stays in its process)."""

    name = "pool"

    def __init__(self, workers: int | None = None):
        import multiprocessing

        self.n_slots = max(1, int(workers or os.cpu_count() or 1))
        self._ctx = multiprocessing.get_context("spawn")
        self._spawned: list = []  # every worker process this executor started (joined by close)
        self._threads: list = []  # the manager threads of the pools let go (joined by close)
        self._leaving: list = []  # worker processes told to exit (release, close), joined by close
        self._pools: list[ProcessPoolExecutor] = []
        try:
            for _ in range(self.n_slots):
                self._pools.append(self._new())
        except BaseException:  # a later worker could not start: the earlier ones go with it
            self.close()
            raise

    def _new(self) -> ProcessPoolExecutor:
        """A one-process pool whose worker is started now, with :data:`WORKER_ENV` (a spawned child
        takes this process's environment at its start), importing the solver while the runner
        prepares its first cases."""
        pool = ProcessPoolExecutor(max_workers=1, mp_context=self._ctx, initializer=_pool_worker_init)
        with _ENV_LOCK:
            saved = {k: os.environ.get(k) for k in WORKER_ENV}
            os.environ.update(WORKER_ENV)
            try:
                pool.submit(_warm_worker)  # spawns the process (ProcessPoolExecutor starts it on a submit)
                self._spawned.extend(self._workers(pool))
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        return pool

    def submit(self, slot: int, task: dict) -> Future:
        return self._pools[slot].submit(run_case, task)

    def wait(self, futures, timeout_s: float = POLL_S) -> set:
        done, _ = _cf_wait(list(futures), timeout=timeout_s, return_when=FIRST_COMPLETED)
        return set(done)

    def result(self, future: Future) -> dict:
        return future.result()

    def _let_go(self, pool: ProcessPoolExecutor) -> None:
        """Tell ``pool``'s worker to exit without waiting; :meth:`close` waits for the worker and for
        the pool's manager thread (which joins the worker too: until it has, the worker's exit
        status can be missing from the Process object, which then still reads as alive)."""
        self._leaving.extend(self._workers(pool))
        t = getattr(pool, "_executor_manager_thread", None)
        if t is not None:
            self._threads.append(t)
        pool.shutdown(wait=False, cancel_futures=True)

    def restart(self, slot: int) -> None:
        self._let_go(self._pools[slot])
        self._pools[slot] = self._new()

    def abort(self, futures=()) -> None:
        """Kill every worker process now (their running cases are lost, nothing else)."""
        procs = [pr for p in self._pools for pr in self._workers(p)]
        for pr in procs:
            try:
                pr.kill()
            except (OSError, ValueError):  # already gone
                pass
        for pr in procs:
            try:
                pr.join(timeout=1.0)
            except (OSError, ValueError, AssertionError):
                pass
        for p in self._pools:
            t = getattr(p, "_executor_manager_thread", None)
            if t is not None:
                self._threads.append(t)
            p.shutdown(wait=False, cancel_futures=True)

    def release(self, slot: int) -> None:
        """The slot has nothing left to run: its worker process exits now, while the others still
        work (a worker's exit, the interpreter tearing down CasADi's solvers, takes 0.2-0.6 s)."""
        self._let_go(self._pools[slot])

    @staticmethod
    def _workers(pool: ProcessPoolExecutor) -> list:
        return list((getattr(pool, "_processes", None) or {}).values())

    CLOSE_GRACE_S = 60.0
    """How long :meth:`close` waits for the workers told to exit before it kills what is left."""

    def close(self) -> None:
        """Every worker is told to exit first, then all are waited for together (one exit's time, not
        n): those of the current pools, of released and restarted slots, and any other process this
        executor started; one still running after :data:`CLOSE_GRACE_S` is killed."""
        for p in self._pools:
            self._let_go(p)
        procs = list({id(pr): pr for pr in self._leaving + self._spawned}.values())
        end = time.monotonic() + self.CLOSE_GRACE_S
        for pr in procs:
            try:
                pr.join(timeout=max(0.0, end - time.monotonic()))
                if pr.is_alive():
                    pr.kill()
                    pr.join(timeout=5.0)
            except (OSError, ValueError, AssertionError):  # never started, or closed already
                pass
        for t in self._threads:
            t.join(timeout=max(1.0, end - time.monotonic()))
        self._leaving.clear()
        self._spawned.clear()
        self._threads.clear()

    def describe(self) -> str:
        return f"process pool of {self.n_slots}"


def _quiet_distributed(level: int) -> None:
    """Only ``distributed``'s log records of ``level`` and above from now on (a logger already
    quieter stays so)."""
    for name in [n for n in logging.root.manager.loggerDict if n.startswith("distributed")]:
        log = logging.getLogger(name)
        log.setLevel(max(log.level, level))


FROM_CACHE = "from the result cache"
"""The ``message`` of a case's row taken from the result cache (finished before, its row lost)."""
NO_WORKER_TIMEOUT_S = 300.0
"""How long a Dask study waits while its scheduler has no worker at all before it stops with a
one-line error, s (a SLURM job's workers past their walltime: it waited for ever, silently; an
adaptive cluster may have none for a moment, so not at once)."""
SCHEDULER_CONNECT_TIMEOUT_S = 20.0
"""How long connecting to a Dask scheduler (and its handshake) may take, s."""
WORKER_CHECK_S = 1.0
"""How often a Dask study asks its scheduler for its workers while no case finishes, s."""
WORKER_CHECK_TIMEOUT_S = 5.0
"""How long that question may take before it is asked again at the next check, s (a scheduler
that died during it would hold the runner for the connect timeout, 30 s, otherwise)."""


class SchedulerLost(StudyError):
    """The connection to a study's Dask scheduler is lost: the study stops (no case's row), the
    finished cases keep theirs."""


class _SchedulerLossRecords(logging.Filter):
    """Drops the log records of a lost scheduler connection that ``distributed`` and tornado print
    on their own, traceback and all, before or while :class:`DaskExecutor` reports the loss in one
    line: a message the client sent on the closed connection (``Exception in callback``, a
    ``CommClosedError``: the client's event loop sees the closed comm before it marks itself
    disconnected) and its failed reconnect (``Failed to reconnect to scheduler``)."""

    def filter(self, record: logging.LogRecord) -> bool:
        from distributed.comm import CommClosedError

        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, CommClosedError):
            return False
        return not (record.name == "distributed.client" and str(record.msg).startswith("Failed to reconnect"))


_LOSS_FILTER = _SchedulerLossRecords()
_LOSS_LOGGERS = ("distributed.client", "tornado.application", "asyncio")
"""The loggers those records are made on (a logger's filters see only its own records)."""


def _check_scheduler(address: str, timeout_s: float) -> None:
    """Connect to ``address`` and complete Dask's handshake within ``timeout_s``, else a one-line
    :class:`StudyError`. ``distributed``'s own timeout bounds the TCP connect only: a server that
    accepts the connection but is no Dask scheduler (its dashboard's HTTP port 8787, a proxy) never
    answers the handshake and ``Client(address)`` waits for ever (dask/distributed#8071), or it
    answers bytes Dask reads as a frame of exabytes (a ``MemoryError``)."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect

    async def probe() -> None:
        # (connect retries a refused or unreachable address for timeout_s itself: an OSError saying so)
        comm = await asyncio.wait_for(connect(address, timeout=timeout_s), timeout_s + 2.0)
        await comm.close()

    where = f"the Dask scheduler {address!r}"
    try:
        with ThreadPoolExecutor(1) as tp:  # its own event loop (a caller may be inside one)
            tp.submit(asyncio.run, probe()).result()
    except ValueError as exc:  # a malformed address: unknown scheme, no port
        raise StudyError(f"cannot connect to {where}: {' '.join(str(exc).split())} "
                         "(an address is tcp://HOST:PORT)") from None
    except TimeoutError:
        raise StudyError(f"cannot connect to {where}: no Dask handshake within {timeout_s + 2.0:g} s "
                         "(is it a Dask scheduler's port? the dashboard's, 8787, is not)") from None
    except OSError as exc:
        raise StudyError(f"cannot connect to {where}: {' '.join(str(exc).split())}") from None
    except Exception as exc:  # whatever a server that is not Dask's makes the reader raise
        raise StudyError(f"cannot connect to {where}: it does not answer as a Dask scheduler "
                         f"({type(exc).__name__})") from None


class DaskExecutor:
    """A ``distributed.Client``: one slot per worker; a chain prefers its worker but may move.

    A lost scheduler (killed, its machine gone) is one :class:`SchedulerLost` whatever the moment:
    a case's future cancelled by the client ("scheduler-connection-lost") as :meth:`wait` waits or
    between two waits, a result not gathered, a case submitted or the workers asked for while the
    client reconnects or after it gave up; no case gets a row from it (a rerun runs the case)."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 connect_timeout_s: float = SCHEDULER_CONNECT_TIMEOUT_S,
                 no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S):
        self.no_worker_timeout_s = float(no_worker_timeout_s)
        self._no_workers_since: float | None = None
        self._workers_checked = -math.inf
        self.lost = False
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise StudyError("the dask executor needs the 'distributed' package: pip install 'torquelab[dask]'") from None
        for name in _LOSS_LOGGERS:
            logging.getLogger(name).addFilter(_LOSS_FILTER)  # (once: a logger holds a filter once)
        self._cluster = None
        if scheduler:
            _check_scheduler(scheduler, connect_timeout_s)
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=connect_timeout_s)
            else:
                self._cluster = LocalCluster(n_workers=max(1, int(workers or os.cpu_count() or 1)), threads_per_worker=1,
                                             processes=True, host="127.0.0.1", dashboard_address=None,
                                             # no dashboard; its HTTP server (metrics) on a free port: the
                                             # default 8787 taken (another cluster) was a UserWarning on stderr
                                             scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
                self.client = Client(self._cluster)
        except (OSError, ValueError) as exc:
            raise StudyError(f"cannot connect to the Dask scheduler {scheduler!r}: {' '.join(str(exc).split())}") from None
        t_end = time.monotonic() + connect_timeout_s
        while not self.client.scheduler_info().get("workers") and time.monotonic() < t_end:
            time.sleep(0.2)
        self.workers = sorted(self.client.scheduler_info().get("workers", {}))
        if not self.workers:
            self.close()
            raise StudyError(f"the Dask scheduler {scheduler!r} has no workers")
        self.n_slots = len(self.workers)
        self.scheduler = scheduler or self.client.scheduler.address

    def _lost(self) -> SchedulerLost:
        """The error of a lost scheduler (raise it); distributed's own records of the loss, its
        cancelled reconnect's at close among them, are not printed from now on."""
        self.lost = True
        _quiet_distributed(logging.CRITICAL)
        return SchedulerLost(f"lost the connection to the Dask scheduler {self.scheduler!r}; the finished "
                             "cases keep their rows: rerun the same command to resume")

    def _connected(self) -> bool:
        return not self.lost and self.client.status == "running"

    def submit(self, slot: int, task: dict):
        # (while the client reconnects it would hold the case back, and once it gave up refuse it:
        # a case submitted after the futures were cancelled would wait for ever)
        if not self._connected():
            raise self._lost()
        key = f"torquelab-case-{task['case']}-{uuid.uuid4().hex[:8]}"
        try:
            return self.client.submit(run_case, task, key=key, workers=[self.workers[slot]], allow_other_workers=True,
                                      pure=False, retries=MAX_TASK_RETRIES)
        except Exception:
            if not self._connected():
                raise self._lost() from None
            raise

    def wait(self, futures, timeout_s: float = POLL_S) -> set:
        from distributed import wait

        futures = list(futures)
        if not futures:
            return set()
        if not self._connected():  # (a closed client has no wait: "No clients found")
            raise self._lost()
        try:
            wait(futures, timeout=timeout_s, return_when="FIRST_COMPLETED")
        except TimeoutError:  # nothing finished within the timeout: report none
            pass
        except CancelledError:  # only the client cancels a running case's future: it lost the scheduler
            raise self._lost() from None
        # the loss may come after the wait: a future cancelled since is done, and no case's result
        if not self._connected() or any(f.cancelled() for f in futures):
            raise self._lost()
        done = {f for f in futures if f.done()}
        if not done:
            self._check_workers()
        return done

    def result(self, future) -> dict:
        """The case's row, or the case's own exception (its error row); a row that cannot be
        gathered (the scheduler gone meanwhile) is the lost scheduler, not the case's error."""
        try:
            return future.result()
        except (CancelledError, OSError):
            if future.status == "error":  # the case raised it
                raise
            raise self._lost() from None
        except Exception:
            if future.status != "error" and not self._connected():
                raise self._lost() from None
            raise

    def _check_workers(self) -> None:
        """Stop (StudyError) once the scheduler has had no worker for :attr:`no_worker_timeout_s`
        (asked every :data:`WORKER_CHECK_S` at most, an answer awaited :data:`WORKER_CHECK_TIMEOUT_S`)."""
        now = time.monotonic()
        if now - self._workers_checked < WORKER_CHECK_S:
            return
        self._workers_checked = now
        rpc = self.client.scheduler  # (None once the client gave up reconnecting)
        if rpc is None or not self._connected():
            raise self._lost()
        try:
            info = self.client.sync(rpc.identity, n_workers=-1, callback_timeout=WORKER_CHECK_TIMEOUT_S)
        except (OSError, CancelledError):  # (TimeoutError is an OSError) no answer: asked again at the next check
            info = None
        if not self._connected():
            raise self._lost()
        if info is None:
            return
        if info.get("workers"):
            self._no_workers_since = None
        elif self._no_workers_since is None:
            self._no_workers_since = now
        elif now - self._no_workers_since > self.no_worker_timeout_s:
            raise StudyError(f"the Dask scheduler {self.scheduler!r} has had no worker for "
                             f"{self.no_worker_timeout_s:g} s; the finished cases keep their rows: start workers "
                             "and rerun the same command to resume")

    def restart(self, slot: int) -> None:
        pass  # the scheduler reruns a task of a dead worker elsewhere

    def release(self, slot: int) -> None:
        pass  # the workers are the scheduler's (or the LocalCluster's, closed with it)

    def abort(self, futures=()) -> None:
        """Stop the running cases: the worker processes of a ``LocalCluster`` of this executor are
        killed; on another scheduler ``futures`` are cancelled (a remote worker finishes its running
        case, whose row is dropped; a lost scheduler has nothing to cancel)."""
        _quiet_distributed(logging.ERROR)  # the lost workers and tasks are expected now
        if self._cluster is not None:  # our own workers: killed first (a cancel would only log from them)
            for nanny in list(getattr(self._cluster, "workers", {}).values()):
                proc = getattr(getattr(nanny, "process", None), "process", None)  # the nanny's AsyncProcess
                pid = getattr(proc, "pid", None)
                if pid:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except OSError:
                        pass
            return
        if self.lost:
            return
        try:
            if futures:
                self.client.cancel(list(futures), force=True)
        except Exception:  # the scheduler may be gone already
            pass

    def close(self) -> None:
        try:
            try:
                self.client.close()
            except Exception:
                if not self.lost:  # (a lost scheduler's client may fail to close: the loss is the error)
                    raise
        finally:
            if self._cluster is not None:
                self._cluster.close()

    def describe(self) -> str:
        return f"dask at {self.scheduler} ({self.n_slots} workers)"


def make_executor(executor: str = "pool", workers: int | None = None, scheduler: str | None = None,
                  no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S):
    """An executor by name (``scheduler`` implies ``dask``; ``no_worker_timeout_s``: Dask's, see
    :data:`NO_WORKER_TIMEOUT_S`)."""
    if scheduler:
        executor = "dask"
    if executor not in EXECUTORS:
        raise StudyError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise StudyError(f"workers must be a positive integer, got {workers!r}")
    if executor == "serial":
        return SerialExecutor()
    if executor == "pool":
        return PoolExecutor(workers)
    return DaskExecutor(scheduler, workers, no_worker_timeout_s=no_worker_timeout_s)


# -----------------------------------------------------------------------------------------
# The study
# -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudyProgress:
    """One progress report, sent whenever a case finishes."""

    done: int
    """Cases with a row (this run's and the skipped ones)."""
    total: int
    """Cases in the study."""
    failed: int
    """Cases whose row is not a success."""
    elapsed_s: float
    """Wall time of this run so far."""
    eta_s: float
    """Estimated time to the end (NaN until a case of this run finished)."""
    last: dict | None
    """The row just written (None for the first report)."""

    @property
    def fraction(self) -> float:
        return self.done / max(self.total, 1)

    @property
    def message(self) -> str:
        eta = "?" if math.isnan(self.eta_s) else f"{self.eta_s:.0f} s"
        return f"{self.done}/{self.total} cases, {self.failed} failed, ETA {eta}"


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` did."""

    directory: Path
    """The study directory (``results.csv``, ``runs/``, ``study.json``)."""
    table_path: Path
    """The results table."""
    n_cases: int
    """Cases in the study."""
    n_run: int
    """Cases run now (the others were skipped: already in the table)."""
    n_ok: int
    """Cases whose row is a success (all rows, not only this run's)."""
    n_failed: int
    """Cases whose row is not a success."""
    wall_s: float
    """Wall time of this run."""
    executor: str
    """The executor's description."""
    iterations: int
    """IPOPT iterations of the cases run now."""
    cancelled: bool = False
    """The run was stopped by its ``cancel`` event (the cases not run have no row)."""

    @property
    def ok(self) -> bool:
        return self.n_failed == 0 and self.n_ok == self.n_cases and not self.cancelled


def chains(study: Study, cases: list[Case]) -> list[list[Case]]:
    """Cases grouped for continuation: same values but for the last numeric axis, sorted by it.

    A closed-loop study, a ``cold`` study or one without a numeric axis gets one chain per case.
    """
    if study.kind != "mintime" or study.continuation == "cold":
        return [[c] for c in cases]
    numeric = study.numeric_axes()
    if not numeric:
        return [[c] for c in cases]
    axis = numeric[-1]
    groups: dict[tuple, list[Case]] = {}
    for c in cases:
        key = tuple((k, repr(v)) for k, v in c.values if k != axis)
        groups.setdefault(key, []).append(c)
    out = []
    for g in groups.values():
        with_v = [c for c in g if c.value(axis) is not None]
        without = [c for c in g if c.value(axis) is None]
        out.append(sorted(with_v, key=lambda c: float(c.value(axis))))
        out += [[c] for c in without]
    return [ch for ch in out if ch]


def _prepare_directory(study: Study, out: Path) -> None:
    if out.exists() and not out.is_dir():  # mkdir said only 'File exists: /dev/null'
        raise StudyError(f"{out}: is a {'file' if out.is_file() else 'special file'}, not a study directory")
    out.mkdir(parents=True, exist_ok=True)
    meta = out / STUDY_NAME
    desc = study.to_dict()
    if meta.exists():
        try:
            old = json.loads(meta.read_text(encoding="utf-8"))
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError):  # JSONDecodeError, UnicodeDecodeError, 4300+ digits
            raise StudyError(f"{meta}: unreadable; use a new --out") from None
        if old.get("study") != json.loads(json.dumps(desc, default=str)):
            other = old.get("study")
            raise StudyError(f"{out} holds another study ({other.get('name') if isinstance(other, dict) else other!r}); "
                             "use a new --out")
        return
    tmp = meta.with_name(f".{meta.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"study": desc, "version": 1}, indent=1, default=str), encoding="utf-8")
        os.replace(tmp, meta)
    except BaseException:  # a signal or a full disk: never leave the temporary file behind
        tmp.unlink(missing_ok=True)
        raise


LOCK_NAME = ".study.lock"
"""The study directory's lock file: one :func:`run_study` writes to a directory at a time."""


@contextlib.contextmanager
def _directory_lock(out: Path):
    """Hold an exclusive lock on ``out``'s :data:`LOCK_NAME` (non-blocking: a second run into the
    same directory is refused at once). A directory made here and left holding only the lock
    (nothing ran: a bad study, a scheduler that cannot be reached) is removed again. A path that is
    a file is left to :func:`_prepare_directory`'s message."""
    if out.exists() and not out.is_dir():
        yield
        return
    made = [d for d in (out, *out.parents) if not d.exists()]  # (deepest first)
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StudyError(f"{out}: another `torquelab study run` is writing to this directory; wait for it "
                             "to end (a rerun then resumes) or use another --out") from None
        yield
    finally:
        os.close(fd)
        if made and {p.name for p in out.iterdir()} == {LOCK_NAME}:
            with contextlib.suppress(OSError):
                (out / LOCK_NAME).unlink()
                for d in made:
                    d.rmdir()


def run_study(study: Study, out: str | os.PathLike, *, executor: str = "pool", workers: int | None = None,
              scheduler: str | None = None, retry_failed: bool = False, max_case_wall_s: float | None = None,
              progress: Callable[[StudyProgress], None] | None = None, executor_obj=None,
              cancel: threading.Event | None = None, case_progress: Callable[[Any], None] | None = None,
              no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S) -> StudyResult:
    """Run every case of ``study`` not yet in ``out/results.csv`` (:func:`_run_study`), holding
    the directory's lock: a second run into the same directory at the same time is refused (two
    ran every case each, and one's end-of-run rewrite of the table could drop a row the other
    appended meanwhile). Parameters, returns and raises: :func:`_run_study`."""
    from core import compiled

    # a bad $TORQUELAB_COMPILE: refused before the directory is made (each case's solve refuses it,
    # which left a directory of error rows, one per case)
    compiled.mode()
    root = Path(out)
    if executor_obj is None and scheduler:
        # before the directory is made: a scheduler that cannot be reached leaves nothing behind
        _check_scheduler(scheduler, SCHEDULER_CONNECT_TIMEOUT_S)
    with _directory_lock(root):
        return _run_study(study, root, executor=executor, workers=workers, scheduler=scheduler,
                          retry_failed=retry_failed, max_case_wall_s=max_case_wall_s, progress=progress,
                          executor_obj=executor_obj, cancel=cancel, case_progress=case_progress,
                          no_worker_timeout_s=no_worker_timeout_s)


def _run_study(study: Study, out: str | os.PathLike, *, executor: str = "pool", workers: int | None = None,
               scheduler: str | None = None, retry_failed: bool = False, max_case_wall_s: float | None = None,
               progress: Callable[[StudyProgress], None] | None = None, executor_obj=None,
               cancel: threading.Event | None = None, case_progress: Callable[[Any], None] | None = None,
               no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S) -> StudyResult:
    """Run every case of ``study`` not yet in ``out/results.csv`` and write one row per case.

    Parameters
    ----------
    study : Study
        The study (its cases are validated before anything runs).
    out : path
        The study directory; a rerun with the same study resumes there.
    executor, workers, scheduler
        See :data:`EXECUTORS`; ``scheduler`` (``tcp://HOST:PORT``) selects Dask. A pool or a
        LocalCluster starts at most one worker per case to run.
    retry_failed : bool
        Run again the cases whose row is a failure (otherwise they are skipped too).
    max_case_wall_s : float, optional
        Wall-time limit of each solve (status ``timeout``).
    no_worker_timeout_s : float
        Dask: stop with a :class:`StudyError` once the scheduler has had no worker this long
        (:data:`NO_WORKER_TIMEOUT_S`).
    progress : callable, optional
        Called with a :class:`StudyProgress` after each case.
    executor_obj : optional
        An executor object made by :func:`make_executor` (kept open by the caller).
    cancel : threading.Event, optional
        Set it (from another thread, or from ``progress``) to stop: no case is started after it,
        and a case it stopped gets no row (a rerun runs it). The serial executor also passes it to
        the running solve (IPOPT stops at its next iteration); a pool or Dask run stops between cases.
    case_progress : callable, optional
        With the serial executor (made here): the :class:`core.mintime.SolveProgress` reports of the
        running case's solve, at every IPOPT iteration.
    """
    cases = study.build_cases()  # StudyError before anything runs
    base_axes = tuple((k, v) for k, v in study.base if k in study.axis_names)  # (shown where a case leaves it out)
    root = Path(out)
    _prepare_directory(study, root)
    table = ResultsTable(root / TABLE_NAME, columns(study.axis_names))
    have = table.latest()
    by_index = {c.index: c for c in cases}

    def finished(c: Case) -> bool:
        r = have.get(c.index)
        if r is None or r.get("scenario_hash") != c.scenario_hash:
            return False
        return bool(r.get("ok")) or not retry_failed

    def done_path(c: Case) -> str | None:
        r = have.get(c.index)
        return r.get("trajectory") if r is not None and r.get("ok") else None

    plan = chains(study, cases)
    # longest chains first (fewer idle slots at the end); a slot with nothing left takes half of
    # another slot's chain (next_task), so a few long chains still keep every slot busy
    queue = sorted(([c for c in ch] for ch in plan), key=lambda ch: -sum(not finished(c) for c in ch))
    todo = sum(1 for c in cases if not finished(c))
    n_failed = sum(1 for c in cases if c.index in have and not have[c.index].get("ok") and finished(c))
    n_done = len(cases) - todo
    t0 = time.monotonic()
    own = executor_obj is None
    if own and executor == "serial" and not scheduler:
        ex = SerialExecutor(progress=case_progress, cancel=cancel)
    else:
        if own and not scheduler and (workers is None or (type(workers) is int and workers >= 1)):
            # no more worker processes than cases to run (each one imports the solver, ~100 MB)
            workers = min(workers or os.cpu_count() or 1, max(1, todo))
        ex = make_executor(executor, workers, scheduler, no_worker_timeout_s) if own else executor_obj
    slot_chain: dict[int, list[Case] | None] = {s: None for s in range(ex.n_slots)}
    slot_warm: dict[int, tuple[int, str] | None] = {s: None for s in range(ex.n_slots)}
    running: dict[Any, tuple[int, Case, dict, int]] = {}
    iterations, n_run = 0, 0
    if progress is not None:
        progress(StudyProgress(n_done, len(cases), n_failed, 0.0, math.nan, None))

    def next_task(slot: int) -> dict | None:
        while True:
            ch = slot_chain[slot]
            if not ch:
                if queue:
                    slot_chain[slot] = ch = queue.pop(0)
                    slot_warm[slot] = None
                else:  # nothing queued: take the upper half of the longest chain another slot still has
                    victim = max((s for s in slot_chain if s != slot and slot_chain[s]),
                                 key=lambda s: len(slot_chain[s]), default=None)
                    if victim is None:
                        return None
                    vch = slot_chain[victim]
                    k = max(1, len(vch) // 2)
                    slot_chain[slot] = ch = vch[-k:]
                    del vch[-k:]
                    # cold: the taken half's first case has no solved neighbour (the victim is solving the
                    # case before it), and a farther one, or a case of another chain, starts it worse than
                    # the point-mass guess (measured: 4056 IPOPT iterations against 3852 all cold)
                    slot_warm[slot] = None
            c = ch.pop(0)
            if finished(c):
                p = done_path(c)
                if p:
                    slot_warm[slot] = (c.index, p)
                continue
            w = slot_warm[slot]
            return {"case": c.index, "kind": study.kind, "scenario": c.scenario, "dir": str(root.resolve()),
                    "warm_path": w[1] if w else None, "warm_from": w[0] if w else None,
                    "mode": study.continuation, "max_wall_s": max_case_wall_s}

    def stopped() -> bool:
        return cancel is not None and cancel.is_set()

    released: set[int] = set()

    def fill() -> None:
        if stopped():
            return
        for slot in range(ex.n_slots):
            if slot in released or any(v[0] == slot for v in running.values()):
                continue
            task = next_task(slot)
            if task is not None:
                running[ex.submit(slot, task)] = (slot, by_index[task["case"]], task, 0)
            elif own:  # nothing left for this slot, ever (no chain to split): its worker may go
                ex.release(slot)
                released.add(slot)

    failed = False
    try:
        fill()
        while running and not stopped():
            for fut in ex.wait(running.keys(), POLL_S):  # a case done as the stop came still gets its row
                slot, case, task, tries = running.pop(fut)
                try:
                    row = ex.result(fut)
                except SchedulerLost:
                    raise  # the study stops: no case's row
                except BrokenProcessPool:
                    if stopped():
                        continue
                    ex.restart(slot)
                    if tries < MAX_TASK_RETRIES:
                        running[ex.submit(slot, task)] = (slot, case, task, tries + 1)
                        continue
                    row = {"case": case.index, "status": "error", "ok": False, "scenario_hash": case.scenario_hash,
                           "message": "the worker process died"}
                except Exception as exc:  # any failure of one case is that case's row
                    # a bound no run can meet is refused (as `torquelab solve --json` says), not an error
                    refused = isinstance(exc, BoundError)
                    row = {"case": case.index, "status": "refused" if refused else "error", "ok": False,
                           "scenario_hash": case.scenario_hash,
                           "message": (' '.join(str(exc).split()) if refused
                                       else f"{type(exc).__name__}: {' '.join(str(exc).split())}")[:300]}
                if stopped() and row.get("status") in ("cancelled", "error"):
                    continue  # stopped (or broken while stopping), not a result: no row, a rerun runs the case
                # (a time_s axis: axis:time_s; an explicit case's axis it does not set: the base's value)
                row.update({axis_column(k): v for k, v in (*base_axes, *case.values)})
                table.append(row)
                have[case.index] = row
                n_run += 1
                n_done += 1
                if row.get("message") != FROM_CACHE:  # (a case taken from the result cache ran no iteration now)
                    iterations += int(row.get("iterations") or 0)
                if not row.get("ok"):
                    n_failed += 1
                elif row.get("trajectory"):
                    slot_warm[slot] = (case.index, row["trajectory"])
                el = time.monotonic() - t0
                eta = el / n_run * (todo - n_run) if n_run else math.nan
                if progress is not None:
                    progress(StudyProgress(n_done, len(cases), n_failed, el, eta, row))
            fill()
    except BaseException:
        failed = True  # (an exception out of the loop: the running cases are abandoned as on a stop)
        raise
    finally:
        halted = (stopped() or failed) and bool(running)
        for fut in list(running):
            try:
                fut.cancel()
            except Exception:
                pass
        if halted:  # the running cases are stopped, not waited for
            ex.abort(list(running))
            _remove_partial_files(root / RUNS_DIR)
        if own:
            ex.close()
        compact(table)
    final = table.latest()
    n_ok = sum(1 for c in cases if final.get(c.index, {}).get("ok"))
    n_bad = sum(1 for c in cases if c.index in final and not final[c.index].get("ok"))
    return StudyResult(root, table.path, len(cases), n_run, n_ok, n_bad, time.monotonic() - t0, ex.describe(), iterations,
                       cancelled=stopped() and len(final) < len(cases))


_TEMP_NAME = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")
"""The temporary names of ``core.trajectory``'s atomic writes (``.NAME.HEX.tmp``)."""


def _remove_partial_files(runs: Path) -> None:
    """After killing workers: remove their temporary files and any run npz left without its sidecar
    (a kill between the two renames of ``Trajectory.save``) from the study's ``runs`` directory."""
    try:
        entries = list(runs.iterdir())
    except OSError:
        return
    for f in entries:
        orphan = f.suffix == ".npz" and not f.with_suffix(".json").exists()
        if _TEMP_NAME.match(f.name) or orphan:
            try:
                f.unlink()
            except OSError:
                pass
