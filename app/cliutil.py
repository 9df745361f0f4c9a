"""Helpers shared by the ``torquelab`` subcommands (``app/cmd_*.py``).

A command module looks like this::

    from app import cliutil

    def register(subparsers) -> None:
        p = cliutil.add_command(
            subparsers, "solve", help="solve a minimum-time manoeuvre",
            description="Solve ... (one paragraph).",
            examples=["torquelab solve --track hairpin", "torquelab solve --track l90 --json"],
        )
        p.add_argument("--step-m", type=cliutil.positive_float, default=2.5, help="grid step (m)")
        cliutil.add_json_flag(p)
        p.set_defaults(func=run)

    def run(args) -> int:
        out = cliutil.Output(args)
        import core.mintime  # heavy imports (casadi) inside run(), so --help stays fast
        with cliutil.progress("solving", enabled=not args.json) as bar:
            traj = core.mintime.solve(..., progress=bar)
        out.result({"time_s": traj.duration_s}, text=f"manoeuvre time {traj.duration_s:.3f} s")
        return 0

Conventions (checked by tests/test_cli.py):

* exit status 0 on success, 1 for a failed run, 2 for a usage error (argparse's own);
* a failed run raises: :class:`CliError`, any ``ValueError`` subclass defined in ``core`` or
  ``app`` (``TrackError``, ``ParameterError``, ``TrajectoryError``, ...) or an ``OSError``;
  ``app.cli.main`` prints one line ``torquelab: error: ...`` on stderr and returns 1;
* with ``--json`` the last line on stdout is one JSON object (``"ok": true`` plus the
  command's fields; on failure ``{"ok": false, "error": ...}``); human messages then go to
  stderr, so stdout stays machine-readable;
* progress bars draw on stderr, and only when stderr is a terminal.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import signal
import sys
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TextIO

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143
"""128 + SIGTERM: stopped by ``kill`` or a service manager."""

PROG = "torquelab"


class CliError(ValueError):
    """A command that cannot do what was asked; its message is shown as one line. ``status``: the
    ``--json`` line's (the solver's status of a solve that ended without a result; default ``error``)."""

    def __init__(self, message: str = "", *, status: str | None = None) -> None:
        super().__init__(message)
        self.status = status


# ---------------------------------------------------------------------------------------
# Usage errors (exit 2, and a JSON line under --json)
# ---------------------------------------------------------------------------------------
class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that remembers its last usage error (for ``--json``).

    ``app.cli.main`` turns the ``SystemExit(2)`` of :meth:`error` into the JSON line
    ``{"ok": false, "status": "usage", "error": ...}`` when ``--json`` was given; the
    subcommand parsers inherit the class (``add_subparsers`` uses the parent's).
    """

    last_error: str | None = None

    def error(self, message: str):  # argparse's
        ArgumentParser.last_error = " ".join(str(message).split())
        super().error(message)


# ---------------------------------------------------------------------------------------
# SIGINT / SIGTERM
# ---------------------------------------------------------------------------------------
class Cancelled(BaseException):
    """Raised in the main thread when SIGINT or SIGTERM arrives (not an ``Exception``, so that
    no ``except Exception`` of a command swallows it); ``app.cli.main`` exits 130 / 143."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class _SignalState:
    """What the handlers of :func:`install_signal_handlers` saw (one per process)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None
        self.cooperative = 0
        self.polling = 0
        self.raised = False
        self.done = False
        self.previous: dict = {}
        self.fast_exit = True
        """Run as a program, a command stopped by a signal ends with ``os._exit`` after its last line
        (``app.cli.main``); a command that leaves cleanup to the interpreter's exit sets this False."""


SIGNALS = _SignalState()
COOPERATIVE_GRACE_S = 0.8
"""How long a solver inside a cooperative section (:func:`cancellable`) has to stop by itself
after a signal before the handler raises :class:`Cancelled` anyway (the work must stop within a
second); outside the solver call the section is interrupted at once."""


RERAISE_INTERVAL_S = 0.3
"""After a signal, :class:`Cancelled` is raised again at this interval until the command has
stopped: a library may swallow the first one (CasADi turns an exception in its IPOPT callback
into a stopped solve and returns, and a loop of solves would go on)."""


def _on_alarm(signum, frame) -> None:
    if SIGNALS.signum is not None and not SIGNALS.done:
        SIGNALS.raised = True
        raise Cancelled(SIGNALS.signum)


