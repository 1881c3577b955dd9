"""The figures' own logic, on curves and results made here (no simulation)."""

import numpy as np

from hipjax import plots


def test_a_force_time_axis_ends_shortly_after_the_last_force():
    # The curves run to the longest row's end time; a row's force is 0 once it
    # has left the floor, and 40-60 % of the axis was a flat zero line.
    t = np.linspace(0.0, 0.18, 1801)
    f1 = np.where(t < 0.05, np.sin(np.pi * t / 0.05), 0.0) * 3000.0
    f2 = np.where(t < 0.08, np.sin(np.pi * t / 0.08), 0.0) * 2000.0
    fig = plots.force_time([("a", t, f1), ("b", t, f2)])
    last = t[f2 > 0].max()
    assert fig.axes[0].get_xlim() == (0.0, 1e3 * plots.TIME_MARGIN * last)
    plots.plt.close(fig)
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
