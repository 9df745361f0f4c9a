"""The ``torquelab`` command (console script ``torquelab = app.cli:main``).

Each subcommand lives in its own module ``app/cmd_<name>.py`` exposing
``register(subparsers)`` (adds its parser, with examples in the epilog, and sets
``func=run``) and ``run(args) -> int``. Command modules import only light modules at import
time; casadi, viser and rerun are imported inside ``run()``, so ``torquelab --help`` is fast.
Shared helpers (``--json``, progress bars, argument types, errors) are in :mod:`app.cliutil`.

Exit status: 0 success, 1 a failed run (one line ``torquelab: error: ...`` on stderr),
2 a usage error, 130 / 143 stopped by SIGINT / SIGTERM (the work stops within a second, no
partial file is left; under ``--json`` the last line is ``{"ok": false, "status": "cancelled", ...}``). ``--debug`` (or ``TORQUELAB_DEBUG=1``) shows the traceback
of a failed run instead of the one-line message.
"""
from __future__ import annotations

import signal as _signal
import sys

_EARLY_SIGNALS: list[int] = []
"""SIGINT / SIGTERM received while this module and its imports load, before :func:`main` installs
its handlers (run as the program only): main() then stops at once with the usual exit status and
JSON line instead of a KeyboardInterrupt traceback."""


def _early_signal(signum, frame) -> None:
    _EARLY_SIGNALS.append(signum)


if __name__ == "__main__" or sys.argv[0].rsplit("/", 1)[-1] == "torquelab":
    for _sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(_sig, _early_signal)

import argparse  # noqa: E402
import importlib  # noqa: E402
import os  # noqa: E402
from types import ModuleType  # noqa: E402

from app import cliutil  # noqa: E402

#: The command modules, in the order ``--help`` lists them: ``app/cmd_<name>.py``.
COMMANDS = ("solve", "simulate", "record", "serve", "allocation_bench", "study", "sensitivity", "pareto")


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("torquelab")
    except Exception:  # not installed as a distribution
        return "unknown"


def load_commands() -> tuple[dict[str, ModuleType], list[str]]:
    """Import every command module; return the modules and the names of missing ones.

    A missing module (``app/cmd_<name>.py`` absent) is reported, not hidden: ``main`` warns
    on stderr and ``--help`` says so. Any other import error propagates (it is a bug).
    """
    modules: dict[str, ModuleType] = {}
    missing: list[str] = []
    for name in COMMANDS:
        modname = f"app.cmd_{name}"
        try:
            modules[name] = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            missing.append(name)
    return modules, missing


def build_parser() -> tuple[argparse.ArgumentParser, list[str]]:
    """The top-level parser with every available subcommand, and the missing command names."""
    modules, missing = load_commands()
    epilog = cliutil.format_examples([
        "torquelab solve --track hairpin --powertrain 4wim-2ws --allocation optimal",
        "torquelab record --from runs/hairpin.npz -o hairpin.rrd",
        "torquelab serve --port 8080",
        "torquelab COMMAND --help",
    ])
    if missing:
        epilog += "\nmissing command modules (a bug): " + ", ".join(f"app/cmd_{m}.py" for m in missing) + "\n"
    parser = cliutil.ArgumentParser(
        prog=cliutil.PROG,
        description="TorqueLab: minimum-time manoeuvres and control allocation for electric cars "
                    "with four in-wheel motors.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback when a command fails")
    sub = parser.add_subparsers(title="commands", dest="command", metavar="COMMAND")
    for name in COMMANDS:
        if name in modules:
            modules[name].register(sub)
    return parser, missing


def _usage_error(code, json_mode: bool, message: str | None = None) -> int:
    """The exit status of a ``SystemExit`` from argparse; under ``--json`` a usage error also
    ends stdout with ``{"ok": false, "status": "usage", "error": ...}``."""
    status = code if isinstance(code, int) else (0 if code is None else cliutil.EXIT_USAGE)
    if status == cliutil.EXIT_USAGE and json_mode:
        msg = message or cliutil.ArgumentParser.last_error or "usage error"
        try:
            cliutil.emit_json({"ok": False, "status": "usage", "error": msg})
        except OSError:  # stdout itself failed (`--json > /dev/full`): the usage message is on stderr
            pass
    return status


def _cancelled(signum: int, json_mode: bool) -> int:
    import signal

    name = signal.Signals(signum).name
    if json_mode:
        try:
            cliutil.emit_json({"ok": False, "status": "cancelled", "signal": name, "error": f"stopped by {name}"})
        except (BrokenPipeError, OSError):
            pass
    print(f"\n{cliutil.PROG}: stopped by {name}", file=sys.stderr)
    return cliutil.exit_status_for_signal(signum)


