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

ENERGY_COLUMNS = ("energy_kwh", "regen_kwh", "losses_kwh")
"""The energy result columns, the keys of ``Trajectory.stats.extra`` that ``torquelab solve --json``
reports too (``core.mintime.output``, ``core.energy.trajectory_energy``)."""

RESULT_COLUMNS = (
    "status", "ok", "time_s", "iterations", *ENERGY_COLUMNS, "wall_s", "worker", "rss_mb", "scenario_hash",
    "trajectory", "warm_from", "cold_time_s", "cold_iterations", "d_time_d_mu", "d_time_d_mass_kg",
    "d_time_d_motor_power_max_w", "message",
)
"""Columns after ``case`` and the axis columns. ``time_s``: manoeuvre time (mintime) or the
simulated time (closed loop); ``energy_kwh``: net energy from the battery over the manoeuvre (a
lap), kWh; ``regen_kwh``: mechanical energy the motors regenerated, kWh; ``losses_kwh``: motor
and inverter losses, kWh (the three empty for a case without the energy model, a closed loop on a vehicle
without ``[energy]``, and a case that did not solve or complete); ``warm_from``: the case whose
solution was the start (empty: cold); ``cold_*``: the cold solve of a ``check`` study;
``d_time_d_*``: IPOPT's lam_p sensitivities of the objective, s per SI unit; ``rss_mb``: the
worker process's peak resident memory after the case, MB; ``trajectory``: the result file,
relative to the study directory."""

LEGACY_RESULT_COLUMNS = tuple(c for c in RESULT_COLUMNS if c not in ENERGY_COLUMNS)
"""The result columns of the tables written before :data:`ENERGY_COLUMNS` existed. Such a table is
read as one of today's columns (:func:`read_table`; its energy cells empty, an ``energy_kwh`` axis
column, then named ``energy_kwh``, as ``axis:energy_kwh``) and rewritten so when a study resumes in
its directory (:class:`ResultsTable`): the resumed cases get their energy cells."""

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


def _upgrade(header: list[str], rows: list[dict[str, Any]]) -> tuple[list[str], list[dict[str, Any]]] | None:
    """Today's header and rows of a table with :data:`LEGACY_RESULT_COLUMNS` (None for any other header).

    Its axis columns are renamed by :func:`axis_column` (``energy_kwh``, an energy budget's axis,
    becomes ``axis:energy_kwh``); the energy cells are empty.
    """
    n = len(LEGACY_RESULT_COLUMNS)
    if len(header) <= n or tuple(header[-n:]) != LEGACY_RESULT_COLUMNS:
        return None
    old_axes = header[1:-n]
    names = [c.removeprefix("axis:") for c in old_axes]
    rename = {old: axis_column(a) for old, a in zip(old_axes, names)}
    header = columns(names)
    renamed = ({rename.get(c, c): v for c, v in r.items()} for r in rows)
    return header, [{c: r.get(c) for c in header} for r in renamed]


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
            rows, hdr, rewrite = _read(self.path)
            if hdr != self.header:
                raise TableError(f"{self.path}: its columns ({', '.join(hdr)}) are not this study's; use a new --out")
            if rewrite:  # a row cut by a crash (keep the whole rows only), or the columns of an earlier version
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
    """(rows, header, whether the file needs rewriting: a torn last row or :data:`LEGACY_RESULT_COLUMNS`);
    the rows and header as of today's columns (:func:`_upgrade`)."""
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
    except csv.Error as exc:  # a field over csv's 131072 characters, a NUL
        raise TableError(f"{path}: not a study results table ({exc})") from None
    if not header or header[0] != "case":
        raise TableError(f"{path}: not a study results table (first column {header[:1]!r})")
    rows = []
    try:
        for n, rec in enumerate(reader, start=2):
            if len(rec) != len(header):
                raise TableError(f"{path}: line {n} has {len(rec)} fields, the header {len(header)}")
            rows.append({c: _parse(c, t) for c, t in zip(header, rec)})
    except csv.Error as exc:
        raise TableError(f"{path}: line {reader.line_num}: {exc}") from None
    upgraded = _upgrade(header, rows)
    if upgraded is not None:
        header, rows = upgraded
    return rows, header, torn or upgraded is not None


def read_table(path: str | os.PathLike) -> tuple[list[str], list[dict[str, Any]]]:
    """(header, one row per case in case order) of a results CSV (:class:`TableError` if unreadable);
    a table of an earlier version as one of today's columns (:data:`LEGACY_RESULT_COLUMNS`)."""
    rows, header, _ = _read(Path(path))
    latest = {r["case"]: r for r in rows if isinstance(r.get("case"), int)}
    return header, [latest[k] for k in sorted(latest)]


def compact(table: ResultsTable) -> None:
    """Rewrite the table atomically with one row per case, in case order."""
    _, rows = read_table(table.path)
    _atomic_text(table.path, _render(table.header, rows))
