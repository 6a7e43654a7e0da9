"""The study's report in a folder: ``report.md``, ``summary.json``, ``draws.csv`` and PNG figures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from sim.metrics import CHANNELS
from sim.plots import _save, plt
from sim.robustness.sampling import Draws
from sim.robustness.summary import DELAY_KEY, RATE_KEY, position_rmse


def fig_rmse(metrics: dict, stable_rmse: float, path: Path) -> Path:
    """Histogram of the position RMSE (log bins), the stability threshold marked."""
    rm = position_rmse(metrics)
    finite = rm[np.isfinite(rm) & (rm > 0)]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    if finite.size:
        lo, hi = np.log10(finite.min()), np.log10(max(finite.max(), finite.min() * 1.01))
        ax.hist(finite * 1e3, bins=np.logspace(lo + 3, hi + 3, 40).tolist(), color="tab:blue", alpha=0.8)
        ax.set_xscale("log")
    ax.axvline(stable_rmse * 1e3, color="tab:red", ls="--", lw=1, label=f"stable ≤ {stable_rmse * 1e3:g} mm")
    n_div = int(np.sum(metrics["diverged"]))
    ax.set_xlabel("position RMSE hypot(rmse_x, rmse_y) (mm)")
    ax.set_ylabel("draws")
    ax.set_title(f"RMSE over {len(rm)} draws ({n_div} diverged, not shown)")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_stability(smap: dict, path: Path) -> Path:
    """Share of stable draws per cell of delay x control rate (number of draws in each cell)."""
    share = np.array([[np.nan if v is None else v for v in row] for row in smap["stable_fraction"]])
    rows, cols = share.shape
    fig, ax = plt.subplots(figsize=(max(4.5, 1.6 + 0.9 * cols), max(3.0, 1.4 + 0.55 * rows)))
    im = ax.imshow(share, origin="lower", cmap="RdYlGn", vmin=0.0, vmax=1.0, aspect="auto")
    for r, row in enumerate(smap["draws"]):
        for c, count in enumerate(row):
            if count:
                ax.text(c, r, f"{share[r, c]:.0%}\n({count})", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(smap["delay_ms"])), smap["delay_ms"], rotation=30, fontsize=8)
    ax.set_yticks(range(len(smap["rate_hz"])), smap["rate_hz"], fontsize=8)
    ax.set_xlabel("delay (ms)")
    ax.set_ylabel("control rate (Hz)")
    ax.set_title("stable draws (count)")
    fig.colorbar(im, ax=ax, label="stable fraction")
    return _save(fig, path)


def fig_sensitivity(sens: dict, path: Path) -> Path:
    """Spearman rank correlation of each varied key with the position RMSE, strongest first."""
    keys = sorted(sens, key=lambda k: abs(sens[k] or 0.0))
    vals = [sens[k] or 0.0 for k in keys]
    fig, ax = plt.subplots(figsize=(6.5, 1.2 + 0.32 * len(keys)))
    ax.barh(range(len(keys)), vals, color=["tab:red" if v > 0 else "tab:blue" for v in vals])
    ax.set_yticks(range(len(keys)), keys, fontsize=8)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlim(-1.0, 1.0)
    ax.set_xlabel("Spearman rank correlation with position RMSE (diverged = worst)")
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _mm(v) -> str:
    return "—" if v is None else f"{v * 1e3:.3g}"


def _by_channel(summary: dict) -> str:
    """`` (drive 1.0%, steer 3.0%)`` when the summary has the per-channel shares."""
    parts = [f"{c} {summary[f'limit_cycle_fraction_{c}']:.1%}" for c in CHANNELS
             if f"limit_cycle_fraction_{c}" in summary]
    return f" ({', '.join(parts)})" if parts else ""


def _cycling(rec: dict) -> str:
    """The channels of a draw's limit cycle (``no``, ``drive``, ``steer``, ``drive, steer``)."""
    which = [c for c in CHANNELS if rec.get(f"limit_cycle_{c}")]
    if which:
        return ", ".join(which)
    return _fmt(rec.get("limit_cycle"))


def _definitions(summary: dict) -> list:
    """What the headline words mean, one sentence each, and which channel oscillated."""
    lines = [
        f"- **stable**: the draw did not diverge, neither channel showed a limit cycle, and its position "
        f"RMSE `hypot(rmse_x, rmse_y)` stayed within {summary.get('stable_rmse', 0.0) * 1e3:g} mm "
        "(`study.stable_rmse`).",
        "- **limit cycle**: a torque channel (drive or steer) oscillated for a sustained second, two "
        "consecutive 0.5 s windows in each of which it swung between its half limits at least twice "
        "(bang-bang) or flipped the sign of its sample-to-sample change at 80 % or more of the samples "
        "(chatter at the sample rate); the run stays bounded but shakes its actuator.",
        "- **diverged**: the run was stopped because its state became non-finite or a position, speed or "
        "velocity error passed its bound (`error_bound`, `speed_bound`, `v_error_bound`, "
        "`omega_error_bound`).",
    ]
    shares = {c: summary.get(f"limit_cycle_fraction_{c}") for c in CHANNELS}
    if all(v is not None for v in shares.values()) and "limit_cycle_fraction" in summary:
        n = summary["draws"]
        counts = {c: int(round(v * n)) for c, v in shares.items()}
        if not any(counts.values()):
            lines.append("- Neither channel oscillated in any draw.")
        else:
            text = " and ".join(f"the {c} channel in {k} draw{'s' if k != 1 else ''}"
                                for c, k in counts.items() if k)
            lines.append(f"- Which channel oscillated: {text}.")
    return lines


