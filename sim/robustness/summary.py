"""The study's aggregate: pure functions of the draws and their metrics (no I/O).

A draw is **stable** when it did not diverge, shows no limit cycle in either channel (when the engine
reports one) and its position RMSE ``hypot(rmse_x, rmse_y)`` is at most ``study.stable_rmse``; the
aggregate says per channel (drive, steer) which one oscillated and how much each saturated.
"""

from __future__ import annotations

import math

import numpy as np

from sim.metrics import CHANNELS
from sim.robustness.sampling import Draws

DELAY_KEY = "delay_ms"  # the stability map's axes, when the spec varies them
RATE_KEY = "rate_hz"
QUANTILES = {"median": 50.0, "p90": 90.0, "p99": 99.0, "max": 100.0}


def position_rmse(metrics: dict) -> np.ndarray:
    """``hypot(rmse_x, rmse_y)`` per draw; NaN for a diverged one."""
    x = np.array([np.nan if v is None else v for v in metrics["rmse_x"]], dtype=float)
    y = np.array([np.nan if v is None else v for v in metrics["rmse_y"]], dtype=float)
    return np.hypot(x, y)


def stable(metrics: dict, stable_rmse: float) -> np.ndarray:
    """Boolean per draw (see the module's docstring)."""
    ok = ~np.asarray(metrics["diverged"], dtype=bool)
    if "limit_cycle" in metrics:
        ok &= ~np.asarray([bool(v) for v in metrics["limit_cycle"]], dtype=bool)
    rm = position_rmse(metrics)
    return ok & (np.nan_to_num(rm, nan=math.inf) <= stable_rmse)


def quantiles(values) -> dict:
    """Median, p90, p99 and max of the finite values (None when there are none)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {k: None for k in QUANTILES}
    return {k: float(np.percentile(v, q)) for k, q in QUANTILES.items()}


def worst(draws: Draws, metrics: dict, count: int) -> list:
    """The ``count`` worst draws: diverged first (earliest first), then by position RMSE."""
    rm = position_rmse(metrics)
    div = metrics["diverged"]
    at = metrics.get("diverged_at", [None] * draws.n)

    def badness(i: int):
        if div[i]:
            return (0, at[i] if at[i] is not None else 0.0, i)
        return (1, -rm[i], i)

    order = sorted(range(draws.n), key=badness)[:count]
    return [draw_record(draws, metrics, i) for i in order]


def draw_record(draws: Draws, metrics: dict, i: int) -> dict:
    """Draw ``i``: its index, seed, varied values and metrics."""
    rm = position_rmse(metrics)[i]
    rec = {"draw": i, "seed": draws.seeds[i], "params": draws.row(i),
           "rmse_xy": None if math.isnan(rm) else float(rm)}
    rec.update({k: v[i] for k, v in metrics.items()})
    return rec


def _axis(values: np.ndarray, bins: int) -> tuple:
    """``(edges or None, labels, index per value)``: its distinct values if few, else equal bins."""
    distinct = np.unique(values)
    if distinct.size <= bins:
        return None, [f"{v:g}" for v in distinct], np.searchsorted(distinct, values)
    lo, hi = float(values.min()), float(values.max())
    if hi - lo >= bins:  # whole-number edges (0-5, 5-10 ms rather than 0.00426-5)
        lo, hi = math.floor(lo), math.ceil(hi)
    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, bins - 1)
    labels = [f"{a:.3g}-{b:.3g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return edges, labels, idx


def stability_map(draws: Draws, ok: np.ndarray, bins: int = 8) -> dict | None:
    """Share of stable draws per (delay, rate) cell, or None when the spec varies neither.

    A key the spec does not vary is one cell. Returns the axes' labels, the share (None for an
    empty cell) and the draws per cell, rows = rate, columns = delay."""
    have = [k for k in (DELAY_KEY, RATE_KEY) if k in draws.values]
    if not have:
        return None
    axes = {}
    for key in (DELAY_KEY, RATE_KEY):
        if key in draws.values:
            axes[key] = _axis(np.asarray(draws.values[key], dtype=float), bins)
        else:
            axes[key] = (None, ["(fixed)"], np.zeros(draws.n, dtype=int))
    _, dl, di = axes[DELAY_KEY]
    _, rl, ri = axes[RATE_KEY]
    count = np.zeros((len(rl), len(dl)), dtype=int)
    good = np.zeros_like(count)
    np.add.at(count, (ri, di), 1)
    np.add.at(good, (ri, di), ok.astype(int))
    share = [[None if c == 0 else float(g / c) for g, c in zip(gr, cr, strict=True)]
             for gr, cr in zip(good, count, strict=True)]
    return {"delay_ms": dl, "rate_hz": rl, "stable_fraction": share, "draws": count.tolist()}


def ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 of ``a``, ties sharing their mean rank (``inf`` ranks last)."""
    order = np.argsort(a, kind="stable")
    r = np.empty(a.size)
    r[order] = np.arange(a.size)
    _, inv, counts = np.unique(a, return_inverse=True, return_counts=True)
    return (np.bincount(inv, weights=r) / counts)[inv]


def spearman(x, y) -> float | None:
    """Spearman's rank correlation (None when either side is constant)."""
    rx, ry = ranks(np.asarray(x, dtype=float)), ranks(np.asarray(y, dtype=float))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry / den) if den > 0 else None


def sensitivity(draws: Draws, metrics: dict) -> dict:
    """Each varied key's rank correlation with the position RMSE (a diverged draw: the worst)."""
    rm = np.nan_to_num(position_rmse(metrics), nan=math.inf)
    return {key: spearman(vals, rm) for key, vals in draws.values.items()}


def aggregate(draws: Draws, metrics: dict, study, wall_s: float, where: str) -> dict:
    """The study's summary object (what ``--json`` prints)."""
    ok = stable(metrics, study.stable_rmse)
    n = draws.n
    out = {
        "draws": n,
        "seed": study.seed,
        "chunk": study.chunk,
        "engine": where,
        "wall_s": round(wall_s, 3),
        "draws_per_s": round(n / wall_s, 3) if wall_s > 0 else None,
        "diverged_fraction": float(np.mean(metrics["diverged"])) if n else None,
        "stable_fraction": float(np.mean(ok)) if n else None,
        "stable_rmse": study.stable_rmse,
    }
    if "limit_cycle" in metrics:
        out["limit_cycle_fraction"] = float(np.mean([bool(v) for v in metrics["limit_cycle"]]))
    if "saturated_fraction" in metrics:
        out["saturated_fraction"] = quantiles(metrics["saturated_fraction"])
    for channel in CHANNELS:  # which channel oscillated, which one saturated
        if f"limit_cycle_{channel}" in metrics:
            out[f"limit_cycle_fraction_{channel}"] = float(np.mean([bool(v) for v in
                                                                    metrics[f"limit_cycle_{channel}"]]))
        if f"saturated_fraction_{channel}" in metrics:
            out[f"saturated_fraction_{channel}"] = quantiles(metrics[f"saturated_fraction_{channel}"])
    out["rmse_xy"] = quantiles(position_rmse(metrics).tolist())
    for key in ("rmse_x", "rmse_y", "rmse_v", "rmse_omega", "rms_torque_drive", "rms_torque_steer"):
        out[key] = quantiles(metrics[key])
    out["stability_map"] = stability_map(draws, ok)
    out["sensitivity"] = sensitivity(draws, metrics)
    out["worst"] = worst(draws, metrics, study.worst)
    return out
