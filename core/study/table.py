"""The results table of a study: one CSV row per case, appended as each case finishes.

CSV (not Parquet): a row is appended with one ``write`` on a file opened ``O_APPEND`` and then
``fsync``-ed, so a crash or Ctrl-C loses no finished case and a reader sees whole rows only
(a torn last line, without its newline, is ignored and cut off on the next run); pandas reads
it with ``pandas.read_csv(DIR / "results.csv")``. Parquet files cannot be appended to row by
row (a crash would lose the open row group), so it would only be an export, and it would add
pyarrow as a dependency of the core.

A case may have more than one row while a study runs (a failed case retried with
``--retry-failed``): the last row of a case wins, and the table is rewritten atomically, one row
per case in case order, when the run ends (:func:`compact`).
"""
from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

RESULT_COLUMNS = (
    "status", "ok", "time_s", "iterations", "wall_s", "worker", "rss_mb", "scenario_hash", "trajectory",
    "warm_from", "cold_time_s", "cold_iterations", "d_time_d_mu", "d_time_d_mass_kg", "d_time_d_motor_power_max_w",
    "message",
)
"""Columns after ``case`` and the axis columns. ``time_s``: manoeuvre time (mintime) or the
simulated time (closed loop); ``warm_from``: the case whose solution was the start (empty: cold); ``cold_*``: the
cold solve of a ``check`` study; ``d_time_d_*``: IPOPT's lam_p sensitivities of the objective, s
per SI unit; ``rss_mb``: the worker process's peak resident memory after the case, MB;
``trajectory``: the result file, relative to the study directory."""

TEXT = {"status", "worker", "scenario_hash", "trajectory", "message"}
"""Columns kept as text; every other cell that reads as a number is one (axis values too)."""
INTEGER = {"case", "iterations", "cold_iterations", "warm_from"}
MAX_FIELD_CHARS = 500


class TableError(ValueError):
    """A results table that cannot be read (one line naming the file and the problem)."""


def axis_column(name: str) -> str:
    """The column of axis ``name``: the name itself, or ``axis:<name>`` where the name is a result
    column too. (A ``time_s`` axis, the time bound of minimum-energy cases, had the column of the
    time found: the header named ``time_s`` twice and each row's bound overwrote its result.)"""
    return f"axis:{name}" if name in RESULT_COLUMNS else name


def columns(axis_names: list[str]) -> list[str]:
    """The table's header: ``case``, the axes (:func:`axis_column`), then :data:`RESULT_COLUMNS`."""
    return ["case", *(axis_column(a) for a in axis_names), *RESULT_COLUMNS]


def _line(header: list[str], row: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([_cell(row.get(c)) for c in header])
    return buf.getvalue()


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    s = " ".join(str(v).split())  # one line per row, always
    return s[:MAX_FIELD_CHARS]


def _parse(col: str, text: str) -> Any:
    if text == "":
        return None
    if col == "ok":
        return text == "true"
    if col in TEXT:
        return text
    try:
        f = float(text)
    except ValueError:
        return text
    return int(f) if col in INTEGER and f.is_integer() else f


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a signal or a full disk: never leave the temporary file behind
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


class ResultsTable:
    """Append-only CSV of a study's results (see the module docstring)."""

    def __init__(self, path: str | os.PathLike, header: list[str]):
        self.path = Path(path)
        self.header = list(header)
        if self.path.exists():
            rows, hdr, torn = _read(self.path)
            if hdr != self.header:
                raise TableError(f"{self.path}: its columns ({', '.join(hdr)}) are not this study's; use a new --out")
            if torn:  # a row cut by a crash: keep the whole rows only
                _atomic_text(self.path, _render(self.header, rows))
        else:
            _atomic_text(self.path, _render(self.header, []))

    def append(self, row: dict[str, Any]) -> None:
        """Write one row (a single O_APPEND write, then fsync)."""
        data = _line(self.header, row).encode("utf-8")
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)

    def rows(self) -> list[dict[str, Any]]:
        """Every row as written (a case may appear more than once; the last one counts)."""
        return _read(self.path)[0]

    def latest(self) -> dict[int, dict[str, Any]]:
        """The last row of each case, by case index."""
        return {r["case"]: r for r in self.rows() if isinstance(r.get("case"), int)}


def _render(header: list[str], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(header)
    return buf.getvalue() + "".join(_line(header, r) for r in rows)


def _read(path: Path) -> tuple[list[dict[str, Any]], list[str], bool]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f"{path}: cannot read ({exc})") from None
    torn = bool(text) and not text.endswith("\n")
    if torn:
        text = text[: text.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise TableError(f"{path}: empty, not a results table") from None
    if not header or header[0] != "case":
        raise TableError(f"{path}: not a study results table (first column {header[:1]!r})")
    rows = []
    for n, rec in enumerate(reader, start=2):
        if len(rec) != len(header):
            raise TableError(f"{path}: line {n} has {len(rec)} fields, the header {len(header)}")
        rows.append({c: _parse(c, t) for c, t in zip(header, rec)})
    return rows, header, torn


def read_table(path: str | os.PathLike) -> tuple[list[str], list[dict[str, Any]]]:
    """(header, one row per case in case order) of a results CSV (:class:`TableError` if unreadable)."""
    rows, header, _ = _read(Path(path))
    latest = {r["case"]: r for r in rows if isinstance(r.get("case"), int)}
    return header, [latest[k] for k in sorted(latest)]


def compact(table: ResultsTable) -> None:
    """Rewrite the table atomically with one row per case, in case order."""
    _, rows = read_table(table.path)
    _atomic_text(table.path, _render(table.header, rows))
