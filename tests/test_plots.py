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


def test_overlay_doubles_traces_with_dashes(runs):
    a, b = runs
    for name, fn in plots.FIGURES.items():
        one = fn([a])
        two = fn([a, b])
        aux = ("envelope", "legend")
        n1 = len([t for t in one.data if (t.meta or {}).get("quantity") not in aux])
        n2 = len([t for t in two.data if (t.meta or {}).get("quantity") not in aux])
        assert n2 == 2 * n1, name
        second = [t for t in _by_run(two, 1) if t.meta.get("quantity") not in aux]
        assert second and all(t.line.dash == "dash" for t in second), name
        first = [t for t in _by_run(two, 0) if t.meta.get("quantity") not in aux]
        assert all(t.line.dash == "solid" for t in first), name
        # which line style is which run is in the legend
        styles = [t for t in two.data if (t.meta or {}).get("quantity") == "legend"]
        if name not in ("speed", "gg"):
            assert [(t.name, t.line.dash) for t in styles] == [("A", "solid"), ("B", "dash")], name
        # the overlay carries the second run's own data
        np.testing.assert_allclose(second[0].x, b["s_m"] if name != "gg" else b["ay_mps2"] / 9.81)


def test_per_wheel_figures_have_four_wheels(runs):
    a, _ = runs
    for fn, field, scale in ((plots.torque_figure, "torque_nm", 1.0),
                             (plots.friction_use_figure, "friction_use", 1.0),
                             (plots.steering_figure, "steer_rad", 180 / np.pi)):
        fig = fn(a)
        assert [t.meta["wheel"] for t in fig.data] == [0, 1, 2, 3]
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
    # steady left turn: the right (outer) wheels carry more load, so gamma1, gamma2 > 0.5 (eq 25b)
    assert np.all(np.asarray(fig.data[1].y) > 0.5) and np.all(np.asarray(fig.data[2].y) > 0.5)


def test_dashboard_figures_and_html(runs, tmp_path):
    a, b = runs
    figs = plots.dashboard_figures(a, b)
    assert list(figs) == list(plots.PANELS)
    out = plots.write_html([a, b], tmp_path / "run.html")
    text = out.read_text()
    assert text.count("plotly-graph-div") >= len(plots.PANELS)
    with pytest.raises(ValueError):
        plots.write_html([], tmp_path / "x.html")
