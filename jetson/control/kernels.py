"""The control laws, the reduced model and RK4 as pure functions over floats and a flat state.

One definition, two builds:

- compiled: with numba installed, every function here is ``numba.njit(cache=True)`` (machine code,
  cached on disk beside this file in ``__pycache__``): what ``clmr sim``, ``clmr paper`` and the
  robustness batches run (:mod:`sim.engine`);
- interpreted: the same source as plain CPython (:func:`interpreted`: this file loaded a second
  time with compilation off), the only build where numba is absent (numba is an optional extra,
  ``pip install clmr[fast-sim]``) or switched off (``CLMR_NUMBA=0``), and what one robot's
  controller runs by default (:class:`jetson.control.controllers.SampledController` calls
  :func:`update`; ``CLMR_NUMBA_CONTROLLER=1``: the compiled build).

Everything is a float, an int, a tuple of floats or a float64 array: no objects, no ``xp``
namespace. The batch path of the controllers (numpy arrays of runs) keeps
:mod:`jetson.control.laws` and the class's own Python path; both are checked equal
(``tests/sim/test_kernels.py``). The state predictor over a batch of runs
(:class:`jetson.control.predictor.StatePredictor` with a kernel, as the robustness batches build it)
runs :func:`predict_runs`, run by run (numpy's own path is kept and checked equal to 1e-12).
The formulas are written operation for operation as in
:mod:`jetson.control.laws`, :mod:`jetson.control.controllers` and :mod:`jetson.dynamics` (same
order, same builtins' semantics: ``_max``/``_min`` are Python's ``max``/``min`` of two floats), so
the compiled and interpreted results agree to the last bit on this machine (libm's ``pow``,
``tan``, ``sin``, ``cos`` in both; no fast-math).

Layouts (built by :func:`pack` from a configured controller):

- ``kind``: :data:`ADAPTIVE_NFTSMC`, :data:`NFTSMC`, :data:`ANFTSMC`, :data:`SMC`;
- ``c`` (law constants, :data:`NC`): ``k1, λ1, η1, k2, λ2, η2, η3, σ, has K̄1, K̄1 drive, K̄1 steer,
  leakage, φ−1, a/b−1, 2−a/b, α, β, αφ, β a/b, has slope bound, slope drive, slope steer, γ, c (SMC),
  adapt_max, anti_windup, k̂(0)``;
- ``b`` (clamps, :data:`NB`): ``±error_max, ±integral_max, ±edot_max, edot_filter_tau,
  ±torque_drive_max, ±torque_steer_max, ±speed_max, ±δ_max, ±accel_max``;
- ``mk`` (model, Eq. 16 closed form): ``m, I_b/L², I_w, I_w/L, 1/L``;
- ``cs`` (controller state, :data:`NS`): ``started, t_c, e_c (2), ∫e (2), ė (2), adapted (2), their
  rates (2), saturated (2), torques before the clamps (2), anti-windup on``.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
from typing import Any, Callable, TypeVar

import numpy as np

_F = TypeVar("_F", bound=Callable[..., Any])

# set to True in the interpreted twin's namespace before this source runs there (interpreted())
_FORCE_INTERPRETED = globals().get("_FORCE_INTERPRETED", False)


def _identity(fn: _F) -> _F:
    return fn


def _decorator() -> tuple:
    """``(jit, compiled)``: ``numba.njit(cache=True)`` where numba imports and is not switched off."""
    if _FORCE_INTERPRETED or os.environ.get("CLMR_NUMBA", "1") == "0":
        return _identity, False
    try:
        import numba  # the fast-sim extra; optional everywhere (the robot runs without it)
    except ImportError:
        return _identity, False
    return numba.njit(cache=True, error_model="numpy"), True


jit, COMPILED = _decorator()

ADAPTIVE_NFTSMC, NFTSMC, ANFTSMC, SMC = 0, 1, 2, 3
KINDS = {"adaptive-nftsmc": ADAPTIVE_NFTSMC, "nftsmc": NFTSMC, "anftsmc": ANFTSMC, "smc": SMC}
NC, NB, NS = 27, 17, 17  # lengths of c, b, cs
NREC = 23  # a recorded row: sim.engine.RECORD_FIELDS
NMON = 5  # a control sample for the monitor: T1, T2, ε̂, ∫e_v, ∫e_ω


# --- elementary pieces: Python's semantics for two floats -----------------------------------------

@jit
def _max(a, b):
    return b if b > a else a  # builtin max(a, b) of two floats (NaN included)


@jit
def _min(a, b):
    return b if b < a else a  # builtin min(a, b)


@jit
def _clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


@jit
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@jit
def _finite(x):
    return math.isfinite(x)


# --- the law's pieces --------------------------------------------------------------------------

@jit
def surface(ie, e, phi1, ab1, ab2, alpha, beta, alpha_phi, beta_ab):
    """``(s, ξ⁻¹χ, |s| |e|^{a/b−1})`` of one channel: Eq. 24, the closed form of Eq. 25 (errata),
    one channel of Eq. 34's rate (jetson.control.laws.surface_terms_of)."""
    aie = abs(ie)
    ae = abs(e)
    pie = aie ** phi1  # |∫e|^{φ-1}
    pe = ae ** ab1  # |e|^{a/b-1}
    s = ie + alpha * (ie * pie) + beta * (e * pe)  # Eq. 24
    xic = (1.0 + alpha_phi * pie) * math.copysign(ae ** ab2, e) / beta_ab  # ξ⁻¹χ (Eq. 25, 27)
    return s, xic, abs(s) * pe


