"""The simulated CLMR plant: one fixed-step RK4 step of Eq. 5 + Eq. 19, and the steering hard stop."""

from __future__ import annotations

import numpy as np

from jetson.control.ops import SCALAR
from jetson.dynamics import ModelConstants, state_derivative


def rk4_step(k: ModelConstants, st: list, h: float, inputs, xp=SCALAR) -> list:
    """Classical RK4 on ``st = [x, y, θ, δ, v, ω]``.

    ``inputs(stage, s) -> (T1, T2)`` gives the applied inputs at stage 0..3 (times ``t, t+h/2,
    t+h/2, t+h``) for the stage state ``s``: a controller per stage, or a held value (ZOH).
    """

    def f(s, stage):
        T1, T2 = inputs(stage, s)
        return state_derivative(k, s[2], s[3], s[4], s[5], T1, T2, xp)

    k1 = f(st, 0)
    k2 = f([a + 0.5 * h * b for a, b in zip(st, k1, strict=True)], 1)
    k3 = f([a + 0.5 * h * b for a, b in zip(st, k2, strict=True)], 2)
    k4 = f([a + h * b for a, b in zip(st, k3, strict=True)], 3)
    return [
        a + (h / 6.0) * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(st, k1, k2, k3, k4, strict=True)
    ]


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
    return np.clip(delta, -dmax, dmax), omega
