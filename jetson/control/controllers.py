"""Sampled-data velocity controllers: Adaptive-NFTSMC (the paper's), NFTSMC, ANFTSMC, SMC.

Each controller tracks ``w_r = [v_r, ω_r]`` (Eq. 22: ``e = w − w_r``) and returns ``T`` (Eq. 57).

Integration rule (stated once, used by all): the integrators ``∫e`` and the adapted gains
(``ε̂`` of Eq. 34, ``k̂`` of ANFTSMC) advance by the trapezoidal rule between committed samples,
``I(t) = I(t_c) + (t − t_c)(e(t_c) + e(t))/2``. ``ė`` (needed by Eq. 33) is the backward difference
``(e(t) − e(t_c))/(t − t_c)``, optionally low-pass filtered (``limits.edot_filter_tau``, for
hardware). :meth:`SampledController.update` is the one entry point (robot, SIL runtime, simulator,
batch of runs): a call with ``advance=True`` (the default: what the robot does every cycle) commits
the sample; ``advance=False`` evaluates the law at ``t`` from the last committed sample without
committing (the simulator's RK4 stages 2-4), so the same object runs per RK4 stage or at a fixed
rate with zero-order hold.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np

from jetson.control.gains import AdaptiveNftsmcGains, AnftsmcGains, NftsmcGains, SmcGains
from jetson.control.laws import (
    adaptive_gain,
    model_inversion,
    soft_sign,
    surface_constants,
    surface_terms_of,
)
from jetson.dynamics import ModelConstants, RobotParams
from jetson.ops import SCALAR, FloatOrArray


class LawInputs(NamedTuple):
    """What a control law reads at one evaluation (after the clamps of ``limits``)."""

    dt: Any  # time since the last committed sample (s)
    ie_v: Any  # ∫e of each channel (trapezoidal)
    ie_omega: Any
    e_v: Any  # e = w − w_r (Eq. 22)
    e_omega: Any
    edot_v: Any  # ė estimate (backward difference)
    edot_omega: Any
    delta: Any  # steering angle δ (rad)
    v: Any  # measured w = (v, ω)
    omega: Any
    vdot_r: Any  # reference ẇ_r
    omegadot_r: Any


class LawOutput(NamedTuple):
    """A law's torques (Eq. 57, before the torque clamps), surfaces, gains and adapted states."""

    torque_drive: Any
    torque_steer: Any
    s_v: Any
    s_omega: Any
    k1_v: Any
    k1_omega: Any
    k2_v: Any
    k2_omega: Any
    eps_hat: Any
    adapt: tuple  # adapted states (ε̂, or k̂ per channel) after this evaluation
    rates: tuple  # their rates


class ControlResult(NamedTuple):
    """One :meth:`SampledController.update`: torques (Eq. 57, clamped), the surfaces ``s`` (Eq. 24),
    the gains in use (Eq. 33), ``ε̂`` (Eq. 34) and the clamped errors. Floats, or arrays of runs.

    ``rejected``: the input (or, which the clamps prevent, the output) was not finite; the torques
    are zero and the controller's state was left untouched (batch path: per run, torques only).
    ``ie_v, ie_omega``: the integrals ``∫e`` of this evaluation (committed with it if it commits).
    """

    torque_drive: Any
    torque_steer: Any
    s_v: Any = 0.0
    s_omega: Any = 0.0
    k1_v: Any = 0.0
    k1_omega: Any = 0.0
    k2_v: Any = 0.0
    k2_omega: Any = 0.0
    eps_hat: Any = 0.0
    e_v: Any = 0.0
    e_omega: Any = 0.0
    rejected: Any = False
    ie_v: Any = 0.0  # ∫e of each channel (trapezoidal, after the anti-windup)
    ie_omega: Any = 0.0


