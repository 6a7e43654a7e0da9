"""Sampled-data velocity controllers: Adaptive-NFTSMC (the paper's), NFTSMC, ANFTSMC, SMC.

Each controller tracks ``w_r = [v_r, ω_r]`` (Eq. 22: ``e = w − w_r``) and returns ``T`` (Eq. 57).

Integration rule (stated once, used by all): the integrators ``∫e`` and the adapted gains
(``ε̂`` of Eq. 34, ``k̂`` of ANFTSMC) advance by the trapezoidal rule between committed samples,
``I(t) = I(t_c) + (t − t_c)(e(t_c) + e(t))/2``. ``ė`` (needed by Eq. 33) is the backward difference
``(e(t) − e(t_c))/(t − t_c)``, optionally low-pass filtered (``limits.edot_filter_tau``, for
hardware). A call with ``advance=True`` (the default: what the robot does every cycle) commits
the sample; ``advance=False`` evaluates the law at ``t`` from the last committed sample without
committing (the simulator's RK4 stages 2-4), so the same object runs per RK4 stage or at a fixed
rate with zero-order hold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from jetson.control.gains import AdaptiveNftsmcGains, AnftsmcGains, NftsmcGains, SmcGains
from jetson.control.laws import (
    adaptive_gain,
    model_inversion,
    soft_sign,
    surface_terms,
)
from jetson.control.ops import SCALAR
from jetson.dynamics import ModelConstants, RobotParams


@dataclass(frozen=True)
class ControlOutput:
    """One controller evaluation. ``torque = [T_drive (N), T_steer (N m)]``; all arrays shape (2,)."""

    torque: np.ndarray
    s: np.ndarray
    k1_hat: np.ndarray
    k2_hat: np.ndarray
    eps_hat: float
    e: np.ndarray
    valid: bool = True


class SampledController:
    """Bookkeeping shared by all laws: errors, trapezoidal integrals, ė estimate, commits, clamps."""

    name = ""

    def __init__(self, gains, robot: RobotParams | None = None, xp=SCALAR):
        self.gains = gains
        self.robot = robot or RobotParams()
        self.model = ModelConstants.of(self.robot)
        self.xp = xp
        self._lim = lim = gains.limits
        self._dmax = self.robot.delta_max
        # the clamp bounds as one tuple: read once per evaluation (hot path)
        self._bounds = (lim.error_max, -lim.error_max, lim.integral_max, -lim.integral_max, lim.edot_max,
                        -lim.edot_max, lim.edot_filter_tau, lim.torque_drive_max, -lim.torque_drive_max,
                        lim.torque_steer_max, -lim.torque_steer_max)
        self._consts = self._law_constants()
        self.reset()

    def _law_constants(self) -> tuple:
        """Gains a law reads at every evaluation, as one tuple (read once per call: hot path)."""
        return ()

    def _adapt_initial(self) -> tuple:
        return ()

    def reset(self) -> None:
        """Forget all history: ``∫e = 0``, adapted gains at their initial values."""
        self._started = False
        self._t = 0.0
        self._e = (0.0, 0.0)
        self._ie = (0.0, 0.0)
        self._ed = (0.0, 0.0)
        self._adapt = self._adapt_initial()
        self._rates = tuple(0.0 for _ in self._adapt)
        self.diag = (0.0,) * 7  # s1, s2, k1a, k1b, k2a, k2b, eps of the last evaluation

    def _trapezoid(self, dt: float, rates: tuple) -> tuple:
        hi, clip, hdt = self._lim.adapt_max, self.xp.clip, 0.5 * dt
        if len(rates) == 1:  # Adaptive-NFTSMC's ε̂ alone: no loop (hot path)
            return (clip(self._adapt[0] + hdt * (self._rates[0] + rates[0]), 0.0, hi),)
        return tuple([clip(a + hdt * (r0 + r), 0.0, hi)
                      for a, r0, r in zip(self._adapt, self._rates, rates, strict=True)])

    def torque(self, t: float, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance: bool = True):
        """Fast path: ``(T1, T2)`` from floats (or arrays of runs). Inputs are trusted to be finite
        and physical (the simulator's); :meth:`step` sanitises them first."""
        clip = self.xp.clip
        em, nem, im, nim, dm, ndm, tau, tdm, ntdm, tsm, ntsm = self._bounds
        e1 = clip(v - v_r, nem, em)
        e2 = clip(omega - omega_r, nem, em)
        if not self._started:
            self._t, self._e = t, (e1, e2)
        dt = t - self._t
        if dt > 0.0:
            (c1, c2), (i1, i2) = self._e, self._ie
            hdt = 0.5 * dt
            ie1 = clip(i1 + hdt * (c1 + e1), nim, im)
            ie2 = clip(i2 + hdt * (c2 + e2), nim, im)
            r1, r2 = (e1 - c1) / dt, (e2 - c2) / dt
            if tau > 0.0:
                d1, d2 = self._ed
                a = dt / (tau + dt)
                r1, r2 = d1 + a * (r1 - d1), d2 + a * (r2 - d2)
            ed1, ed2 = clip(r1, ndm, dm), clip(r2, ndm, dm)
        else:
            (ie1, ie2), (ed1, ed2) = self._ie, self._ed
        T1, T2, adapt, rates = self._law(dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega,
                                         vdot_r, omegadot_r)
        T1 = clip(T1, ntdm, tdm)
        T2 = clip(T2, ntsm, tsm)
        if advance or not self._started:
            self._started = True
            self._t, self._e, self._ie, self._ed = t, (e1, e2), (ie1, ie2), (ed1, ed2)
            self._adapt, self._rates = adapt, rates
        return T1, T2

    def _sanitise(self, v, omega, delta, vdot_r, omegadot_r) -> tuple:
        """Clamp measured speeds, δ and ``ẇ_r`` to physical bounds (finite torque for any finite input)."""
        clip, lim = self.xp.clip, self._lim
        sm, am = lim.speed_max, lim.accel_max
        return (clip(v, -sm, sm), clip(omega, -sm, sm), clip(delta, -self._dmax, self._dmax),
                clip(vdot_r, -am, am), clip(omegadot_r, -am, am))

    def step(self, t: float, w: Sequence[float], delta: float, ref, advance: bool = True) -> ControlOutput:
        """One sample: time (s), measured ``w = (v, ω)``, steering angle δ (rad), reference.

        ``ref`` has attributes ``v, omega, v_dot, omega_dot`` (a :class:`jetson.reference.RefSample`).
        A non-finite input yields zero torque, ``valid=False``, and leaves the state untouched.
        """
        vals = (t, w[0], w[1], delta, ref.v, ref.omega, ref.v_dot, ref.omega_dot)
        if not all(math.isfinite(float(x)) for x in vals):
            return _rejected()
        t, v, om, de, vr, wr, vd, wd = (float(x) for x in vals)
        v, om, de, vd, wd = self._sanitise(v, om, de, vd, wd)
        T1, T2 = self.torque(t, v, om, de, vr, wr, vd, wd, advance=advance)
        if not (math.isfinite(T1) and math.isfinite(T2)):  # cannot happen with the clamps; never move on it
            return _rejected()
        s1, s2, ka, kb, qa, qb, eps = self.diag
        (e1, e2) = self._e if advance else (float(w[0]) - ref.v, float(w[1]) - ref.omega)
        return ControlOutput(np.array([T1, T2]), np.array([s1, s2]), np.array([ka, kb]),
                             np.array([qa, qb]), float(eps), np.array([e1, e2]))

    def _law(self, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr):
        """``(T1, T2, adapted states, their rates)`` from integrals, errors, ė, δ, w and ẇ_r."""
        raise NotImplementedError


def _rejected() -> ControlOutput:
    """Zero torque, flagged invalid: what a rejected sample returns."""
    z = np.zeros(2)
    return ControlOutput(z, z.copy(), z.copy(), z.copy(), 0.0, z.copy(), valid=False)


class AdaptiveNftsmc(SampledController):
    """The paper's Adaptive-NFTSMC, Eq. 57 with Eq. 24, 33, 34 (as a rate), 47-49."""

    name = "adaptive-nftsmc"

    def _law_constants(self) -> tuple:
        g = self.gains
        return (g.k1, g.lambda1, g.eta1, g.k2, g.lambda2, g.eta2, g.eta3, g.sigma)

    def _adapt_initial(self) -> tuple:
        return (0.0,)  # ε̂(0) = 0 (errata: Eq. 34 is a rate)

    def _law(self, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr):
        sg, xp = self.gains.surface, self.xp
        k1, l1, n1, k2, l2, n2, eta3, sigma = self._consts
        s1, x1, q1 = surface_terms(ie1, e1, sg, xp)  # Eq. 24, ξ⁻¹χ of Eq. 25, Eq. 34's terms
        s2, x2, q2 = surface_terms(ie2, e2, sg, xp)
        rate = eta3 * (q1 + q2)  # Eq. 34
        (eps,) = self._trapezoid(dt, (rate,))
        k1a = adaptive_gain(e1, k1, l1, n1, xp)  # Eq. 33
        k1b = adaptive_gain(e2, k1, l1, n1, xp)
        k2a = adaptive_gain(ed1, k2, l2, n2, xp)
        k2b = adaptive_gain(ed2, k2, l2, n2, xp)
        u1 = -k1a * s1 - (k2a + eps) * soft_sign(s1, sigma, xp) + vdr - x1
        u2 = -k1b * s2 - (k2b + eps) * soft_sign(s2, sigma, xp) + odr - x2
        T1, T2 = model_inversion(self.model, delta, v, omega, u1, u2, xp)  # Eq. 57
        self.diag = (s1, s2, k1a, k1b, k2a, k2b, eps)
        return T1, T2, (eps,), (rate,)


class Nftsmc(SampledController):
    """NFTSMC of Eq. 28: fixed ``K1, K2``; sign(s) as printed unless ``sigma > 0``."""

    name = "nftsmc"

    def _law(self, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr):
        g, sg, xp = self.gains, self.gains.surface, self.xp
        s1, x1, _ = surface_terms(ie1, e1, sg, xp)  # Eq. 24, ξ⁻¹χ of Eq. 25
        s2, x2, _ = surface_terms(ie2, e2, sg, xp)
        u1 = -g.k1 * s1 - g.k2 * soft_sign(s1, g.sigma, xp) + vdr - x1
        u2 = -g.k1 * s2 - g.k2 * soft_sign(s2, g.sigma, xp) + odr - x2
        T1, T2 = model_inversion(self.model, delta, v, omega, u1, u2, xp)  # Eq. 28, T = B̄⁻¹τ
        self.diag = (s1, s2, g.k1, g.k1, g.k2, g.k2, 0.0)
        return T1, T2, (), ()


class Anftsmc(SampledController):
    """ANFTSMC baseline (literature form, see sim/README.md): NFTSM surface of Yang & Yang (2011),
    identical to Eq. 24, fixed linear reaching gain, and per-channel switching gains adapted by
    ``dk̂_i/dt = γ |s_i|`` (Huang, Kuo & Chang 2008), with the boundary layer of Eq. 47."""

    name = "anftsmc"

    def _adapt_initial(self) -> tuple:
        return (self.gains.k2_initial, self.gains.k2_initial)

    def _law(self, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr):
        g, sg, xp = self.gains, self.gains.surface, self.xp
        s1, x1, _ = surface_terms(ie1, e1, sg, xp)
        s2, x2, _ = surface_terms(ie2, e2, sg, xp)
        rates = (g.gamma * xp.abs(s1), g.gamma * xp.abs(s2))
        ka, kb = self._trapezoid(dt, rates)
        u1 = -g.k1 * s1 - ka * soft_sign(s1, g.sigma, xp) + vdr - x1
        u2 = -g.k1 * s2 - kb * soft_sign(s2, g.sigma, xp) + odr - x2
        T1, T2 = model_inversion(self.model, delta, v, omega, u1, u2, xp)
        self.diag = (s1, s2, g.k1, g.k1, ka, kb, 0.0)
        return T1, T2, (ka, kb), rates


class Smc(SampledController):
    """Classical SMC baseline: linear surface ``s = e + c ∫e``, ``ṡ = −k1 s − k2 s/(|s|+σ)``
    by model inversion (equivalent control ``−c e`` plus reaching law)."""

    name = "smc"

    def _law(self, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr):
        g, xp = self.gains, self.xp
        s1 = e1 + g.c * ie1
        s2 = e2 + g.c * ie2
        u1 = -g.k1 * s1 - g.k2 * soft_sign(s1, g.sigma, xp) + vdr - g.c * e1
        u2 = -g.k1 * s2 - g.k2 * soft_sign(s2, g.sigma, xp) + odr - g.c * e2
        T1, T2 = model_inversion(self.model, delta, v, omega, u1, u2, xp)
        self.diag = (s1, s2, g.k1, g.k1, g.k2, g.k2, 0.0)
        return T1, T2, (), ()


CONTROLLERS = {
    AdaptiveNftsmc.name: (AdaptiveNftsmc, AdaptiveNftsmcGains),
    Nftsmc.name: (Nftsmc, NftsmcGains),
    Anftsmc.name: (Anftsmc, AnftsmcGains),
    Smc.name: (Smc, SmcGains),
}
