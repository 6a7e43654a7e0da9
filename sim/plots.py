"""Figures (matplotlib, PNG): one run (``clmr sim --plot``) and the paper's Figs. 6-18 (``clmr paper``)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# The paper's line styles (Section 4: "the reference signals are shown as black dashed lines,
# Adaptive-NFTSMC as red dashed lines, ANFTSMC as green dashed lines, and SMC as blue dashed lines";
# Fig. 12: the linear disturbance orange dashed, the steering one purple dashed). Every line of its
# figures is dashed, so ours are; NFTSMC (not in the paper) is orange.
COLORS = {"adaptive-nftsmc": "tab:red", "anftsmc": "tab:green", "smc": "tab:blue", "nftsmc": "tab:orange"}
LABELS = {"adaptive-nftsmc": "Adaptive-NFTSMC", "anftsmc": "ANFTSMC", "smc": "SMC", "nftsmc": "NFTSMC"}
DISTURBANCE_COLORS = ("tab:orange", "tab:purple")  # Fig. 12: drive, steering
PAPER_LINE = "--"


def _save(fig, path: Path, tight: bool = True) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches=None if tight else "tight")
    plt.close(fig)
    return path


def magnified_window(runs: dict, skip_s: float = 1.0) -> tuple[float, float, float] | None:
    """The centre and half-width ``(x, y, half)`` of the magnified area of Fig. 6: where the runs'
    paths lie farthest apart after the first ``skip_s`` (the transient), at least 4x that spread
    wide; None for a single run."""
    if len(runs) < 2:
        return None
    series = list(runs.values())
    n = min(len(r["x"]) for r in series)
    t = np.asarray(series[0]["t"][:n])
    xy = np.stack([np.stack([np.asarray(r["x"][:n]), np.asarray(r["y"][:n])]) for r in series])  # run, xy, k
    spread = np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1), axis=0)
    spread[t < min(skip_s, t[-1] / 2)] = -1.0
    k = int(np.argmax(spread))
    half = max(4.0 * float(spread[k]), 0.02)
    return float(xy[:, 0, k].mean()), float(xy[:, 1, k].mean()), half


def fig_trajectory(runs: dict, title: str, path: Path) -> Path:
    """x-y paths against the reference (Figs. 6, 13), with the paper's magnified area on the right."""
    fig = trajectory_figure(runs, title)
    return _save(fig, path, tight=not fig.axes[0].child_axes)  # the magnified area outside: "tight" bbox


def trajectory_figure(runs: dict, title: str):
    """The figure of :func:`fig_trajectory` (its axes: the paths, then the magnified area if any)."""
    zoom = magnified_window(runs)
    fig, ax = plt.subplots(figsize=(9.5 if zoom else 6, 5.5))
    first = next(iter(runs.values()))
    axes = [ax]
    if zoom:
        fig.subplots_adjust(right=0.62)
        axes.append(ax.inset_axes((1.08, 0.2, 0.6, 0.6)))
    for a in axes:
        a.plot(first["x_r"], first["y_r"], "k" + PAPER_LINE, lw=1.2, label="reference")
        for name, s in runs.items():
            a.plot(s["x"], s["y"], PAPER_LINE, color=COLORS.get(name), lw=1.2, label=LABELS.get(name, name))
    if zoom:
        x, y, half = zoom
        inset = axes[1]
        inset.set_xlim(x - half, x + half)
        inset.set_ylim(y - half, y + half)
        inset.set_aspect("equal")
        inset.set_title("magnified", fontsize=8)
        inset.tick_params(labelsize=7)
        ax.indicate_inset_zoom(inset, edgecolor="0.4")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", "datalim")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig_disturbance(series: dict, title: str, path: Path) -> Path:
    """Fig. 12: the drive and steering disturbances of one run (orange and purple dashed)."""
    return _save(disturbance_figure(series, title), path)


def disturbance_figure(series: dict, title: str):
    """The figure of :func:`fig_disturbance`."""
    panels = (("drive disturbance (N)", "dist_drive"), ("steering disturbance (N m)", "dist_steer"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 5.2), sharex=True)
    for ax, (label, key), color in zip(axes, panels, DISTURBANCE_COLORS, strict=True):
        ax.plot(series["t"], series[key], PAPER_LINE, color=color, lw=1.1, label=label)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    return fig


def fig_series(runs: dict, quantities, title: str, path: Path, t_max=None) -> Path:
    """Time series, one panel per ``(label, function of series)`` (Figs. 7-9, 14-16)."""
    fig, axes = plt.subplots(
        len(quantities), 1, figsize=(7, 2.6 * len(quantities)), sharex=True, squeeze=False
    )
    for ax, (label, fn) in zip(axes[:, 0], quantities, strict=True):
        for name, s in runs.items():
            ax.plot(s["t"], fn(s), PAPER_LINE, color=COLORS.get(name), lw=1.1, label=LABELS.get(name, name))
        ax.axhline(0.0, color="k", ls=PAPER_LINE, lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if t_max:
            ax.set_xlim(0, t_max)
    axes[0, 0].set_title(title)
    axes[0, 0].legend()
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def fig_bars(table: dict, keys, labels, title: str, path: Path) -> Path:
    """Grouped bars of metrics per controller (Figs. 10-11, 17-18)."""
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 3.4), squeeze=False)
    names = list(table)
    for ax, key, label in zip(axes[0], keys, labels, strict=True):
        vals = [table[n][key] if table[n][key] is not None else np.nan for n in names]
        ax.bar(range(len(names)), vals, color=[COLORS.get(n) for n in names])
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([LABELS.get(n, n) for n in names], rotation=20, fontsize=8)
        ax.set_title(label, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


ERRORS = (("e_x (m)", lambda s: s["x"] - s["x_r"]), ("e_y (m)", lambda s: s["y"] - s["y_r"]))
E_V = (("e_v (m/s)", lambda s: s["v"] - s["v_ref"]),)
E_W = (("e_ω (rad/s)", lambda s: s["omega"] - s["omega_ref"]),)
TORQUES = (("T_drive (N)", lambda s: s["torque_drive"]), ("T_steer (N m)", lambda s: s["torque_steer"]))


def plot_run(result, out_dir: Path) -> list:
    """Figures of one recorded run: path, position errors, velocity errors, torques, adaptation."""
    s, c = result.series, result.config
    runs = {c.controller: s}
    tag = f"{c.controller}_{c.trajectory}_{c.mode}_{c.scenario}"
    out_dir = Path(out_dir)
    return [
        fig_trajectory(runs, tag, out_dir / f"{tag}_path.png"),
        fig_series(runs, ERRORS, "tracking error", out_dir / f"{tag}_position_error.png"),
        fig_series(runs, E_V + E_W, "velocity errors", out_dir / f"{tag}_velocity_error.png"),
        fig_series(runs, TORQUES, "control inputs", out_dir / f"{tag}_torque.png"),
        fig_series(
            runs,
            (("k1 (v)", lambda q: q["k1_v"]), ("k2 (v)", lambda q: q["k2_v"]), ("ε̂", lambda q: q["eps_hat"])),
            "adaptive gains",
            out_dir / f"{tag}_gains.png",
        ),
    ]