class Controller(Protocol):
    """What the runtime (:mod:`jetson.runtime.control_loop.runner`) and the simulator (:mod:`sim.engine`) call
    on a controller; :class:`SampledController` and its laws are the ones. Values are floats (one
    robot) or arrays of runs (``xp=ARRAY``)."""

    name: str  # its name in :data:`CONTROLLERS` (robot.toml's ``controller.name``)
    gains: Any  # its gains dataclass (``gains.limits``: the clamps)

    def reset(self) -> None:
        """Forget all history (at every (re-)arm)."""

    def update(self, t: FloatOrArray, v: FloatOrArray, omega: FloatOrArray, delta: FloatOrArray,
               v_r: FloatOrArray, omega_r: FloatOrArray, vdot_r: FloatOrArray, omegadot_r: FloatOrArray,
               advance: bool = True) -> ControlResult:
        """One sample (committed if ``advance``): the torques (Eq. 57) and the law's terms."""

    def saturation(self, drive: FloatOrArray, steer: FloatOrArray) -> None:
        """The actuator could not deliver the last committed sample's torque (per channel)."""


def _kernels() -> Any:
    """The kernels one robot's controller runs (jetson/control/kernels.py, the law's one definition for
    floats): by default the source as plain Python (5.7 µs per update against 7.4 µs for this class's own
    Python path; no numba import, which with the cache's load adds about 1 s to a process's start);
    ``CLMR_NUMBA_CONTROLLER=1``: the compiled build where numba is installed (2.2 µs per update)."""
    if os.environ.get("CLMR_NUMBA_CONTROLLER") == "1":
        from jetson.control import kernels

        return kernels
    twin = sys.modules.get("jetson.control.kernels_interpreted")
    if twin is not None:
        return twin
    import importlib.util
    from pathlib import Path

    path = str(Path(__file__).with_name("kernels.py"))  # load_interpreted, without importing numba
    spec = importlib.util.spec_from_file_location("jetson.control.kernels_interpreted", path)
    assert spec is not None and spec.loader is not None
    twin = importlib.util.module_from_spec(spec)
    twin.__dict__["_FORCE_INTERPRETED"] = True
    sys.modules[spec.name] = twin
    spec.loader.exec_module(twin)
    return twin


REJECTED = ControlResult(0.0, 0.0, rejected=True)  # zero torque: what a rejected sample returns
_isfinite = math.isfinite
_new = tuple.__new__  # a NamedTuple without its Python-level __new__ (hot path: 4x per RK4 step)