def _exit_now(status: int) -> None:
    """End the process at once with ``status``: stdout and stderr flushed, the interpreter's teardown
    skipped (freeing CasADi's expression graphs and solvers, joining library threads took 0.1-1 s,
    most of the time from a signal to the exit). Only after a signal: by then the command has
    written its last line and leaves no file behind (files are written to temporary names and
    renamed, and nothing is saved after a signal)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def main(argv: list[str] | None = None) -> int:
    """Run ``torquelab``; return the exit status.

    0 success; 1 a failed run (one line on stderr); 2 a usage error; 130 / 143 stopped by
    SIGINT / SIGTERM. Under ``--json`` the last stdout line is one JSON object in every case
    (``"ok": false`` with ``"status": "usage"`` or ``"cancelled"`` for the last two).

    Called as the program (``argv`` None: the console script, ``python -m app.cli``), a command
    stopped by a signal exits through :func:`_exit_now` right after its last line; called with an
    ``argv`` list (tests, other Python code) it always returns.
    """
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    json_mode = "--json" in argv
    cliutil.ArgumentParser.last_error = None
    installed = cliutil.install_signal_handlers()
    try:
        try:
            if _EARLY_SIGNALS:  # a signal while the program was still loading: nothing has run yet
                cliutil.SIGNALS.signum = _EARLY_SIGNALS[0]
                raise cliutil.Cancelled(_EARLY_SIGNALS[0])
            return _main(argv, json_mode)
        except cliutil.Cancelled as exc:
            signum = exc.signum
        except BaseException:
            if not (installed and cliutil.SIGNALS.signum is not None):
                raise
            signum = cliutil.SIGNALS.signum  # a solver's wrapped exception after a signal
        while True:  # a re-raise timer may fire once more before stop_handling() takes effect
            try:
                cliutil.stop_handling()
                status = _cancelled(signum, json_mode)
                if as_program and cliutil.SIGNALS.fast_exit:
                    _exit_now(status)
                return status
            except cliutil.Cancelled:
                continue
    finally:
        if installed and as_program:  # the process exits now: its status is the one reported
            cliutil.ignore_signals_until_exit()
        elif installed:
            cliutil.restore_signal_handlers()


def _main(argv: list[str], json_mode: bool) -> int:
    parser, missing = build_parser()
    for name in missing:
        print(f"{cliutil.PROG}: warning: command module app/cmd_{name}.py is missing", file=sys.stderr)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) and usage errors (2)
        return _usage_error(exc.code, json_mode)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_usage(sys.stderr)
        msg = "a command is required (see torquelab --help)"
        print(f"{cliutil.PROG}: error: {msg}", file=sys.stderr)
        return _usage_error(cliutil.EXIT_USAGE, json_mode, msg)
    json_mode = json_mode or bool(getattr(args, "json", False))
    debug = args.debug or os.environ.get("TORQUELAB_DEBUG", "") not in ("", "0")
    try:
        rc = func(args)
        return cliutil.EXIT_OK if rc is None else int(rc)
    except SystemExit as exc:  # parser.error() from a command's cross-option checks (2)
        return _usage_error(exc.code, json_mode)
    except KeyboardInterrupt:  # off the main thread, or a handler replaced by a library
        return _cancelled(2, json_mode)
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): not worth a traceback.
        try:
            sys.stdout = open(os.devnull, "w")  # silence the interpreter's flush at exit
        except OSError:
            pass
        return cliutil.EXIT_FAILURE
    except Exception as exc:  # classified below; bugs are re-raised
        if cliutil.SIGNALS.signum is not None:
            raise cliutil.Cancelled(cliutil.SIGNALS.signum) from None
        if debug or not cliutil.is_user_error(exc):
            raise
        msg = cliutil.error_message(exc)
        if getattr(args, "json", False):  # (status: "refused" for a bound no run can meet, the solver's
            # for a solve that ended without a result, else "error")
            status = getattr(exc, "status", None) if isinstance(exc, cliutil.CliError) else None
            status = status or ("refused" if type(exc).__name__ == "BoundError" else "error")
            try:
                cliutil.emit_json({"ok": False, "status": status, "error": msg})
            except OSError:  # stdout itself failed (`--json > /dev/full`): the line below says why
                pass
        print(f"{cliutil.PROG}: error: {msg}", file=sys.stderr)
        return cliutil.EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
