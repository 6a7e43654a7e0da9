"""The figures of a run, drawn from its cycle log after the run (matplotlib; a workstation's tool).

``clmr run`` and ``clmr sil`` find :func:`plot_run` through the ``clmr.run_plots`` entry point
(pyproject.toml; :func:`jetson.runtime.control_loop.runner.Runtime.plots`), so the robot's runtime
never imports this module or matplotlib. Without matplotlib the plots are skipped with a note.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jetson.runtime.logs.run_summary import load_log

TRUE_POSE_CSV = "true_pose.csv"  # a simulated run's truth per cycle, beside cycles.csv (sim/truth.py)


def _load_truth(path: Path, d: np.ndarray) -> np.ndarray | None:
    """The true ``(x, y, theta)`` per row of the cycle log ``d`` from ``true_pose.csv`` (matched by
    run time ``t``; NaN where it has none), or None when there is no such file."""
    if not path.exists():
        return None
    try:
        tp = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True, dtype=float))
    except (OSError, ValueError):
        return None
    out = np.full((np.atleast_1d(d).size, 3), np.nan)
    if not tp.size or not tp.dtype.names or "t" not in tp.dtype.names:
        return None
    t = np.atleast_1d(d)["t"]
    i = np.clip(np.searchsorted(t, tp["t"]), 0, t.size - 1)
    hit = np.abs(t[i] - tp["t"]) < 1e-6
    out[i[hit]] = np.column_stack([tp["x"], tp["y"], tp["theta"]])[hit]
    return out


def plot_run(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Figures of a run (PNG) next to its log; [] with a note when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("plots skipped: matplotlib is not installed (pip install 'clmr[sim]')")
        return []
    d = load_log(log_path)
    if d.size < 2:
        return []
    out_dir = Path(out_dir)
    t = d["t"]
    files = []

    truth = _load_truth(out_dir / TRUE_POSE_CSV, d)  # a simulated run's plant pose (None on a robot)
    fig, ax = plt.subplots(figsize=(8, 6))
    ax.plot(d["x_r"], d["y_r"], "k--", label="reference")
    ax.plot(d["x"], d["y"], "r-", lw=1, label="robot (odometry)")
    if truth is not None:
        ax.plot(truth[:, 0], truth[:, 1], "b-", lw=1, label="robot (true pose)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)  # outside the data
    ax.set_title("trajectory")
    files.append(out_dir / "trajectory.png")

    fig2, axs = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    axs[0].plot(t, (d["x"] - d["x_r"]) * 1e3, label="x - x_r (odometry)")
    axs[0].plot(t, (d["y"] - d["y_r"]) * 1e3, label="y - y_r (odometry)")
    if truth is not None:
        axs[0].plot(t, (truth[:, 0] - d["x_r"]) * 1e3, "--", label="x - x_r (true)")
        axs[0].plot(t, (truth[:, 1] - d["y_r"]) * 1e3, "--", label="y - y_r (true)")
    axs[0].set_ylabel("tracking error (mm)")
    axs[1].plot(t, d["v"], label="v")
    axs[1].plot(t, d["v_r"], "k--", label="v_r")
    axs[1].set_ylabel("m/s")
    axs[2].plot(t, d["omega"], label="omega (steering rate)")
    axs[2].plot(t, d["omega_r"], "k--", label="omega_r")
    axs[2].set_ylabel("rad/s")
    axs[3].plot(t, d["duty_drive"], label="drive duty")
    axs[3].plot(t, d["duty_steer"], label="steer duty")
    axs[3].set_ylabel("duty")
    axs[3].set_xlabel("t (s)")
    for a in axs:
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)
        a.grid(alpha=0.3)
    files.append(out_dir / "signals.png")

    fig3, axs3 = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axs3[0].plot(t, d["period_error_us"], lw=0.5)
    axs3[0].set_ylabel("period error (us)")
    axs3[1].plot(t, d["compute_us"], lw=0.5)
    axs3[1].set_ylabel("compute (us)")
    axs3[2].plot(t, d["feedback_age_us"] / 1e3, lw=0.5)
    axs3[2].set_ylabel("feedback age (ms)")
    axs3[2].set_xlabel("t (s)")
    files.append(out_dir / "timing.png")

    for fg, path in zip((fig, fig2, fig3), files, strict=True):
        fg.tight_layout()
        fg.savefig(path, dpi=110, bbox_inches="tight")  # the legends outside the axes included
        plt.close(fg)
    return files
