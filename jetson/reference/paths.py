"""Reference trajectories with analytic derivatives up to 4th order.

Each class exposes ``derivatives(t)`` (position and its first four time derivatives) and
``sample(t) -> RefSample``. Time starts at 0; the paths are defined for all ``t >= 0``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, Tuple

import numpy as np

from jetson.config import bounded
from jetson.dynamics import RobotParams
from jetson.ops import ARRAY, SCALAR
from jetson.reference.sample import RefSample, sample_from_derivatives

Vec = Tuple[float, float]  # typing's alias: a run-time subscript of tuple needs Python 3.9
WHEELBASE = RobotParams().L  # Table 2 default; pass the robot's L


class ReferencePath(Protocol):
    """What the runtime (:mod:`jetson.runtime.control_loop.runner`, the MCAP log's path) and the simulator
    (:mod:`sim.engine`) read of a trajectory; :class:`Trajectory` and its paths are the ones."""

    def sample(self, t: float) -> RefSample:
        """Reference at time ``t`` (s): pose, ``w_r``, ``ẇ_r``."""

    def sample_many(self, t) -> RefSample:
        """References at an array of times: a RefSample whose fields are arrays."""


class Trajectory:
    """Base: ``sample(t)`` from ``derivatives(t)``; ``L`` is the wheelbase used for ``δ_r``."""

    L: float = WHEELBASE

    def derivatives(self, t, xp=SCALAR) -> tuple[Vec, Vec, Vec, Vec, Vec]:
        raise NotImplementedError

    def sample(self, t: float) -> RefSample:
        """Reference at time ``t`` (s): pose, ``w_r``, ``ẇ_r`` (see :class:`RefSample`)."""
        return sample_from_derivatives(float(t), self.derivatives(float(t)), self.L)

    def sample_many(self, t) -> RefSample:
        """References at an array of times: a RefSample whose fields are arrays."""
        t = np.asarray(t, dtype=float)
        return sample_from_derivatives(t, self.derivatives(t, ARRAY), self.L, ARRAY)


@dataclass(frozen=True)
class Circle(Trajectory):
    """Eq. 58: ``x_r = R sin(c t)``, ``y_r = −R cos(c t) + R`` (R = 1.5 m, c = 0.4 rad/s)."""

    radius: float = bounded(1.5, 0.0, 1e4, lo_open=True, unit="m")
    rate: float = bounded(0.4, 0.0, 100.0, lo_open=True, unit="rad/s")
    L: float = bounded(WHEELBASE, 0.0, 10.0, lo_open=True, unit="m")

    def derivatives(self, t, xp=SCALAR):
        R, c = self.radius, self.rate
        s, co = xp.sin(c * t), xp.cos(c * t)
        return ((R * s, -R * co + R), (R * c * co, R * c * s), (-R * c * c * s, R * c * c * co),
                (-R * c ** 3 * co, -R * c ** 3 * s), (R * c ** 4 * s, -R * c ** 4 * co))


@dataclass(frozen=True)
class Lemniscate(Trajectory):
    """Figure-eight (lemniscate of Gerono): ``x = A sin(c t)``, ``y = (A/2) sin(2 c t)``."""

    size: float = bounded(1.5, 0.0, 1e4, lo_open=True, unit="m", doc="half width A")
    rate: float = bounded(0.25, 0.0, 100.0, lo_open=True, unit="rad/s")
    L: float = bounded(WHEELBASE, 0.0, 10.0, lo_open=True, unit="m")

    def derivatives(self, t, xp=SCALAR):
        A, c = self.size, self.rate
        s1, c1 = xp.sin(c * t), xp.cos(c * t)
        s2, c2 = xp.sin(2 * c * t), xp.cos(2 * c * t)
        h, w = A / 2.0, 2.0 * c
        return ((A * s1, h * s2), (A * c * c1, h * w * c2), (-A * c * c * s1, -h * w * w * s2),
                (-A * c ** 3 * c1, -h * w ** 3 * c2), (A * c ** 4 * s1, h * w ** 4 * s2))


def _phi(z, xp=SCALAR):
    return xp.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def _Phi(z, xp=SCALAR):
    return 0.5 * (1.0 + xp.erf(z / math.sqrt(2.0)))


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """A smooth path through user waypoints: the constant-speed polyline through them,
    smoothed in time by a Gaussian of width ``blend`` (closed form with erf, C∞).

    Straight stretches are followed exactly; a corner of turn angle ψ is rounded: the path passes
    at ``2 sin(ψ/2) · speed · blend / √(2π)`` from the waypoint (0.56 · speed · blend for 90°), with
    a speed dip to ``speed · cos(ψ/2)``. Keep ``blend`` large enough for the steering limit. Before the
    first waypoint and after the last, the path continues straight.
    """

    points: tuple[Vec, ...] = ((0.0, 0.0), (4.0, 0.0), (4.0, 12.0))
    speed: float = bounded(0.6, 0.0, 100.0, lo_open=True, unit="m/s")
    blend: float = bounded(1.0, 0.0, 100.0, lo_open=True, unit="s")
    L: float = bounded(WHEELBASE, 0.0, 10.0, lo_open=True, unit="m")
    _knots: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        pts = [(float(x), float(y)) for x, y in self.points]
        if len(pts) < 2:
            raise ValueError("a waypoint path needs at least 2 points")
        vels, times, t = [], [], 0.0
        for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
            d = math.hypot(x1 - x0, y1 - y0)
            if d <= 0.0:
                raise ValueError("consecutive waypoints must differ")
            vels.append(((x1 - x0) / d * self.speed, (y1 - y0) / d * self.speed))
            times.append(t)
            t += d / self.speed
        for a, b in zip(vels, vels[1:]):
            if a[0] * b[0] + a[1] * b[1] <= -0.999 * self.speed ** 2:
                raise ValueError("a waypoint path cannot reverse (turn of 180 degrees)")
        jumps = tuple((tk, vb[0] - va[0], vb[1] - va[1])
                      for tk, va, vb in zip(times[1:], vels, vels[1:]))
        object.__setattr__(self, "_knots", (pts[0], vels[0], jumps))

    def derivatives(self, t, xp=SCALAR):
        (x0, y0), (vx, vy), jumps = self._knots
        sg = self.blend
        p = [x0 + vx * t, y0 + vy * t]
        d1, d2, d3, d4 = [vx, vy], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        for tk, dvx, dvy in jumps:
            z = (t - tk) / sg
            P, f = _Phi(z, xp), _phi(z, xp)
            psi = sg * (z * P + f)       # ∫ Φ: the smoothed ramp (t − t_k)+
            g1, g2, g3 = f / sg, -z * f / sg ** 2, (z * z - 1.0) * f / sg ** 3
            for i, dv in ((0, dvx), (1, dvy)):
                p[i] += dv * psi
                d1[i] += dv * P
                d2[i] += dv * g1
                d3[i] += dv * g2
                d4[i] += dv * g3
        return tuple(p), tuple(d1), tuple(d2), tuple(d3), tuple(d4)


def line_turn(L: float = WHEELBASE, speed: float = 0.6) -> Waypoints:
    """A straight line, a smooth 90° left turn, and a straight line again."""
    return Waypoints(points=((0.0, 0.0), (4.0, 0.0), (4.0, 12.0)), speed=speed, blend=1.0, L=L)


def waypoint_path(points: Sequence[Vec], speed: float = 0.6, blend: float = 1.0,
                  L: float = WHEELBASE) -> Waypoints:
    """Smooth path through ``points`` at ``speed`` (see :class:`Waypoints`)."""
    return Waypoints(points=tuple((float(x), float(y)) for x, y in points), speed=speed, blend=blend, L=L)
