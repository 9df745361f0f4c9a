"""The HTML report of a finished study directory (plotly, self-contained: plotly.js is inlined).

Manoeuvre time against each numeric axis, one line per combination of the other axes' values
(and, when the study has cases with the energy model, the battery energy they used the same way);
a ranking of the solved cases (with their energy columns then); the cases that did not solve,
listed with their status (never plotted or ranked as results).
"""
from __future__ import annotations

import html
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.study.run import STUDY_NAME, TABLE_NAME
from core.study.table import ENERGY_COLUMNS, RESULT_COLUMNS, read_table
from core.trajectory import TEMP_NAME_CHARS
from core.validation import is_number


def load_results(directory: str | os.PathLike) -> tuple[dict[str, Any], list[str], list[dict[str, Any]]]:
    """(study description, axis names, one row per case) of a study directory."""
    d = Path(directory)
    header, rows = read_table(d / TABLE_NAME)
    try:
        meta = json.loads((d / STUDY_NAME).read_text(encoding="utf-8")).get("study", {})
        if not isinstance(meta, dict):
            meta = {}
    except (OSError, ValueError, RecursionError, AttributeError):  # not JSON, not an object, 4300+ digits
        meta = {}
    axes = [c for c in header[1:] if c not in RESULT_COLUMNS]
    return meta, axes, rows


def _is_num(v: Any) -> bool:
    return is_number(v)  # finite: a NaN time ranked first (sorting by it), an infinite one last


def numeric_axes(axes: list[str], rows: list[dict]) -> list[str]:
    """Axes whose every value is a number."""
    return [a for a in axes if rows and all(_is_num(r.get(a)) for r in rows)]


def has_energy(rows: list[dict]) -> bool:
    """Whether any solved case has its energy (a case with the energy model, or a closed loop on a
    vehicle with ``[energy]``)."""
    return any(r.get("ok") and _is_num(r.get("energy_kwh")) for r in rows)


def minimises_energy(row: dict, meta: dict | None = None) -> bool:
    """Whether a case minimised the battery energy (a time bound: an ``axis:time_s`` value, or a
    ``time_s`` in the study's base) rather than the time."""
    if "axis:time_s" in row:
        return _is_num(row.get("axis:time_s"))
    return _is_num(((meta or {}).get("base") or {}).get("time_s"))


def ranking(axes: list[str], rows: list[dict], meta: dict | None = None) -> list[dict]:
    """Solved cases by what each minimised: the minimum-time cases fastest first, with the gap to
    the fastest (``gap_s``), then the minimum-energy cases (a time bound: their time is the bound)
    least energy first, with the gap to the least (``gap_kwh``); ``objective`` says which. With
    the energy columns (:data:`core.study.table.ENERGY_COLUMNS`, None for a case without the
    energy model). ``meta``: the study's description (:func:`load_results`; its base may hold the
    time bound)."""
    ok = [r for r in rows if r.get("ok")]
    t_rows = sorted((r for r in ok if not minimises_energy(r, meta) and _is_num(r.get("time_s"))),
                    key=lambda r: r["time_s"])
    e_rows = sorted((r for r in ok if minimises_energy(r, meta) and _is_num(r.get("energy_kwh"))),
                    key=lambda r: r["energy_kwh"])
    out = []
    for kind, group, col in (("time", t_rows, "time_s"), ("energy", e_rows, "energy_kwh")):
        best = group[0][col] if group else 0.0
        out += [{"rank": i + 1, "objective": kind, "case": r["case"], **{a: r.get(a) for a in axes},
                 "time_s": r["time_s"], "gap_s": r["time_s"] - best if kind == "time" else None,
                 "gap_kwh": r["energy_kwh"] - best if kind == "energy" else None,
                 **{c: r.get(c) for c in ENERGY_COLUMNS}} for i, r in enumerate(group)]
    return out


@dataclass(frozen=True)
class Quantity:
    """A result column of the study table in words and units, as the study figures show it (this
    report's and the dashboard's Study tab, :func:`app.study_plots.sweep_figure`)."""

    column: str
    """The results-table column (:data:`core.study.table.RESULT_COLUMNS`)."""
    title: str
    """What a figure of it is called (``manoeuvre time``)."""
    axis: str
    """Its axis in words, without the unit (``time``)."""
    unit: str
    """Its unit (``s``, ``kWh``)."""
    short: str
    """One word for it in hover text (``time``)."""
    digits: int
    """Decimals shown."""

    @property
    def y_title(self) -> str:
        """The report's axis title (``time, s``)."""
        return f"{self.axis}, {self.unit}"

    @property
    def hover(self) -> str:
        """The plotly hover line of a point's y value (``time %{y:.3f} s``)."""
        return f"{self.short} %{{y:.{self.digits}f}} {self.unit}"

    def text(self, value: float) -> str:
        """A value with its unit (``0.1200 kWh``)."""
        return f"{float(value):.{self.digits}f} {self.unit}"


QUANTITIES = {q.column: q for q in (
    Quantity("time_s", "manoeuvre time", "time", "s", "time", 3),
    Quantity("energy_kwh", "battery energy", "net battery energy", "kWh", "energy", 4),
    Quantity("regen_kwh", "regenerated energy", "regenerated energy", "kWh", "regen", 4),
    Quantity("losses_kwh", "motor and inverter losses", "losses", "kWh", "losses", 4),
)}
"""The result columns the study figures and the dashboard's case list show (the report plots
``time_s`` and, with :func:`has_energy`, ``energy_kwh``)."""


