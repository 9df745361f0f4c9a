"""Figure construction: the right traces, axes and data, and the overlay of two runs."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import circle_run

from app import plots


@pytest.fixture(scope="module")
def runs():
    return circle_run(speed_mps=12.0, label="A"), circle_run(speed_mps=15.0, radius_m=40.0, label="B")


def _by_run(fig, k):
    return [t for t in fig.data if (t.meta or {}).get("run") == k]


def test_speed_figure_data_and_axes(runs):
    a, _ = runs
    fig = plots.speed_figure(a)
    assert len(fig.data) == 1
    np.testing.assert_allclose(fig.data[0].x, a["s_m"])
    np.testing.assert_allclose(fig.data[0].y, 3.6 * a["speed_mps"])
    assert "distance" in fig.layout.xaxis.title.text
    assert "km/h" in fig.layout.yaxis.title.text
    assert f"{a.duration_s:.2f} s" in fig.data[0].name


def test_overlay_gives_every_run_its_own_colour_and_legend_entry(runs):
    a, b = runs
    c, d = circle_run(speed_mps=13.0, label="C"), circle_run(speed_mps=14.0, label="D")
    for panel in plots.PANEL_LIST:
        name, fn = panel.name, panel.build
        if not panel.applies([a, b, c, d]):  # the energy panels (tests/test_energy_dashboard.py)
            continue
        one = fn([a])
        four = fn([a, b, c, d])
        aux = ("envelope", "legend", "start", "delta_t") + (("gamma0", "gamma1", "gamma2") if name == "shares" else ())
        n1 = len([t for t in one.data if (t.meta or {}).get("quantity") not in aux])
        n4 = len([t for t in four.data if (t.meta or {}).get("quantity") not in aux])
        assert n4 == 4 * n1, name
        for k in range(4):
            mine = [t for t in _by_run(four, k) if t.meta.get("quantity") not in aux]
            if name == "delta_t":
                continue
            assert mine and all(t.line.color == plots.RUN_COLORS[k] for t in mine), name
        # every run is named in the legend (by its own traces or a legend entry)
        if name != "map":
            names = " ".join(str(t.name) for t in four.data if t.showlegend is not False)
            assert all(n in names for n in "ABCD"), (name, names)
        # the cursor kind is declared for the dashboard
        assert four.layout.meta["cursor"] in ("x", "xy"), name
    # a fifth run is not drawn (a reference and three compared runs)
    five = plots.speed_figure([a, b, c, d, circle_run(label="E")])
    assert len(five.data) == 4


def test_time_axis_choice(runs):
    a, _ = runs
    for name in ("speed", "torque", "friction_use", "shares", "steering"):
        fig = plots.FIGURES[name](a, x="t")
        np.testing.assert_allclose(fig.data[0].x, a["t_s"])
        assert "time" in fig.layout.xaxis.title.text
    with pytest.raises(ValueError, match="x axis"):
        plots.speed_figure(a, x="q")


def test_time_difference_of_two_constant_speeds_is_linear_in_distance():
    """On the same circle at 12 and 15 m/s: dt(s) = s (1/15 - 1/12), negative (B is quicker)."""
    a, b = circle_run(speed_mps=12.0, label="A"), circle_run(speed_mps=15.0, label="B")
    fig = plots.delta_t_figure([a, b])
    (tr,) = [t for t in fig.data if t.meta["quantity"] == "delta_t"]
    s = np.asarray(tr.x)
    np.testing.assert_allclose(tr.y, s * (1 / 15.0 - 1 / 12.0), atol=1e-6)
    assert s.max() <= b["s_m"][-1] + 1e-9  # only where both runs have data


def test_a_run_that_spun_is_marked_and_not_compared_as_a_time():
    from dataclasses import replace

    from app.outcome import outcome_of

    a = circle_run(speed_mps=12.0, label="A")
    b = circle_run(speed_mps=15.0, label="B")
    b = replace(b, stats=replace(b.stats, extra={"outcome": "spun"}, message="spun: heading +91 deg off"))
    assert outcome_of(b).kind == "spun" and not outcome_of(b).completed
    assert outcome_of(b).where_s_m == pytest.approx(float(b["s_m"][-1]))
    fig = plots.delta_t_figure([a, b])
    assert not [t for t in fig.data if t.meta["quantity"] == "delta_t"]
    assert "not compared" in fig.layout.annotations[0].text
    spd = plots.speed_figure([a, b])
    marks = [sh for sh in spd.layout.shapes if sh.label and sh.label.text == "spun"]
    assert len(marks) == 1 and marks[0].x0 == pytest.approx(float(b["s_m"][-1]))
    assert "spun" in spd.data[1].name and f"{b.duration_s:.2f} s" not in spd.data[1].name


def test_torque_shares_are_bounded_and_undefined_without_torque():
    t = np.array([[100.0, 300.0, 100.0, 100.0],   # front 4/6, front left 1/4, rear left 1/2
                  [-50.0, 150.0, 0.0, 0.0],       # mixed signs: shares of |T|, rear undefined
                  [0.0, 0.0, 0.0, 0.0]])          # coasting: all undefined
    sh = plots.torque_shares(t)
    np.testing.assert_allclose(sh["front"][:2], [4 / 6, 1.0])
    np.testing.assert_allclose(sh["front_left"][:2], [0.25, 0.25])
    assert sh["rear_left"][0] == pytest.approx(0.5) and np.isnan(sh["rear_left"][1])
    assert all(np.isnan(v[2]) for v in sh.values())
    assert all(np.nanmin(v) >= 0 and np.nanmax(v) <= 1 for v in sh.values())


def test_speed_axis_spans_at_least_ten_kmh():
    r = circle_run(speed_mps=27.78)
    lo, hi = plots.speed_figure(r).layout.yaxis.range
    assert hi - lo == pytest.approx(10.0)


def test_per_wheel_figures_have_four_wheels(runs):
    a, _ = runs
    for fn, field, scale in ((plots.torque_figure, "torque_nm", 1.0),
                             (plots.friction_use_figure, "friction_use", 1.0),
                             (plots.steering_figure, "steer_rad", 180 / np.pi)):
        fig = fn(a)
        assert [t.meta["wheel"] for t in fig.data] == [0, 1, 2, 3]
        assert all(t.line.color == plots.WHEEL_COLORS[i] for i, t in enumerate(fig.data))
        assert not [t for t in fig.data if t.meta["quantity"] == "legend"]  # one run: no style entries
        for i, t in enumerate(fig.data):
            np.testing.assert_allclose(t.y, scale * a[field][:, i])
            assert t.name.startswith(plots.WHEEL_LABELS[i])


def test_gg_envelope_is_the_friction_circle(runs):
    a, b = runs
    fig = plots.gg_figure([a, b], mu=[1.0, 0.6])
    env = [t for t in fig.data if t.meta["quantity"] == "envelope"]
    assert sorted(round(t.meta["mu"], 3) for t in env) == [0.6, 1.0]
    for t in env:
        np.testing.assert_allclose(np.hypot(t.x, t.y), t.meta["mu"], rtol=1e-12)
    gg = [t for t in fig.data if t.meta["quantity"] == "gg"]
    # steady cornering: a_x = 0, a_y = v^2/R, in g
    np.testing.assert_allclose(gg[0].x, 12.0 ** 2 / 30.0 / 9.81)
    np.testing.assert_allclose(gg[0].y, 0.0, atol=1e-12)
    assert fig.layout.yaxis.scaleanchor == "x"


def test_gg_estimates_mu_from_the_samples():
    r = circle_run(mu=0.7)
    fig = plots.gg_figure(r)
    env = [t for t in fig.data if t.meta["quantity"] == "envelope"]
    assert len(env) == 1
    r2 = circle_run(mu=0.7)
    object.__setattr__(r2, "scenario", {})  # no scenario: mu from eta^2 and the forces
    env2 = [t for t in plots.gg_figure(r2).data if t.meta["quantity"] == "envelope"]
    assert env2[0].meta["mu"] == pytest.approx(0.7, rel=1e-9)


def test_gamma_figure(runs):
    a, _ = runs
    fig = plots.gamma_figure(a)
    assert [t.meta["quantity"] for t in fig.data] == ["gamma0", "gamma1", "gamma2"]
    sh = plots.shares_figure(a)
    assert [t.meta["quantity"] for t in sh.data][:3] == ["share_front", "share_front_left", "share_rear_left"]
    assert tuple(sh.layout.yaxis.range) == (-0.05, 1.05)
    # steady left turn: the right (outer) wheels carry more load, so gamma1, gamma2 > 0.5 (eq 25b)
    assert np.all(np.asarray(fig.data[1].y) > 0.5) and np.all(np.asarray(fig.data[2].y) > 0.5)


def test_dashboard_figures_and_html(runs, tmp_path):
    a, b = runs
    figs = plots.dashboard_figures(a, b)
    assert list(figs) == list(plots.PANELS)
    out = plots.write_html([a, b], tmp_path / "run.html")
    text = out.read_text()
    assert text.count("plotly-graph-div") >= sum(p.applies([a, b]) for p in plots.PANEL_LIST)
    with pytest.raises(ValueError):
        plots.write_html([], tmp_path / "x.html")


def test_speed_axis_autoranges_after_a_constant_run():
    """A varying run says autorange outright: plotly.js keeps the previous figure's explicit range
    (a constant run's 10 km/h window) when the next figure in the same plot gives none."""
    const = plots.speed_figure(circle_run(speed_mps=27.78)).layout.yaxis
    assert const.autorange is False and const.range is not None
    a, b = circle_run(speed_mps=12.0), circle_run(speed_mps=20.0)
    varying = plots.speed_figure([a, b]).layout.yaxis
    assert varying.autorange is True and varying.range is None


def test_time_difference_reaches_the_end_both_runs_cover():
    """A compared run that ends between two of the reference's nodes (a closed-loop run a few
    metres short): the difference is drawn up to its end, where it is t_B(s_end) - t_A(s_end)."""
    a = circle_run(speed_mps=12.0, n=150, label="A")
    b = circle_run(speed_mps=15.0, n=97, arc_rad=0.973 * np.pi, label="B")
    s_end = float(b["s_m"][-1])
    assert not np.any(np.isclose(a["s_m"], s_end))  # between two of A's nodes
    for x in ("s", "t"):
        fig = plots.delta_t_figure([a, b], x=x)
        (tr,) = [t for t in fig.data if t.meta["quantity"] == "delta_t"]
        assert tr.y[-1] == pytest.approx(s_end * (1 / 15.0 - 1 / 12.0), abs=1e-6)
        assert tr.x[-1] == pytest.approx(s_end if x == "s" else s_end / 12.0, rel=1e-6)


def test_marks_in_the_time_difference_plot_have_their_runs_colours():
    """The reference is run 0: a compared run's outcome mark has that run's colour, not its neighbour's."""
    from dataclasses import replace

    a, b = circle_run(speed_mps=12.0, label="A"), circle_run(speed_mps=13.0, label="B")
    c = circle_run(speed_mps=15.0, label="C")
    c = replace(c, stats=replace(c.stats, extra={"outcome": "spun"}, message="spun"))
    for fig in (plots.delta_t_figure([a, b, c]), plots.speed_figure([a, b, c])):
        (mark,) = [sh for sh in fig.layout.shapes if sh.label and sh.label.text == "spun"]
        assert mark.line.color == plots.RUN_COLORS[2]


def test_an_outcome_already_in_a_runs_name_is_not_repeated():
    from dataclasses import replace

    a = circle_run(speed_mps=12.0, label="A")
    b = circle_run(speed_mps=15.0, label="B")
    b = replace(b, stats=replace(b.stats, extra={"outcome": "spun"}, message="spun"))
    spd = plots.speed_figure([a, b], names=["#1 optimal", "#2 online causal (spun)"])
    assert spd.data[1].name == "#2 online causal (spun)"
    assert plots.speed_figure([a, b], names=["#1 optimal", "#2 online causal"]).data[1].name == "#2 online causal (spun)"
    note = plots.delta_t_figure([b, a], names=["#2 online causal (spun)", "#1 optimal"]).layout.annotations[0].text
    assert note.count("spun") == 1


def test_line_styles_have_a_legend_of_their_own_with_several_runs(runs):
    """With several runs the wheels' line styles sit in a second legend at the right (the runs'
    colours stay under the plot): in one legend the styles scrolled out of sight."""
    a, b = runs
    for fig in (plots.torque_figure([a, b]), plots.friction_use_figure([a, b])):
        key = [t for t in fig.data if t.legend == "legend2"]
        assert [t.name for t in key] == list(plots.WHEEL_LABELS)
        assert all(t.line.dash == d for t, d in zip(key, plots.WHEEL_DASHES))
        assert fig.layout.legend2.x == 1.0 and fig.layout.margin.r >= plots.STYLE_LEGEND_MARGIN_PX
    one = plots.torque_figure(a)
    assert not [t for t in one.data if t.legend == "legend2"] and one.layout.margin.r < plots.STYLE_LEGEND_MARGIN_PX


def test_legends_stay_in_the_figure_whatever_its_height_and_run_count(runs):
    """The runs' legend sits at the foot of the figure with its entries side by side (at y = -0.3 of
    the plot area it fell out of the gg diagram's taller figure, and plotly's grouped order stacked
    the entries one per row, so a third and fourth run were cut off in the per-wheel plots); in the
    torque shares the line styles and the raw gammas are in the key at the right, the gammas in
    colours no run has (raw γ1 and γ2 were drawn dotted in runs #1 and #2's colours, as their rear
    left shares)."""
    a, b = runs
    c, d = circle_run(speed_mps=13.0, label="C"), circle_run(speed_mps=14.0, label="D")
    for panel in ("speed", "delta_t", "gg", "torque", "friction_use", "shares", "steering"):
        lg = plots.FIGURES[panel]([a, b, c, d]).layout.legend
        assert (lg.yref, lg.y, lg.yanchor, lg.traceorder) == ("container", 0.0, "bottom", "normal"), panel
    sh = plots.shares_figure([a, b, c, d])
    main = [t.name for t in sh.data if t.legend in (None, "legend") and t.showlegend is not False]
    assert main == ["A", "B", "C", "D"]
    key = [t for t in sh.data if t.legend == "legend2"]
    assert [t.name for t in key] == ["front share", "left share, front", "left share, rear",
                                     "raw γ0 (eq 22)", "raw γ1 (eq 22)", "raw γ2 (eq 22)"]
    assert not {t.line.color for t in key if t.meta["quantity"].startswith("gamma")} & set(plots.RUN_COLORS)
    assert sh.layout.margin.r >= plots.STYLE_LEGEND_MARGIN_PX and sh.layout.margin.t == 44


def test_every_plot_has_the_same_tool_bar_without_the_select_buttons(runs):
    """The title rule below holds for a tool bar of the line plots' width. plotly adds box and lasso
    select to the bar of a plot with selectable traces (bars, markers): the bar of "Energy per wheel
    over the run" grew about 48 px and reached its title (1 px between them at 450 px; the line
    plots: 23 px and more). Nothing reads a selection and a drag is the playback seek, so every
    figure, the per-wheel energy bars included, drops both buttons (measured in a browser:
    tests/test_energy_dashboard.py)."""
    from app import energy_plots, study_plots

    a, b = runs
    figs = [p.build([a, b]) for p in plots.PANEL_LIST if p.applies([a, b])]
    figs += [energy_plots.energy_split_figure([a]), energy_plots.family_front_figure([]),
             energy_plots.pareto_figure([])]
    # the Study tab's figures (built without the builder, they kept both select buttons: the sweep's
    # markers are selectable traces)
    rows = [{"case": 0, "mu": 0.6, "ok": True, "status": "solved", "time_s": 11.1, "energy_kwh": 0.2},
            {"case": 1, "mu": 0.4, "ok": False, "status": "infeasible", "time_s": None},
            {"case": 2, "mu": 1.0, "ok": True, "status": "solved", "time_s": 8.7}]
    s = np.linspace(0.0, 100.0, 11)
    figs += [study_plots.sweep_figure(rows, "mu", label="Friction μ", pending=[1.2]),
             study_plots.sweep_figure(rows, "mu", label="Friction μ", column="energy_kwh"),
             study_plots.sensitivity_figure(s, np.full(11, 0.05), np.full(11, -0.01), title="hairpin"),
             study_plots.sensitivity_figure(s, np.full(11, 0.05), np.full(11, -0.01))]
    assert len(figs) >= 14
    for fig in figs:
        assert set(fig.layout.modebar.remove) == {"select2d", "lasso2d"}, fig.layout.title.text
        assert fig.layout.dragmode is False
        assert fig.layout.margin.autoexpand is False  # the builder's fixed margins (no auto-margin redraws)


def test_titles_leave_room_for_the_plot_tool_bar(runs):
    """A title ran under the plot's tool bar (always shown, about 216 px at the right of a 450 px
    plot): "Time difference against the reference (positive: slower)" lost its sign convention under
    it; the sign is in the axis title now. 34 characters at 13 px fit left of the bar."""
    a, b = runs
    for panel in plots.PANEL_LIST:
        fig = panel.build([a, b, circle_run(speed_mps=13.0, label="C"), circle_run(speed_mps=14.0, label="D")])
        assert len(fig.layout.title.text) <= 34, (panel.name, fig.layout.title.text)
    assert "> 0: slower" in plots.delta_t_figure([a, b]).layout.yaxis.title.text
    # the torque shares' note over the plot ran out of the figure ("... γ1, γ2 likewise per axle" cut off)
    note = plots.shares_figure([a, b]).layout.annotations[0].text
    assert len(note) <= 84 and "raw γ" in note and "spikes" in note, note


def test_hover_header_names_the_x_value_and_its_unit(runs):
    """The unified hover's header showed a bare '180.3' (#12: hover labels without names or units)."""
    a, b = runs
    for x, words in (("s", "= %{x:.1f} m"), ("t", "= %{x:.1f} s")):
        for name in ("speed", "torque", "friction_use", "shares", "steering"):
            fig = plots.FIGURES[name]([a, b], x=x)
            assert fig.layout.hovermode == "x unified"
            head = fig.layout.xaxis.unifiedhovertitle.text
            assert head.endswith(words) and head.split(" =")[0] in fig.layout.xaxis.title.text, (name, head)
    # the track map: metres on its ticks (no room for axis titles) and its marks named
    m = plots.map_figure([a, b])
    assert m.layout.xaxis.ticksuffix == " m" and m.layout.yaxis.ticksuffix == " m"
    assert "start" in m.layout.title.text and "car" in m.layout.title.text
