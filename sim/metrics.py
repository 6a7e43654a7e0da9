"""Run metrics, accumulated online (one code path for a single run and a batch of runs).

- RMSE (Eq. 61) of ``e_x = x − x_r``, ``e_y = y − y_r`` and of the velocity errors ``e_v, e_ω``
  the velocity controller sees (``w − w_ref``; in tracking mode ``w_ref`` is the corrected reference);
  RMS (Eq. 62) of both torques; all over the samples at every integration step, t = 0 .. duration.
- Convergence time (our definition; the paper gives none): the earliest time after which both
  velocity errors stay inside their bands to the end of the run, ``|e_v| <= band_v`` and
  ``|e_ω| <= band_ω`` (defaults 0.02 m/s and 0.02 rad/s). ``None`` if the errors are outside at the
  end; 0 if they never leave.
- max |e_x|, max |e_y|; ``diverged`` when a state is non-finite, a position error exceeds its
  bound or a velocity error its bound (unbounded in practice), with ``diverged_at`` the time.
- Over the control samples (:class:`ControlMonitor`): ``saturated_fraction``, the share of samples
  with an actuator channel at its limit; ``limit_cycle`` (our definition): two consecutive 0.5 s
  windows in each of which one torque channel either reverses at least twice between its half limits
  (from ``T >= +lim/2`` to ``T <= -lim/2`` or back: bang-bang) or has its increment ``ΔT`` change sign
  at 80 % or more of the samples with ``|ΔT| >= 2 %`` of its limit (sign oscillation at the sample
  rate); ``eps_hat_max`` and ``integral_max``, the largest ``ε̂`` (Eq. 34) and ``|∫e_i|`` of the run
  (windup indicators). Per channel (:data:`CHANNEL_KEYS`): ``limit_cycle_drive``,
  ``limit_cycle_steer`` (that channel cycling in two consecutive windows; ``limit_cycle`` is either),
  ``saturated_fraction_drive``, ``saturated_fraction_steer`` (that channel at its limit).
- :data:`TRUTH_KEYS`, the figures a SIL run gives of the plant's true pose (:mod:`sim.truth`), for
  parity: here the controller's pose is the plant's, so ``true_rmse_x``/``true_rmse_y`` are
  ``rmse_x``/``rmse_y`` and ``odometry_drift_end_m``/``heading_drift_deg`` are 0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from jetson.control.controllers import ControlResult

KEYS = (
    "rmse_x",
    "rmse_y",
    "rmse_v",
    "rmse_omega",
    "rms_torque_drive",
    "rms_torque_steer",
    "convergence_time",
    "max_abs_x",
    "max_abs_y",
    "diverged",
    "diverged_at",
)
CONTROL_KEYS = ("saturated_fraction", "limit_cycle", "eps_hat_max", "integral_max")
CHANNELS = ("drive", "steer")
# the per-channel figures: which channel saturated, which one oscillated
CHANNEL_KEYS = tuple(f"{k}_{c}" for k in ("limit_cycle", "saturated_fraction") for c in CHANNELS)
# The true pose's figures of a SIL run (sim/truth.py), for parity: in ``clmr sim`` the controller's
# state is the plant's (no estimator), so the true RMSE is the RMSE and the odometry drifts by 0.
TRUTH_KEYS = ("true_rmse_x", "true_rmse_y", "odometry_drift_end_m", "heading_drift_deg")
WINDOW_S = 0.5  # limit-cycle window
REVERSALS = 2  # bang-bang reversals per window
FLIP_SHARE = 0.8  # share of samples whose increment flips sign
FLIP_MIN = 0.02  # |ΔT| of a flip, as a fraction of the limit


class MetricAccumulator:
    """Sums of squares, maxima and the last out-of-band time, updated once per sample."""

    def __init__(self, band_v: float, band_omega: float, xp):
        self.xp = xp
        self._array = xp.name == "array"
        self.band_v, self.band_omega = band_v, band_omega
        self.n = 0
        self.sx = self.sy = self.sv = self.so = self.st1 = self.st2 = 0.0
        self.mx = self.my = 0.0
        self.last_out = -1.0  # time of the last out-of-band sample (−1: none)
        self.t_last = 0.0

    def update(self, t, ex, ey, ev, eo, T1, T2):
        xp = self.xp
        self.n += 1
        self.sx = self.sx + ex * ex
        self.sy = self.sy + ey * ey
        self.sv = self.sv + ev * ev
        self.so = self.so + eo * eo
        self.st1 = self.st1 + T1 * T1
        self.st2 = self.st2 + T2 * T2
        ab = xp.abs
        self.mx = xp.maximum(self.mx, ab(ex))
        self.my = xp.maximum(self.my, ab(ey))
        if self._array:
            inside = (ab(ev) <= self.band_v) & (ab(eo) <= self.band_omega)
            self.last_out = xp.where(inside, self.last_out, t)
        elif not (abs(ev) <= self.band_v and abs(eo) <= self.band_omega):
            self.last_out = t
        self.t_last = t

    def result(self, diverged, dt: float, diverged_at=math.nan) -> dict:
        """Metrics as plain floats (one run) or lists (batch); diverged runs get None, and
        ``diverged_at`` the time the run was stopped (None if it did not diverge)."""
        n = max(self.n, 1)
        vals = {
            "rmse_x": np.sqrt(self.sx / n),
            "rmse_y": np.sqrt(self.sy / n),
            "rmse_v": np.sqrt(self.sv / n),
            "rmse_omega": np.sqrt(self.so / n),
            "rms_torque_drive": np.sqrt(self.st1 / n),
            "rms_torque_steer": np.sqrt(self.st2 / n),
            "max_abs_x": self.mx,
            "max_abs_y": self.my,
        }
        lo = np.asarray(self.last_out, dtype=float)
        conv = np.where(lo < 0.0, 0.0, lo + dt)
        never = lo >= self.t_last - 0.5 * dt  # still outside the band at the end
        div = np.asarray(diverged, dtype=bool)
        out = {}
        for key in KEYS:
            if key == "diverged":
                arr = div
            elif key == "diverged_at":
                arr = np.asarray(diverged_at, dtype=float)
            elif key == "convergence_time":
                arr = np.where(never | div, np.nan, conv)
            else:
                arr = np.where(div, np.nan, np.asarray(vals[key], dtype=float))
            out[key] = _plain(arr, key == "diverged")
        out.update(truth_parity(out))
        return out


def truth_parity(m: dict) -> dict:
    """:data:`TRUTH_KEYS` of a ``clmr sim`` run (or batch): the RMSE of the plant's own pose, no
    odometry drift (0; None where the RMSE is None: a diverged run)."""
    def zero(v):
        if isinstance(v, list):
            return [None if x is None else 0.0 for x in v]
        return None if v is None else 0.0

    return {"true_rmse_x": m["rmse_x"], "true_rmse_y": m["rmse_y"], "odometry_drift_end_m": zero(m["rmse_x"]),
            "heading_drift_deg": zero(m["rmse_x"])}


def _plain(arr: np.ndarray, is_bool: bool):
    def one(x):
        if is_bool:
            return bool(x)
        x = float(x)
        return x if math.isfinite(x) else None

    if arr.ndim == 0:
        return one(arr)
    return [one(x) for x in arr]


def median_summary(per_seed: dict) -> dict:
    """Medians over seeds (None entries, i.e. diverged or never converged, are skipped)."""
    out: dict[str, Any] = {}
    for key in KEYS + tuple(k for k in CONTROL_KEYS + CHANNEL_KEYS + TRUTH_KEYS if k in per_seed):
        vals = per_seed[key]
        if key == "diverged" or key.startswith("limit_cycle"):
            out[key] = any(vals)
            continue
        good = [v for v in vals if v is not None]
        out[key] = float(np.median(good)) if good else None
    return out


def rms(x) -> float:
    """Eq. 61/62 over a recorded series."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x)))


