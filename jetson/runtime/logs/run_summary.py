"""The end-of-run summary: tracking RMSE (Eq. 61), timing statistics, link counters.

:class:`RunStats` is filled once per cycle by the runner with plain appends (no numpy in the
loop); :func:`summarise` turns it into one flat JSON-able dict, :func:`format_summary` into text,
and :func:`load_log` reads a cycle log back. The run's figures are drawn by a ``clmr.run_plots``
entry point (``web/run_plots.py``, matplotlib), which the robot's runtime never imports.

While a run lasts, :class:`StatsDigest` keeps the same statistics incrementally (a bounded step
of work at a time, in the loop's idle time) for the summary checkpoints of
:mod:`jetson.runtime.logs.run_folder`; its percentiles come from log-spaced bins (within
:data:`BIN_RELATIVE` of the exact ones). :func:`stats_from_log` rebuilds a RunStats from
``cycles.csv`` (``clmr log repair`` of a run that did not end).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jetson.cli import entry_points
from jetson.runtime.control_loop.cycle import CycleRecord

# The entry points that draw a run's figures, ``(log_path, out_dir) -> [Path]`` (pyproject.toml:
# ``web.run_plots:plot_run``); looked up, never imported by name, so the runtime needs no matplotlib.
RUN_PLOTS_GROUP = "clmr.run_plots"
NAV_INPUTS = ("udp", "ros")  # summary keys of the navigation inputs' counters


@dataclass
class RunStats:
    period_error_us: array = field(default_factory=lambda: array("d"))
    compute_us: array = field(default_factory=lambda: array("d"))
    feedback_age_us: array = field(default_factory=lambda: array("d"))
    cmd_latency_us: array = field(default_factory=lambda: array("d"))
    ex: array = field(default_factory=lambda: array("d"))  # x - x_r over tracking cycles
    ey: array = field(default_factory=lambda: array("d"))
    ev: array = field(default_factory=lambda: array("d"))
    ew: array = field(default_factory=lambda: array("d"))
    cycles: int = 0
    deadlines: int = 0  # deadlines elapsed (cycles run + deadlines skipped)
    missed: int = 0  # cycles that finished after the next deadline, plus deadlines skipped
    armed_cycles: int = 0

    def add(self, rec: CycleRecord, tracked: bool) -> None:
        """One cycle's record; ``tracked``: a new measurement compared with the reference at its time
        (the tracking errors of Eq. 61)."""
        self.period_error_us.append(rec.period_error_us)
        self.compute_us.append(rec.compute_us)
        if math.isfinite(rec.feedback_age_us):
            self.feedback_age_us.append(rec.feedback_age_us)
        if tracked:
            self.ex.append(rec.x - rec.x_r)
            self.ey.append(rec.y - rec.y_r)
            self.ev.append(rec.v - rec.v_n)
            self.ew.append(rec.omega - rec.omega_n)


def _pct(a: array, q: float) -> float:
    return float(np.percentile(np.frombuffer(a, dtype=float), q)) if len(a) else float("nan")


def _rmse(a: array) -> float:
    """Eq. 61: sqrt(mean(e^2))."""
    return float(np.sqrt(np.mean(np.frombuffer(a, dtype=float) ** 2))) if len(a) else float("nan")


def _max(a: array) -> float:
    return float(np.max(np.abs(np.frombuffer(a, dtype=float)))) if len(a) else float("nan")


# the statistics of the series: (summary key, series, what: "rmse", "max" or a percentile)
STAT_KEYS: tuple[tuple[str, str, Any], ...] = (
    ("rmse_x", "ex", "rmse"), ("rmse_y", "ey", "rmse"), ("rmse_v", "ev", "rmse"),
    ("rmse_omega", "ew", "rmse"),
    ("max_abs_ex", "ex", "max"), ("max_abs_ey", "ey", "max"),
    ("period_error_p50_us", "period_error_us", 50), ("period_error_p99_us", "period_error_us", 99),
    ("period_error_max_us", "period_error_us", "max"),
    ("compute_p50_us", "compute_us", 50), ("compute_p99_us", "compute_us", 99),
    ("compute_max_us", "compute_us", "max"),
    ("feedback_age_p50_us", "feedback_age_us", 50), ("feedback_age_p99_us", "feedback_age_us", 99),
    ("cmd_to_feedback_p50_us", "cmd_latency_us", 50), ("cmd_to_feedback_p99_us", "cmd_latency_us", 99),
)
SERIES = tuple(dict.fromkeys(series for _, series, _ in STAT_KEYS))


def stat_fields(st: RunStats) -> dict[str, float]:
    """The statistics of STAT_KEYS, exact (numpy over the whole series)."""
    out = {}
    for key, series, what in STAT_KEYS:
        a = getattr(st, series)
        out[key] = _rmse(a) if what == "rmse" else _max(a) if what == "max" else _pct(a, what)
    return out


def summarise(st: RunStats, *, rate_hz: float, duration_s: float, link: dict[str, Any],
              decoder: dict[str, int], supervisor_trips: dict[str, int], watchdog_trips: int,
              extra: dict[str, Any] | None = None, stats: dict[str, float] | None = None) -> dict[str, Any]:
    """One flat dict (the ``--json`` object). ``stats``: the statistics of STAT_KEYS already
    computed (a :class:`StatsDigest`'s), instead of from ``st``'s series."""
    total = st.deadlines
    out: dict[str, Any] = {
        "rate_hz": rate_hz,
        "duration_s": round(duration_s, 3),
        "cycles": st.cycles,
        "armed_cycles": st.armed_cycles,
        **(stat_fields(st) if stats is None else stats),
        "deadline_misses": st.missed,
        "deadline_miss_ratio": st.missed / total if total else 0.0,
        "crc_errors": decoder.get("crc_errors", 0),
        "frames_rejected": sum(v for k, v in decoder.items() if k not in ("frames", "seq_gaps", "seq_lost")),
        "frames": decoder.get("frames", 0),
        "seq_gaps": decoder.get("seq_gaps", 0),
        "reconnects": link.get("reconnects", 0),
        "disconnects": link.get("disconnects", 0),
        "max_outage_s": link.get("max_outage_s", 0.0),
        "watchdog_trips": watchdog_trips,
        "supervisor_trips": dict(supervisor_trips),
        "decoder": dict(decoder),
        "link": {k: v for k, v in link.items() if k != "last_error" or v},
    }
    if extra:
        out.update(extra)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


BIN_RELATIVE = 0.01  # a digest's percentile is within this share of the exact one (bin width 2x this)
BIN_FLOOR = 1e-3  # |values| below this are one bin (0)
_LOG_STEP = math.log1p(2 * BIN_RELATIVE)
_BINS = int(math.ceil(math.log(1e12 / BIN_FLOOR) / _LOG_STEP)) + 2  # up to 1e12 (us: 11 days)
STEP_ITEMS = 2000  # values of one series taken per step
_MIDS = np.concatenate([[0.0], BIN_FLOOR * np.exp((np.arange(1, _BINS) - 0.5) * _LOG_STEP)])  # geometric
_BIN_VALUES = np.concatenate([-_MIDS[::-1], _MIDS])  # the negative bins reversed, then the others


class _Digest:
    """One series: count, sum of squares, largest |value|, and counts in log-spaced bins by sign."""

    def __init__(self) -> None:
        self.n = 0
        self.sumsq = 0.0
        self.maxabs = 0.0
        self.pos = np.zeros(_BINS, dtype=np.int64)
        self.neg = np.zeros(_BINS, dtype=np.int64)

    def add(self, x: np.ndarray) -> None:
        if not len(x):
            return
        self.n += len(x)
        self.sumsq += float(np.dot(x, x))
        mag = np.abs(x)
        self.maxabs = max(self.maxabs, float(mag.max()))
        with np.errstate(divide="ignore"):
            idx = np.where(mag < BIN_FLOOR, 0, np.floor(np.log(np.maximum(mag, BIN_FLOOR) / BIN_FLOOR)
                                                         / _LOG_STEP) + 1)
        idx = np.minimum(idx, _BINS - 1).astype(np.intp)
        self.pos += np.bincount(idx[x >= 0], minlength=_BINS)
        self.neg += np.bincount(idx[x < 0], minlength=_BINS)

    def percentile(self, q: float) -> float:
        if not self.n:
            return math.nan
        cum = np.cumsum(np.concatenate([self.neg[::-1], self.pos]))  # in value order: most negative first
        rank = q / 100 * (self.n - 1)  # numpy's default (linear) percentile: the value at this rank
        lo = int(np.searchsorted(cum, math.floor(rank), "right"))
        hi = int(np.searchsorted(cum, math.ceil(rank), "right"))
        frac = rank - math.floor(rank)
        return float(_BIN_VALUES[lo] * (1 - frac) + _BIN_VALUES[hi] * frac)

    def value(self, what: Any) -> float:
        if what == "rmse":
            return math.sqrt(self.sumsq / self.n) if self.n else math.nan
        if what == "max":
            return self.maxabs if self.n else math.nan
        return self.percentile(what)


class StatsDigest:
    """The statistics of STAT_KEYS over a RunStats that grows, taken a bounded step at a time.

    :meth:`step` reads at most :data:`STEP_ITEMS` new values of one series (a copy of that slice:
    the loop keeps appending to the arrays) and returns whether it is caught up; :meth:`fields`
    gives the statistics so far (percentiles within :data:`BIN_RELATIVE`)."""

    def __init__(self, stats: RunStats) -> None:
        self.stats = stats
        self._series = {name: _Digest() for name in SERIES}
        self._done = dict.fromkeys(SERIES, 0)

    def step(self) -> bool:
        for name in SERIES:
            a, start = getattr(self.stats, name), self._done[name]
            if len(a) > start:
                end = min(len(a), start + STEP_ITEMS)
                self._series[name].add(np.frombuffer(a[start:end], dtype=float))
                self._done[name] = end
                return False
        return True

    def fields(self) -> dict[str, float]:
        return {key: self._series[series].value(what) for key, series, what in STAT_KEYS}


def stats_from_log(d: np.ndarray, rate_hz: float) -> RunStats:
    """A RunStats rebuilt from ``cycles.csv`` (:func:`load_log`), as far as the log allows: the
    timing series per row (feedback age where finite, the command latency where it changes), the
    tracking errors where the reference at the measurement's time is known and the feedback
    sample is new (``fb_seq`` advanced), ``deadlines`` from the run time (the missed deadlines
    column counts the skipped ones)."""
    st = RunStats()
    d = np.atleast_1d(d)
    if not d.size:
        return st

    def put(name: str, values: np.ndarray) -> None:
        getattr(st, name).frombytes(np.ascontiguousarray(values, dtype=float).tobytes())

    put("period_error_us", d["period_error_us"])
    put("compute_us", d["compute_us"])
    age = d["feedback_age_us"]
    put("feedback_age_us", age[np.isfinite(age)])
    lat = d["cmd_latency_us"]
    fin = np.isfinite(lat)
    changed = fin & np.concatenate([[True], lat[1:] != lat[:-1]])
    put("cmd_latency_us", lat[changed])
    ref = np.isfinite(d["x_r"]) & np.isfinite(d["x"])
    seq = d["fb_seq"]
    new = ref & np.concatenate([[True], seq[1:] != seq[:-1]])
    put("ex", (d["x"] - d["x_r"])[new])
    put("ey", (d["y"] - d["y_r"])[new])
    put("ev", (d["v"] - d["v_n"])[new])
    put("ew", (d["omega"] - d["omega_n"])[new])
    st.cycles = int(d.size)
    st.armed_cycles = int(np.nansum(d["armed"]))
    missed = d["missed"][np.isfinite(d["missed"])]
    st.missed = int(missed[-1]) if missed.size else 0
    span = float(d["t"][-1] - d["t"][0]) if d.size > 1 else 0.0
    st.deadlines = max(st.cycles, int(round(span * rate_hz)) + 1)
    return st


def lost_at_end(s: dict[str, Any]) -> str:
    """``, lost at the end after N open attempts`` when the run ended with the link down."""
    link = s.get("link") or {}
    if not link.get("outage_ongoing_s"):
        return ""
    return f", lost at the end: {link.get('open_failures', 0)} open attempts failed"


def format_summary(s: dict[str, Any]) -> str:
    def f(key: str, unit: str = "", scale: float = 1.0, fmt: str = ".1f") -> str:
        v = s.get(key)
        return "n/a" if v is None else f"{v * scale:{fmt}}{unit}"

    lines = [
        f"run: {s['duration_s']:.1f} s at {s['rate_hz']:g} Hz, {s['cycles']} cycles "
        f"({s['armed_cycles']} armed)",
        f"tracking RMSE: x {f('rmse_x', ' mm', 1e3, '.2f')}, y {f('rmse_y', ' mm', 1e3, '.2f')}, "
        f"v {f('rmse_v', ' m/s', 1, '.4f')}, omega {f('rmse_omega', ' rad/s', 1, '.4f')}",
        f"period error: p50 {f('period_error_p50_us', ' us')}, p99 {f('period_error_p99_us', ' us')}, "
        f"max {f('period_error_max_us', ' us')}; missed deadlines {s['deadline_misses']} "
        f"({s['deadline_miss_ratio'] * 100:.3f} %)",
        f"compute: p50 {f('compute_p50_us', ' us')}, p99 {f('compute_p99_us', ' us')}, "
        f"max {f('compute_max_us', ' us')}",
        f"feedback age: p50 {f('feedback_age_p50_us', ' us')}, p99 {f('feedback_age_p99_us', ' us')}; "
        f"command->feedback: p50 {f('cmd_to_feedback_p50_us', ' us')}, "
        f"p99 {f('cmd_to_feedback_p99_us', ' us')}",
        f"link: {s['frames']} frames, {s['frames_rejected']} rejected ({s['crc_errors']} CRC), "
        f"{s['seq_gaps']} seq gaps, {s['reconnects']} reconnects (longest outage "
        f"{(s['max_outage_s'] or 0) * 1000:.0f} ms{lost_at_end(s)}), "
        f"{s['watchdog_trips']} MCU watchdog trips",
    ]
    truth = format_truth(s)
    if truth:
        lines.insert(2, truth)
    if s.get("supervisor_trips"):
        lines.append("supervisor stops: " + ", ".join(f"{k} x{v}" for k, v in s["supervisor_trips"].items()))
    for name in NAV_INPUTS:  # the navigation input's counters (jetson.runtime.nav.nav_input)
        nav = s.get(name)
        if isinstance(nav, dict) and "accepted" in nav:
            why = ", ".join(f"{k} x{v}" for k, v in sorted(nav.get("rejections", {}).items()))
            lines.append(f"{name} input: {nav['accepted']} accepted, {nav['rejected']} rejected"
                         f"{f' ({why})' if why else ''}, {nav['timeouts']} timeouts")
    if s.get("final_mode"):
        ended = f"; ended by {s['ended_by']}" if s.get("ended_by") else ""
        lines.append(f"reference tracked {s.get('reference_time_s', 0.0):.1f} s; at the end: "
                     f"{s['final_mode']} ({s.get('final_reason', '')}){ended}")
    return "\n".join(lines)


def format_truth(s: dict[str, Any]) -> str:
    """The true-pose line of a simulated run (``true_rmse_x`` etc., sim/truth.py; '' on a robot)."""
    if s.get("true_rmse_x") is None and s.get("odometry_drift_end_m") is None:
        why = s.get("true_pose_error")
        return f"true pose: not known ({why})" if why else ""

    def mm(key: str) -> str:
        v = s.get(key)
        return "n/a" if v is None else f"{v * 1e3:.2f} mm"

    h = s.get("heading_drift_deg")
    return (f"true pose (the plant's): RMSE x {mm('true_rmse_x')}, y {mm('true_rmse_y')}; odometry drift at "
            f"the end {mm('odometry_drift_end_m')}, heading {'n/a' if h is None else f'{h:+.3f} deg'}")


def load_log(path: str | Path) -> np.ndarray:
    """The cycle log as a numpy structured array (column names from the header)."""
    return np.genfromtxt(path, delimiter=",", names=True, dtype=float)


def plot_run(log_path: str | Path, out_dir: str | Path) -> list[Path]:
    """The run's figures from every :data:`RUN_PLOTS_GROUP` entry point; [] with a note when none is
    installed (the drawing itself skips with a note when matplotlib is missing)."""
    found = entry_points(RUN_PLOTS_GROUP)
    if not found:
        print(f"plots skipped: no {RUN_PLOTS_GROUP} entry point installed (pip install 'clmr[sim]')")
        return []
    files: list[Path] = []
    for ep in found:
        try:
            draw = ep.load()
        except ImportError as exc:
            print(f"plots skipped: {ep.value} needs the package {exc.name or exc!s}")
            continue
        files.extend(draw(log_path, out_dir))
    return files
