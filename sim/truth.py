"""The plant's true pose beside the runtime's estimate: what a simulator knows and a robot does not.

A SIL run's summary, ``--json`` and run folder carry the true-pose error beside the estimate's
(:data:`TRUTH_KEYS`, defined in ``sim/README.md``):

* ``true_rmse_x``, ``true_rmse_y``: RMSE (Eq. 61) over the tracked cycles (those the summary's
  ``rmse_x`` is over: a new feedback sample, the reference at its time known) of the plant's true
  x (y) at the sample's time against the reference x_r (y_r) at that time;
* ``odometry_drift_end_m``: the distance between the estimate and the truth at the last cycle that
  has both (the odometry's drift over the run);
* ``heading_drift_deg``: the heading estimate minus the true heading there, wrapped to +-180 deg;
* ``pose_error_rmse_m``: the RMS distance between the estimate and the truth over every cycle that
  has both (how well the runtime knows where it is, apart from how well it tracks).

Where the truth comes from: :class:`TruthRecorder` polls the plant's handle (``.snapshot()``: the
SIL device's, or the firmware plant's of ``--firmware``) at :data:`TRUTH_HZ`; each snapshot has
the plant's ``x, y, theta, v`` and ``mcu_time_us``, the plant's time on the MCU's clock (the SIL
device's clock is the MCU's: ``micros()`` of its model; the simulated ATmega2560's counts its
cycles). The runtime's ``cycles.csv`` has the MCU time of the Feedback each cycle's estimate is of
(``mcu_time_us``, with its ``feedback_seq``), so the truth is interpolated at exactly that sample's
time (cubic Hermite on the position with the plant's velocity, linear on the heading): no clock
is guessed. Only the MCU's last boot is compared (a restart starts its clock again: the snapshots'
``resets`` tell the boots apart, the log's MCU time going back tells its own).
"""

from __future__ import annotations

import csv
import json
import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

TRUTH_HZ = 50.0  # snapshots per second (interpolated: the position error at 1 m/s is below 1 um)
TRUE_POSE_TOPIC = "/sil/true_pose"  # the plant's pose: ROS (clmr sil --ros) and run.mcap
TRUE_POSE_CSV = "true_pose.csv"  # in the run folder: the truth at each cycle's sample
TRUTH_KEYS = ("true_rmse_x", "true_rmse_y", "odometry_drift_end_m", "heading_drift_deg")
U32 = 1 << 32


class TruthRecorder:
    """The plant's pose on the MCU clock, from ``dev.snapshot()`` every 1/``hz`` s (a thread)."""

    def __init__(self, dev: Any, hz: float = TRUTH_HZ) -> None:
        self.dev = dev
        self.period = 1.0 / hz
        self.samples: list[tuple[int, int, float, float, float, float]] = []  # boot, mcu us, x, y, th, v
        self.problem = ""  # why there is no truth ('' while there is)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sil-truth", daemon=True)

    def start(self) -> TruthRecorder:
        self._thread.start()
        return self

    def sample(self) -> None:
        """One snapshot's truth (a stopped or silent plant: nothing)."""
        try:
            snap = self.dev.snapshot()
        except Exception as exc:  # noqa: BLE001 - the device stopped: the run is ending
            self.problem = self.problem or f"snapshot failed: {type(exc).__name__}: {exc}"
            return
        p = snap.get("plant") or {}
        mcu = snap.get("mcu_time_us")
        if mcu is None or not all(k in p for k in ("x", "y", "theta", "v")):
            self.problem = "the plant's snapshot has no MCU time (mcu_time_us)"
            return
        boot = int(snap.get("resets", 0) or 0)
        self.samples.append((boot, int(mcu), float(p["x"]), float(p["y"]), float(p["theta"]), float(p["v"])))

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def stop(self) -> list[tuple[int, int, float, float, float, float]]:
        """Stop polling (one last snapshot first); the samples."""
        if not self._stop.is_set():
            self._stop.set()
            if self._thread.is_alive():
                self._thread.join(5.0)
            self.sample()
        return self.samples


def unwrap_u32(a: np.ndarray) -> np.ndarray:
    """A wrapping u32 clock made monotonic (steps back by more than half its span are wraps)."""
    a = np.asarray(a, dtype=np.float64)
    if a.size < 2:
        return a
    d = np.diff(a)
    d[d < -U32 / 2] += U32
    return np.concatenate([[a[0]], a[0] + np.cumsum(d)])


def last_boot(mcu: np.ndarray) -> np.ndarray:
    """A mask of the entries after the last restart of a clock (a step back of less than half the u32
    span: a wrap is not a restart); entries < 0 (no feedback) are never in it."""
    valid = mcu >= 0
    idx = np.flatnonzero(valid)
    start = 0
    if idx.size > 1:
        d = np.diff(mcu[idx])
        back = np.flatnonzero((d < 0) & (d > -U32 / 2))
        if back.size:
            start = idx[back[-1] + 1]
    out = valid.copy()
    out[:start] = False
    return out


