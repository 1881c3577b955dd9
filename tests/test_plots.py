"""The figures' own logic, on curves and results made here (no simulation)."""

import numpy as np
import pytest

from hipjax import plots


def test_a_force_time_axis_ends_shortly_after_the_last_force():
    # The curves run to the longest row's end time; a row's force is 0 once it
    # has left the floor, and 40-60 % of the axis was a flat zero line.
    t = np.linspace(0.0, 0.18, 1801)
    f1 = np.where(t < 0.05, np.sin(np.pi * t / 0.05), 0.0) * 3000.0
    f2 = np.where(t < 0.08, np.sin(np.pi * t / 0.08), 0.0) * 2000.0
    fig = plots.force_time([("a", t, f1), ("b", t, f2)])
    last = t[f2 > plots.LOADED_SHARE * f2.max()].max()
    assert 0.079 < last < 0.08
    # (to rounding: the limit is formed as 1e3 * (margin * last))
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 1e3 * plots.TIME_MARGIN * last),
                                                   rel=1e-15)
    plots.plt.close(fig)
    # a padded row's force from the body's motion leaves round-off after it
    # has unloaded: not a force that holds the axis open
    fig = plots.force_time([("a", t, f1 + np.where(t >= 0.05, 1e-10, 0.0))])
    assert fig.axes[0].get_xlim()[1] < 1e3 * plots.TIME_MARGIN * 0.05
    # a curve still loaded at its end keeps the whole axis (no margin past the data)
    fig = plots.force_time([("c", t, 1000.0 + t)])
    assert fig.axes[0].get_xlim()[1] == 1e3 * t.max()
    plots.plt.close(fig)


def test_a_long_title_is_wrapped_onto_the_figure():
    # the tornado's title ran off the figure's right edge
    title = "Mean elasticity over 5 subject(s) (a floor's, a pad's over the rows with one)"
    fig = plots.tornado(["height_m", "a_very_long_quantity_name_N_per_m"], [1.7, -0.3],
                        title=title)
    shown = fig.axes[0].get_title()
    assert "\n" in shown and shown.replace("\n", " ") == title
    fig.canvas.draw()
    box = fig.axes[0].title.get_window_extent()
    assert 0 <= box.x0 and box.x1 <= fig.bbox.width
    plots.plt.close(fig)


def test_the_design_map_names_the_reference_without_a_pad():
    grid = {"thickness_m": np.array([0.004, 0.01, 0.02]),
            "stiffness_N_per_m": np.array([2e4, 2e5, 2e6]),
            "objective": np.array([[0.40, 0.35, 0.30], [0.38, 0.30, 0.25], [0.35, 0.27, 0.20]])}
    result = {"grid": grid, "thickness_m": 0.02, "stiffness_N_per_m": 2e6, "objective": 0.2,
              "unprotected": 0.452,
              "grid_best": {"thickness_m": 0.02, "stiffness_N_per_m": 2e6, "objective": 0.2}}
    fig = plots.design_map(result)
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend == ["grid best (0.2000)", "gradient optimum (0.2000)",
                      "without a pad: 0.4520"]
    plots.plt.close(fig)


def test_the_displacements_are_drawn_while_the_hip_is_loaded():
    # below the forces: the tissue's, the pad's and the floor's, each while its
    # curve's force is on (after it, the tissue's "compression" is the gap of a
    # body moving away, and ran to -100 mm); a quantity 0 everywhere is left out
    t = np.linspace(0.0, 0.18, 1801)
    f = np.where(t < 0.05, np.sin(np.pi * t / 0.05), 0.0) * 3000.0
    tissue = 0.04 * np.sin(np.pi * t / 0.06)
    fig = plots.force_time([("a", t, f)], displacements=[
        {"tissue": tissue, "pad": 0.0 * t, "floor": 0.0 * t}])
    low = fig.axes[1]
    (drawn,) = [line for line in low.get_lines() if len(line.get_xdata())]
    assert drawn.get_xdata().max() == 1e3 * t[f > plots.LOADED_SHARE * f.max()].max()
    assert drawn.get_ydata().min() >= 0
    assert [x.get_text() for x in low.get_legend().get_texts()] == ["tissue compression"]
    plots.plt.close(fig)

