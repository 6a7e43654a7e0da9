"""What the controller measures in ``clmr sim``: quantised encoders (``--encoder-cpr N``) and
measurement noise (``--noise SCALE``), sampled once per control period.

- Encoders (as on the robot, :mod:`jetson.motor` and the runtime's estimator): the drive encoder
  counts the rear wheel's travel, the steering encoder the steering angle from the centred position,
  both ``floor(position · cpr · n / 2π + 1/2)`` (the count whose centre is nearest, as
  :meth:`jetson.motor.Encoder.counts`: a floor would read the steering half a count low) with the
  nominal transmission ratios ``n``; ``v`` and ``ω``
  are count differences over the estimator's velocity window (at least one control period,
  ``[estimator] velocity_window_ms`` = 10 ms) divided by its length, ``δ`` is the steering count.
- Noise: zero-mean Gaussian, independent per sample, with the standard deviations of
  :class:`NoiseStd` times ``noise``, on ``v, ω, δ`` and on the pose ``x, y, θ`` the tracking law
  reads. The pose is the plant's (a localisation system's reading) plus that noise: the robot's
  odometry drift is not modelled. Each run draws its noise from its own stream
  (``numpy.random.default_rng([seed, 1])``), so a run's result does not depend on its batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jetson.config import bounded
from jetson.motor import MotorsConfig, drive_actuator, steer_actuator
from jetson.ops import SCALAR, FloatOrArray

VELOCITY_WINDOW_S = 0.010  # the runtime's default [estimator] velocity_window_ms


@dataclass(frozen=True)
class NoiseStd:
    """``[scenario.noise]``: standard deviations of the measurement noise at ``noise = 1``."""

    v: float = bounded(0.005, 0.0, 10.0, unit="m/s", doc="drive speed")
    omega: float = bounded(0.02, 0.0, 100.0, unit="rad/s", doc="steering rate")
    delta: float = bounded(0.001, 0.0, 1.0, unit="rad", doc="steering angle")
    xy: float = bounded(0.0005, 0.0, 1.0, unit="m", doc="position, each axis")
    theta: float = bounded(0.001, 0.0, 1.0, unit="rad", doc="heading")


class Sensors:
    """Measurements ``[x, y, θ, δ, v, ω]`` of a run or a batch at each control sample."""

    def __init__(self, motors: MotorsConfig, cpr, noise, std: NoiseStd, seeds: list, samples: int,
                 period: float, xp=SCALAR):
        self.xp = xp
        self.scalar = xp is SCALAR
        self.period = period
        self.window = int(round(velocity_window(period) / period))  # control samples
        cpr_a = np.asarray(cpr, dtype=float)
        self.quantised = bool(np.any(cpr_a > 0))
        self.exact: FloatOrArray = cpr_a <= 0  # runs without encoders (batch; a bool for one run)
        two_pi = 2.0 * math.pi
        self.cpu_d: FloatOrArray
        self.cpu_s: FloatOrArray  # counts per m and per rad: arrays of runs, floats for one run
        self.cpu_d = np.where(self.exact, 1.0, cpr_a) * drive_actuator(motors).ratio / two_pi  # counts per m
        self.cpu_s = np.where(self.exact, 1.0, cpr_a) * steer_actuator(motors).ratio / two_pi  # per rad
        if self.scalar:
            self.cpu_d, self.cpu_s, self.exact = float(self.cpu_d), float(self.cpu_s), bool(self.exact)
        self._counts: list = []  # (drive, steer) counts of the last samples
        scale = np.asarray(noise, dtype=float) * np.ones(len(seeds))
        self.noisy = bool(np.any(scale > 0))
        if self.noisy:
            sd = np.array([std.xy, std.xy, std.theta, std.delta, std.v, std.omega])
            draws = [np.random.default_rng([int(s), 1]).standard_normal((samples + 1, 6)) for s in seeds]
            z = np.stack(draws, axis=2) * (sd[None, :, None] * scale[None, None, :])  # (samples, 6, runs)
            self._noise = [list(map(float, row[:, 0])) for row in z] if self.scalar else z

    def measure(self, k: int, st: list, travel) -> list:
        """The measurement at control sample ``k`` of state ``st`` (``travel``: the drive wheel's path)."""
        m = list(st)
        if self.quantised:
            xp = self.xp
            cd, cs = xp_floor(travel * self.cpu_d + 0.5, xp), xp_floor(st[3] * self.cpu_s + 0.5, xp)
            self._counts.append((cd, cs))
            if len(self._counts) > self.window + 1:
                del self._counts[0]
            od, os_ = self._counts[0]
            span = (len(self._counts) - 1) * self.period
            delta_q = cs / self.cpu_s
            if span > 0.0:
                v_q, om_q = (cd - od) / (self.cpu_d * span), (cs - os_) / (self.cpu_s * span)
            else:  # the first sample: no difference yet, the state's own rates
                v_q, om_q = st[4], st[5]
            if self.scalar:
                if not self.exact:
                    m[3], m[4], m[5] = delta_q, v_q, om_q
            else:
                m[3], m[4], m[5] = (np.where(self.exact, st[c], q)
                                    for c, q in ((3, delta_q), (4, v_q), (5, om_q)))
        if self.noisy:
            n = self._noise[k]
            m = [a + b for a, b in zip(m, n, strict=True)]
        return m


def velocity_window(period: float) -> float:
    """The estimator's velocity window at this control period: whole periods, at least 10 ms."""
    return max(1, int(math.ceil(VELOCITY_WINDOW_S / period - 1e-9))) * period


def xp_floor(x, xp):
    """``floor`` for a float or an array."""
    return math.floor(x) if xp is SCALAR else np.floor(x)
