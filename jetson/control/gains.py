"""Controller gains as frozen, range-checked dataclasses (loadable from the runtime's TOML).

Adaptive-NFTSMC defaults are Table 3. The baselines' gains are not given in the paper; the
values here and their justification are in ``sim/README.md`` (section "Baseline gains").
"""

from __future__ import annotations

from dataclasses import dataclass

from jetson.config import bounded


@dataclass(frozen=True)
class SurfaceGains:
    """Sliding surface of Eq. 24: ``s = ∫e + α sig^φ(∫e) + β sig^{a/b}(e)`` (errata reading)."""

    alpha: float = bounded(0.8, 0.0, 1e4, lo_open=True, doc="α (Table 3)")
    phi: float = bounded(2.6, 1.0, 10.0, lo_open=True, doc="φ > a/b (Table 3)")
    beta: float = bounded(1.0, 0.0, 1e4, lo_open=True, doc="β (Table 3)")
    a_over_b: float = bounded(9.0 / 7.0, 1.0, 2.0, lo_open=True, hi_open=True, doc="a/b in (1, 2) (Table 3)")


@dataclass(frozen=True)
class Limits:
    """Safety clamps of the sampled-data implementation (not in the paper; they never bind in Sec. 4).

    Inputs beyond these bounds are clamped so the torque stays finite for any finite input.
    """

    torque_drive_max: float = bounded(500.0, 0.0, 1e6, lo_open=True, unit="N", doc="|T1| clamp")
    torque_steer_max: float = bounded(5.0, 0.0, 1e6, lo_open=True, unit="N m", doc="|T2| clamp")
    error_max: float = bounded(100.0, 0.0, 1e6, lo_open=True, doc="clamp on |e_i| (m/s, rad/s)")
    accel_max: float = bounded(1e4, 0.0, 1e9, lo_open=True, doc="clamp on the reference |ẇ_r|")
    speed_max: float = bounded(100.0, 0.0, 1e6, lo_open=True, doc="clamp on measured |v|, |ω| in model terms")
    integral_max: float = bounded(100.0, 0.0, 1e6, lo_open=True, doc="clamp on |∫e_i| (anti-windup)")
    edot_max: float = bounded(1e4, 0.0, 1e9, lo_open=True, doc="clamp on the |ė_i| estimate")
    adapt_max: float = bounded(1e4, 0.0, 1e9, lo_open=True, doc="clamp on adapted gains (ε̂, k̂)")
    edot_filter_tau: float = bounded(0.0, 0.0, 1.0, unit="s",
                                     doc="first-order filter on the ė backward difference (0: none)")
    anti_windup: bool = bounded(True, doc="while an actuator saturates: ∫e of that channel stops winding "
                                "further (conditional integration), adapted gains frozen")


@dataclass(frozen=True)
class AdaptiveNftsmcGains:
    """Adaptive-NFTSMC (Eq. 24, 33, 34, 47-49, 57), Table 3."""

    surface: SurfaceGains = SurfaceGains()
    k1: float = bounded(50.0, 0.0, 1e6, lo_open=True, doc="k1 (Eq. 33)")
    k2: float = bounded(30.0, 0.0, 1e6, doc="k2 (Eq. 33)")
    lambda1: float = bounded(0.7, 0.0, 2.0, lo_open=True, doc="λ1 (Eq. 33), paper: [0.5, 1]")
    lambda2: float = bounded(1.1, 0.0, 2.0, lo_open=True, doc="λ2 (Eq. 33), paper: [1, 1.5]")
    eta1: float = bounded(3e-5, 0.0, 10.0, lo_open=True, doc="η1 floor of |e| (Eq. 33)")
    eta2: float = bounded(3e-5, 0.0, 10.0, lo_open=True, doc="η2 floor of |ė| (Eq. 33)")
    eta3: float = bounded(0.001, 0.0, 1e3, doc="η3 rate of ε̂ (Eq. 34)")
    sigma: float = bounded(0.8, 0.0, 100.0, lo_open=True, doc="σ of s/(|s|+σ) (Eq. 47)")
    k1_max: float = bounded(0.0, 0.0, 1e6, doc="bound on K̂1 of Eq. 33 (0: none, the paper's; "
                            "jetson/control/README.md derives it from the rate and delay)")
    slope_max: float = bounded(0.0, 0.0, 1e6, unit="1/s",
                               doc="bound on the slope (K̂2 + ε̂)/σ of Eq. 47's soft sign at s = 0 (0: none, "
                               "the paper's; σ widens per channel to keep it: jetson/control/README.md)")
    leakage: float = bounded(0.0, 0.0, 1e3, unit="1/s", doc="σ-modification of Eq. 34: − leakage ε̂ (0: none)")
    limits: Limits = Limits()


@dataclass(frozen=True)
class NftsmcGains:
    """NFTSMC of Eq. 28 (fixed gains; ``sigma = 0`` is the literal sign(s))."""

    surface: SurfaceGains = SurfaceGains()
    k1: float = bounded(50.0, 0.0, 1e6, lo_open=True, doc="k1 (Eq. 28)")
    k2: float = bounded(30.0, 0.0, 1e6, doc="k2 (Eq. 28)")
    sigma: float = bounded(0.0, 0.0, 100.0, doc="0: sign(s) as printed; > 0: s/(|s|+σ)")
    limits: Limits = Limits()


@dataclass(frozen=True)
class AnftsmcGains:
    """ANFTSMC baseline: Eq. 24 surface, fixed linear gain, adaptive switching gain ``dk̂/dt = γ|s|``."""

    surface: SurfaceGains = SurfaceGains()
    k1: float = bounded(50.0, 0.0, 1e6, lo_open=True, doc="fixed linear reaching gain")
    k2_initial: float = bounded(30.0, 0.0, 1e6, doc="k̂(0), switching gain at start")
    gamma: float = bounded(1.0, 0.0, 1e6, doc="adaptation rate γ of dk̂_i/dt = γ |s_i|")
    sigma: float = bounded(0.8, 0.0, 100.0, lo_open=True, doc="σ of s/(|s|+σ)")
    limits: Limits = Limits()


@dataclass(frozen=True)
class SmcGains:
    """Classical SMC baseline: ``s = e + c ∫e``, reaching law ``-k1 s - k2 s/(|s|+σ)``."""

    c: float = bounded(3.0, 0.0, 1e4, doc="integral weight of the linear surface")
    k1: float = bounded(12.0, 0.0, 1e6, lo_open=True, doc="linear reaching gain")
    k2: float = bounded(1.0, 0.0, 1e6, doc="switching gain")
    sigma: float = bounded(0.8, 0.0, 100.0, lo_open=True, doc="σ of s/(|s|+σ)")
    limits: Limits = Limits()