def interpolate(samples: list[tuple], mcu_us: np.ndarray) -> np.ndarray:
    """The true ``(x, y, theta)`` at the MCU times ``mcu_us`` (already unwrapped, on the same base as
    the samples' after :func:`unwrap_u32`) from the samples of the last boot; NaN outside them."""
    out = np.full((len(mcu_us), 3), np.nan)
    if not samples:
        return out
    boot = max(s[0] for s in samples)
    s = np.array([r[1:] for r in samples if r[0] == boot], dtype=float)
    s = s[last_boot(s[:, 0])]
    t = unwrap_u32(s[:, 0]) * 1e-6
    keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated time (no step between snapshots)
    s, t = s[keep], t[keep]
    if t.size < 2:
        return out
    x, y, th, v = s[:, 1], s[:, 2], np.unwrap(s[:, 3]), s[:, 4]
    q = np.asarray(mcu_us, dtype=float) * 1e-6
    inside = (q >= t[0]) & (q <= t[-1])
    i = np.clip(np.searchsorted(t, q[inside], "right") - 1, 0, t.size - 2)
    h = t[i + 1] - t[i]
    u = (q[inside] - t[i]) / h
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    for col, (p, dp) in enumerate(((x, v * np.cos(th)), (y, v * np.sin(th)))):
        out[inside, col] = h00 * p[i] + h10 * h * dp[i] + h01 * p[i + 1] + h11 * h * dp[i + 1]
    out[inside, 2] = th[i] + u * (th[i + 1] - th[i])
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def true_pose(d: np.ndarray, samples: list[tuple]) -> tuple[np.ndarray, str]:
    """The truth ``(x, y, theta)`` at each row of a cycle log
    (:func:`jetson.runtime.logs.run_summary.load_log`) at its Feedback's MCU time; NaN where unknown. With
    why there is none ('' if there is)."""
    d = np.atleast_1d(d)
    out = np.full((d.size, 3), np.nan)
    if "mcu_time_us" not in (d.dtype.names or ()):
        return out, "the cycle log has no mcu_time_us column"
    if not samples:
        return out, "no snapshot of the plant"
    mcu = np.nan_to_num(np.asarray(d["mcu_time_us"], dtype=float), nan=-1.0)
    rows = last_boot(mcu)
    if not rows.any():
        return out, "no feedback in the cycle log"
    boot = max(s[0] for s in samples)
    first = min(s[1] for s in samples if s[0] == boot)
    q = unwrap_u32(mcu[rows])  # from the same boot's first values as the snapshots': the same base
    truth_rows = interpolate(samples, q)
    out[rows] = truth_rows
    if not np.isfinite(out[:, 0]).any():
        return out, (f"the log's MCU times ({int(mcu[rows][0])}..{int(mcu[rows][-1])} us) are outside the "
                     f"plant's snapshots (from {first} us)")
    return out, ""


def tracked_rows(d: np.ndarray) -> np.ndarray:
    """The cycles the summary's tracking RMSE is over
    (:func:`jetson.runtime.logs.run_summary.stats_from_log`)."""
    d = np.atleast_1d(d)
    ref = np.isfinite(d["x_r"]) & np.isfinite(d["x"])
    seq = d["fb_seq"]
    return ref & np.concatenate([[True], seq[1:] != seq[:-1]])


def truth_figures(d: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    """:data:`TRUTH_KEYS` of a cycle log and its truth (None where not known)."""
    d = np.atleast_1d(d)
    out: dict[str, Any] = dict.fromkeys(TRUTH_KEYS + ("pose_error_rmse_m",))
    known = np.isfinite(truth[:, 0])
    tr = tracked_rows(d) & known
    if tr.any():
        out["true_rmse_x"] = float(np.sqrt(np.mean((truth[tr, 0] - d["x_r"][tr]) ** 2)))
        out["true_rmse_y"] = float(np.sqrt(np.mean((truth[tr, 1] - d["y_r"][tr]) ** 2)))
    both = np.flatnonzero(known & np.isfinite(d["x"]) & np.isfinite(d["theta"]))
    if both.size:
        k = both[-1]
        out["odometry_drift_end_m"] = float(math.hypot(d["x"][k] - truth[k, 0], d["y"][k] - truth[k, 1]))
        out["heading_drift_deg"] = float(np.degrees(_wrap(np.array(d["theta"][k] - truth[k, 2]))))
        ex, ey = d["x"][both] - truth[both, 0], d["y"][both] - truth[both, 1]
        out["pose_error_rmse_m"] = float(np.sqrt(np.mean(ex * ex + ey * ey)))
    out["true_pose_cycles"] = int(known.sum())
    return out


def write_true_pose_csv(path: Path, d: np.ndarray, truth: np.ndarray) -> None:
    """``true_pose.csv``: per cycle with a truth, its run time, Feedback seq and MCU time, and the pose."""
    d = np.atleast_1d(d)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("t", "feedback_seq", "mcu_time_us", "x", "y", "theta"))
        for k in np.flatnonzero(np.isfinite(truth[:, 0])):
            w.writerow((f"{d['t'][k]:.9g}", int(d["feedback_seq"][k]), int(d["mcu_time_us"][k]),
                        f"{truth[k, 0]:.9g}", f"{truth[k, 1]:.9g}", f"{truth[k, 2]:.9g}"))
    os.replace(tmp, path)