def markdown(summary: dict, spec_path: str, varied: list, figures: dict) -> str:
    """``report.md``: the aggregate, the RMSE quantiles, the worst draws and the figures."""
    lines = [
        "# Robustness study",
        "",
        f"Spec `{spec_path}`, {summary['draws']} draws from seed {summary['seed']} "
        f"(chunks of {summary['chunk']}), {summary['engine']}: {summary['wall_s']} s, "
        f"{summary['draws_per_s']} draws/s.",
        "",
        "| | |",
        "| --- | --- |",
        f"| stable (no divergence, no limit cycle, RMSE within bound) | {summary['stable_fraction']:.1%} |",
        f"| diverged | {summary['diverged_fraction']:.1%} |",
    ]
    if "limit_cycle_fraction" in summary:
        lines.append(f"| limit cycle | {summary['limit_cycle_fraction']:.1%}{_by_channel(summary)} |")
    for channel in CHANNELS:
        q = summary.get(f"saturated_fraction_{channel}")
        if q is not None and q["median"] is not None:
            lines.append(f"| {channel} saturated (share of samples: median, p90) | {q['median']:.1%}, "
                         f"{q['p90']:.1%} |")
    lines += ["", *_definitions(summary), "", "## RMSE (mm, draws that did not diverge)", "",
              "| | median | p90 | p99 | max |", "| --- | --- | --- | --- | --- |"]
    for key in ("rmse_xy", "rmse_x", "rmse_y"):
        q = summary[key]
        lines.append(f"| `{key}` | " + " | ".join(_mm(q[k]) for k in ("median", "p90", "p99", "max")) + " |")
    lines += ["", f"![RMSE distribution]({figures['rmse']})", ""]
    lines += ["## Stability over delay x control rate", ""]
    if "stability" in figures:
        lines += [f"![stability map]({figures['stability']})", ""]
    else:
        lines += [f"(the spec varies neither `{DELAY_KEY}` nor `{RATE_KEY}`)", ""]
    lines += [f"## Worst {len(summary['worst'])} draws", ""]
    head = ["draw", "seed", *varied, "RMSE x (mm)", "RMSE y (mm)", "diverged"]
    if "limit_cycle_fraction" in summary:
        head.append("limit cycle")
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for rec in summary["worst"]:
        row = [str(rec["draw"]), str(rec["seed"]), *(_fmt(rec["params"][k]) for k in varied),
               _mm(rec["rmse_x"]), _mm(rec["rmse_y"]), _fmt(rec["diverged"])]
        if "limit_cycle_fraction" in summary:
            row.append(_cycling(rec))
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## Sensitivity", "", "Spearman rank correlation of each varied key with the position RMSE "
              "(a diverged draw ranks worst): which parameter the tracking error follows.", "",
              "| key | rank correlation |", "| --- | --- |"]
    sens = summary["sensitivity"]
    for key in sorted(sens, key=lambda k: -abs(sens[k] or 0.0)):
        lines.append(f"| `{key}` | {_fmt(sens[key])} |")
    lines += ["", f"![rank correlation of each varied key]({figures['sensitivity']})", "",
              "Every draw: `draws.csv`; the aggregate: `summary.json`. A draw is rerun alone from its "
              "seed and parameters (`clmr sim` with the same options)."]
    return "\n".join(lines) + "\n"


def write_csv(draws: Draws, metrics: dict, path: Path) -> Path:
    keys = list(metrics)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["draw", "seed", *draws.values, *keys])
        for i in range(draws.n):
            w.writerow([i, draws.seeds[i], *(v[i] for v in draws.values.values()),
                        *("" if metrics[k][i] is None else metrics[k][i] for k in keys)])
    return path


def write_report(out: Path, spec_path: str, draws: Draws, metrics: dict, summary: dict,
                 stable_rmse: float) -> list:
    """Every file of the report; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    figures = {"rmse": "figures/rmse.png", "sensitivity": "figures/sensitivity.png"}
    written = [fig_rmse(metrics, stable_rmse, fig_dir / "rmse.png"),
               fig_sensitivity(summary["sensitivity"], fig_dir / "sensitivity.png")]
    if summary["stability_map"] is not None:
        figures["stability"] = "figures/stability_map.png"
        written.append(fig_stability(summary["stability_map"], fig_dir / "stability_map.png"))
    md = out / "report.md"
    md.write_text(markdown(summary, spec_path, list(draws.values), figures))
    js = out / "summary.json"
    js.write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    written += [md, js, write_csv(draws, metrics, out / "draws.csv")]
    return written
