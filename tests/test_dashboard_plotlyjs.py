"""The dashboard sends plotly.js's basic bundle (app/dashboard/plotlyjs.py): same version as the plotly
package that writes the figures, every trace the dashboard draws is of a type the bundle has, and viser
then sends no second (full) bundle."""
from __future__ import annotations

import json
import re
from pathlib import Path

import plotly
import pytest

from app import energy_plots, plots
from app.dashboard import plotlyjs
from core.trajectory import Trajectory

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "assets" / "examples").glob("hairpin-*.npz"))


def test_bundle_version_matches_the_plotly_package():
    """The shipped bundle is the plotly.js line (major.minor) of the installed plotly package's own
    bundle, the one whose figure JSON the package writes; pyproject.toml's plotly range keeps a
    fresh install on it (plotly 7.3 carries plotly.js 4.4, the bundle is 4.1.1)."""
    full = (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_text(encoding="utf-8")
    basic = plotlyjs.basic_bundle()
    assert "basic" in basic[:200]
    ours, theirs = plotlyjs.bundle_version(basic), plotlyjs.bundle_version(full[:400])
    assert ours is not None and theirs is not None
    assert ours.split(".")[:2] == theirs.split(".")[:2], (ours, theirs)
    assert len(basic) < len(full) / 3  # the point of it


def _trace_types(fig) -> set[str]:
    return {t.get("type", "scatter") for t in json.loads(fig.to_json())["data"]}


def test_every_dashboard_figure_uses_basic_trace_types():
    runs = [Trajectory.load(p) for p in EXAMPLES]
    assert len(runs) == 2
    types: set[str] = set()
    for x in ("s", "t"):
        for fig in plots.dashboard_figures(runs[0], runs[1:], x=x).values():
            types |= _trace_types(fig)
        for f in (energy_plots.energy_figure, energy_plots.battery_power_figure, energy_plots.energy_split_figure):
            types |= _trace_types(f(runs, x=x))
    types |= _trace_types(plots.follow_figure(runs[0])) if "follow" in runs[0].stats.extra else set()
    pts = [{"key": "a", "config": "4wim-2ws · optimal", "time_s": 9.1, "energy_kwh": 0.1, "ok": True},
           {"key": "b", "config": "4wim-2ws · optimal", "time_s": 9.3, "energy_kwh": 0.08, "ok": True, "min_energy": True}]
    types |= _trace_types(energy_plots.family_front_figure(pts, current="a"))
    assert types and types <= plotlyjs.BASIC_TRACE_TYPES, types - plotlyjs.BASIC_TRACE_TYPES
    # and no module of the app constructs another trace class by name
    for src in (ROOT / "app").rglob("*.py"):
        for cls in re.findall(r"\bgo\.([A-Z]\w+)\(", src.read_text()):
            assert cls in {"Figure", "Layout", "Scatter", "Bar", "Pie"}, f"{src.name}: go.{cls}"


class _Recorder:
    def __init__(self) -> None:
        self.sources: list[str] = []

    def queue_message(self, msg) -> None:
        if type(msg).__name__ == "RunJavascriptMessage":
            self.sources.append(msg.source)


def test_viser_sends_no_full_bundle_after_the_basic_one(monkeypatch):
    import plotly.graph_objects as go
    import viser

    from tests.helpers import free_port

    monkeypatch.delenv(plotlyjs.ENV, raising=False)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        gui = server.gui
        rec = _Recorder()
        real = gui._websock_interface.queue_message

        def spy(msg):
            rec.queue_message(msg)
            real(msg)

        monkeypatch.setattr(gui._websock_interface, "queue_message", spy)

        class Client:  # what send_plotly_js uses of a ClientHandle: its gui
            pass

        c = Client()
        c.gui = gui
        assert plotlyjs.send_plotly_js(c) == "basic"
        assert plotlyjs.send_plotly_js(c) == "basic"  # once per client
        gui.add_plotly(go.Figure(go.Scatter(x=[0, 1], y=[1, 0])))
        bundles = [s for s in rec.sources if "plotly.js" in s[:300]]
        assert len(bundles) == 1 and "basic" in bundles[0][:200]
    finally:
        server.stop()


def test_bundle_choice_from_the_environment(monkeypatch):
    monkeypatch.setenv(plotlyjs.ENV, "full")

    class Gui:
        _setup_plotly_js = False

    class C:
        gui = Gui()

    assert plotlyjs.send_plotly_js(C()) == "full" and C.gui._setup_plotly_js is False
    monkeypatch.setenv(plotlyjs.ENV, "tiny")
    with pytest.raises(plotlyjs.PlotlyBundleError, match="TORQUELAB_PLOTLY_BUNDLE='tiny'"):
        plotlyjs.bundle_choice()


def test_a_missing_bundle_is_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setattr(plotlyjs, "BUNDLE_PATH", tmp_path / "none.js")
    plotlyjs.basic_bundle.cache_clear()
    try:
        with pytest.raises(plotlyjs.PlotlyBundleError, match="cannot be read"):
            plotlyjs.basic_bundle()
    finally:
        plotlyjs.basic_bundle.cache_clear()