@jit
def adaptive_gain(z, k, lam, floor):
    """Eq. 33: ``k max(|z|, η)^{λ−1}``."""
    return k * _max(abs(z), floor) ** (lam - 1.0)


@jit
def soft_sign(s, sigma):
    """Eq. 47/49: ``s/(|s| + σ)``; ``σ = 0``: ``sign(s)`` of Eq. 28/32."""
    if sigma > 0.0:
        return s / (abs(s) + sigma)
    return _sign(s)


@jit
def reduced(m, ib_l2, i_w, iw_l, t, omega):
    """``(M11, M12, M22, B11, V11, V21)`` of Eq. 16 (errata closed form) from ``t = tan δ``; the model
    ``m, I_b/L², I_w, I_w/L`` (jetson.dynamics.reduced_matrices_tan)."""
    t2 = t * t
    sec2 = 1.0 + t2
    m12 = iw_l * t
    return (m + ib_l2 * t2, m12, i_w, 1.0 + t2 / sec2, ib_l2 * t * sec2 * omega, iw_l * sec2 * omega)


@jit
def model_inversion(mk, delta, v, omega, u1, u2):
    """Eq. 57: ``T = B̄⁻¹ (M̄ u + V̄ w)`` (``M̄ D̄ = −V̄ w`` by Eq. 19)."""
    m11, m12, m22, b11, v11, v21 = reduced(mk[0], mk[1], mk[2], mk[3], math.tan(delta), omega)
    tau1 = m11 * u1 + m12 * u2 + v11 * v
    tau2 = m12 * u1 + m22 * u2 + v21 * v
    return tau1 / b11, tau2


@jit
def accelerations(m, ib_l2, i_w, iw_l, t, v, omega, T1, T2):
    """Eq. 19 from ``t = tan δ``: ``(v̇, ω̇)`` (jetson.dynamics.accelerations_tan)."""
    m11, m12, m22, b11, v11, v21 = reduced(m, ib_l2, i_w, iw_l, t, omega)
    r1 = b11 * T1 - v11 * v
    r2 = T2 - v21 * v
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@jit
def state_derivative(m, ib_l2, i_w, iw_l, inv_l, theta, delta, v, omega, T1, T2):
    """Eq. 5 (kinematics) and Eq. 19 (``ẇ = M̄⁻¹ (B̄ T − V̄ w)``): ``(ẋ, ẏ, θ̇, δ̇, v̇, ω̇)``
    (jetson.dynamics.state_derivative)."""
    t = math.tan(delta)
    vdot, wdot = accelerations(m, ib_l2, i_w, iw_l, t, v, omega, T1, T2)
    return v * math.cos(theta), v * math.sin(theta), v * t * inv_l, omega, vdot, wdot


@jit
def derivative(mk, theta, delta, v, omega, T1, T2):
    """:func:`state_derivative` of the model ``mk``."""
    return state_derivative(mk[0], mk[1], mk[2], mk[3], mk[4], theta, delta, v, omega, T1, T2)


