"""A path started from rest: the same points, reached on a time warp whose speed rises smoothly.

The packaged paths (Eq. 58's circle, the lemniscate) start at full speed, which a robot at rest
cannot follow: the drive asks for more force than the tyres hold and the wheels spin. Here the
path is followed on a warped clock ``tau(t)``: ``tau' = rho(t / T)`` rises from 0 to 1 over
``T`` as the 7th-order smoothstep ``rho(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7`` (zero slope,
curvature and jerk at both ends, so the reference's ``w_r`` and ``ẇ_r`` stay continuous), then
``tau = t - T/2``. The pose, heading and steering angle are the path's at ``tau`` (the shape does
not change); by the chain rule ``v = v_p rho``, ``ω = ω_p rho``, ``θ̇ = θ̇_p rho``,
``v̇ = v̇_p rho^2 + v_p rho'``, ``ω̇ = ω̇_p rho^2 + ω_p rho'``. The peak of ``rho'`` is
``35/16`` per ``T``: ``T = 35 v_0 / (16 a_max)`` keeps the launch's acceleration within
``[reference] max_accel`` (``v_0``: the path's speed at its start).

Before that, the steering: a robot at rest stands with its wheels centred, and a path that starts
on a curve (the circle at ``atan(L / R)``, the lemniscate at full lock) would otherwise set off with
the steering still on its way, off the path (58 mm in the lemniscate's first 2 s). For ``steer_s``
the reference stands at the path's start with ``delta = delta_0 rho(t / steer_s)`` (the same
smoothstep: ``omega = delta_0 rho' / steer_s``), ``steer_s = 35 |delta_0| / (16 omega_max)`` within
``[reference] max_steer_rate``; the launch's clock starts after it. Departure from the paper: its
reference starts at full speed (Section 4); this is the runtime's, never ``clmr sim``'s or
``clmr paper``'s.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, field
from typing import Any

import numpy as np

from jetson.reference.paths import ReferencePath
from jetson.reference.sample import RefSample

RHO_PEAK_SLOPE = 35.0 / 16.0  # max of rho'(u) on [0, 1], at u = 1/2


def _rho(u):
    """tau'(t) for u = t / T in [0, 1], and its derivative by u."""
    u2 = u * u
    return (u2 * u2 * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u2 * u),
            u2 * u * (140.0 - 420.0 * u + 420.0 * u2 - 140.0 * u2 * u))


def _tau(u):
    """The integral of rho from 0 to u (``T`` times it is tau); 1/2 at u = 1."""
    u2 = u * u
    return u2 * u2 * u * (7.0 - 14.0 * u + 10.0 * u2 - 2.5 * u2 * u)


def _warp(t, ramp_s: float, xp_min):
    """``(tau, rho, rho')`` ``t`` s into a ramp of ``ramp_s`` from rest (rho' is 0 from u = 1 on, where
    the smoothstep is flat); ``xp_min``: ``min`` for a float, ``np.minimum`` for an array."""
    u = xp_min(t / ramp_s, 1.0)
    rho, drho = _rho(u)
    return ramp_s * _tau(u) + (t - ramp_s) * (u >= 1.0), rho, drho / ramp_s


@dataclass(frozen=True)
class FromRest:
    """``path`` started from rest over ``ramp_s`` seconds (see the module)."""

    path: ReferencePath
    ramp_s: float
    steer_s: float = 0.0  # the steering set to the path's start angle first (0: none)
    _start: RefSample = field(init=False, repr=False, compare=False)  # the path at 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(f"a launch ramp needs a positive duration, not {self.ramp_s!r} s")
        if not (math.isfinite(self.steer_s) and self.steer_s >= 0.0):
            raise ValueError(f"a steering phase needs a duration of 0 or more, not {self.steer_s!r} s")
        object.__setattr__(self, "_start", self.path.sample(0.0))

    def sample(self, t: float) -> RefSample:
        """The reference at time ``t`` (s): the steering phase, then the path's at ``tau(t - steer_s)``."""
        t = max(0.0, float(t))
        if t < self.steer_s:
            return RefSample(*(float(v) for v in astuple(self._steering(t))))
        tau, rho, slope = _warp(t - self.steer_s, self.ramp_s, min)
        return warped(t, self.path.sample(float(tau)), float(rho), float(slope))

    def sample_many(self, t) -> RefSample:
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        tau, rho, slope = _warp(np.maximum(t - self.steer_s, 0.0), self.ramp_s, np.minimum)
        out = warped(t, self.path.sample_many(tau), rho, slope)
        if self.steer_s > 0.0 and np.any(t < self.steer_s):
            first = t < self.steer_s
            st = self._steering(t)
            out = RefSample(*(np.where(first, a, b) for a, b in zip(astuple(st), astuple(out))))
        return out

    def _steering(self, t: Any) -> RefSample:
        """The steering phase at ``t`` (< steer_s): at the path's start, the angle rising to its own."""
        p0 = self._start
        u = np.minimum(np.asarray(t, dtype=float) / self.steer_s, 1.0)
        rho, drho = _rho(u)
        d2rho = u * u * (420.0 - 1680.0 * u + 2100.0 * u * u - 840.0 * u * u * u)
        zero = 0.0 * u
        return RefSample(t=t, x=p0.x + zero, y=p0.y + zero, theta=p0.theta + zero, v=zero,
                         delta=p0.delta * rho, omega=p0.delta * drho / self.steer_s, theta_dot=zero,
                         v_dot=zero, omega_dot=p0.delta * d2rho / self.steer_s ** 2)


