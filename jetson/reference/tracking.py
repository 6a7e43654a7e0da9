"""Pose-tracking outer loop: pose error in the robot frame -> corrected ``(v_r, ω_r)``.

Kanayama-type law (Y. Kanayama, Y. Kimura, F. Miyazaki, T. Noguchi, "A stable tracking control
method for an autonomous mobile robot", IEEE ICRA 1990), written for the car-like robot, whose
yaw rate is set through the steering angle and whose velocity loop tracks the steering *rate*::

    e_x =  cos θ (x_r − x) + sin θ (y_r − y)          (along-track, robot frame)
    e_y = −sin θ (x_r − x) + cos θ (y_r − y)          (cross-track)
    e_θ = wrap(θ_r − θ)
    v_c = v_r cos e_θ + k_x e_x
    θ̇_c = θ̇_r + v_r (k_y e_y + k_θ sin e_θ)            (Kanayama)
    δ_c = atan(L θ̇_c / v_c)                           (bicycle model, Eq. 3)
    ω_c = δ̇_r + k_δ (δ_c − δ)                          (steering-angle loop -> steering rate)

Departure: ``ẇ_r`` handed to the velocity controller stays the nominal trajectory's (the
correction's own derivative is left to the velocity loop's feedback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jetson.config import bounded
from jetson.dynamics import RobotParams
from jetson.ops import SCALAR
from jetson.reference.sample import RefSample

_ROBOT = RobotParams()  # defaults only: callers replace L and delta_max_deg with their robot's


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the outer loop. Defaults: cross-track natural frequency ``v_r √k_y`` ≈ 5 rad/s
    at 0.6 m/s, damping ``k_θ v_r / (2 v_r √k_y)`` ≈ 1, steering loop 4x faster."""

    k_x: float = bounded(5.0, 0.0, 1e3, unit="1/s", doc="along-track gain")
    k_y: float = bounded(70.0, 0.0, 1e4, unit="1/m^2", doc="cross-track gain")
    k_theta: float = bounded(17.0, 0.0, 1e3, unit="1/m", doc="heading gain")
    k_delta: float = bounded(20.0, 0.0, 1e4, unit="1/s", doc="steering-angle loop gain")
    v_min: float = bounded(0.05, 0.0, 10.0, lo_open=True, unit="m/s",
                           doc="|v_c| floor used to turn a yaw rate into a steering angle")
    delta_max_deg: float = bounded(_ROBOT.delta_max_deg, 0.0, 80.0, lo_open=True, unit="deg",
                                   doc="δ_c clamp: set it to the robot's")
    L: float = bounded(_ROBOT.L, 0.0, 10.0, lo_open=True, unit="m", doc="wheelbase: set it to the robot's")


def wrap_angle(a: float) -> float:
    """Angle in [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def pose_error(ref: RefSample, x, y, theta, xp=SCALAR):
    """``(e_x, e_y, e_θ)``: reference pose minus robot pose, in the robot frame (Kanayama 1990)."""
    dx, dy = ref.x - x, ref.y - y
    c, s = xp.cos(theta), xp.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref.theta - theta)


def track(ref: RefSample, x: float, y: float, theta: float, delta: float,
          g: TrackingGains = TrackingGains()) -> RefSample:
    """Corrected reference for the velocity controller: ``ref`` with ``v``, ``omega`` replaced.

    A non-finite pose returns ``ref`` unchanged (open-loop reference) rather than propagating NaN.
    """
    if not all(math.isfinite(a) for a in (x, y, theta, delta)):
        return ref
    v_c, omega_c = track_velocities(ref, x, y, theta, delta, g)
    # the constructor, not dataclasses.replace (several times cheaper: once per control cycle)
    return RefSample(ref.t, ref.x, ref.y, ref.theta, v_c, ref.delta, omega_c, ref.theta_dot, ref.v_dot,
                     ref.omega_dot)


def track_velocities(ref: RefSample, x, y, theta, delta, g: TrackingGains = TrackingGains(), xp=SCALAR):
    """``(v_c, ω_c)`` of the law in the module docstring (floats, or arrays of runs with ``xp=ARRAY``)."""
    ex, ey, eth = pose_error(ref, x, y, theta, xp)
    v_c = ref.v * xp.cos(eth) + g.k_x * ex
    yaw_c = ref.theta_dot + ref.v * (g.k_y * ey + g.k_theta * xp.sin(eth))
    v_den = xp.where(xp.abs(v_c) >= g.v_min, v_c, xp.copysign(g.v_min, v_c))
    dmax = math.radians(g.delta_max_deg)
    delta_c = xp.clip(xp.atan(g.L * yaw_c / v_den), -dmax, dmax)
    return v_c, ref.omega + g.k_delta * (delta_c - delta)