class SampledController:
    """Bookkeeping shared by all laws: errors, trapezoidal integrals, ė estimate, commits, clamps.

    Lifecycle: built configured (gains, robot), :meth:`reset` at every (re-)arm, then one
    :meth:`update` per sample (the only entry point: robot, SIL runtime and simulator alike).
    """

    name = ""

    def __init__(self, gains, robot: RobotParams | None = None, xp=SCALAR):
        self.gains = gains
        self.robot = robot or RobotParams()
        self.model = ModelConstants.of(self.robot)
        self.xp = xp
        self._lim = lim = gains.limits
        self._anti_windup = lim.anti_windup
        dm = self.robot.delta_max
        # the clamp bounds as one tuple: read once per evaluation (hot path)
        self._bounds = (lim.error_max, -lim.error_max, lim.integral_max, -lim.integral_max, lim.edot_max,
                        -lim.edot_max, lim.edot_filter_tau, lim.torque_drive_max, -lim.torque_drive_max,
                        lim.torque_steer_max, -lim.torque_steer_max)
        self._input_bounds = (lim.speed_max, -lim.speed_max, dm, -dm, lim.accel_max, -lim.accel_max)
        self._consts = self._law_constants()
        # one robot: the shared kernel's update (below); None: the Python definition of this class (the
        # batch path's, and the reference tests/sim/test_kernels.py checks the kernel against)
        self._kernel: tuple | None = None
        if xp is SCALAR:
            self._pack_kernel(warm=True)
        self.reset()

    @property
    def kernel(self) -> Callable[..., Any] | None:
        """The kernel function one robot's :meth:`update` runs (None: this class's Python definition)."""
        return None if self._kernel is None else self._kernel[0]

    def use_class_definition(self) -> None:
        """Run this class's own Python definition from now on (the reference the kernel is tested
        against; a batch's path), not the shared kernel."""
        self._kernel = None

    def _pack_kernel(self, warm: bool = False) -> None:
        """One robot's path: :func:`jetson.control.kernels.update`, the law's one definition for floats
        (the simulator's compiled closed loop runs the same functions), compiled where numba is
        installed (``warm``: compiled or loaded from numba's cache now, not at the first sample), plain
        Python otherwise. The state lives in the kernel's flat list/array ``_cs``."""
        K = _kernels()
        kind, c, b, mk, cs = K.pack(self)
        if K.COMPILED:
            if warm:
                K.update(kind, c, b, mk, cs.copy(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True)
            self._kernel, self._cs0 = (K.update, kind, c, b, mk), cs
        else:  # the state as a list of Python floats: several times faster to index than numpy's
            self._kernel, self._cs0 = (K.update, kind, c, b, mk), cs.tolist()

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
        self._sat = (False, False)  # channels saturated since the last committed sample (anti-windup)
        self._t_last = (0.0, 0.0)  # the torques (before the clamps) of the last committed sample
        self._aw = False  # anti-windup acts until the next committed sample
        if self._kernel is not None:
            self._cs = self._cs0.copy()

    @property
    def integrals(self) -> tuple:
        """``(∫e_v, ∫e_ω)`` of the last committed sample (floats, or arrays of runs)."""
        if self._kernel is not None:
            return float(self._cs[4]), float(self._cs[5])
        return self._ie

    def saturation(self, drive, steer) -> None:
        """The actuator could not deliver the last committed sample's torque (per channel: bools, or
        arrays of runs): the runtime's ``Duties.saturated``, the simulator's motor model. Until the
        next committed sample, ∫e of a saturated channel stops winding further and ε̂ is frozen
        (``limits.anti_windup``; the controller's own torque clamps count as saturation too)."""
        if self._kernel is not None:  # the kernel's flags: saturated (2), anti-windup on
            cs = self._cs
            s1, s2 = bool(cs[12]) or bool(drive), bool(cs[13]) or bool(steer)
            cs[12], cs[13] = float(s1), float(s2)
            cs[16] = 1.0 if self._anti_windup and (s1 or s2) else 0.0
            return
        s1, s2 = self._sat[0] | drive, self._sat[1] | steer
        self._sat = (s1, s2)
        self._aw = self._anti_windup and (bool(s1 or s2) if self.xp is SCALAR else bool(np.any(s1 | s2)))

    def _trapezoid(self, dt: float, rates: tuple) -> tuple:
        hi, clip, hdt = self._lim.adapt_max, self.xp.clip, 0.5 * dt
        if len(rates) == 1:  # Adaptive-NFTSMC's ε̂ alone: no loop (hot path)
            out = (clip(self._adapt[0] + hdt * (self._rates[0] + rates[0]), 0.0, hi),)
            if not self._aw:
                return out
        else:
            out = tuple([clip(a + hdt * (r0 + r), 0.0, hi)
                         for a, r0, r in zip(self._adapt, self._rates, rates)])
        if self._aw:  # departure: adapted gains frozen while saturated (anti-windup)
            hold, where = self._sat[0] | self._sat[1], self.xp.where
            out = tuple([where(hold, a, n) for a, n in zip(self._adapt, out)])
        return out

    def update(self, t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance: bool = True
               ) -> ControlResult:
        """One sample: time (s), measured ``w = (v, ω)``, steering angle δ (rad), reference ``w_r``
        and ``ẇ_r``. Floats (one robot) or arrays of shape (N,) (a batch of runs, ``xp=ARRAY``).

        ``advance=True`` commits the sample (once per control cycle); ``advance=False`` evaluates at
        ``t`` from the last committed sample (RK4 stages 2-4). Inputs are sanitised here: a
        non-finite one gives :data:`REJECTED`; measured speeds, δ and ``ẇ_r`` are clamped to
        ``limits`` (finite torque for any finite input).
        """
        if self._kernel is not None:  # one robot: the shared kernel (jetson.control.kernels.update)
            upd, kind, c, b, mk = self._kernel
            r = upd(kind, c, b, mk, self._cs, float(t), float(v), float(omega), float(delta), float(v_r),
                    float(omega_r), float(vdot_r), float(omegadot_r), bool(advance))
            if r[11]:
                return REJECTED
            return _new(ControlResult, (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10],
                                        False, r[12], r[13]))
        if self.xp is SCALAR:
            if not (_isfinite(t) and _isfinite(v) and _isfinite(omega) and _isfinite(delta)
                    and _isfinite(v_r) and _isfinite(omega_r) and _isfinite(vdot_r)
                    and _isfinite(omegadot_r)):
                return REJECTED
            sm, nsm, dm, ndm, am, nam = self._input_bounds
            v = nsm if v < nsm else (sm if v > sm else v)
            omega = nsm if omega < nsm else (sm if omega > sm else omega)
            delta = ndm if delta < ndm else (dm if delta > dm else delta)
            vdot_r = nam if vdot_r < nam else (am if vdot_r > am else vdot_r)
            omegadot_r = nam if omegadot_r < nam else (am if omegadot_r > am else omegadot_r)
            r = self._evaluate(t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance)
            if not (_isfinite(r.torque_drive) and _isfinite(r.torque_steer)):  # the clamps prevent it
                return REJECTED
            return r
        return self._update_batch(t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance)

    def _update_batch(self, t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance) -> ControlResult:
        """:meth:`update` on arrays of runs: a run with a non-finite input gets zero torque and
        ``rejected`` set (the simulator freezes such a run); the others are computed unchanged."""
        clip, sm, nsm, dm, ndm, am, nam = self.xp.clip, *self._input_bounds
        bad = ~np.isfinite(v + omega + delta + v_r + omega_r + vdot_r + omegadot_r + t)
        r = self._evaluate(t, clip(v, nsm, sm), clip(omega, nsm, sm), clip(delta, ndm, dm), v_r, omega_r,
                           clip(vdot_r, nam, am), clip(omegadot_r, nam, am), advance)
        if not bad.any():
            return r._replace(rejected=bad)
        return r._replace(torque_drive=np.where(bad, 0.0, r.torque_drive),
                          torque_steer=np.where(bad, 0.0, r.torque_steer), rejected=bad)

    def _evaluate(self, t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance) -> ControlResult:
        """Errors (Eq. 22), trapezoidal ∫e, ė, the law, the torque clamps; commits if ``advance``."""
        clip = self.xp.clip
        em, nem, im, nim, dm, ndm, tau, tdm, ntdm, tsm, ntsm = self._bounds
        e1 = clip(v - v_r, nem, em)  # Eq. 22
        e2 = clip(omega - omega_r, nem, em)
        if not self._started:
            self._t, self._e = t, (e1, e2)
        dt = t - self._t
        if dt > 0.0:
            (c1, c2), (i1, i2) = self._e, self._ie
            hdt = 0.5 * dt
            ie1 = clip(i1 + hdt * (c1 + e1), nim, im)
            ie2 = clip(i2 + hdt * (c2 + e2), nim, im)
            if self._aw:
                # departure (anti-windup, conditional integration): a saturated channel's ∫e does
                # not wind further (∂T_i/∂∫e_i < 0: integrating an e_i of the torque's opposite
                # sign would push the torque further beyond the limit)
                (s1, s2), (t1, t2), where = self._sat, self._t_last, self.xp.where
                ie1 = where(s1 & ((c1 + e1) * t1 < 0.0), i1, ie1)
                ie2 = where(s2 & ((c2 + e2) * t2 < 0.0), i2, ie2)
            r1, r2 = (e1 - c1) / dt, (e2 - c2) / dt
            if tau > 0.0:
                d1, d2 = self._ed
                a = dt / (tau + dt)
                r1, r2 = d1 + a * (r1 - d1), d2 + a * (r2 - d2)
            ed1, ed2 = clip(r1, ndm, dm), clip(r2, ndm, dm)
        else:
            (ie1, ie2), (ed1, ed2) = self._ie, self._ed
        o = self.law(_new(LawInputs, (dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdot_r, omegadot_r)))
        c1, c2 = clip(o[0], ntdm, tdm), clip(o[1], ntsm, tsm)
        if advance or not self._started:
            self._started = True
            self._t, self._e, self._ie, self._ed = t, (e1, e2), (ie1, ie2), (ed1, ed2)
            self._adapt, self._rates = o.adapt, o.rates
            if self._anti_windup:  # the torque clamps bind: saturated (anti-windup)
                s1, s2 = c1 != o[0], c2 != o[1]
                self._aw = (s1 or s2) if self.xp is SCALAR else bool(np.any(s1 | s2))
                self._sat, self._t_last = (s1, s2), (o[0], o[1])
        return _new(ControlResult, (c1, c2, *o[2:9], e1, e2, False, ie1, ie2))

    def law(self, x: LawInputs) -> LawOutput:
        """Torques, surfaces, gains and adapted states from one evaluation's inputs."""
        raise NotImplementedError