def warped(t, p: RefSample, rho, slope) -> RefSample:
    """The path's sample ``p`` on a clock running at ``rho`` (its rate) rising at ``slope`` per second:
    the chain rule of the module's doc, the sample's time ``t``."""
    return RefSample(t=t, x=p.x, y=p.y, theta=p.theta, v=p.v * rho, delta=p.delta, omega=p.omega * rho,
                     theta_dot=p.theta_dot * rho, v_dot=p.v_dot * rho * rho + p.v * slope,
                     omega_dot=p.omega_dot * rho * rho + p.omega * slope)


@dataclass(frozen=True)
class AlongStart:
    """``path`` turned about its start point so that it starts along the odometry's x axis, the
    heading the robot has where it stands (the estimator's origin): a car-like robot cannot turn on
    the spot, and a path that starts 45 deg off its heading (the lemniscate) began with a swerve of
    tens of mm. The shape, the speeds and the steering are the path's."""

    path: ReferencePath
    _turn: tuple[float, float, float] = field(init=False, repr=False, compare=False)  # x0, y0, angle

    def __post_init__(self) -> None:
        p0 = self.path.sample(0.0)
        object.__setattr__(self, "_turn", (float(p0.x), float(p0.y), -float(p0.theta)))

    def _turned(self, r: RefSample) -> RefSample:
        x0, y0, phi = self._turn
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = r.x - x0, r.y - y0
        return RefSample(r.t, x0 + c * dx - s * dy, y0 + s * dx + c * dy, r.theta + phi, r.v, r.delta,
                         r.omega, r.theta_dot, r.v_dot, r.omega_dot)

    def sample(self, t: float) -> RefSample:
        return self._turned(self.path.sample(t))

    def sample_many(self, t) -> RefSample:
        return self._turned(self.path.sample_many(t))


def along_start(path: ReferencePath) -> ReferencePath:
    """``path`` starting along the x axis (:class:`AlongStart`; itself if it already does)."""
    return AlongStart(path) if abs(float(path.sample(0.0).theta)) > 1e-12 else path


def from_rest(path: ReferencePath, max_accel: float, max_steer_rate: float = 0.0) -> ReferencePath:
    """``path`` started from rest within ``max_accel`` (m/s^2; 0: the path as it is), its steering
    first set to the start's angle within ``max_steer_rate`` (rad/s; 0: no steering phase)."""
    if max_accel <= 0.0:
        return path
    p0 = path.sample(0.0)
    v0 = abs(p0.v)
    if v0 <= 0.0:
        return path
    steer_s = RHO_PEAK_SLOPE * abs(p0.delta) / max_steer_rate if max_steer_rate > 0.0 else 0.0
    return FromRest(path, ramp_time(v0, max_accel), steer_s)


class RisingSpeedLimit:
    """A streamed reference speed (the navigation inputs: UDP, ROS) whose magnitude rises within
    ``max_accel``, the packaged paths' launch limit: a teleop step from rest to 1 m/s held the drive
    at the tyres' force limit (14.2 N) without it, 5.5 N at most with it. It falls at once (a stop, a
    slower command, a timeout is never delayed: the drive-force limit bounds the braking), and a
    reversal passes through rest.
    ``max_accel`` 0: the speed as it comes."""

    def __init__(self, max_accel: float):
        self.max_accel = max_accel
        self.reset()

    def reset(self, v: float = 0.0) -> None:
        """Start from speed ``v`` (an arm: the robot's measured speed)."""
        self.v = v if math.isfinite(v) else 0.0
        self._t: float | None = None

    def step(self, v_target: float, t: float, commit: bool = True) -> tuple[float, float]:
        """(v, v_dot) at time ``t`` (s) toward ``v_target`` (m/s); a non-finite target passes through.
        ``commit=False``: the same answer, the ramp left where it was (a read-out)."""
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        v, v_dot = self._next(v_target, dt)
        if commit:
            self._t = t
            self.v = v if math.isfinite(v) else self.v
        return v, v_dot

    def _next(self, v_target: float, dt: float) -> tuple[float, float]:
        if self.max_accel <= 0.0 or not math.isfinite(v_target):
            return v_target, 0.0
        prev = 0.0 if v_target * self.v < 0.0 else self.v  # a reversal: through rest
        if abs(v_target) <= abs(prev):
            return v_target, 0.0
        rise = min(abs(v_target) - abs(prev), self.max_accel * dt)
        return prev + math.copysign(rise, v_target), math.copysign(rise / dt, v_target) if dt > 0.0 else 0.0


def ramp_time(v: float, max_accel: float) -> float:
    """The time-warp ramp that brings speed ``v`` from rest within ``max_accel`` (0: none)."""
    return RHO_PEAK_SLOPE * abs(v) / max_accel if max_accel > 0.0 and math.isfinite(v) else 0.0


@dataclass
class Resume:
    """A path resumed from rest at its time ``tau0``: the same warp as :class:`FromRest`'s, started
    there (after a pause the robot stands where the path goes on at speed). ``elapsed``: seconds of
    the reference clock since the resume."""

    tau0: float
    ramp_s: float
    elapsed: float = 0.0

    def at(self, offset: float = 0.0) -> tuple[float, float, float]:
        """(the path's time, its rate rho, rho's slope per second), ``offset`` s after now."""
        tau, rho, slope = _warp(max(0.0, self.elapsed + offset), self.ramp_s, min)
        return self.tau0 + tau, rho, slope

    @property
    def done(self) -> bool:
        return self.elapsed >= self.ramp_s
