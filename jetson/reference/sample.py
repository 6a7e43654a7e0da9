"""Reference sample and the path-to-reference kinematics (Eq. 59-60 for any smooth planar path)."""

from __future__ import annotations

from dataclasses import dataclass

from jetson.ops import SCALAR


@dataclass(frozen=True)
class RefSample:
    """Reference at time ``t``: pose, velocities ``w_r = (v, omega)`` and ``ẇ_r = (v_dot, omega_dot)``.

    ``omega`` is the steering rate ``δ̇_r`` (Eq. 59), ``theta_dot`` the yaw rate (Eq. 60).
    """

    t: float
    x: float
    y: float
    theta: float
    v: float
    delta: float
    omega: float
    theta_dot: float
    v_dot: float
    omega_dot: float


def sample_from_derivatives(t, d, L: float, xp=SCALAR) -> RefSample:
    """Eq. 59-60 generalised: from ``d = ((x, y), (ẋ, ẏ), (ẍ, ÿ), (x⃛, y⃛), (x⁗, y⁗))`` to a RefSample.

    ``v = |ṗ|``, ``θ = atan2(ẏ, ẋ)``, curvature ``κ = (ẋÿ − ẏẍ)/v³``, ``θ̇ = v κ``,
    ``δ = atan(L κ)`` (= atan2(θ̇ L, v), Eq. 60), ``ω = δ̇``, ``ω̇ = δ̈`` by the chain rule.
    Works on floats or, with ``xp=ARRAY``, on arrays of times.
    """
    (x, y), (x1, y1), (x2, y2), (x3, y3), (x4, y4) = d
    q = x1 * x1 + y1 * y1
    v = xp.sqrt(q)
    c = x1 * y2 - y1 * x2
    c1 = x1 * y3 - y1 * x3
    c2 = x2 * y3 + x1 * y4 - y2 * x3 - y1 * x4
    q1 = 2.0 * (x1 * x2 + y1 * y2)
    q2 = 2.0 * (x2 * x2 + y2 * y2 + x1 * x3 + y1 * y3)
    k = c / (q * v)
    k1 = c1 / (q * v) - 1.5 * c * q1 / (q * q * v)
    k2 = (c2 / (q * v) - 3.0 * c1 * q1 / (q * q * v) + 3.75 * c * q1 * q1 / (q ** 3 * v)
          - 1.5 * c * q2 / (q * q * v))
    den = 1.0 + (L * k) ** 2
    delta = xp.atan(L * k)
    ddelta = L * k1 / den
    dddelta = L * k2 / den - 2.0 * L ** 3 * k * k1 * k1 / (den * den)
    return RefSample(t=t, x=x, y=y, theta=xp.atan2(y1, x1), v=v, delta=delta, omega=ddelta,
                     theta_dot=v * k, v_dot=q1 / (2.0 * v), omega_dot=dddelta)