class AdaptiveNftsmc(SampledController):
    """The paper's Adaptive-NFTSMC, Eq. 57 with Eq. 24, 33, 34 (as a rate), 47-49."""

    name = "adaptive-nftsmc"

    def _law_constants(self) -> tuple:
        g = self.gains
        k1_max = (g.k1_max, g.k1_max) if g.k1_max > 0.0 else None  # per channel (drive, steer)
        slope_max = (g.slope_max, g.slope_max) if g.slope_max > 0.0 else None
        return (g.k1, g.lambda1, g.eta1, g.k2, g.lambda2, g.eta2, g.eta3, g.sigma, k1_max, g.leakage,
                surface_constants(g.surface), slope_max)

    def bound_gains(self, k1_max: tuple, slope_max: tuple) -> None:
        """Bound, per channel ``(drive, steer)`` (floats, or arrays of runs), Eq. 33's ``K̂1`` and the
        slope ``(K̂2 + ε̂)/σ`` of Eq. 47's soft sign at ``s = 0``
        (:func:`jetson.control.tuning.channel_bounds`: derived for the loop's rate and delay); a
        smaller bound of the gains (``k1_max``, ``slope_max``) is kept."""
        c, mn = list(self._consts), self.xp.minimum
        for i, new in ((8, k1_max), (11, slope_max)):
            old = c[i]
            c[i] = tuple(new) if old is None else tuple(mn(a, b) for a, b in zip(old, new))
        self._consts = tuple(c)
        if self._kernel is not None:  # the kernel's constants (its state kept)
            self._pack_kernel()

    def _adapt_initial(self) -> tuple:
        return (0.0,)  # ε̂(0) = 0 (errata: Eq. 34 is a rate)

    def law(self, x: LawInputs) -> LawOutput:
        xp = self.xp
        k1, l1, n1, k2, l2, n2, eta3, sigma, k1_max, leak, sc, slope_max = self._consts
        e1, e2 = x.e_v, x.e_omega
        s1, x1, q1 = surface_terms_of(x.ie_v, e1, sc, xp)  # Eq. 24, ξ⁻¹χ of Eq. 25, Eq. 34's terms
        s2, x2, q2 = surface_terms_of(x.ie_omega, e2, sc, xp)
        rate = eta3 * (q1 + q2)  # Eq. 34
        if leak > 0.0:  # departure: σ-modification, dε̂/dt = η3 Σ|s_i||e_i|^{a/b-1} − leakage ε̂
            rate = rate - leak * self._adapt[0]
        (eps,) = self._trapezoid(x.dt, (rate,))
        k1a = adaptive_gain(e1, k1, l1, n1, xp)  # Eq. 33
        k1b = adaptive_gain(e2, k1, l1, n1, xp)
        if k1_max is not None:  # departure: K̂1 bounded for the rate and delay (jetson/control/README.md)
            k1a, k1b = xp.minimum(k1a, k1_max[0]), xp.minimum(k1b, k1_max[1])
        k2a = adaptive_gain(x.edot_v, k2, l2, n2, xp)
        k2b = adaptive_gain(x.edot_omega, k2, l2, n2, xp)
        if slope_max is None:
            u1 = -k1a * s1 - (k2a + eps) * soft_sign(s1, sigma, xp) + x.vdot_r - x1
            u2 = -k1b * s2 - (k2b + eps) * soft_sign(s2, sigma, xp) + x.omegadot_r - x2
        else:  # departure: σ of Eq. 47 widened per channel so that the slope (K̂2 + ε̂)/σ stays bounded
            g1, g2 = k2a + eps, k2b + eps
            u1 = -k1a * s1 - g1 * s1 / (xp.abs(s1) + xp.maximum(sigma, g1 / slope_max[0])) + x.vdot_r - x1
            u2 = -k1b * s2 - g2 * s2 / (xp.abs(s2) + xp.maximum(sigma, g2 / slope_max[1])) + x.omegadot_r - x2
        T1, T2 = model_inversion(self.model, x.delta, x.v, x.omega, u1, u2, xp)  # Eq. 57
        return _new(LawOutput, (T1, T2, s1, s2, k1a, k1b, k2a, k2b, eps, (eps,), (rate,)))