@jit
def law(kind, c, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdr, odr, mk, cs):
    """One evaluation of a law from its inputs (jetson.control.controllers.LawInputs) and the committed
    adapted states in ``cs``: ``(T1, T2, s1, s2, K̂1 (2), K̂2 (2), ε̂, adapted (2), rates (2))``."""
    hi, hdt = c[24], 0.5 * dt
    hold = cs[16] != 0.0 and (cs[12] != 0.0 or cs[13] != 0.0)  # anti-windup: adapted gains frozen
    if kind == SMC:  # s = e + c ∫e, equivalent term c e
        cc = c[23]
        s1, s2, x1, x2 = e1 + cc * ie1, e2 + cc * ie2, cc * e1, cc * e2
    else:
        s1, x1, q1 = surface(ie1, e1, c[12], c[13], c[14], c[15], c[16], c[17], c[18])  # Eq. 24, 25, 34
        s2, x2, q2 = surface(ie2, e2, c[12], c[13], c[14], c[15], c[16], c[17], c[18])
    if kind == ADAPTIVE_NFTSMC:
        rate = c[6] * (q1 + q2)  # Eq. 34 (a rate: errata)
        if c[11] > 0.0:  # departure: σ-modification
            rate = rate - c[11] * cs[8]
        eps = _clip(cs[8] + hdt * (cs[10] + rate), 0.0, hi)  # trapezoid
        if hold:
            eps = cs[8]
        k1a = adaptive_gain(e1, c[0], c[1], c[2])  # Eq. 33
        k1b = adaptive_gain(e2, c[0], c[1], c[2])
        if c[8] != 0.0:  # departure: K̂1 bounded for the rate and delay
            k1a, k1b = _min(k1a, c[9]), _min(k1b, c[10])
        k2a = adaptive_gain(ed1, c[3], c[4], c[5])
        k2b = adaptive_gain(ed2, c[3], c[4], c[5])
        if c[19] == 0.0:  # Eq. 47-49 inside Eq. 57's bracket
            u1 = -k1a * s1 - (k2a + eps) * soft_sign(s1, c[7]) + vdr - x1
            u2 = -k1b * s2 - (k2b + eps) * soft_sign(s2, c[7]) + odr - x2
        else:  # departure: σ widened per channel, slope (K̂2 + ε̂)/σ bounded
            g1, g2 = k2a + eps, k2b + eps
            u1 = -k1a * s1 - g1 * s1 / (abs(s1) + _max(c[7], g1 / c[20])) + vdr - x1
            u2 = -k1b * s2 - g2 * s2 / (abs(s2) + _max(c[7], g2 / c[21])) + odr - x2
        T1, T2 = model_inversion(mk, delta, v, omega, u1, u2)  # Eq. 57
        return T1, T2, s1, s2, k1a, k1b, k2a, k2b, eps, eps, 0.0, rate, 0.0
    if kind == ANFTSMC:  # dk̂_i/dt = γ |s_i| (trapezoid)
        ra, rb = c[22] * abs(s1), c[22] * abs(s2)
        ka = _clip(cs[8] + hdt * (cs[10] + ra), 0.0, hi)
        kb = _clip(cs[9] + hdt * (cs[11] + rb), 0.0, hi)
        if hold:
            ka, kb = cs[8], cs[9]
    else:  # fixed switching gain
        ka = kb = c[3]
        ra = rb = 0.0
    k1 = c[0]
    u1 = -k1 * s1 - ka * soft_sign(s1, c[7]) + vdr - x1
    u2 = -k1 * s2 - kb * soft_sign(s2, c[7]) + odr - x2
    T1, T2 = model_inversion(mk, delta, v, omega, u1, u2)  # T = B̄⁻¹τ (Eq. 57)
    return T1, T2, s1, s2, k1, k1, ka, kb, 0.0, ka, kb, ra, rb


@jit
def _rejected():
    return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0


@jit
def update(kind, c, b, mk, cs, t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r, advance):
    """:meth:`jetson.control.controllers.SampledController.update` on one robot: sanitised inputs,
    errors (Eq. 22), trapezoidal ∫e with the anti-windup, ``ė``, the law, the torque clamps; commits
    into ``cs`` if ``advance``. Returns the 14 fields of ``ControlResult`` (``rejected`` as 0.0/1.0)."""
    if not (_finite(t) and _finite(v) and _finite(omega) and _finite(delta) and _finite(v_r)
            and _finite(omega_r) and _finite(vdot_r) and _finite(omegadot_r)):
        return _rejected()
    v = _clip(v, b[12], b[11])
    omega = _clip(omega, b[12], b[11])
    delta = _clip(delta, b[14], b[13])
    vdot_r = _clip(vdot_r, b[16], b[15])
    omegadot_r = _clip(omegadot_r, b[16], b[15])
    e1 = _clip(v - v_r, b[1], b[0])  # Eq. 22
    e2 = _clip(omega - omega_r, b[1], b[0])
    started = cs[0] != 0.0
    if not started:
        cs[1], cs[2], cs[3] = t, e1, e2
    dt = t - cs[1]
    if dt > 0.0:
        c1, c2, i1, i2 = cs[2], cs[3], cs[4], cs[5]
        hdt = 0.5 * dt
        ie1 = _clip(i1 + hdt * (c1 + e1), b[3], b[2])
        ie2 = _clip(i2 + hdt * (c2 + e2), b[3], b[2])
        if cs[16] != 0.0:  # departure: conditional integration while saturated
            if cs[12] != 0.0 and (c1 + e1) * cs[14] < 0.0:
                ie1 = i1
            if cs[13] != 0.0 and (c2 + e2) * cs[15] < 0.0:
                ie2 = i2
        r1, r2 = (e1 - c1) / dt, (e2 - c2) / dt
        tau = b[6]
        if tau > 0.0:
            d1, d2 = cs[6], cs[7]
            a = dt / (tau + dt)
            r1, r2 = d1 + a * (r1 - d1), d2 + a * (r2 - d2)
        ed1, ed2 = _clip(r1, b[5], b[4]), _clip(r2, b[5], b[4])
    else:
        ie1, ie2, ed1, ed2 = cs[4], cs[5], cs[6], cs[7]
    T1, T2, s1, s2, k1a, k1b, k2a, k2b, eps, a0, a1, q0, q1 = law(
        kind, c, dt, ie1, ie2, e1, e2, ed1, ed2, delta, v, omega, vdot_r, omegadot_r, mk, cs)
    o1, o2 = _clip(T1, b[8], b[7]), _clip(T2, b[10], b[9])
    if advance or not started:
        cs[0], cs[1], cs[2], cs[3], cs[4], cs[5], cs[6], cs[7] = 1.0, t, e1, e2, ie1, ie2, ed1, ed2
        cs[8], cs[9], cs[10], cs[11] = a0, a1, q0, q1
        if c[25] != 0.0:  # the torque clamps bind: saturated (anti-windup)
            sat1, sat2 = o1 != T1, o2 != T2
            cs[12], cs[13] = 1.0 if sat1 else 0.0, 1.0 if sat2 else 0.0
            cs[16] = 1.0 if (sat1 or sat2) else 0.0
            cs[14], cs[15] = T1, T2
    if not (_finite(o1) and _finite(o2)):  # the clamps prevent it
        return _rejected()
    return o1, o2, s1, s2, k1a, k1b, k2a, k2b, eps, e1, e2, 0.0, ie1, ie2