AXIS_WORDS = {"axis:energy_kwh": ("energy budget", "kWh"), "axis:time_s": ("time bound", "s")}
"""Words and unit of an axis named like a result column (:func:`core.study.table.axis_column`):
the figures name it so, not by its column name (the dashboard's Study tab says the same,
``app.dashboard.tabs.study.RESULT_AXES``)."""


def axis_words(axis: str) -> tuple[str, str]:
    """(words, unit) of a study axis on a figure: a result-named axis in words, any other by its name."""
    return AXIS_WORDS.get(axis, (axis, ""))


def figures(axes: list[str], rows: list[dict]) -> list:
    """One plotly figure per numeric axis (or one bar chart when there is none) of the manoeuvre
    time, then as many of the battery energy when the study has it (:func:`has_energy`)."""
    figs = _figures(axes, rows, "time_s")
    if has_energy(rows):
        figs += _figures(axes, rows, "energy_kwh")
    return figs


def _figures(axes: list[str], rows: list[dict], col: str) -> list:
    """The figures of result column ``col`` (a key of :data:`QUANTITIES`) of the solved cases that have it."""
    import plotly.graph_objects as go

    q = QUANTITIES[col]
    what, y_title, hover = q.title, q.y_title, q.hover
    ok = [r for r in rows if r.get("ok") and _is_num(r.get(col))]
    figs = []
    num = numeric_axes(axes, rows)
    for ax in num:
        words, unit = axis_words(ax)
        x_title = f"{words}, {unit}" if unit else words
        others = [a for a in axes if a != ax]
        groups: dict[tuple, list[dict]] = {}
        for r in ok:
            groups.setdefault(tuple(r.get(a) for a in others), []).append(r)
        fig = go.Figure()
        for key, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
            rs = sorted(rs, key=lambda r: r[ax])
            name = ", ".join(f"{axis_words(a)[0]}={v}" for a, v in zip(others, key)) or what
            fig.add_trace(go.Scatter(x=[r[ax] for r in rs], y=[r[col] for r in rs], mode="lines+markers", name=name,
                                     customdata=[r["case"] for r in rs],
                                     hovertemplate=f"{html.escape(words)} %{{x}} {unit}<br>{hover}<br>case %{{customdata}}"
                                                   f"<extra>{html.escape(name)}</extra>"))
        fig.update_layout(title=f"{what} against {words}", xaxis_title=x_title, yaxis_title=y_title, height=420,
                          margin=dict(l=60, r=20, t=50, b=50))
        figs.append(fig)
    if not num and ok:
        labels = [", ".join(str(r.get(a)) for a in axes) for r in ok]
        fig = go.Figure(go.Bar(x=labels, y=[r[col] for r in ok]))
        fig.update_layout(title=f"{what} per case", yaxis_title=y_title, height=420)
        figs.append(fig)
    return figs


def _table_html(cols: list[str], rows: list[dict]) -> str:
    def cell(v):
        if isinstance(v, float):
            return f"{v:.4f}"
        return html.escape("" if v is None else str(v))

    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{cell(r.get(c))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def write_report(directory: str | os.PathLike, path: str | os.PathLike | None = None, *,
                 plotlyjs: str = "inline") -> Path:
    """Write ``report.html`` (or ``path``) for a study directory; returns the path (written atomically).

    ``plotlyjs="inline"`` embeds plotly.js (a self-contained file of about 5 MB); ``"cdn"`` loads it
    from the plotly CDN (small files, for the bundled reports in ``docs/studies/``).
    """
    if plotlyjs not in ("inline", "cdn"):
        raise ValueError(f"plotlyjs must be 'inline' or 'cdn', got {plotlyjs!r}")
    d = Path(directory)
    meta, axes, rows = load_results(d)
    out = Path(path) if path is not None else d / "report.html"
    figs = figures(axes, rows)
    parts = []
    for i, f in enumerate(figs):
        parts.append(f.to_html(full_html=False, include_plotlyjs=(i == 0) and (True if plotlyjs == "inline" else "cdn"), config={"displaylogo": False}))
    rank = ranking(axes, rows, meta)
    by_energy = any(r["objective"] == "energy" for r in rank)
    bad = [r for r in rows if not r.get("ok")]
    title = html.escape(str(meta.get("name", d.name)))
    n_ok = sum(1 for r in rows if r.get("ok"))
    doc = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>Study {title}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1100px}} table{{border-collapse:collapse;font-size:13px}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}} th{{background:#eee}}</style></head>
<body><h1>Study {title}</h1>
<p>{html.escape(str(meta.get("description", "")))}</p>
<p>{len(rows)} cases: {n_ok} solved, {len(bad)} not solved (not plotted, not ranked). Axes: {html.escape(", ".join(axes))}.</p>
{"".join(parts)}
<h2>Ranking (solved cases{": minimum-time cases by time, then minimum-energy cases (a time bound) by energy" if by_energy else ""})</h2>
{_table_html(["rank", *(["objective"] if by_energy else []), "case", *axes, "time_s", "gap_s", *(["gap_kwh"] if by_energy else []),
              *(ENERGY_COLUMNS if has_energy(rows) else ())], rank)}
<h2>Cases that did not solve</h2>
{_table_html(["case", *axes, "status", "message"], bad) if bad else "<p>none</p>"}
</body></html>
"""
    tmp = out.with_name(f".{out.name[:TEMP_NAME_CHARS]}.{os.getpid()}.tmp")
    tmp.write_text(doc, encoding="utf-8")
    os.replace(tmp, out)
    return out
