"""Run metrics, accumulated online (one code path for a single run and a batch of runs).

- RMSE (Eq. 61) of ``e_x = x − x_r``, ``e_y = y − y_r`` and of the velocity errors ``e_v, e_ω``
  the velocity controller sees (``w − w_ref``; in tracking mode ``w_ref`` is the corrected reference);
  RMS (Eq. 62) of both torques; all over the samples at every integration step, t = 0 .. duration.
- Convergence time (our definition; the paper gives none): the earliest time after which both
  velocity errors stay inside their bands to the end of the run, ``|e_v| <= band_v`` and
  ``|e_ω| <= band_ω`` (defaults 0.02 m/s and 0.02 rad/s). ``None`` if the errors are outside at the
  end; 0 if they never leave.
- max |e_x|, max |e_y|; ``diverged`` when a state is non-finite or an error exceeds the bound,
  with ``diverged_at`` the time it happened.
"""

from __future__ import annotations

import math

import numpy as np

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
        return out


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
    out = {}
    for key in KEYS:
        vals = per_seed[key]
        if key == "diverged":
            out[key] = any(vals)
            continue
        good = [v for v in vals if v is not None]
        out[key] = float(np.median(good)) if good else None
    return out


def rms(x) -> float:
    """Eq. 61/62 over a recorded series."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x)))