@jit
def track_velocities(R, j, x, y, theta, delta, tg):
    """``(v_c, ω_c)`` of the pose-tracking law (jetson.reference.tracking) at reference half-step ``j``
    (``R``: rows x, y, θ, v, δ, ω, θ̇, v̇, ω̇); ``tg``: ``k_x, k_y, k_θ, k_δ, v_min, L, δ_max``."""
    dx, dy = R[0, j] - x, R[1, j] - y
    cth, sth = math.cos(theta), math.sin(theta)
    ex, ey = cth * dx + sth * dy, -sth * dx + cth * dy
    eth = (R[2, j] - theta + math.pi) % (2.0 * math.pi) - math.pi
    rv = R[3, j]
    v_c = rv * math.cos(eth) + tg[0] * ex
    yaw_c = R[6, j] + rv * (tg[1] * ey + tg[2] * math.sin(eth))
    v_den = v_c if abs(v_c) >= tg[4] else math.copysign(tg[4], v_c)
    delta_c = _clip(math.atan(tg[5] * yaw_c / v_den), -tg[6], tg[6])
    return v_c, R[5, j] + tg[3] * (delta_c - delta)


@jit
def _control(kind, c, b, mk, cs, R, j, h2, st, tracking, tg, advance):
    """The controller at half-step ``j`` for the state ``st`` (paper mode: the reference's velocities;
    tracking mode: the tracking law's)."""
    if tracking:
        vr, omr = track_velocities(R, j, st[0], st[1], st[2], st[3], tg)
    else:
        vr, omr = R[3, j], R[5, j]
    return update(kind, c, b, mk, cs, h2 * j, st[4], st[5], st[3], vr, omr, R[7, j], R[8, j], advance)


