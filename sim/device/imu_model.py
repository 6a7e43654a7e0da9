"""The SIL device's IMU: an MPU-6050 class part as the firmware reads it (arduino/clmr_firmware/src/imu.h).

The plant hands it the truth at the IMU's site every firmware sample (the grid of ``kImuSamplePeriodUs``):
yaw rate and the specific force along the robot's x and y (:class:`ImuTruth`). Each sample is what the
part outputs, in raw LSB on its own axes (the protocol's ``IMU_GYRO_LSB_PER_DPS`` and
``IMU_ACCEL_LSB_PER_G``):

    raw = round(LSB * ((1 + scale) * u_part + bias + n)),   u_part = R(-mounting_yaw) u_robot,

with a gyro bias that walks (``b += walk * sqrt(dt) * N(0, 1)`` per sample: a rate random walk), white
noise ``n`` of the datasheet's noise density over the part's low-pass filter (``sigma = density *
sqrt(pi / 2 * dlpf_hz)``, a first-order filter's noise bandwidth), clipped to the i16 range (a clipped
sample is *saturated*). :meth:`ImuModel.take` gives what the firmware puts in a Feedback: the means of
the samples since the last take, rounded to nearest (halves away from zero, as ``imu.cpp``), their
number, and whether one saturated.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from protocol import IMU_ACCEL_LSB_PER_G, IMU_GYRO_LSB_PER_DPS

from .device_config import ImuParams
from .fw_headers import IMU_SAMPLE_PERIOD_US

GRAVITY = 9.80665  # m/s^2 per g (the datasheet's g)
SAMPLE_PERIOD_S = IMU_SAMPLE_PERIOD_US * 1e-6
I16 = (-0x8000, 0x7FFF)


@dataclass(frozen=True)
class ImuTruth:
    """The truth at the IMU's site, robot axes (x forward, y left, z up): yaw rate, specific force."""

    yaw_rate: float = 0.0  # rad/s
    accel_x: float = 0.0  # m/s^2
    accel_y: float = 0.0  # m/s^2


@dataclass(frozen=True)
class ImuReading:
    """What one Feedback carries: raw means since the previous one (part axes), their count, saturation."""

    gyro_z: int = 0
    accel_x: int = 0
    accel_y: int = 0
    samples: int = 0
    saturated: bool = False


def mean_rounded(total: int, n: int) -> int:
    """``total / n`` rounded to nearest, halves away from zero (the firmware's integer mean)."""
    half = n // 2
    return (total + half) // n if total >= 0 else -((-total + half) // n)


class ImuModel:
    """The part's error model and the firmware's sums (one per plant; its own random numbers)."""

    def __init__(self, p: ImuParams, seed: int) -> None:
        self.p = p
        self._rng = random.Random(seed * 1_000_003 + 0x1A0)  # apart from the plant's noise sequence
        self.gyro_bias_dps = p.gyro_bias_dps
        bandwidth = math.sqrt(0.5 * math.pi * p.dlpf_hz)
        self._gyro_sigma_dps = p.gyro_noise_dps_rt_hz * bandwidth
        self._accel_sigma_g = p.accel_noise_ug_rt_hz * 1e-6 * bandwidth
        yaw = math.radians(p.mounting_yaw_deg)
        self._cos, self._sin = math.cos(yaw), math.sin(yaw)
        self._sums = [0, 0, 0]
        self._count = 0
        self._saturated = False

    def _raw(self, value: float, lsb: float) -> tuple[int, bool]:
        q = round(value * lsb)
        clipped = min(I16[1], max(I16[0], q))
        return clipped, clipped in I16

    def sample(self, truth: ImuTruth) -> None:
        """One sample of the part (the firmware's 500 Hz read): noise, bias walk, scale, mounting, clip."""
        p, g = self.p, self._rng.gauss
        if p.gyro_bias_walk_dps_rt_s > 0.0:
            self.gyro_bias_dps += p.gyro_bias_walk_dps_rt_s * math.sqrt(SAMPLE_PERIOD_S) * g(0.0, 1.0)
        rate_dps = math.degrees(truth.yaw_rate)
        gz = (1.0 + p.gyro_scale_error) * rate_dps + self.gyro_bias_dps + g(0.0, self._gyro_sigma_dps)
        ax_g, ay_g = truth.accel_x / GRAVITY, truth.accel_y / GRAVITY
        part_x = self._cos * ax_g + self._sin * ay_g  # the part's x: the robot's turned by mounting_yaw
        part_y = -self._sin * ax_g + self._cos * ay_g
        ax = (1.0 + p.accel_scale_error) * part_x + p.accel_bias_x_mg * 1e-3 + g(0.0, self._accel_sigma_g)
        ay = (1.0 + p.accel_scale_error) * part_y + p.accel_bias_y_mg * 1e-3 + g(0.0, self._accel_sigma_g)
        raws = (self._raw(gz, IMU_GYRO_LSB_PER_DPS), self._raw(ax, IMU_ACCEL_LSB_PER_G),
                self._raw(ay, IMU_ACCEL_LSB_PER_G))
        if self._count < 0xFF:  # the firmware keeps the first 255 of a long period
            for i, (raw, _) in enumerate(raws):
                self._sums[i] += raw
            self._count += 1
        self._saturated = self._saturated or any(sat for _, sat in raws)

    def take(self) -> ImuReading:
        """The means since the last take (the Feedback's fields), and a fresh start."""
        n = self._count
        s = self._sums
        gz, ax, ay = (mean_rounded(v, n) if n else 0 for v in s)
        out = ImuReading(gz, ax, ay, samples=n, saturated=self._saturated)
        self._sums, self._count, self._saturated = [0, 0, 0], 0, False
        return out
