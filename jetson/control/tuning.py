"""Gains for the loop's sample rate and delay, per channel (departure from the paper; derivation in
jetson/control/README.md, "Gains for the sample rate and the delay").

Near the sliding surface one channel's error obeys ``ė ≈ −G e`` with
``G = (K̂1 + (K̂2 + ε̂)/σ) ∂s/∂e``: Eq. 33's terminal gain and the slope of Eq. 47's soft sign at
``s = 0``, through Eq. 24's ``∂s/∂e = β (a/b) |e|^{a/b−1}``, times the model's inertia over the
plant's (Eq. 57 inverts the model's). Sampled every ``T`` with zero-order hold and ``d = τ/T``
samples of delay, ``e_{k+1} = e_k − G T e_{k−d}`` is stable iff ``G T < 2 sin(π / (2 (2d + 1)))``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# the plant's inertia may be this fraction of the model's, per channel (drive: the mass with its
# payload; steer: the steering's small inertia I_w = 2 I_wzz, the least certain of the robot's)
INERTIA_FLOOR = (0.8, 0.7)
# share of the predicted horizon the prediction leaves uncompensated: the plant's departure from the
# nominal model over the horizon (an inertia 1.5 x the model's leaves a third of the predicted change
# of ω unpredicted; a fourth covers the realistic spec's spread, sim/README.md)
PREDICTION_RESIDUAL = 0.25
# the tracking law's steering-angle loop (ω_r = ω_ref + k_δ (δ_c − δ), jetson/reference) around the
# steering channel: at most this share of the channel's loop gain (a cascade's inner loop is faster)
CASCADE_SHARE = 0.5


class ChannelBounds(NamedTuple):
    """``k1_max`` (Eq. 33) and ``slope_max`` (Eq. 47) per channel, ``(drive, steer)``: floats, or
    arrays of runs."""

    k1_max: tuple
    slope_max: tuple


def loop_gain_limit(period: float, delay):
    """``Ḡ = sin(π / (2 (2d + 1))) / T`` with ``d = delay / T``: half the largest ``G`` that keeps
    ``e_{k+1} = e_k − G T e_{k−d}`` stable (gain margin 2). ``delay``: a float or an array of runs."""
    d = np.maximum(np.asarray(delay, dtype=float), 0.0) / period
    out = np.sin(np.pi / (2.0 * (2.0 * d + 1.0))) / period
    return float(out) if out.ndim == 0 else out


def effective_delay(delay, lag: float = 0.0, predicted: bool = False):
    """The delay the gains are derived for: the transport ``delay`` plus the velocity estimate's ``lag``
    (half its window), or :data:`PREDICTION_RESIDUAL` of that when a predictor compensates it."""
    total = np.asarray(delay, dtype=float) + lag
    out = PREDICTION_RESIDUAL * total if predicted else total
    return float(out) if out.ndim == 0 else out


def channel_bounds(gains, period: float, delay, inertia_floor: tuple = INERTIA_FLOOR) -> ChannelBounds:
    """Per channel ``i``: ``K̂1 ≤ ρ_i Ḡ / (β (a/b))`` and ``(K̂2 + ε̂)/σ ≤ ρ_i Ḡ / (β (a/b))``
    (``ρ_i``: :data:`INERTIA_FLOOR`), each at ``|∂s/∂e| = β (a/b)`` (|e| ~ 1). Each term alone keeps
    gain margin 2 against the lightest plant; both at their bound, the margin of the sum is 1 at
    ``|e| ~ 1`` and grows as ``|e|^{1−a/b}`` below (the soft sign's part fades with ``∂s/∂e``)."""
    g = gains.surface
    per = loop_gain_limit(period, delay) / (g.beta * g.a_over_b)
    bound = tuple(rho * per for rho in inertia_floor)
    return ChannelBounds(bound, bound)


def rate_aware(ctrl, period: float, delay, lag: float = 0.0, predicted: bool = False) -> ChannelBounds | None:
    """Bound ``ctrl``'s gains for this loop (:meth:`~jetson.control.controllers.AdaptiveNftsmc.bound_gains`);
    controllers without these gains (the baselines) are left unchanged (None)."""
    if not hasattr(ctrl, "bound_gains"):
        return None
    b = channel_bounds(ctrl.gains, period, effective_delay(delay, lag, predicted))
    ctrl.bound_gains(*b)
    return b


def steering_angle_gain(k_delta: float, period: float, delay) -> float:
    """The tracking law's ``k_δ`` for this loop: at most :data:`CASCADE_SHARE` of the steering channel's
    loop gain ``ρ_steer Ḡ`` (the slowest run's, for a batch), so that the steering angle's loop around
    the channel stays the slower of the two."""
    g = float(np.min(loop_gain_limit(period, delay)))
    return min(k_delta, CASCADE_SHARE * INERTIA_FLOOR[1] * g)