@jit
def closed_loop(kind, c, b, mk, pk, cs, R, n, h, every, tracking, tg, rdrive, rsteer, dhold, g1, g2, st,
                bounds, bands, dmax, record):
    """One run of :func:`sim.engine.simulate` without the actuator, sensor and delay options: RK4 of
    Eq. 5 + Eq. 19 at step ``h`` for ``n`` steps, the controller per stage (``every = 0``, stage 1
    committing) or every ``every`` steps with zero-order hold, the Section 4.2 disturbance
    ``T_i g_i + r_i(t)``, the steering hard stop, the metric sums and the divergence check.

    ``pk``: the plant's model; ``cs``: the controller's state (updated); ``st``: the initial
    ``[x, y, θ, δ, v, ω]`` (updated to the last state); ``bounds``: ``error, speed, v error, ω error``;
    ``bands``: ``band_v, band_ω``. Returns ``(rows (steps, 23), samples (k, 5), acc, diverged_at)``:
    the recorded rows (if ``record``), the committed control samples (T1, T2, ε̂, ∫e_v, ∫e_ω),
    ``acc = [n, Σe_x², Σe_y², Σe_v², Σe_ω², ΣT1², ΣT2², max|e_x|, max|e_y|, last out-of-band t,
    last t, diverged]`` and the time the run diverged (NaN: it did not).
    """
    h2 = 0.5 * h
    rows = np.zeros((n + 1 if record else 0, NREC))
    mon = np.zeros((n + 1, NMON))
    acc = np.zeros(12)
    acc[9] = -1.0
    nmon = 0
    diverged_at = math.nan
    held = _rejected()
    have = False
    x, y, th, de, v, om = st[0], st[1], st[2], st[3], st[4], st[5]
    s = np.empty(6)
    for i in range(n + 1):
        t = i * h
        j = 2 * i
        s[0], s[1], s[2], s[3], s[4], s[5] = x, y, th, de, v, om
        if every == 0 or i % every == 0 or not have:
            held = _control(kind, c, b, mk, cs, R, j, h2, s, tracking, tg, True)
            have = True
            mon[nmon, 0], mon[nmon, 1], mon[nmon, 2] = held[0], held[1], held[8]
            mon[nmon, 3], mon[nmon, 4] = held[12], held[13]
            nmon += 1
        T1, T2 = held[0], held[1]
        # metrics at the step boundary (sim.metrics.MetricAccumulator)
        if tracking:
            vr, omr = track_velocities(R, j, x, y, th, de, tg)
        else:
            vr, omr = R[3, j], R[5, j]
        ex, ey = x - R[0, j], y - R[1, j]
        ev, eo = v - vr, om - omr
        acc[0] += 1.0
        acc[1] = acc[1] + ex * ex
        acc[2] = acc[2] + ey * ey
        acc[3] = acc[3] + ev * ev
        acc[4] = acc[4] + eo * eo
        acc[5] = acc[5] + T1 * T1
        acc[6] = acc[6] + T2 * T2
        acc[7] = _max(acc[7], abs(ex))
        acc[8] = _max(acc[8], abs(ey))
        if not (abs(ev) <= bands[0] and abs(eo) <= bands[1]):
            acc[9] = t
        acc[10] = t
        k = int(t / dhold + 1e-9)  # the disturbance's held random value (sim.disturbance)
        rd, rs = rdrive[k], rsteer[k]
        if record:
            r = rows[i]
            r[0], r[1], r[2], r[3], r[4], r[5], r[6] = t, x, y, th, de, v, om
            r[7], r[8], r[9], r[10], r[11] = R[0, j], R[1, j], R[2, j], vr, omr
            r[12], r[13], r[14], r[15] = T1, T2, (g1 - 1.0) * T1 + rd, (g2 - 1.0) * T2 + rs
            r[16], r[17], r[18], r[19], r[20], r[21], r[22] = (held[2], held[3], held[4], held[5], held[6],
                                                               held[7], held[8])
        if not (abs(ex) < bounds[0] and abs(ey) < bounds[0] and abs(v) < bounds[1] and abs(om) < bounds[1]
                and abs(ev) < bounds[2] and abs(eo) < bounds[3] and math.isfinite(th)
                and math.isfinite(de)):
            acc[11] = 1.0
            diverged_at = t
            break
        if i == n:
            break
        # RK4 (sim.rigid_body.rk4_step): stage 1 the committed torque, stages 2-4 re-evaluated when
        # continuous, held (zero-order hold) otherwise
        a1, b1, c1, d1, e1, f1 = derivative(pk, th, de, v, om, T1 * g1 + rd, T2 * g2 + rs)
        s[0], s[1], s[2] = x + h2 * a1, y + h2 * b1, th + h2 * c1
        s[3], s[4], s[5] = de + h2 * d1, v + h2 * e1, om + h2 * f1
        if every == 0:
            r2 = _control(kind, c, b, mk, cs, R, j + 1, h2, s, tracking, tg, False)
            U1, U2 = r2[0], r2[1]
        else:
            U1, U2 = T1, T2
        a2, b2, c2, d2, e2, f2 = derivative(pk, s[2], s[3], s[4], s[5], U1 * g1 + rd, U2 * g2 + rs)
        s[0], s[1], s[2] = x + h2 * a2, y + h2 * b2, th + h2 * c2
        s[3], s[4], s[5] = de + h2 * d2, v + h2 * e2, om + h2 * f2
        if every == 0:
            r3 = _control(kind, c, b, mk, cs, R, j + 1, h2, s, tracking, tg, False)
            U1, U2 = r3[0], r3[1]
        a3, b3, c3, d3, e3, f3 = derivative(pk, s[2], s[3], s[4], s[5], U1 * g1 + rd, U2 * g2 + rs)
        s[0], s[1], s[2] = x + h * a3, y + h * b3, th + h * c3
        s[3], s[4], s[5] = de + h * d3, v + h * e3, om + h * f3
        if every == 0:
            r4 = _control(kind, c, b, mk, cs, R, j + 2, h2, s, tracking, tg, False)
            U1, U2 = r4[0], r4[1]
        a4, b4, c4, d4, e4, f4 = derivative(pk, s[2], s[3], s[4], s[5], U1 * g1 + rd, U2 * g2 + rs)
        w = h / 6.0
        x = x + w * (a1 + 2.0 * (a2 + a3) + a4)
        y = y + w * (b1 + 2.0 * (b2 + b3) + b4)
        th = th + w * (c1 + 2.0 * (c2 + c3) + c4)
        de = de + w * (d1 + 2.0 * (d2 + d3) + d4)
        v = v + w * (e1 + 2.0 * (e2 + e3) + e4)
        om = om + w * (f1 + 2.0 * (f2 + f3) + f4)
        if de > dmax:  # the steering hard stop (sim.rigid_body.steering_stop), inelastic
            de, om = dmax, _min(om, 0.0)
        elif de < -dmax:
            de, om = -dmax, _max(om, 0.0)
    st[0], st[1], st[2], st[3], st[4], st[5] = x, y, th, de, v, om
    return rows[: i + 1] if record else rows, mon[:nmon], acc, diverged_at


@jit
def _np_min(a, b):
    return a if (a < b or a != a) else b  # numpy.minimum (NaN propagates)


@jit
def _np_max(a, b):
    return a if (a > b or a != a) else b  # numpy.maximum


@jit
def _forces(u, r, v, om, g1, g2, da, ds):
    """The motors' forward model at a stage's speeds, ``clamp(a − b·rate, ±lim)`` (sim.actuator.MotorLoop
    .forces), with the disturbance: ``u`` rows ``a, b, lim, −lim`` of drive then steer."""
    return (_clip(u[0, r] - u[1, r] * v, u[6, r], u[2, r]) * g1 + da,
            _clip(u[3, r] - u[4, r] * om, u[7, r], u[5, r]) * g2 + ds)


