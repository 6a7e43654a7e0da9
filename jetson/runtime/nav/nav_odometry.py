"""Odometry for a navigation stack, from the runtime's estimate (REP-103/105 conventions).

Frames: the pose is the robot's rear-axle midpoint (``base_link``, x forward, y left, z up) in
``odom``, the frame where the estimator started (x forward of the start pose, counter-clockwise
yaw); the twist is in ``base_link``: ``linear.x = v``, ``angular.z`` the yaw rate
``v tan(delta) / L`` (Eq. 3). The heading is the estimator's continuous one; the quaternion is
its yaw about z (Eq. 1, 3: a planar robot).

Covariances (row-major 6x6 over x, y, z, roll, pitch, yaw): once the pose filter is engaged (an
IMU reading, a pose fix: jetson/estimation/pose_filter.py) its variances of x, y and the yaw (the
cycle record's ``var_x``, ``var_y``, ``var_theta``). Before, and without it, the estimator integrates
encoder counts (dead reckoning), whose error grows with the distance travelled (slip, wheel radius and
wheelbase errors), so the pose's standard deviations grow linearly with it:
``sigma_xy = POS_SIGMA0 + POS_DRIFT * s``, ``sigma_yaw = YAW_SIGMA0 + YAW_DRIFT * s`` (2 % and
0.02 rad per metre: wheel odometry on a hard floor; tune them for your floor, they are a fusion
filter's weights, not a measurement). The planar robot's z, roll and pitch (and the twist's
vertical and roll/pitch rates) are not measured: ``UNMEASURED`` (1e6), the value ROS's odometry
publishers use so that a filter ignores them. The lateral speed is known instead: a car-like
robot's ``vy`` is 0 by its rolling constraint (Eq. 1, no side slip), so it gets a small variance
(``LATERAL_V_VARIANCE``) and a filter (robot_localization) may fuse it. Twist: v from counts over a window
(``V_SIGMA``), the yaw rate from v and the steering angle (``YAW_RATE_SIGMA``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

POS_SIGMA0 = 0.001  # m
POS_DRIFT = 0.02  # m of sigma per m travelled
YAW_SIGMA0 = 0.001  # rad
YAW_DRIFT = 0.02  # rad of sigma per m travelled
V_SIGMA = 0.01  # m/s
YAW_RATE_SIGMA = 0.02  # rad/s
UNMEASURED = 1e6
LATERAL_V_VARIANCE = 1e-4  # (m/s)^2: vy = 0 by the no-side-slip constraint, give or take 1 cm/s


class Odometry(NamedTuple):
    """One odometry sample: pose in ``odom``, twist in ``base_link``, covariances row-major 6x6."""

    stamp_ns: int  # host monotonic time of the measurement
    x: float
    y: float
    yaw: float
    quaternion: tuple[float, float, float, float]  # (x, y, z, w)
    v: float
    yaw_rate: float
    delta: float  # steering angle (rad)
    omega: float  # steering rate (rad/s)
    travel: float  # m travelled (absolute) since the start
    pose_covariance: tuple[float, ...]
    twist_covariance: tuple[float, ...]


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """The rotation by ``yaw`` about z as a quaternion (x, y, z, w)."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def diagonal(*d: float) -> tuple[float, ...]:
    """A 6x6 row-major matrix with diagonal ``d``."""
    out = [0.0] * 36
    for i, x in enumerate(d):
        out[7 * i] = x
    return tuple(out)


def pose_covariance(travel: float) -> tuple[float, ...]:
    sxy = POS_SIGMA0 + POS_DRIFT * travel
    syaw = YAW_SIGMA0 + YAW_DRIFT * travel
    return diagonal(sxy * sxy, sxy * sxy, UNMEASURED, UNMEASURED, UNMEASURED, syaw * syaw)


TWIST_COVARIANCE = diagonal(V_SIGMA ** 2, LATERAL_V_VARIANCE, UNMEASURED, UNMEASURED, UNMEASURED,
                            YAW_RATE_SIGMA ** 2)


class OdometryTrack:
    """Turns successive estimates into :class:`Odometry` samples (keeps the distance travelled)."""

    def __init__(self, wheelbase: float):
        self.L = wheelbase
        self.travel = 0.0
        self._last: tuple[float, float] | None = None

    def sample(self, stamp_ns: int, x: float, y: float, theta: float, v: float, delta: float,
               omega: float, variances: tuple[float, float, float] | None = None) -> Odometry | None:
        """The odometry of one estimate; None when it has no pose (link down: NaN). ``variances``:
        the fused pose's (x, y, theta; the pose filter's), else the dead-reckoning model's."""
        if not all(math.isfinite(a) for a in (x, y, theta, v, delta)):
            return None
        if self._last is not None:
            self.travel += math.hypot(x - self._last[0], y - self._last[1])
        self._last = (x, y)
        cov = (diagonal(variances[0], variances[1], UNMEASURED, UNMEASURED, UNMEASURED, variances[2])
               if variances is not None and all(math.isfinite(a) for a in variances)
               else pose_covariance(self.travel))
        return Odometry(stamp_ns, x, y, theta, yaw_quaternion(theta), v, v * math.tan(delta) / self.L, delta,
                        omega if math.isfinite(omega) else 0.0, self.travel, cov,
                        TWIST_COVARIANCE)  # Eq. 3: yaw rate
