"""The Mega's IMU as the host reads it: Feedback's raw means to SI in the robot frame, the gyro's
bias calibrated whenever the robot stands.

Feedback (protocol v4) carries the means of the IMU samples since the previous Feedback:
``gyro_z`` (LSB; ``deg/s = gyro_z / IMU_GYRO_LSB_PER_DPS``), ``accel_x``, ``accel_y`` (``g = raw /
IMU_ACCEL_LSB_PER_G``) on the part's own axes, and ``imu_samples`` (0: no IMU, or none since). The
part is mounted flat, z up, turned by ``[imu] mount_yaw_deg`` about z from the robot's x axis
(forward): the yaw rate is the part's z, the robot's accelerations are the part's x/y turned by
that angle. ``gyro_scale`` multiplies the part's rate (a sensitivity calibrated by turning the
robot a known angle; 1: the datasheet's).

The gyro's bias (the MPU-6050's is up to +-20 deg/s at power-up, a few hundredths of that after
a warm-up, and it walks) is the mean of the rate while the robot stands: the wheel and the
steering encoders still for ``standstill_s``, then every standing Feedback refines it (a running
mean over ``bias_window_s``). A bias known to 0.01 deg/s turns the heading by 0.25 deg in 25 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jetson.config import bounded
from protocol.messages import IMU_ACCEL_LSB_PER_G, IMU_GYRO_LSB_PER_DPS, Feedback

G = 9.80665  # m/s^2 per g
RAD_PER_LSB = math.radians(1.0 / IMU_GYRO_LSB_PER_DPS)
MPS2_PER_LSB = G / IMU_ACCEL_LSB_PER_G


@dataclass(frozen=True)
class ImuConfig:
    """``[imu]``: the Mega's IMU (protocol v4 Feedback), if there is one."""

    present: bool = bounded(True, doc="use the IMU when the Mega reports one (Capabilities.IMU, "
                                      "imu_samples > 0); false: the odometry alone, as before")
    mount_yaw_deg: float = bounded(0.0, -180.0, 180.0, unit="deg",
                                   doc="the part's x axis from the robot's forward axis, about z (up)")
    gyro_scale: float = bounded(1.0, 0.5, 1.5, doc="the part's rate times this is the true rate")
    standstill_s: float = bounded(0.5, 0.05, 10.0, unit="s",
                                  doc="encoders still this long: the robot stands, the gyro's bias is read")
    bias_window_s: float = bounded(30.0, 0.5, 600.0, unit="s",
                                   doc="the bias is the mean rate over at most this much standing time")


@dataclass(frozen=True)
class ImuSample:
    """One Feedback's IMU reading in the robot frame (SI), the bias already taken off the rate."""

    yaw_rate: float  # rad/s, about z (up), bias-corrected
    accel_x: float  # m/s^2, forward
    accel_y: float  # m/s^2, left
    raw_rate: float  # rad/s, before the bias
    bias: float  # rad/s, the bias taken off
    bias_known: bool  # the robot has stood long enough for a bias
    standing: bool = False  # the encoders have been still for standstill_s (the rate is the bias)


class ImuReader:
    """Feedback -> :class:`ImuSample`, with the gyro bias from the standing times (MCU time)."""

    def __init__(self, cfg: ImuConfig):
        self.cfg = cfg
        c, s = math.cos(math.radians(cfg.mount_yaw_deg)), math.sin(math.radians(cfg.mount_yaw_deg))
        self._rot = (c, s)
        self.reset()

    def reset(self) -> None:
        """A restarted MCU (its IMU configured afresh): the bias is learnt again."""
        self._still_since: float | None = None
        self._t: float | None = None
        self._last: tuple[int, int] | None = None
        self._n = 0.0
        self.bias = 0.0
        self.bias_known = False

    def update(self, t: float, fb: Feedback) -> ImuSample | None:
        """The reading of ``fb`` at MCU time ``t`` (s); None without an IMU sample in it (or with
        ``[imu] present = false``)."""
        if not self.cfg.present or fb.imu_samples <= 0:
            self._last = (fb.drive_count, fb.steer_count)
            return None
        rate = fb.gyro_z * RAD_PER_LSB * self.cfg.gyro_scale
        counts = (fb.drive_count, fb.steer_count)
        still = self._last is not None and counts == self._last
        self._last = counts
        if not still:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = t
        standing = still and self._still_since is not None and t - self._still_since >= self.cfg.standstill_s
        if standing:
            self._learn(rate, t)
        self._t = t
        c, s = self._rot
        ax, ay = fb.accel_x * MPS2_PER_LSB, fb.accel_y * MPS2_PER_LSB
        return ImuSample(rate - self.bias, c * ax - s * ay, s * ax + c * ay, rate, self.bias, self.bias_known,
                         standing)

    def _learn(self, rate: float, t: float) -> None:
        # a running mean over at most bias_window_s of standing Feedbacks: an old bias fades (it walks)
        dt = t - self._t if self._t is not None and t > self._t else 0.01
        self._n = min(self._n + 1.0, max(1.0, self.cfg.bias_window_s / dt))
        self.bias += (rate - self.bias) / self._n
        self.bias_known = True