@jit
def _rk4_one(pk, st, r, h, motor, u, g1, g2, da, ds, dmax, out):
    """One run's RK4 step (sim.rigid_body.rk4_step) and the hard stop (steering_stop, numpy's
    minimum/maximum: the batch path's) from ``st[:, r]`` into ``out[:, r]``; inputs held (``u`` rows
    T1, T2) or the motors' (``motor``: ``u`` = :meth:`sim.actuator.MotorLoop.plant_linear`'s rows)."""
    h2 = 0.5 * h
    w = h / 6.0
    m, ibl, iw, iwl, invl = pk[0, r], pk[1, r], pk[2, r], pk[3, r], pk[4, r]
    x, y, th, de, v, om = st[0, r], st[1, r], st[2, r], st[3, r], st[4, r], st[5, r]
    if motor:
        T1, T2 = _forces(u, r, v, om, g1, g2, da, ds)
    else:
        T1, T2 = u[0, r] * g1 + da, u[1, r] * g2 + ds
    a1, b1, c1, d1, e1, f1 = state_derivative(m, ibl, iw, iwl, invl, th, de, v, om, T1, T2)
    v2, om2 = v + h2 * e1, om + h2 * f1
    if motor:
        T1, T2 = _forces(u, r, v2, om2, g1, g2, da, ds)
    a2, b2, c2, d2, e2, f2 = state_derivative(m, ibl, iw, iwl, invl, th + h2 * c1, de + h2 * d1, v2, om2,
                                              T1, T2)
    v3, om3 = v + h2 * e2, om + h2 * f2
    if motor:
        T1, T2 = _forces(u, r, v3, om3, g1, g2, da, ds)
    a3, b3, c3, d3, e3, f3 = state_derivative(m, ibl, iw, iwl, invl, th + h2 * c2, de + h2 * d2, v3, om3,
                                              T1, T2)
    v4, om4 = v + h * e3, om + h * f3
    if motor:
        T1, T2 = _forces(u, r, v4, om4, g1, g2, da, ds)
    a4, b4, c4, d4, e4, f4 = state_derivative(m, ibl, iw, iwl, invl, th + h * c3, de + h * d3, v4, om4,
                                              T1, T2)
    de = de + w * (d1 + 2.0 * (d2 + d3) + d4)
    om = om + w * (f1 + 2.0 * (f2 + f3) + f4)
    if de > dmax:
        om = _np_min(om, 0.0)
    elif de < -dmax:
        om = _np_max(om, 0.0)
    out[0, r] = x + w * (a1 + 2.0 * (a2 + a3) + a4)
    out[1, r] = y + w * (b1 + 2.0 * (b2 + b3) + b4)
    out[2, r] = th + w * (c1 + 2.0 * (c2 + c3) + c4)
    out[3, r] = _clip(de, -dmax, dmax)
    out[4, r] = v + w * (e1 + 2.0 * (e2 + e3) + e4)
    out[5, r] = om


@jit
def rk4_batch(pk, st, h, motor, u, g1, g2, rd, rs, dmax):
    """One RK4 step of Eq. 5 + Eq. 19 for each run of a batch, then the steering hard stop: ``pk``
    (5, N) the plant per run, ``st`` (6, N), ``rd, rs`` (N,) the disturbance's random part, ``g1, g2``
    its gains; ``u``: held inputs (2, N), or with ``motor`` the forward model's rows (8, N).
    Returns the new state (6, N)."""
    out = np.empty((6, st.shape[1]))
    for r in range(st.shape[1]):
        _rk4_one(pk, st, r, h, motor, u, g1, g2, rd[r], rs[r], dmax, out)
    return out


@jit
def _effective_duty(duty, max_duty, dead_band):
    """jetson.motor.effective_duty (the array form's operations): saturation, then the dead band."""
    d = _clip(duty if math.isfinite(duty) else 0.0, -max_duty, max_duty)
    mag = abs(d) - dead_band
    return math.copysign(mag / (1.0 - dead_band), d) if mag > 0.0 else 0.0


