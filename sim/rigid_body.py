"""The simulated CLMR plant: one fixed-step RK4 step of Eq. 5 + Eq. 19, and the steering hard stop."""

from __future__ import annotations

import numpy as np

from jetson.dynamics import ModelConstants, state_derivative
from jetson.ops import ARRAY, SCALAR


def rk4_step(k: ModelConstants, st: list, h: float, inputs, xp=SCALAR) -> list:
    """Classical RK4 on ``st = [x, y, θ, δ, v, ω]``.

    ``inputs(stage, s) -> (T1, T2)`` gives the applied inputs at stage 0..3 (times ``t, t+h/2,
    t+h/2, t+h``) for the stage state ``s``: a controller per stage, or a held value (ZOH).
    Written out per component (no per-stage lists): a third of the cost for one run.
    """
    f = state_derivative
    x, y, th, de, v, om = st
    h2 = 0.5 * h
    T1, T2 = inputs(0, st)
    a1, b1, c1, d1, e1, f1 = f(k, th, de, v, om, T1, T2, xp)
    s2 = [x + h2 * a1, y + h2 * b1, th + h2 * c1, de + h2 * d1, v + h2 * e1, om + h2 * f1]
    T1, T2 = inputs(1, s2)
    a2, b2, c2, d2, e2, f2 = f(k, s2[2], s2[3], s2[4], s2[5], T1, T2, xp)
    s3 = [x + h2 * a2, y + h2 * b2, th + h2 * c2, de + h2 * d2, v + h2 * e2, om + h2 * f2]
    T1, T2 = inputs(2, s3)
    a3, b3, c3, d3, e3, f3 = f(k, s3[2], s3[3], s3[4], s3[5], T1, T2, xp)
    s4 = [x + h * a3, y + h * b3, th + h * c3, de + h * d3, v + h * e3, om + h * f3]
    T1, T2 = inputs(3, s4)
    a4, b4, c4, d4, e4, f4 = f(k, s4[2], s4[3], s4[4], s4[5], T1, T2, xp)
    w = h / 6.0
    return [x + w * (a1 + 2.0 * (a2 + a3) + a4), y + w * (b1 + 2.0 * (b2 + b3) + b4),
            th + w * (c1 + 2.0 * (c2 + c3) + c4), de + w * (d1 + 2.0 * (d2 + d3) + d4),
            v + w * (e1 + 2.0 * (e2 + e3) + e4), om + w * (f1 + 2.0 * (f2 + f3) + f4)]


def steering_stop(delta, omega, dmax: float, xp=SCALAR):
    """Hard stop at ``|δ| = δ_max`` (Sec. 4): δ clamped, an outward steering rate set to 0 (inelastic)."""
    if xp is SCALAR:
        if delta > dmax:
            return dmax, min(omega, 0.0)
        if delta < -dmax:
            return -dmax, max(omega, 0.0)
        return delta, omega
    over, under = delta > dmax, delta < -dmax
    omega = np.where(over, np.minimum(omega, 0.0), np.where(under, np.maximum(omega, 0.0), omega))
    return ARRAY.clip(delta, -dmax, dmax), omega
