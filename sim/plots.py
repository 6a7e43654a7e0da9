"""Figures (matplotlib, PNG): one run (``clmr sim --plot``) and the paper's Figs. 6-18 (``clmr paper``)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# The paper's colours: reference black, Adaptive-NFTSMC red, ANFTSMC green, SMC blue.
COLORS = {"adaptive-nftsmc": "tab:red", "anftsmc": "tab:green", "smc": "tab:blue", "nftsmc": "tab:orange"}
LABELS = {"adaptive-nftsmc": "Adaptive-NFTSMC", "anftsmc": "ANFTSMC", "smc": "SMC", "nftsmc": "NFTSMC"}


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_trajectory(runs: dict, title: str, path: Path) -> Path:
    """x-y paths against the reference (Figs. 6, 13)."""
    fig, ax = plt.subplots(figsize=(6, 5.5))
    first = next(iter(runs.values()))
    ax.plot(first["x_r"], first["y_r"], "k--", lw=1.2, label="reference")
    for name, s in runs.items():
        ax.plot(s["x"], s["y"], "--", color=COLORS.get(name), lw=1.2, label=LABELS.get(name, name))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", "datalim")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_series(runs: dict, quantities, title: str, path: Path, t_max=None) -> Path:
    """Time series, one panel per ``(label, function of series)`` (Figs. 7-9, 14-16)."""
    fig, axes = plt.subplots(
        len(quantities), 1, figsize=(7, 2.6 * len(quantities)), sharex=True, squeeze=False
    )
    for ax, (label, fn) in zip(axes[:, 0], quantities, strict=True):
        for name, s in runs.items():
            ax.plot(s["t"], fn(s), "--", color=COLORS.get(name), lw=1.1, label=LABELS.get(name, name))
        ax.axhline(0.0, color="k", ls="--", lw=0.8)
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
