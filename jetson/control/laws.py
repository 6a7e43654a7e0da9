"""Pure control-law pieces, one channel at a time (floats or arrays, via an ``xp`` namespace).

Every function is elementwise in the channel quantities so it serves one robot (floats) and a
batch of runs (arrays of shape (N,)) unchanged. For floats, one robot's controller and the
simulator's compiled closed loop run :mod:`jetson.control.kernels`: the same formulas operation for
operation (``tests/sim/test_kernels.py`` holds them equal over 10,000 random states).
"""

from __future__ import annotations

import dataclasses
import math

from jetson.control.gains import SurfaceGains
from jetson.dynamics import ModelConstants, reduced_matrices_tan
from jetson.ops import SCALAR


def surface_terms(ie, e, g: SurfaceGains, xp=SCALAR):
    """One channel's ``(s, ξ⁻¹χ, |s| |e|^{a/b-1})``: Eq. 24, the closed form of Eq. 25, Eq. 34's term.

    - Eq. 24 (errata reading): ``s = ∫e + α sig^φ(∫e) + β sig^{a/b}(e)``.
    - ``ξ⁻¹χ`` in closed form (errata: corrected χ of Eq. 25, finite at e = 0):
      ``χ = e + α φ |∫e|^{φ-1} e``, ``ξ = β (a/b) |e|^{a/b-1}``, so
      ``ξ⁻¹χ = (1 + α φ |∫e|^{φ-1}) sig^{2-a/b}(e) / (β a/b)``.
    - one channel of Eq. 34 read as a rate (errata): ``|s_i| |e_i|^{a/b-1}`` (sᵀ|e|^{a/b-1}sign(s)).

    The powers are shared (``sig^γ(x) = x |x|^{γ-1}``): three powers per channel instead of five;
    this runs 4x per RK4 step and per run of a batch.
    """
    return surface_terms_of(ie, e, surface_constants(g), xp)


def surface_constants(g: SurfaceGains) -> tuple:
    """The gains' numbers :func:`surface_terms_of` reads, computed once (hot path):
    ``(φ−1, a/b−1, 2−a/b, α, β, αφ, β a/b)``."""
    return (g.phi - 1.0, g.a_over_b - 1.0, 2.0 - g.a_over_b, g.alpha, g.beta, g.alpha * g.phi,
            g.beta * g.a_over_b)


def surface_terms_of(ie, e, c: tuple, xp=SCALAR):
    """:func:`surface_terms` from :func:`surface_constants` ``c`` (the one definition of the formulas)."""
    phi1, ab1, ab2, alpha, beta, alpha_phi, beta_ab = c
    ab = xp.abs
    aie, ae = ab(ie), ab(e)
    pie = aie ** phi1  # |∫e|^{φ-1}
    pe = ae ** ab1  # |e|^{a/b-1}
    s = ie + alpha * (ie * pie) + beta * (e * pe)  # sig^γ(x) = x |x|^{γ-1}: the same bits as copysign
    xic = (1.0 + alpha_phi * pie) * xp.copysign(ae ** ab2, e) / beta_ab
    return s, xic, ab(s) * pe


def nftsm_surface(ie, e, g: SurfaceGains, xp=SCALAR):
    """Eq. 24 (errata reading): ``s = ∫e + α sig^φ(∫e) + β sig^{a/b}(e)`` (see :func:`surface_terms`)."""
    return surface_terms(ie, e, g, xp)[0]


def xi_inv_chi(ie, e, g: SurfaceGains, xp=SCALAR):
    """``ξ⁻¹χ`` in closed form (errata: corrected χ of Eq. 25; see :func:`surface_terms`)."""
    return surface_terms(ie, e, g, xp)[1]


def xi(e, g: SurfaceGains, xp=SCALAR):
    """Diagonal entry of ``ξ = β (a/b) |e|^{a/b-1}`` (Eq. 27)."""
    return g.beta * g.a_over_b * xp.abs(e) ** (g.a_over_b - 1.0)


def adaptive_gain(z, k: float, lam: float, floor: float, xp=SCALAR):
    """Eq. 33: ``k |z̃|^{λ-1}`` with ``z̃ = z`` if ``|z| > η`` else ``η`` (so ``|z̃| = max(|z|, η)``)."""
    return k * xp.maximum(xp.abs(z), floor) ** (lam - 1.0)


def soft_sign(s, sigma: float, xp=SCALAR):
    """Eq. 47/49: ``s/(|s| + σ)``; with ``σ = 0`` the literal ``sign(s)`` of Eq. 28/32."""
    if sigma > 0.0:
        return s / (xp.abs(s) + sigma)
    return xp.sign(s)


def model_inversion(k: ModelConstants, delta, v, omega, u1, u2, xp=SCALAR):
    """``T = B̄⁻¹ M̄ [u − D̄] = B̄⁻¹ (M̄ u + V̄ w)`` (Eq. 57; ``M̄ D̄ = −V̄ w`` by Eq. 19).

    ``u`` is the bracket of Eq. 57 without ``−D̄``: ``−K̂1 s − (K̂2 + ε̂) s/(|s|+σ) + ẇ_r − ξ⁻¹χ``.
    """
    m11, m12, m22, b11, v11, v21 = reduced_matrices_tan(k, xp.tan(delta), omega)
    tau1 = m11 * u1 + m12 * u2 + v11 * v
    tau2 = m12 * u1 + m22 * u2 + v21 * v
    return tau1 / b11, tau2


def terminal_gain_bound(g: SurfaceGains, period: float, delay: float = 0.0) -> float:
    """A bound on Eq. 33's ``K̂1`` for a loop sampled every ``period`` seconds whose input reaches
    the plant ``delay`` seconds after its measurement (transport delay plus half the velocity
    estimate's window): ``K̄1 = sin(π / (2 (2d + 1))) / (β (a/b) T)`` with ``d = delay / T``.

    Departure from the paper (derivation in jetson/control/README.md): near the surface the error
    obeys ``ė ≈ −G e`` with ``G ≈ K̂1 β (a/b)`` (``∂s/∂e`` at |e| ~ 1); sampled with zero-order hold and
    ``d`` samples of delay, ``e_{k+1} = e_k − G T e_{k−d}`` is stable for
    ``G T < 2 sin(π / (2 (2d + 1)))``; the bound keeps half of that (gain margin 2).
    """
    d = max(delay, 0.0) / period
    return math.sin(math.pi / (2.0 * (2.0 * d + 1.0))) / (g.beta * g.a_over_b * period)


def with_terminal_gain_bound(gains, period: float, delay: float = 0.0):
    """``gains`` with ``k1_max`` = :func:`terminal_gain_bound` for this loop (a smaller ``k1_max``
    already set is kept); gains without a ``k1_max`` (the baselines) are returned unchanged."""
    if not hasattr(gains, "k1_max"):
        return gains
    bound = terminal_gain_bound(gains.surface, period, delay)
    if gains.k1_max > 0.0:
        bound = min(bound, gains.k1_max)
    return dataclasses.replace(gains, k1_max=bound)