class _FixedGainSmc(SampledController):
    """A law ``u = −k1 s − k̂ sat(s) + ẇ_r − (equivalent term)`` (the baselines), by Eq. 57's inversion."""

    def _surfaces(self, x: LawInputs) -> tuple:
        """``(s1, s2, equivalent term 1, 2)``."""
        raise NotImplementedError

    def _switching(self, x: LawInputs, s1, s2) -> tuple:
        """``(k̂ of each channel, adapted states, their rates)``; fixed ``k2`` by default."""
        k2 = self.gains.k2
        return k2, k2, (), ()

    def law(self, x: LawInputs) -> LawOutput:
        g, xp = self.gains, self.xp
        s1, s2, x1, x2 = self._surfaces(x)
        ka, kb, adapt, rates = self._switching(x, s1, s2)
        u1 = -g.k1 * s1 - ka * soft_sign(s1, g.sigma, xp) + x.vdot_r - x1
        u2 = -g.k1 * s2 - kb * soft_sign(s2, g.sigma, xp) + x.omegadot_r - x2
        T1, T2 = model_inversion(self.model, x.delta, x.v, x.omega, u1, u2, xp)  # T = B̄⁻¹τ (Eq. 57)
        return _new(LawOutput, (T1, T2, s1, s2, g.k1, g.k1, ka, kb, 0.0, adapt, rates))