def _arm(first_s: float) -> None:
    if hasattr(signal, "setitimer"):
        signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, first_s, RERAISE_INTERVAL_S)


def _solver_running() -> bool:
    """The main thread is inside a minimum-time NLP solver call (``core.mintime.problem.solver_running``;
    False if that module was never imported: then no solve is running)."""
    mod = sys.modules.get("core.mintime.problem")
    running = getattr(mod, "solver_running", None)
    return bool(running is not None and running(threading.main_thread().ident))


def _on_signal(signum, frame) -> None:
    if SIGNALS.signum is not None:  # a repeated Ctrl-C: the stop is already under way
        return
    SIGNALS.signum = signum
    SIGNALS.event.set()
    if SIGNALS.cooperative > 0 and (SIGNALS.polling > 0 or _solver_running()):
        # inside IPOPT: the solver polls SIGNALS.event at its next iteration and stops by itself
        # (an exception raised there would be swallowed by CasADi); if it has not within the grace
        # time, Cancelled is raised anyway. Outside the solver (building the NLP, the outputs, the
        # sensitivity analysis) nothing is gained by waiting: Cancelled is raised at once.
        _arm(COOPERATIVE_GRACE_S)
        return
    _arm(RERAISE_INTERVAL_S)
    SIGNALS.raised = True
    raise Cancelled(signum)


def stop_handling() -> None:
    """The command has stopped (``app.cli.main`` reports it now): no more :class:`Cancelled`."""
    SIGNALS.done = True
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)