class ControlMonitor:
    """Saturation and limit cycles over the control samples (one run: floats; a batch: arrays),
    per channel (drive, steer) and for either.

    :meth:`sample` appends a sample to :attr:`buf` (the hot path: the engine appends to it
    directly); once :attr:`cap` samples are in, :meth:`flush` evaluates them with numpy in windows
    of :data:`WINDOW_S`, carrying the last sample, the last half-limit sign and the last window's
    verdict to the next flush.
    """

    def __init__(self, period: float, limits: tuple, runs: int, scalar: bool = False):
        self.scalar = scalar
        self.per = max(2, int(round(WINDOW_S / period)))  # samples per window
        self.cap = self.per * (10 if scalar else 1)  # samples per flush: whole windows
        self.lim = np.asarray(limits, dtype=float).reshape(2, -1) * np.ones((1, runs))  # (2, runs)
        self.runs = runs
        self.buf: list = []
        self.sats: list = []
        self.n = 0
        self.n_sat = np.zeros(runs)  # samples with either channel saturated
        self.n_sat_ch = np.zeros((2, runs))  # per channel
        self.last = None  # (2, runs): last T of the previous flush
        self.last_dt = np.zeros((2, runs))  # its increment
        self.side = np.zeros((2, runs))  # last half-limit side (+1, -1; 0: none yet)
        self.prev_cycling = np.zeros((2, runs), dtype=bool)
        self.cycle = np.zeros((2, runs), dtype=bool)
        self.eps_max = np.zeros(runs)
        self.ie_max = np.zeros(runs)

    def sample(self, result, sat=None) -> None:
        """One control sample: the controller's committed ``ControlResult`` (torques, ``ε̂``, ``∫e``)
        and, from an actuator model, its saturation flags: ``(drive, steer)``, or one flag for
        either channel (then counted in ``saturated_fraction`` only, not per channel); the
        controller's own clamp counts too. Give ``sat`` at every sample of a run or at none."""
        self.buf.append(result)
        if sat is not None:
            self.sats.append(sat)
        if len(self.buf) >= self.cap:
            self.flush()

    def sample_torques(self, torque_drive: float, torque_steer: float, sat=None) -> None:
        """A sample of the torques alone (a logged run's, the runtime's cycle records: no ``ε̂`` or
        ``∫e`` known): a ``ControlResult`` of those torques, its other fields at their defaults."""
        self.sample(ControlResult(torque_drive, torque_steer), sat)

    def _external(self, m: int) -> tuple:
        """The actuators' flags of the buffered samples: ``(either (m, runs), per channel (m, 2, runs))``."""
        zero = np.zeros((m, 2, self.runs), dtype=bool)
        if not self.sats:
            return zero[:, 0], zero
        if isinstance(self.sats[0], tuple):
            ch = np.array([[np.broadcast_to(c, (self.runs,)) for c in s] for s in self.sats], dtype=bool)
            return ch.any(axis=1), ch
        either = np.array([np.broadcast_to(x, (self.runs,)) for x in self.sats], dtype=bool)
        return either, zero

    def flush(self) -> None:
        """Evaluate the buffered samples (whole windows, and a last partial one at the end)."""
        if not self.buf:
            return
        cols = (0, 1, 8, 12, 13)  # ControlResult: torque_drive, torque_steer, eps_hat, ie_v, ie_omega
        if self.scalar:
            a = np.array(self.buf, dtype=float)[:, cols, None]  # (samples, 5, 1)
        else:
            a = np.array([np.broadcast_arrays(*(np.asarray(b[c], dtype=float) for c in cols))
                          for b in self.buf])
        m = a.shape[0]
        ext, ext_ch = self._external(m)
        self.buf.clear()
        self.sats.clear()
        T, lim = a[:, :2], self.lim[None]
        clamp = np.abs(T) >= lim * (1.0 - 1e-9)  # (samples, 2, runs)
        sat_ch = ext_ch | clamp
        sat = ext | sat_ch.any(axis=1)
        self.eps_max = np.fmax(self.eps_max, np.fmax.reduce(a[:, 2], axis=0))
        self.ie_max = np.fmax(self.ie_max, np.fmax.reduce(np.abs(a[:, 3:5]), axis=(0, 1)))
        self.n += m
        self.n_sat += sat.sum(axis=0)
        self.n_sat_ch += sat_ch.sum(axis=0)
        # bang-bang: reversals between the half limits (forward-filled side)
        side = np.where(T >= 0.5 * lim, 1.0, np.where(T <= -0.5 * lim, -1.0, 0.0))
        side = np.concatenate([self.side[None], side])
        idx = np.where(side != 0.0, np.arange(side.shape[0])[:, None, None], 0)
        filled = np.take_along_axis(side, np.maximum.accumulate(idx, axis=0), axis=0)
        rev = (filled[1:] != filled[:-1]) & (filled[:-1] != 0.0)  # (samples, 2, runs)
        self.side = filled[-1]
        # sample-rate sign oscillation of the increments
        prev = T[:1] if self.last is None else self.last[None]
        d = np.diff(np.concatenate([prev, T]), axis=0)
        dprev = np.concatenate([self.last_dt[None], d[:-1]])
        flip = (d * dprev < 0.0) & (np.minimum(np.abs(d), np.abs(dprev)) >= FLIP_MIN * lim)
        self.last, self.last_dt = T[-1], d[-1]
        # per window (reduceat: sums over [start_k, start_k+1)); sustained = two windows in a row,
        # the same channel in both
        starts = np.arange(0, m, self.per)
        size = np.diff(np.append(starts, m))[:, None, None]
        revs = np.add.reduceat(rev.astype(int), starts, axis=0)
        flips = np.add.reduceat(flip.astype(int), starts, axis=0)
        cycling = (revs >= REVERSALS) | (flips >= FLIP_SHARE * size)  # (windows, 2, runs)
        before = np.concatenate([self.prev_cycling[None], cycling[:-1]])
        self.cycle |= (cycling & before).any(axis=0)
        self.prev_cycling = cycling[-1]

    def result(self, diverged) -> dict:
        """:data:`CONTROL_KEYS` and :data:`CHANNEL_KEYS` as floats/bools (one run) or lists."""
        self.flush()
        div = np.asarray(diverged, dtype=bool).reshape(-1)
        n = max(self.n, 1)
        out: dict[str, np.ndarray] = {"saturated_fraction": np.where(div, np.nan, self.n_sat / n),
               "limit_cycle": np.asarray(self.cycle.any(axis=0)),
               "eps_hat_max": np.where(div, np.nan, self.eps_max),
               "integral_max": np.where(div, np.nan, self.ie_max)}
        for c, name in enumerate(CHANNELS):
            out[f"limit_cycle_{name}"] = self.cycle[c]
            out[f"saturated_fraction_{name}"] = np.where(div, np.nan, self.n_sat_ch[c] / n)
        return {k: _plain(v[0] if self.scalar else v, k.startswith("limit_cycle")) for k, v in out.items()}