@jit
def advance_batch(i0, n, every, h, st, travel, counting, pk, motor, cmd, ring, dsteps, mot, vb, held,
                  R, tracking, tg, rdrive, rsteer, dhold, g1, g2, acc, diverged, diverged_at, bounds, bands,
                  dmax):
    """A realistic batch (sim.engine.simulate with the actuator, sensor or delay options, arrays of runs
    ``N``) from step ``i0``, a control sample, to the next sample: per step the transport delay
    (``ring`` (2, size, N) and ``dsteps`` (N,): the command of step ``i`` applied from ``i + d``, zero
    before the first), the motors' forward model at the applied duties (``mot`` (2, 5, N): ``g = ηnk/R,
    b, lim, max_duty, dead_band`` per channel, ``vb`` the battery), the metric sums of ``held`` (2, N)
    (the committed torques), the divergence check, RK4 and the hard stop, the drive wheel's ``travel``.
    ``st``, ``travel``, ``ring``, ``acc`` (9, N: Σe_x², Σe_y², Σe_v², Σe_ω², ΣT1², ΣT2², max|e_x|,
    max|e_y|, last out-of-band t), ``diverged``, ``diverged_at`` are updated in place.
    Returns ``(steps done, stopped)``: stopped at step ``n`` or with every run diverged."""
    N = st.shape[1]
    size = ring.shape[1]
    u = np.empty((8 if motor else 2, N))
    out = np.empty((6, N))
    steps = 0
    for i in range(i0, n + 1):
        if i > i0 and i % every == 0:
            return steps, False
        t = i * h
        j = 2 * i
        k = i % size
        for r in range(N):  # the delay line (sim.engine.DelayLine)
            ring[0, k, r], ring[1, k, r] = cmd[0, r], cmd[1, r]
            slot = (k - dsteps[r]) % size
            a0, a1 = ring[0, slot, r], ring[1, slot, r]
            if motor:  # sim.actuator.MotorLoop.plant_linear at the applied duties
                ad = mot[0, 0, r] * _effective_duty(a0, mot[0, 3, r], mot[0, 4, r]) * vb[r]
                as_ = mot[1, 0, r] * _effective_duty(a1, mot[1, 3, r], mot[1, 4, r]) * vb[r]
                u[0, r], u[1, r], u[2, r] = ad if math.isfinite(ad) else 0.0, mot[0, 1, r], mot[0, 2, r]
                u[3, r], u[4, r], u[5, r] = as_ if math.isfinite(as_) else 0.0, mot[1, 1, r], mot[1, 2, r]
                u[6, r], u[7, r] = -mot[0, 2, r], -mot[1, 2, r]
            else:
                u[0, r], u[1, r] = a0, a1
        kd = int(t / dhold + 1e-9)
        steps += 1
        every_bad = True
        for r in range(N):  # metrics at the step boundary (sim.metrics.MetricAccumulator, arrays)
            x, y, th, de, v, om = st[0, r], st[1, r], st[2, r], st[3, r], st[4, r], st[5, r]
            if tracking:
                vr, omr = track_velocities(R, j, x, y, th, de, tg)
            else:
                vr, omr = R[3, j], R[5, j]
            ex, ey = x - R[0, j], y - R[1, j]
            ev, eo = v - vr, om - omr
            T1, T2 = held[0, r], held[1, r]
            acc[0, r] = acc[0, r] + ex * ex
            acc[1, r] = acc[1, r] + ey * ey
            acc[2, r] = acc[2, r] + ev * ev
            acc[3, r] = acc[3, r] + eo * eo
            acc[4, r] = acc[4, r] + T1 * T1
            acc[5, r] = acc[5, r] + T2 * T2
            acc[6, r] = _np_max(acc[6, r], abs(ex))
            acc[7, r] = _np_max(acc[7, r], abs(ey))
            if not (abs(ev) <= bands[0] and abs(eo) <= bands[1]):
                acc[8, r] = t
            bad = not (abs(ex) < bounds[0] and abs(ey) < bounds[0] and abs(v) < bounds[1]
                       and abs(om) < bounds[1] and abs(ev) < bounds[2] and abs(eo) < bounds[3]
                       and math.isfinite(th) and math.isfinite(de))
            if bad and not diverged[r]:
                diverged_at[r] = t
            diverged[r] = diverged[r] or bad
            every_bad = every_bad and diverged[r]
        if every_bad or i == n:
            return steps, True
        for r in range(N):
            v_before = st[4, r]
            _rk4_one(pk, st, r, h, motor, u, g1, g2, rdrive[kd, r], rsteer[kd, r], dmax, out)
            for c in range(6):
                st[c, r] = out[c, r]
            if counting:
                travel[r] = travel[r] + 0.5 * h * (v_before + st[4, r])
    return steps, True


# --- the state predictor over a batch of runs (jetson.control.predictor, xp=ARRAY) ----------------

@jit
def _predict_velocities(mk, de, v, om, T1, T2, h):
    """``(v, ω)`` after ``h`` at the steering angle ``de``: RK4 of Eq. 19 (StatePredictor._velocities)."""
    t, m, ib_l2, i_w, iw_l = math.tan(de), mk[0], mk[1], mk[2], mk[3]
    a1, b1 = accelerations(m, ib_l2, i_w, iw_l, t, v, om, T1, T2)
    a2, b2 = accelerations(m, ib_l2, i_w, iw_l, t, v + 0.5 * h * a1, om + 0.5 * h * b1, T1, T2)
    a3, b3 = accelerations(m, ib_l2, i_w, iw_l, t, v + 0.5 * h * a2, om + 0.5 * h * b2, T1, T2)
    a4, b4 = accelerations(m, ib_l2, i_w, iw_l, t, v + h * a3, om + h * b3, T1, T2)
    return v + h / 6.0 * (a1 + 2.0 * (a2 + a3) + a4), om + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)


@jit
def _predict_step(mk, dmax, q, T1, T2, h):
    """One RK4 step of Eq. 5 and 19 of length ``h`` on ``q = [x, y, θ, δ, v, ω]`` in place, then the
    steering's stop (StatePredictor._step)."""
    k1 = derivative(mk, q[2], q[3], q[4], q[5], T1, T2)
    k2 = derivative(mk, q[2] + 0.5 * h * k1[2], q[3] + 0.5 * h * k1[3], q[4] + 0.5 * h * k1[4],
                    q[5] + 0.5 * h * k1[5], T1, T2)
    k3 = derivative(mk, q[2] + 0.5 * h * k2[2], q[3] + 0.5 * h * k2[3], q[4] + 0.5 * h * k2[4],
                    q[5] + 0.5 * h * k2[5], T1, T2)
    k4 = derivative(mk, q[2] + h * k3[2], q[3] + h * k3[3], q[4] + h * k3[4], q[5] + h * k3[5], T1, T2)
    for c in range(6):
        q[c] = q[c] + h / 6.0 * (k1[c] + 2.0 * (k2[c] + k3[c]) + k4[c])
    de = _clip(q[3], -dmax, dmax)
    if de != q[3] and q[5] * q[3] > 0.0:
        q[5] = 0.0
    q[3] = de