def install_signal_handlers() -> bool:
    """SIGINT and SIGTERM stop the command: :class:`Cancelled` in the main thread, or inside
    :func:`cancellable` the event a solver polls. Returns False off the main thread (no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return False
    SIGNALS.__init__()  # a fresh state per command (tests run several in one process)
    SIGNALS.previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    return True


def restore_signal_handlers() -> None:
    """Undo :func:`install_signal_handlers` (``app.cli.main`` calls it on return).

    After a signal stopped the command, further SIGINT / SIGTERM are ignored instead: a repeated
    Ctrl-C while the interpreter exits (Python resets its handlers to the default then) must not
    turn exit 130 into death by signal."""
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)
    if SIGNALS.signum is not None:
        SIGNALS.raised = True
        for sig in SIGNALS.previous:
            signal.signal(sig, signal.SIG_IGN)
        SIGNALS.previous = {}
        return
    for sig, handler in getattr(SIGNALS, "previous", {}).items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    SIGNALS.previous = {}


def ignore_signals_until_exit() -> None:
    """The command has reported its result and the program exits now: SIGINT and SIGTERM are
    ignored from here on (``app.cli.main`` run as the program). Python's default handler, put back
    for the interpreter's teardown, turned a signal arriving just after an ``"ok": true`` line into
    exit 130 (seen with ``pareto`` under ``timeout -s INT``)."""
    if hasattr(signal, "setitimer"):
        signal.setitimer(signal.ITIMER_REAL, 0)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    SIGNALS.previous = {}


@contextlib.contextmanager
def cancellable(*, polls: bool = False):
    """A section whose work polls a cancel event (``core.mintime``'s ``cancel=``): yields the
    event. A signal sets it; if the main thread is inside an NLP solver call (or ``polls``: the
    section's own code polls the event and cleans up, as ``run_study`` does) the section then has
    :data:`COOPERATIVE_GRACE_S` to return (the solver stops at its next iteration), otherwise
    :class:`Cancelled` is raised at once; on leaving the section it is raised too (so no file is
    written after a signal)."""
    SIGNALS.cooperative += 1
    SIGNALS.polling += int(polls)
    try:
        yield SIGNALS.event
    finally:
        SIGNALS.cooperative -= 1
        SIGNALS.polling -= int(polls)
    if SIGNALS.signum is not None:
        SIGNALS.raised = True
        raise Cancelled(SIGNALS.signum)


def check_cancelled() -> None:
    """Raise :class:`Cancelled` if a signal has arrived (between steps of a long command)."""
    if SIGNALS.signum is not None:
        raise Cancelled(SIGNALS.signum)


def exit_status_for_signal(signum: int) -> int:
    """130 for SIGINT, 143 for SIGTERM (128 + the signal number)."""
    return EXIT_TERMINATED if signum == signal.SIGTERM else EXIT_INTERRUPTED if signum == signal.SIGINT else 128 + signum


# ---------------------------------------------------------------------------------------
# Run files (--out)
# ---------------------------------------------------------------------------------------
def run_file_name(text: str) -> str:
    """argparse type of ``--out RUN.npz``: a non-empty name ending in ``.npz`` (or without a suffix)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty file name")
    suffix = Path(text).suffix
    if suffix not in ("", ".npz"):
        raise argparse.ArgumentTypeError(
            f"{text!r}: names the run's .npz file (its .json sidecar is written next to it), not a {suffix} file")
    return text


def add_force_flag(parser) -> None:
    """``--force``: let a saved run replace files TorqueLab did not write."""
    parser.add_argument("--force", action="store_true",
                        help="replace an existing .json next to the output even if TorqueLab did not write it")


def check_run_output(parser: argparse.ArgumentParser, path: str | None, *, force: bool = False,
                     out: Output | None = None, option: str = "--out") -> None:
    """Check a ``--out`` before any long work: a usage error (exit 2) for an empty name, a special
    file or directory, or a foreign file in the sidecar's place (unless ``--force``); a warning
    for an earlier run's files that will be replaced."""
    if path is None:
        return
    from core.trajectory import TrajectoryError, check_output

    try:
        chk = check_output(path, force=force)
    except TrajectoryError as exc:
        parser.error(f"{option}: {exc}")
    if out is not None:
        for f in chk.replaces:
            out.warn(f"{option}: will replace {f}")


# ---------------------------------------------------------------------------------------
# Parsers
# ---------------------------------------------------------------------------------------
def format_examples(lines: Iterable[str]) -> str:
    """The ``examples:`` epilog of a subcommand's ``--help``."""
    body = "\n".join(f"  {line}" for line in lines)
    return f"examples:\n{body}\n" if body else ""


def add_command(subparsers, name: str, *, help: str, description: str | None = None,
                examples: Iterable[str] = (), aliases: Iterable[str] = ()) -> argparse.ArgumentParser:
    """Add a subcommand parser with the house style (description, examples in the epilog)."""
    return subparsers.add_parser(  # parser class: the parent's (ArgumentParser above)
        name, help=help, description=description or help[:1].upper() + help[1:] + ".",
        epilog=format_examples(examples), aliases=list(aliases),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    """``--json``: print one JSON object as the last line of stdout."""
    parser.add_argument("--json", action="store_true",
                        help="machine-readable output: the last line on stdout is one JSON object")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = _number(text, float)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return v


MU_MAX = 2.0
"""Largest peak friction coefficient ``--mu`` takes: :data:`core.params.MU_MAX` (a copy: core.params
imports casadi, and the command modules are imported for ``--help``; tests/test_cli.py holds them equal)."""
MU_HELP = f"0 < mu <= {MU_MAX:g}"
"""The range of a friction option in its ``--help`` text."""


def float_in(text: str, lo: float, hi: float, *, lo_open: bool = False, unit: str = "", alternative: str = "") -> float:
    """For an argparse type: ``text`` as a finite number in [lo, hi] (``(lo, hi]`` with ``lo_open``),
    else ``ArgumentTypeError("must lie in [LO, HI] UNIT[ or be ALTERNATIVE], got 'TEXT'")``."""
    v = _number(text, float)
    if not ((v > lo if lo_open else v >= lo) and v <= hi):
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")
        raise argparse.ArgumentTypeError(f"must lie in {rng}{f' or be {alternative}' if alternative else ''}, got {text!r}")
    return v


def friction_coefficient(text: str) -> float:
    """argparse type: a peak friction coefficient, a finite number in (0, :data:`MU_MAX`] (refused
    as a usage error, like any option value out of its range: mu 3 was refused only by the
    scenario, as a failed run, exit 1, while mu 0 was a usage error, exit 2)."""
    return float_in(text, 0.0, MU_MAX, lo_open=True)


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    v = _number(text, float)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be non-negative, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer > 0."""
    v = _number(text, int)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v


def port_number(text: str) -> int:
    """argparse type: a TCP port, 0..65535 (0 = any free port)."""
    v = _number(text, int)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 0..65535, got {text!r}")
    return v


def _number(text: str, kind):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a{'n integer' if kind is int else ' number'}: {text!r}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------
def is_user_error(exc: BaseException) -> bool:
    """True for errors that mean bad input or a failed run (one line, exit 1), not a bug."""
    if isinstance(exc, (CliError, OSError)):
        return True
    if isinstance(exc, ValueError):
        mod = type(exc).__module__ or ""
        return mod.split(".")[0] in ("core", "app")
    return False


def error_message(exc: BaseException) -> str:
    """A one-line description of ``exc``."""
    if isinstance(exc, OSError) and exc.strerror:
        msg = exc.strerror
        if exc.filename is not None:
            msg += f": {exc.filename}"
        if getattr(exc, "filename2", None) is not None:
            msg += f" -> {exc.filename2}"
    else:
        msg = str(exc) or type(exc).__name__
    return " ".join(msg.split())


# ---------------------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------------------
def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy values, paths and dataclasses converted; NaN and inf become ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    tolist = getattr(obj, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return to_jsonable(tolist())
    return str(obj)


def emit_json(obj: Mapping[str, Any], stream: TextIO | None = None) -> None:
    """Print ``obj`` as one line of strict JSON (no NaN) and flush."""
    stream = stream or sys.stdout
    stream.write(json.dumps(to_jsonable(obj), sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n")
    stream.flush()


class Output:
    """Where a command's messages go, depending on ``--json``.

    ``info`` lines go to stdout, or to stderr under ``--json``; :meth:`result` ends the
    command's output with the human text or with the JSON line.
    """

    def __init__(self, args: argparse.Namespace | None = None, *, json_mode: bool | None = None):
        self.json = bool(getattr(args, "json", False)) if json_mode is None else json_mode

    def info(self, message: str) -> None:
        print(message, file=sys.stderr if self.json else sys.stdout, flush=True)

    def warn(self, message: str) -> None:
        print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)

    def result(self, fields: Mapping[str, Any], text: str | None = None) -> None:
        """Finish: ``text`` for people, or ``{"ok": true, **fields}`` as the last stdout line."""
        if self.json:
            emit_json({"ok": True, **fields})
        elif text:
            print(text, flush=True)


# ---------------------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------------------
class Progress:
    """A one-line progress bar on stderr (tqdm), drawn only when stderr is a terminal.

    Use it as a context manager; call it as ``bar(fraction, message)`` (fraction in [0, 1]),
    as ``bar(report)`` with an object that has a ``fraction`` attribute (so ``progress=bar``
    fits ``core.mintime.solve``), or ``bar.update(done, message)`` with ``done`` out of ``total``.
    When stderr is not a terminal nothing is drawn, so logs and captured output stay clean.
    """

    def __init__(self, label: str = "", total: float = 1.0, *, enabled: bool | None = None,
                 stream: TextIO | None = None, width: int = 28, min_interval_s: float = 0.1):
        from tqdm import tqdm

        stream = stream or sys.stderr
        isatty = getattr(stream, "isatty", None)
        tty = bool(isatty and isatty())
        self.enabled = tty if enabled is None else (enabled and tty)
        self.total = float(total) if total > 0 else 1.0
        self._bar = tqdm(total=self.total, desc=label, file=stream, disable=not self.enabled, ncols=width + 40,
                         mininterval=min_interval_s, miniters=0, ascii=".#", leave=True,
                         bar_format="{desc} [{bar:" + str(width) + "}] {percentage:3.0f}% {elapsed}{postfix}")

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __call__(self, fraction: Any, message: str = "") -> None:
        """``bar(0.4, "msg")``, or ``bar(report)`` with a report object that has ``fraction``
        (and optionally ``stage``/``message``), such as ``core.mintime.SolveProgress``."""
        if hasattr(fraction, "fraction"):
            report = fraction
            message = message or str(getattr(report, "stage", "") or getattr(report, "message", ""))
            fraction = report.fraction
        self.update(float(fraction) * self.total, message)

    def update(self, done: float, message: str = "") -> None:
        done = min(max(float(done), 0.0), self.total)
        if message:
            self._bar.set_postfix_str(message, refresh=False)
        self._bar.update(done - self._bar.n)

    def advance(self, n: float = 1.0, message: str = "") -> None:
        self.update(self._bar.n + n, message)

    @property
    def fraction(self) -> float:
        return self._bar.n / self.total

    def close(self) -> None:
        self._bar.close()


def progress(label: str = "", total: float = 1.0, *, enabled: bool | None = None) -> Progress:
    """A :class:`Progress` bar on stderr (a no-op unless stderr is a terminal)."""
    return Progress(label, total, enabled=enabled)
