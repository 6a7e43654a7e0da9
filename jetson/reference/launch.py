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
``[reference] max_accel`` (``v_0``: the path's speed at its start). Departure from the paper: its
reference starts at full speed (Section 4); this is the runtime's, never ``clmr sim``'s or
``clmr paper``'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


@dataclass(frozen=True)
class FromRest:
    """``path`` started from rest over ``ramp_s`` seconds (see the module)."""

    path: ReferencePath
    ramp_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(f"a launch ramp needs a positive duration, not {self.ramp_s!r} s")

    def _warp(self, t, xp_min):
        """``(tau, rho, rho')`` at ``t`` (rho' is 0 from u = 1 on, where the smoothstep is flat)."""
        T = self.ramp_s
        u = xp_min(t / T, 1.0)
        rho, drho = _rho(u)
        return T * _tau(u) + (t - T) * (u >= 1.0), rho, drho / T

    def sample(self, t: float) -> RefSample:
        """The reference at time ``t`` (s), the path's at ``tau(t)``."""
        t = max(0.0, float(t))
        tau, rho, slope = self._warp(t, min)
        return _warped(t, self.path.sample(float(tau)), float(rho), float(slope))

    def sample_many(self, t) -> RefSample:
        t = np.maximum(np.asarray(t, dtype=float), 0.0)
        tau, rho, slope = self._warp(t, np.minimum)
        return _warped(t, self.path.sample_many(tau), rho, slope)


def _warped(t, p: RefSample, rho, slope) -> RefSample:
    return RefSample(t=t, x=p.x, y=p.y, theta=p.theta, v=p.v * rho, delta=p.delta, omega=p.omega * rho,
                     theta_dot=p.theta_dot * rho, v_dot=p.v_dot * rho * rho + p.v * slope,
                     omega_dot=p.omega_dot * rho * rho + p.omega * slope)


def from_rest(path: ReferencePath, max_accel: float) -> ReferencePath:
    """``path`` started from rest within ``max_accel`` (m/s^2); 0: the path as it is."""
    if max_accel <= 0.0:
        return path
    v0 = abs(path.sample(0.0).v)
    return FromRest(path, RHO_PEAK_SLOPE * v0 / max_accel) if v0 > 0.0 else path
