"""The paper's figures as it draws them (sim/plots.py): every line dashed in its colours (Section 4),
Fig. 6's magnified area where the paths lie apart, Fig. 12's orange and purple disturbances."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from sim import plots


def circle_runs(errors: dict[str, float]) -> dict:
    """Paths about the unit circle whose wobble grows with each controller's error."""
    t = np.linspace(0.0, 25.0, 2501)
    ref = {"t": t, "x_r": np.cos(t / 2), "y_r": np.sin(t / 2)}
    wobble = {name: 1 + e * np.sin(3 * t) for name, e in errors.items()}
    return {name: {**ref, "x": w * ref["x_r"], "y": w * ref["y_r"]} for name, w in wobble.items()}


def test_fig6_dashed_in_the_papers_colours_with_the_magnified_area_where_the_paths_differ():
    runs = circle_runs({"adaptive-nftsmc": 0.001, "anftsmc": 0.005, "smc": 0.04})
    fig = plots.trajectory_figure(runs, "Fig. 6")
    ax = fig.axes[0]
    assert [line.get_linestyle() for line in ax.lines] == ["--"] * 4
    want = ["k", "tab:red", "tab:green", "tab:blue"]
    assert [line.get_color() for line in ax.lines] == want
    (inset,) = ax.child_axes
    assert [line.get_label() for line in inset.lines] == [line.get_label() for line in ax.lines]
    x, y, half = plots.magnified_window(runs)
    smc = runs["smc"]
    wobble = np.hypot(smc["x"] - smc["x_r"], smc["y"] - smc["y_r"])
    k = int(np.argmin(np.hypot(smc["x_r"] - x, smc["y_r"] - y)))
    assert wobble[k] == pytest.approx(wobble.max(), rel=0.05)  # where the SMC is farthest off
    assert inset.get_xlim() == pytest.approx((x - half, x + half))
    assert 0.02 <= half < 0.5  # the spread in view, not the whole circle


def test_a_single_run_has_no_magnified_area():
    runs = circle_runs({"adaptive-nftsmc": 0.01})
    assert plots.magnified_window(runs) is None
    assert plots.trajectory_figure(runs, "one run").axes[0].child_axes == []


def test_fig12_drive_orange_steering_purple_dashed():
    t = np.linspace(0.0, 5.0, 501)
    series = {"t": t, "dist_drive": np.sin(t), "dist_steer": 0.1 * np.cos(t)}
    fig = plots.disturbance_figure(series, "Fig. 12")
    lines = [ax.lines[0] for ax in fig.axes]
    assert [line.get_linestyle() for line in lines] == ["--", "--"]
    assert [to_rgba(line.get_color()) for line in lines] == [to_rgba("tab:orange"), to_rgba("tab:purple")]
    assert np.allclose(lines[1].get_ydata(), 0.1 * np.cos(t))