class Nftsmc(_FixedGainSmc):
    """NFTSMC of Eq. 28: fixed ``K1, K2``; sign(s) as printed unless ``sigma > 0``."""

    name = "nftsmc"

    def _law_constants(self) -> tuple:
        return (surface_constants(self.gains.surface),)

    def _surfaces(self, x: LawInputs) -> tuple:
        (sc,), xp = self._consts, self.xp
        s1, x1, _ = surface_terms_of(x.ie_v, x.e_v, sc, xp)  # Eq. 24, ξ⁻¹χ of Eq. 25
        s2, x2, _ = surface_terms_of(x.ie_omega, x.e_omega, sc, xp)
        return s1, s2, x1, x2  # Eq. 28


class Anftsmc(Nftsmc):
    """ANFTSMC baseline (literature form, see sim/README.md): NFTSM surface of Yang & Yang (2011),
    identical to Eq. 24, fixed linear reaching gain, and per-channel switching gains adapted by
    ``dk̂_i/dt = γ |s_i|`` (Huang, Kuo & Chang 2008), with the boundary layer of Eq. 47."""

    name = "anftsmc"

    def _adapt_initial(self) -> tuple:
        return (self.gains.k2_initial, self.gains.k2_initial)

    def _switching(self, x: LawInputs, s1, s2) -> tuple:
        g, xp = self.gains, self.xp
        rates = (g.gamma * xp.abs(s1), g.gamma * xp.abs(s2))
        ka, kb = self._trapezoid(x.dt, rates)
        return ka, kb, (ka, kb), rates


class Smc(_FixedGainSmc):
    """Classical SMC baseline: linear surface ``s = e + c ∫e``, ``ṡ = −k1 s − k2 s/(|s|+σ)``
    by model inversion (equivalent control ``−c e`` plus reaching law)."""

    name = "smc"

    def _surfaces(self, x: LawInputs) -> tuple:
        c = self.gains.c
        return x.e_v + c * x.ie_v, x.e_omega + c * x.ie_omega, c * x.e_v, c * x.e_omega


CONTROLLERS = {
    AdaptiveNftsmc.name: (AdaptiveNftsmc, AdaptiveNftsmcGains),
    Nftsmc.name: (Nftsmc, NftsmcGains),
    Anftsmc.name: (Anftsmc, AnftsmcGains),
    Smc.name: (Smc, SmcGains),
}
