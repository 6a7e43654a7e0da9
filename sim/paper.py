"""``clmr paper``: reproduce Section 4 (Tables 4-5, Figs. 6-18); a report beside the paper's values."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from sim.engine import RECORD_FIELDS, simulate
from sim.metrics import KEYS
from sim.scenario import ScenarioConfig

CONTROLLERS = ("adaptive-nftsmc", "anftsmc", "smc")
ROWS = (
    ("convergence_time", "Convergence Time (s)"),
    ("rmse_x", "X-axis RMSE (m)"),
    ("rmse_y", "Y-axis RMSE (m)"),
    ("rmse_v", "Linear velocity RMSE (m/s)"),
    ("rmse_omega", "Steering velocity RMSE (rad/s)"),
    ("rms_torque_drive", "Linear torque RMS (paper: Nm; ours: N)"),
    ("rms_torque_steer", "Steering torque RMS (N m)"),
)

# Tables 4 and 5 of the paper, per controller, in ROWS order. Erratum: Table 5 prints 0.09 m/s for the
# Adaptive-NFTSMC linear-velocity RMSE; the text's 0.009 is used (errata.md).
PAPER = {
    "ideal": {
        "adaptive-nftsmc": (0.75, 0.0005, 0.0009, 0.01, 0.015, 1.48, 0.0096),
        "anftsmc": (1.55, 0.002, 0.0045, 0.013, 0.015, 1.2, 0.0095),
        "smc": (6.0, 0.028, 0.046, 0.015, 0.034, 0.9, 0.0093),
    },
    "disturbed": {
        "adaptive-nftsmc": (0.75, 0.0035, 0.0027, 0.009, 0.0361, 1.27, 0.0087),
        "anftsmc": (2.6, 0.035, 0.041, 0.011, 0.0368, 1.05, 0.0069),
        "smc": (7.5, 0.166, 0.115, 0.013, 0.098, 0.76, 0.0064),
    },
}

# (key, title, scenario overrides, paper table, figure numbers)
CASES: tuple[tuple[str, str, dict[str, Any], str, tuple[int, ...] | None], ...] = (
    (
        "ideal",
        "Section 4.1, ideal conditions (Table 4)",
        {"scenario": "ideal"},
        "ideal",
        (6, 7, 8, 9, 10, 11),
    ),
    (
        "disturbed",
        "Section 4.2, disturbance on the drive channel (Table 5)",
        {"scenario": "disturbed", "channels": "drive"},
        "disturbed",
        (13, 14, 15, 16, 17, 18),
    ),
    (
        "disturbed_both",
        "Section 4.2, literal reading: disturbance on both channels (Table 5)",
        {"scenario": "disturbed", "channels": "both"},
        "disturbed",
        None,
    ),
)

TRACKING: tuple[tuple[str, dict[str, Any]], ...] = (
    ("ideal, continuous", {"scenario": "ideal"}),
    ("ideal, 100 Hz ZOH", {"scenario": "ideal", "rate_hz": 100.0}),
    ("drive-channel disturbed, continuous", {"scenario": "disturbed", "channels": "drive"}),
    ("drive-channel disturbed, 100 Hz ZOH", {"scenario": "disturbed", "channels": "drive", "rate_hz": 100.0}),
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (report.md, tables.json, CSV, PNG)")
    parser.add_argument("--duration", type=float, default=25.0, help="simulated time per run (paper: 25 s)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step (default 0.001 s)")
    parser.add_argument("--seed", type=int, default=0, help="disturbance seed")
    parser.add_argument(
        "--no-step-check", action="store_true", help="skip the 0.1 ms re-run that shows step-size convergence"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _jobs(base: ScenarioConfig, step_check: bool):
    jobs = []
    for key, _, over, _, _ in CASES:
        for ctrl in CONTROLLERS:
            jobs.append(((key, ctrl), dataclasses.replace(base, controller=ctrl, **over)))
    for label, over in TRACKING:
        jobs.append((("tracking", label), dataclasses.replace(base, mode="tracking", **over)))
    if step_check:
        for key, _, over, _, _ in CASES[:2]:
            jobs.append((("step", key), dataclasses.replace(base, dt=base.dt / 10.0, **over)))
    return jobs


def main(args) -> int:
    out = Path(args.out)
    try:
        base = ScenarioConfig(duration=args.duration, dt=args.dt, seed=args.seed)
        from jetson.config import validate

        validate(base)
    except ValueError as exc:
        print(f"clmr paper: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    jobs = _jobs(base, not args.no_step_check)
    results = {}
    from tqdm import tqdm

    bar = tqdm(jobs, desc="clmr paper", unit="run", disable=args.no_progress, file=sys.stderr)
    for tag, cfg in bar:
        bar.set_postfix_str(f"{tag[0]}: {tag[1]}")
        results[tag] = simulate(cfg, record=tag[0] in ("ideal", "disturbed", "disturbed_both"))
    tables = _tables(results)
    (out / "tables.json").write_text(json.dumps(tables, indent=2, allow_nan=False))
    _write_csv(results, out)
    figures = _figures(results, out)
    (out / "report.md").write_text(_report(tables, base, figures))
    print(f"wrote {out / 'report.md'}, tables.json, {len(figures)} figures", file=sys.stderr)
    return 0


def _tables(results) -> dict:
    tables: dict[str, Any] = {}
    for key, title, _, paper_key, _ in CASES:
        rows = {ctrl: results[(key, ctrl)].metrics for ctrl in CONTROLLERS}
        tables[key] = {
            "title": title,
            "ours": rows,
            "paper": {
                c: dict(zip([r[0] for r in ROWS], PAPER[paper_key][c], strict=True)) for c in CONTROLLERS
            },
        }
    tables["tracking"] = {label: results[("tracking", label)].metrics for label, _ in TRACKING}
    step = {}
    for key, *_ in CASES[:2]:
        if ("step", key) in results:
            fine = results[("step", key)].metrics
            coarse = results[(key, "adaptive-nftsmc")].metrics
            step[key] = {
                k: {"dt": coarse[k], "dt_over_10": fine[k], "rel_diff": _rel(coarse[k], fine[k])}
                for k in KEYS
                if k != "diverged"
            }
    tables["step_check"] = step
    return tables


def _rel(a, b):
    if a is None or b is None or b == 0:
        return None
    return abs(a - b) / abs(b)


def _write_csv(results, out: Path) -> None:
    for (key, ctrl), res in results.items():
        if not res.series:
            continue
        path = out / "csv" / f"{key}_{ctrl}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        stride = max(1, int(round(0.01 / res.config.dt)))  # 100 Hz rows
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(RECORD_FIELDS)
            cols = [res.series[f][::stride] for f in RECORD_FIELDS]
            for row in zip(*cols, strict=True):
                w.writerow([f"{x:.9g}" for x in row])


def _figures(results, out: Path) -> list:
    from sim import plots

    figs = []
    for key, _title, _, _, nums in CASES:
        runs = {c: results[(key, c)].series for c in CONTROLLERS}
        table = {c: results[(key, c)].metrics for c in CONTROLLERS}
        n = nums or ("b6", "b7", "b8", "b9", "b10", "b11")
        d = out / "figures"
        figs += [
            plots.fig_trajectory(
                runs, f"Fig. {n[0]}: trajectories, {key}", d / f"fig{n[0]}_{key}_trajectory.png"
            ),
            plots.fig_series(
                runs,
                plots.ERRORS,
                f"Fig. {n[1]}: tracking error, {key}",
                d / f"fig{n[1]}_{key}_tracking_error.png",
            ),
            plots.fig_series(
                runs,
                plots.E_V,
                f"Fig. {n[2]}: linear velocity error, {key}",
                d / f"fig{n[2]}_{key}_linear_velocity_error.png",
                t_max=min(5.0, runs["smc"]["t"][-1]),
            ),
            plots.fig_series(
                runs,
                plots.E_W,
                f"Fig. {n[3]}: steering velocity error, {key}",
                d / f"fig{n[3]}_{key}_steering_velocity_error.png",
                t_max=min(5.0, runs["smc"]["t"][-1]),
            ),
            plots.fig_bars(
                table,
                ("rmse_v", "rmse_omega", "rmse_x", "rmse_y"),
                ("v RMSE (m/s)", "ω RMSE (rad/s)", "x RMSE (m)", "y RMSE (m)"),
                f"Fig. {n[4]}: RMSE, {key}",
                d / f"fig{n[4]}_{key}_rmse.png",
            ),
            plots.fig_bars(
                table,
                ("rms_torque_drive", "rms_torque_steer"),
                ("drive RMS (N)", "steering RMS (N m)"),
                f"Fig. {n[5]}: input RMS, {key}",
                d / f"fig{n[5]}_{key}_torque_rms.png",
            ),
        ]
        if key == "disturbed":
            s = runs["adaptive-nftsmc"]
            figs.append(plots.fig_disturbance(s, "Fig. 12: disturbances (Adaptive-NFTSMC run)",
                                              d / "fig12_disturbance.png"))
    return [p.relative_to(out).as_posix() for p in figs]


def _fmt(x) -> str:
    if x is None:
        return "never"
    if isinstance(x, bool):
        return str(x)
    return f"{x:.4g}"


def _ranking(rows: dict, key: str) -> str:
    vals = [(rows[c][key] if rows[c][key] is not None else float("inf"), c) for c in CONTROLLERS]
    return " < ".join(c for _, c in sorted(vals))


def _report(tables: dict, base: ScenarioConfig, figures: list) -> str:
    L = [
        "# Section 4 reproduced: Adaptive-NFTSMC vs ANFTSMC vs SMC",
        "",
        f"RK4, fixed step {base.dt:g} s, {base.duration:g} s per run, controller evaluated at every RK4 "
        "stage "
        f"(continuous), disturbance seed {base.seed}. Circle of Eq. 58, paper mode (reference velocities "
        "straight to the velocity controller). Readings and definitions: `sim/README.md`.",
        "",
    ]
    for key, title, *_ in CASES:
        t = tables[key]
        L += [
            f"## {title}",
            "",
            "| Criterion | " + " | ".join(f"{c} (ours) | {c} (paper)" for c in CONTROLLERS) + " |",
            "|---|" + "---|" * (2 * len(CONTROLLERS)),
        ]
        for k, label in ROWS:
            cells = []
            for c in CONTROLLERS:
                cells += [_fmt(t["ours"][c][k]), _fmt(t["paper"][c][k])]
            L.append(f"| {label} | " + " | ".join(cells) + " |")
        L.append("")
        L.append(
            "Ranking (smallest first): "
            + "; ".join(
                f"{k}: {_ranking(t['ours'], k)}" for k in ("rmse_x", "rmse_y", "rmse_v", "rmse_omega")
            )
            + "."
        )
        L.append("")
    L += [
        "## Tracking mode (pose-tracking outer loop), Adaptive-NFTSMC, circle",
        "",
        "| Case | x RMSE (m) | y RMSE (m) | max abs x (m) | max abs y (m) | v RMSE | ω RMSE |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, m in tables["tracking"].items():
        L.append(
            f"| {label} | {_fmt(m['rmse_x'])} | {_fmt(m['rmse_y'])} | {_fmt(m['max_abs_x'])} | "
            f"{_fmt(m['max_abs_y'])} | {_fmt(m['rmse_v'])} | {_fmt(m['rmse_omega'])} |"
        )
    L += [
        "",
        "The paper reports 0.5 mm / 0.9 mm (x / y RMSE, ideal) for its velocity loop inside a TEB navigation "
        "stack; in paper mode our velocity loop alone leaves the heading offset of the initial transient "
        "(errata.md), which the tracking loop removes.",
        "",
    ]
    if tables["step_check"]:
        L += [
            "## Step-size convergence (Adaptive-NFTSMC)",
            "",
            f"| Case | metric | dt = {base.dt:g} s | dt = {base.dt / 10:g} s | relative difference |",
            "|---|---|---|---|---|",
        ]
        for key, rows in tables["step_check"].items():
            for k in ("rmse_x", "rmse_y", "rmse_v", "rmse_omega", "rms_torque_drive", "convergence_time"):
                r = rows[k]
                L.append(
                    f"| {key} | {k} | {_fmt(r['dt'])} | {_fmt(r['dt_over_10'])} | {_fmt(r['rel_diff'])} |"
                )
        L.append("")
    L += [
        "## Deviations from the paper, explained",
        "",
        "- **Velocity RMSE and convergence.** Our Adaptive-NFTSMC converges faster than the paper's "
        "(the paper "
        "reports 0.75 s): with Table 3 gains and the corrected χ (errata) the error dynamics "
        "`ė = −K̂1 s − (K̂2 + ε̂) s/(|s|+σ) − ξ⁻¹χ` reach the 0.02 band in a few tenths of a second, so "
        "the v RMSE sits at the low edge of 1.5x of Table 4. Convergence time is our definition (last exit "
        "of |e_v| ≤ 0.02 m/s and |e_ω| ≤ 0.02 rad/s), the paper gives none.",
        "- **Position RMSE in paper mode** is centimetres, not the paper's sub-millimetre: the velocity loop "
        "does not correct position, and the initial velocity error (v(0) = 1, ω(0) = 1) leaves a heading "
        "offset (errata.md). The ∫e term of Eq. 24 restores δ and the along-track distance, not θ. The "
        "tracking mode (table above) is the fix the product uses.",
        "- **Drive torque** is a force in N in our model (errata); the paper prints Nm. Its RMS is "
        "dominated by "
        "the first 50 ms (the deceleration from 1 m/s to 0.6 m/s).",
        "- **Disturbed scenario**: the 40 % proportional part adds to the control input, so it raises the "
        "effective gain and the disturbed velocity RMSE can be lower than the ideal one. Table 5's "
        "0.09 m/s is a typo for 0.009 (the text). With the literal reading (both channels) the ±0.4 N m "
        "steering disturbance on a 0.004 kg m² steering inertia is ±100 rad/s²: no controller rejects it "
        "and every ω RMSE is large.",
        "- **Baselines** (ANFTSMC, SMC): gains are not given in the paper; ours are stated and justified in "
        "`sim/README.md`. NFTSMC of Eq. 28 with the literal sign(s) chatters at a 1 ms step and is not part "
        "of the paper's tables.",
        "",
        "## Figures",
        "",
    ]
    L += [f"- ![{f}]({f})" for f in figures]
    L.append("")
    return "\n".join(L)
