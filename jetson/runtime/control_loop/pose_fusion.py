"""The runtime's pose: the odometry's, or the pose filter's once an IMU reading or a pose fix
arrives (:mod:`jetson.estimation.pose_filter`).

Each new Feedback's estimate (:class:`~jetson.runtime.control_loop.estimator.State`) becomes one
filter step: the interval's MCU time, the encoder's travel (``Estimator.travel``), the odometry's
heading change and the gyro's rate (:class:`~jetson.estimation.imu.ImuSample`, its ``raw_rate``:
the filter owns the bias). The state the runtime uses is the estimate with the filter's ``x, y,
theta``; the speed, steering and everything else stay the estimator's (the velocity loop controls
the wheel). Fixes stamped on the host clock are put on the Feedback clock through the MCU clock
sync (:class:`~jetson.runtime.control_loop.estimator.McuClock`).

With ``[pose_filter] enabled = false``, or no IMU reading and no fix ever, the pose is the
odometry's unchanged.
"""

from __future__ import annotations

import math
from typing import Any

from jetson.estimation.imu import ImuSample
from jetson.estimation.pose_filter import Fix, PoseFilter, PoseFilterConfig, Step
from jetson.runtime.control_loop.estimator import State
from jetson.runtime.nav.pose_fix_input import HostFix

NAN3 = (math.nan, math.nan, math.nan)


class PoseFusion:
    """Odometry + IMU + fixes -> the pose the runtime tracks with."""

    def __init__(self, cfg: PoseFilterConfig, wheelbase: float):
        self.cfg = cfg
        self.filter = PoseFilter(cfg, wheelbase)
        self._prev: tuple[float, float, float] | None = None  # (t, travel, odometry theta) of the last step
        self.state: State | None = None

    @property
    def engaged(self) -> bool:
        return self.filter.engaged

    def calibrating_gyro(self, imu: ImuSample | None) -> bool:
        """An IMU reads and its bias is not yet known to ``start_bias_dps`` (a start's arm waits)."""
        if imu is None or not self.cfg.enabled or not self.filter.engaged:
            return False
        return self.filter.bias_sigma() > math.radians(self.cfg.start_bias_dps)

    def yaw_rate(self, imu: ImuSample | None) -> float | None:
        """The gyro's yaw rate less the filter's bias (rad/s); None without a reading or a trusted bias."""
        if imu is None or not self.filter.engaged or not self.filter.gyro_trusted:
            return None
        return imu.raw_rate - float(self.filter.x[3])

    def rehearse(self) -> None:
        """A dry run of the filter's last step (nothing kept): see PoseFilter.rehearse."""
        if self.cfg.enabled:
            self.filter.rehearse()

    def restart(self) -> None:
        """The MCU restarted (its clock and counts start again): the next estimate starts a new interval."""
        self._prev = None

    def update(self, s: State, travel: float, imu: ImuSample | None) -> State:
        """The fused state for the new estimate ``s`` (the estimator's travel then, its IMU reading)."""
        f = self.filter
        if not self.cfg.enabled:
            return s
        if not f.engaged and imu is not None:
            f.engage(s.t, s.x, s.y, s.theta, imu.bias if imu.bias_known else None)
        elif f.engaged and self._prev is None:
            f.restart(s.t)
        elif f.engaged and self._prev is not None:
            t0, travel0, th0 = self._prev
            f.step(s.t, Step(s.t - t0, travel - travel0, s.theta - th0,
                             None if imu is None else imu.raw_rate, imu is not None and imu.standing))
        self._prev = (s.t, travel, s.theta)
        self.state = self._fused(s)
        return self.state

    def _fused(self, s: State) -> State:
        """``s`` with the filter's pose (``s`` itself while the filter is not engaged)."""
        f = self.filter
        if not f.engaged:
            return s
        x, y, theta = f.x[:3].tolist()
        return s.moved(s.t, x, y, theta, s.delta)

    def fix(self, hf: HostFix, mcu_offset_ns: float | None) -> bool:
        """Apply a host-stamped fix (``mcu_offset_ns``: host minus MCU time, None before a sync)."""
        if not self.cfg.enabled:
            return self.filter.reject("disabled", "[pose_filter] enabled = false")
        if mcu_offset_ns is None:
            return self.filter.reject("no_pose", "no feedback on this connection yet")
        s = self.state
        if not self.filter.engaged and s is not None:  # a fix engages the filter (no IMU: kinematic heading)
            self.filter.engage(s.t, s.x, s.y, s.theta)
        t = (hf.stamp_ns - mcu_offset_ns) * 1e-9
        ok = self.filter.fix(Fix(t, hf.x, hf.y, hf.theta, hf.cov, hf.source))
        if ok and s is not None:  # the newest sample's pose, corrected
            self.state = self._fused(s)
        return ok

    def variances(self) -> tuple[float, float, float]:
        """var(x), var(y) (m^2), var(theta) (rad^2); NaN before the filter engages."""
        if not self.filter.engaged:
            return NAN3
        p = self.filter.p
        return float(p[0, 0]), float(p[1, 1]), float(p[2, 2])

    def as_dict(self) -> dict[str, Any]:
        return self.filter.as_dict()