def add_true_pose_to_mcap(path: Path, d: np.ndarray, truth: np.ndarray) -> int:
    """``run.mcap`` rewritten with the truth on :data:`TRUE_POSE_TOPIC` (foxglove.PoseInFrame, as
    ``/pose``): a message per cycle with a truth, at that cycle's log time (the ``/state`` message's
    of the same run time). Returns the messages added (0: no file, or no ``/state`` to time them)."""
    from mcap.records import Channel as ChannelRecord
    from mcap.records import Message, Metadata, Schema

    from jetson.runtime.logs.log_schemas import pose_channel, stamp
    from jetson.runtime.logs.mcap_log import STATE_TOPIC, McapWriter, salvaged

    if not path.exists():
        return 0
    d = np.atleast_1d(d)
    tmp = path.with_name(f".{path.name}.truth")
    out = McapWriter(tmp, None)
    base_ns = None
    state_id = None
    schemas: dict[int, Any] = {}
    channels: dict[int, int] = {}
    added = 0
    try:
        for rec in salvaged(path):
            if isinstance(rec, str):
                if rec:
                    raise OSError(f"{path.name}: {rec}")
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, ChannelRecord):
                if rec.topic != TRUE_POSE_TOPIC:
                    channels[rec.id] = out.copy_channel(rec, schemas.get(rec.schema_id))
                    if rec.topic == STATE_TOPIC:
                        state_id = channels[rec.id]
            elif isinstance(rec, Message):
                cid = channels.get(rec.channel_id)
                if cid is None:
                    continue
                if base_ns is None and cid == state_id:
                    base_ns = rec.log_time - int(round(float(json.loads(rec.data)["t"]) * 1e9))
                out._writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            elif isinstance(rec, Metadata):
                out._writer.add_metadata(rec.name, dict(rec.metadata))
        if base_ns is not None:
            ch = pose_channel(TRUE_POSE_TOPIC, ("x", "y", "theta"))
            cid = out.channel(ch.topic, ch.schema)
            msgs = []
            for k in np.flatnonzero(np.isfinite(truth[:, 0])):
                ns = base_ns + int(round(float(d["t"][k]) * 1e9))
                sec, nsec = stamp(ns)
                msgs.append((cid, ns, ch.encode(tuple(map(float, truth[k])), sec, nsec)))
            out.add(msgs)
            added = len(msgs)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)
        raise
    out.close()
    if added:
        os.replace(tmp, path)
    else:
        tmp.unlink(missing_ok=True)
    return added


def report_truth(folder: Path | str | None, samples: list[tuple]) -> dict[str, Any]:
    """The truth of a run folder's ``cycles.csv`` against the plant's snapshots: the summary's
    :data:`TRUTH_KEYS` (and ``true_pose_cycles``), ``true_pose.csv`` written, the truth added to
    ``run.mcap``; ``true_pose_error`` says why a figure is missing."""
    from jetson.runtime.logs.run_summary import load_log

    out: dict[str, Any] = dict.fromkeys(TRUTH_KEYS)
    if folder is None or not (Path(folder) / "cycles.csv").exists():
        out["true_pose_error"] = "no cycle log"
        return out
    folder = Path(folder)
    d = np.atleast_1d(load_log(folder / "cycles.csv"))
    if d.size == 0 or not d.dtype.names:
        out["true_pose_error"] = "an empty cycle log"
        return out
    truth, why = true_pose(d, samples)
    out.update(truth_figures(d, truth))
    if why:
        out["true_pose_error"] = why
        return out
    try:
        write_true_pose_csv(folder / TRUE_POSE_CSV, d, truth)
        add_true_pose_to_mcap(folder / "run.mcap", d, truth)
    except (OSError, ImportError) as exc:
        out["true_pose_error"] = f"writing the truth: {exc}"
    return out
