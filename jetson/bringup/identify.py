"""Identification of one channel's motor model (:mod:`jetson.motor`) from sampled speed and duty.

The model is the one the controller inverts (:class:`jetson.motor.Actuator`): armature current
``i = (u_eff V - k n w) / R`` with ``u_eff`` the duty after the dead band
(:func:`jetson.motor.effective_duty`), generalised force ``eta n k i``; on blocks the channel moves
an inertia ``J`` (kg for the drive, kg m^2 for the steering) against friction ``c sgn(w) + b w``::

    J w' = E (eta n k / R) (u_eff V - k n w) - b w - c sgn(w)        (E = 1 bridge driving, 0 coasting)

which is linear in ``theta = (eta n k / (R J), eta n^2 k^2 / (R J), b / J, c / J)`` once the dead
band is fixed. Over each window of samples the speed change is the integral of the right-hand
side (trapezoid over the feedback intervals: no differentiated acceleration), so ``theta`` is a
linear least-squares fit (numpy.linalg.lstsq) for every dead band of a grid, refined by a golden
section; the dead band with the least residual wins. Then ``k = theta_2 / (n theta_1)``,
``R = eta n k / (theta_1 J)``, ``b = theta_3 J``, ``c = theta_4 J`` and the time constant
``tau = 1 / (theta_2 + theta_3)``. The dead band and Coulomb friction are told apart because the
fit sees duties opposite to the motion (a reversal) and coasting (no motor term). Intervals where
the model's current would pass the driver's limit, where the speed is too small for the sign of the
friction to be known, or which the caller excludes (an end stop) are left out, and so are the
windows whose residual passes OUTLIER robust standard deviations (a glitch of the counts: least
squares would bend the whole fit to it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from jetson.motor import MotorParams, effective_duty
from jetson.ops import ARRAY

MIN_WINDOWS = 20
MIN_COAST_WINDOWS = 4  # fewer windows of coasting: the viscous friction is taken as 0 (not separable)
OUTLIER = 5.0  # robust standard deviations (1.4826 MAD) of the residual past which a window is left out


@dataclass(frozen=True)
class Series:
    """One channel's samples: MCU time (s), position (m or rad), the duty in force over the interval
    ending at each sample (fraction), whether the bridge drove it (False: coasting), battery (V)."""

    t: np.ndarray
    p: np.ndarray
    u: np.ndarray
    driven: np.ndarray
    v_bat: np.ndarray
    keep: np.ndarray  # False: the caller excludes the sample (an end stop, a gap)


@dataclass(frozen=True)
class Fit:
    """What the fit found, in the units of :class:`jetson.motor.MotorParams`, and how well it fits."""

    resistance_ohm: float
    torque_constant: float
    dead_band: float
    coulomb: float  # N (drive) or N m (steer)
    viscous: float  # N s/m or N m s/rad
    tau_s: float  # mechanical time constant J / (eta n^2 k^2 / R + b)
    residual_rms: float  # of the windows' speed changes (m/s or rad/s)
    signal_rms: float  # RMS of those speed changes
    windows: int

    @property
    def residual_ratio(self) -> float:
        return self.residual_rms / self.signal_rms if self.signal_rms > 0 else math.inf


def speeds(t: np.ndarray, p: np.ndarray, half: int) -> np.ndarray:
    """Central-difference speed at each sample over +-``half`` samples (a count's quantisation over a
    longer base is a smaller speed error); NaN where the base does not fit."""
    v = np.full(p.shape, np.nan)
    h = max(1, half)
    v[h:-h] = (p[2 * h :] - p[: -2 * h]) / (t[2 * h :] - t[: -2 * h])
    return v


GAP = 3.0  # a feedback interval this many median periods long: the samples across it are left out


def uniform(s: Series) -> Series:
    """``s`` on a uniform grid of its median period (a loaded MCU or host skips feedback periods):
    positions interpolated linearly, the duty, bridge state and battery of the sample at or after each
    grid point; grid points inside a gap longer than GAP periods are not kept."""
    dt = float(np.median(np.diff(s.t)))
    grid = np.arange(s.t[0], s.t[-1], dt)
    after = np.minimum(np.searchsorted(s.t, grid, side="left"), len(s.t) - 1)
    before = np.maximum(after - 1, 0)
    gap = (s.t[after] - s.t[before]) > GAP * dt
    keep = s.keep[after] & s.keep[before] & ~gap
    return Series(grid, np.interp(grid, s.t, s.p), s.u[after], s.driven[after], s.v_bat[after], keep)


def _windows(ok: np.ndarray, width: int, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of windows of ``width`` intervals (interval j ends at sample j + 1) inside runs of
    usable intervals, ``margin`` usable intervals clear of each run's ends (the speeds' base)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], ok.astype(np.int8), [0]))))
    starts: list[int] = []
    for lo, hi in zip(edges[::2] + margin, edges[1::2] - margin):
        starts.extend(range(int(lo), int(hi) - width + 1, width))
    a = np.array(starts, dtype=np.int_)
    return a, a + width


def _design(s: Series, v: np.ndarray, dead_band: float, win: tuple[np.ndarray, np.ndarray], half: int):
    """Per window: the integrated features (columns of theta) and the speed change.

    The speeds are central differences over +-``half`` samples, a moving mean of the true speed over
    ``2 half`` intervals; the ODE being linear, they obey it with each interval's features smoothed
    by the same mean, so the features are (``box``), then summed over the window."""
    dt = np.diff(s.t)
    vm = np.diff(s.p) / dt  # each interval's mean speed, exactly what the counts say
    p = MotorParams(dead_band=dead_band, max_duty=1.0)
    # a Command takes effect when the MCU reads it, at no known point of the interval: half of it
    # under the duty echoed at its start, half under the one echoed at its end (the expected value,
    # over Commands at every phase of the interval: the session's sweep_phase, calibrate_motors.py)
    ueff_all = np.asarray(effective_duty(s.u, p, xp=ARRAY), np.float64)
    ueff = 0.5 * (ueff_all[1:] + ueff_all[:-1])
    e = s.driven[1:].astype(float)
    feats = np.stack([e * ueff * s.v_bat[1:], -e * vm, -vm, -np.sign(vm)], axis=1) * dt[:, None]
    box = np.ones(2 * half) / (2 * half)
    smooth = np.stack(
        [np.convolve(feats[:, c], box, mode="full")[half : half + len(dt)] for c in range(4)], axis=1
    )
    cum = np.vstack([np.zeros(4), np.cumsum(smooth, axis=0)])
    a, b = win
    return cum[b] - cum[a], v[b] - v[a]


def _lstsq(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """theta by least squares; without enough coasting windows, with no viscous term."""
    coasting = int(np.sum(a[:, 1] == 0.0))  # no back-EMF term: the bridge was open
    if coasting < MIN_COAST_WINDOWS:  # nothing tells viscous friction from the back-EMF: no viscous term
        theta3, *_ = np.linalg.lstsq(a[:, [0, 1, 3]], y, rcond=None)
        return np.array([theta3[0], theta3[1], 0.0, theta3[2]])
    theta, *_ = np.linalg.lstsq(a, y, rcond=None)
    return theta


def _solve(s: Series, v: np.ndarray, dead_band: float, win: tuple[np.ndarray, np.ndarray], half: int):
    """theta, residual and signal RMS, windows used: a least-squares fit, then again without the
    windows whose residual passes OUTLIER robust standard deviations (a glitch of the counts)."""
    a, y = _design(s, v, dead_band, win, half)
    if len(y) < MIN_WINDOWS:
        raise ValueError(f"only {len(y)} usable windows of samples (need {MIN_WINDOWS}): run longer")
    theta = _lstsq(a, y)
    resid = y - a @ theta
    inlier = np.abs(resid) <= OUTLIER * 1.4826 * np.median(np.abs(resid))
    if not inlier.all() and inlier.sum() >= MIN_WINDOWS:
        a, y = a[inlier], y[inlier]
        theta = _lstsq(a, y)
        resid = y - a @ theta
    return theta, float(np.sqrt(np.mean(resid**2))), float(np.sqrt(np.mean(y**2))), len(y)


def _usable(s: Series, v: np.ndarray, v_min: float) -> np.ndarray:
    """Intervals the model can be fitted on: both ends kept, one bridge state, a known friction sign."""
    vm = 0.5 * (v[1:] + v[:-1])
    same = s.driven[1:] == s.driven[:-1]
    moving = (np.abs(v[1:]) > v_min) & (np.abs(v[:-1]) > v_min) & (np.sign(v[1:]) == np.sign(v[:-1]))
    return s.keep[1:] & s.keep[:-1] & same & moving & np.isfinite(vm)


def identify(
    s: Series,
    *,
    ratio: float,
    inertia: float,
    efficiency: float,
    current_limit_a: float,
    v_min: float,
    width: int = 20,
    half: int = 4,
    dead_band_max: float = 0.3,
) -> Fit:
    """Fit the channel (transmission ratio ``ratio``, moved inertia ``inertia``, gearbox ``efficiency``)."""
    s = uniform(s)
    v = speeds(s.t, s.p, half)
    ok = _usable(s, v, v_min)
    theta = None
    for _ in range(2):  # the second pass leaves out what the first fit says was current-limited
        win = _windows(ok, width, half + 1)
        db = _best_dead_band(s, v, win, half, dead_band_max)
        theta, rms, sig, n = _solve(s, v, db, win, half)
        k = theta[1] / (ratio * theta[0])
        r = efficiency * ratio * k / (theta[0] * inertia)
        p = MotorParams(dead_band=db, max_duty=1.0)
        ueff = np.asarray(effective_duty(s.u[1:], p, xp=ARRAY), np.float64)
        vm = 0.5 * (v[1:] + v[:-1])
        amps = np.abs(ueff * s.v_bat[1:] - k * ratio * vm) / r
        ok = ok & ~(s.driven[1:] & (amps > 0.8 * current_limit_a))
    assert theta is not None
    return Fit(
        resistance_ohm=float(r),
        torque_constant=float(k),
        dead_band=float(db),
        coulomb=float(theta[3] * inertia),
        viscous=float(theta[2] * inertia),
        tau_s=float(1.0 / (theta[1] + theta[2])),
        residual_rms=rms,
        signal_rms=sig,
        windows=n,
    )


def _best_dead_band(
    s: Series, v: np.ndarray, win: tuple[np.ndarray, np.ndarray], half: int, hi: float
) -> float:
    """The dead band of least residual: a grid, then a golden section around the best point."""

    def cost(db: float) -> float:
        return _solve(s, v, db, win, half)[1]

    grid = np.linspace(0.0, hi, 31)
    costs = [cost(float(d)) for d in grid]
    i = int(np.argmin(costs))
    a, b = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = cost(c), cost(d)
    for _ in range(30):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = cost(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = cost(d)
    return max(0.0, 0.5 * (a + b))


def fitted_params(base: MotorParams, fit: Fit) -> MotorParams:
    """``base`` with the identified resistance, torque constant and dead band."""
    return replace(
        base,
        resistance_ohm=round(fit.resistance_ohm, 4),
        torque_constant=round(fit.torque_constant, 6),
        dead_band=round(fit.dead_band, 4),
    )