@jit
def predict_runs(mk, dmax, period, lag, cmds, horizon, state, out):
    """StatePredictor.predict over runs (``xp=ARRAY``, commands one period apart): ``state`` (6, N) the
    measurements, ``horizon`` (N,) each run's (clipped), ``cmds`` (n, 2, N) the commands in flight, the
    latest first (zeros before the first one), ``out`` (6, N) the predicted states. Each run's command
    ``j`` acts over ``[horizon - (j+1) period, horizon - j period)`` relative to its measurement, as
    many commands for every run as the longest horizon needs (a shorter one's extra steps are 0 long)."""
    n = cmds.shape[0]
    q = np.empty(6)
    for r in range(state.shape[1]):
        for c in range(6):
            q[c] = state[c, r]
        hz = horizon[r]
        for jj in range(n):
            j = n - 1 - jj
            T1, T2 = cmds[j, 0, r], cmds[j, 1, r]
            start, stop = hz - (j + 1) * period, hz - j * period
            if lag > 0.0:
                h = _max(_min(stop, 0.0) - _max(start, -lag), 0.0)
                q[4], q[5] = _predict_velocities(mk, q[3], q[4], q[5], T1, T2, h)
            _predict_step(mk, dmax, q, T1, T2, _max(stop - _max(start, 0.0), 0.0))
        for c in range(6):
            out[c, r] = q[c]


# --- building the inputs from the configured Python objects --------------------------------------

def pack(ctrl) -> tuple:
    """``(kind, c, b, mk, cs)`` of a configured :class:`~jetson.control.controllers.SampledController`
    (its gains, bounds from :meth:`bound_gains`, model) in its reset state: ``c``, ``b``, ``mk`` tuples of
    floats (constants: numba keeps them in registers, a third faster than arrays), ``cs`` a float64
    array (the state, written in place)."""
    g, name = ctrl.gains, ctrl.name
    kind = KINDS[name]
    lim = g.limits
    c = np.zeros(NC)
    c[24], c[25] = lim.adapt_max, float(lim.anti_windup)
    if kind != SMC:
        from jetson.control.laws import surface_constants

        c[12:19] = surface_constants(g.surface)
    c[0], c[7] = g.k1, g.sigma
    if kind == ADAPTIVE_NFTSMC:
        k1, l1, n1, k2, l2, n2, eta3, sigma, k1_max, leak, _, slope_max = ctrl._consts
        c[0:8] = (k1, l1, n1, k2, l2, n2, eta3, sigma)
        if k1_max is not None:
            c[8], c[9], c[10] = 1.0, float(k1_max[0]), float(k1_max[1])
        c[11] = leak
        if slope_max is not None:
            c[19], c[20], c[21] = 1.0, float(slope_max[0]), float(slope_max[1])
    elif kind == ANFTSMC:
        c[22], c[26] = g.gamma, g.k2_initial
    else:
        c[3] = g.k2
        if kind == SMC:
            c[23] = g.c
    b = np.array(tuple(ctrl._bounds) + tuple(ctrl._input_bounds), dtype=float)
    mdl = ctrl.model
    mk = np.array([mdl.m, mdl.I_b_L2, mdl.I_w, mdl.I_w_L, mdl.inv_L])
    cs = np.zeros(NS)
    if kind == ANFTSMC:
        cs[8] = cs[9] = g.k2_initial
    return kind, tuple(c.tolist()), tuple(b.tolist()), tuple(mk.tolist()), cs


def model_of(k) -> tuple:
    """``mk`` of a :class:`~jetson.dynamics.ModelConstants`."""
    return tuple(float(x) for x in (k.m, k.I_b_L2, k.I_w, k.I_w_L, k.inv_L))


TWIN = "jetson.control.kernels_interpreted"  # the interpreted build's module name (load_interpreted)


def load_interpreted(path: str) -> Any:
    """The kernel source at ``path`` loaded as :data:`TWIN` with compilation off (once per process):
    no numba import. ``jetson.control.controllers`` loads it this way without importing this module."""
    mod = sys.modules.get(TWIN)
    if mod is None:
        spec = importlib.util.spec_from_file_location(TWIN, path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        mod.__dict__["_FORCE_INTERPRETED"] = True
        sys.modules[TWIN] = mod
        spec.loader.exec_module(mod)
    return mod


def interpreted() -> Any:
    """This module as plain CPython: itself when it is not compiled, else this file loaded again with
    compilation off (the same source: the interpreted reference of the parity tests and benchmarks,
    and what one robot's controller runs)."""
    if not COMPILED:
        return sys.modules[__name__]
    return load_interpreted(__file__)
