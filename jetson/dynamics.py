"""CLMR dynamics: parameters (Table 2), the full model (Eq. 12, 14) and the reduced model (Eq. 15-19).

State ``q = [x, y, θ, δ]`` (Eq. 6), velocities ``w = [v, ω]`` with ω the steering rate (Eq. 14).
The reduced model ``M̄ ẇ + V̄ w = B̄ T`` (Eq. 15) is evaluated in the closed form of errata.md
(with ``t = tan δ``)::

    M̄ = [[m + I_b t²/L², I_w t/L], [I_w t/L, I_w]]      B̄ = diag(1 + sin²δ, 1)
    V̄ = [[I_b t sec²δ ω / L², 0], [I_w sec²δ ω / L, 0]]  (I_c cancels)

The functions take an ``xp`` namespace (:mod:`jetson.ops`) so the same code serves one
robot (floats) and a batch of runs (numpy arrays). The first input ``T[0]`` is a force along the
body axis (N; the paper calls it a torque), ``T[1]`` a steering torque (N m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from jetson.config import bounded, from_mapping
from jetson.ops import SCALAR


@dataclass(frozen=True)
class RobotParams:
    """Robot parameters, Table 2 defaults. Inertias follow the errata reading of Eq. 9 unless given.

    Set any of ``m``, ``I_b``, ``I_w``, ``I_c`` to a positive value to replace the derived one with
    a measured value; 0 means "derive from Table 2" (errata.md, Eq. 9 reading).
    """

    m_c: float = bounded(2.3, 0.0, 1000.0, lo_open=True, unit="kg", doc="chassis mass")
    m_w: float = bounded(0.23, 0.0, 100.0, unit="kg", doc="mass of each wheel")
    L: float = bounded(0.2, 0.0, 10.0, lo_open=True, unit="m", doc="wheelbase")
    l: float = bounded(0.05, 0.0, 10.0, unit="m", doc="half track width")
    b: float = bounded(0.1, 0.0, 10.0, unit="m", doc="centre of mass to rear-axle midpoint")
    I_bzz: float = bounded(0.015, 0.0, 1000.0, unit="kg m^2", doc="body yaw inertia")
    I_wzz: float = bounded(0.002, 0.0, 100.0, lo_open=True, unit="kg m^2", doc="wheel inertia about z")
    delta_max_deg: float = bounded(45.0, 0.0, 80.0, lo_open=True, unit="deg", doc="steering limit (Sec. 4)")
    m: float = bounded(0.0, 0.0, 1000.0, unit="kg", doc="total mass override (0: m_c + 4 m_w)")
    I_b: float = bounded(0.0, 0.0, 1000.0, unit="kg m^2", doc="yaw inertia override (0: Eq. 9 reading)")
    I_w: float = bounded(0.0, 0.0, 100.0, unit="kg m^2", doc="steering inertia override (0: 2 I_wzz)")
    I_c: float = bounded(0.0, 0.0, 1000.0, unit="kg m", doc="coupling term override (0: Eq. 9 reading)")

    # Erratum (errata.md, Eq. 9 garbled): m = m_c + 4 m_w, I_w = 2 I_wzz,
    # I_b = m_c (L-b)^2 + I_bzz + 2 m_w (L^2 + 2 l^2) + 4 I_wzz, I_c = m_c (L-b) + 2 L m_w.
    @property
    def mass(self) -> float:
        return self.m or self.m_c + 4.0 * self.m_w

    @property
    def inertia_w(self) -> float:
        return self.I_w or 2.0 * self.I_wzz

    @property
    def inertia_b(self) -> float:
        return self.I_b or (self.m_c * (self.L - self.b) ** 2 + self.I_bzz
                            + 2.0 * self.m_w * (self.L ** 2 + 2.0 * self.l ** 2) + 4.0 * self.I_wzz)

    @property
    def inertia_c(self) -> float:
        return self.I_c or self.m_c * (self.L - self.b) + 2.0 * self.L * self.m_w

    @property
    def delta_max(self) -> float:
        """Steering limit in rad."""
        return math.radians(self.delta_max_deg)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any] | None, where: str = "robot") -> RobotParams:
        return from_mapping(cls, table, where)


@dataclass(frozen=True)
class ModelConstants:
    """The four constants the reduced model needs, computed once from :class:`RobotParams`."""

    m: float
    I_b: float
    I_w: float
    L: float
    if TYPE_CHECKING:  # the checker's view of the attributes derived below (not fields at run time)
        I_b_L2: float = field(init=False, repr=False, compare=False)
        I_w_L: float = field(init=False, repr=False, compare=False)
        inv_L: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # derived once (hot path): I_b / L², I_w / L, 1 / L
        object.__setattr__(self, "I_b_L2", self.I_b / (self.L * self.L))
        object.__setattr__(self, "I_w_L", self.I_w / self.L)
        object.__setattr__(self, "inv_L", 1.0 / self.L)

    @classmethod
    def of(cls, p: RobotParams) -> ModelConstants:
        return cls(p.mass, p.inertia_b, p.inertia_w, p.L)


def reduced_matrices(k: ModelConstants, delta, omega, xp=SCALAR):
    """Closed-form ``M̄, B̄, V̄`` (errata.md reading of Eq. 16) as entries.

    Returns ``(M11, M12, M22, B11, V11, V21)``; ``M21 = M12``, ``B̄ = diag(B11, 1)``, ``V̄[:, 1] = 0``.
    """
    return reduced_matrices_tan(k, xp.tan(delta), omega)


def reduced_matrices_tan(k: ModelConstants, t, omega):
    """:func:`reduced_matrices` from ``t = tan δ`` (callers that need ``tan δ`` themselves pass it).

    ``sin²δ = t² / (1 + t²) = t² / sec²δ`` (no second trigonometric call).
    """
    t2 = t * t
    sec2 = 1.0 + t2
    m12 = k.I_w_L * t
    return (k.m + k.I_b_L2 * t2, m12, k.I_w, 1.0 + t2 / sec2, k.I_b_L2 * t * sec2 * omega,
            k.I_w_L * sec2 * omega)


def accelerations(k: ModelConstants, delta, v, omega, T1, T2, xp=SCALAR):
    """``ẇ = M̄⁻¹ (B̄ T − V̄ w)`` (Eq. 19 with ΔF̄ = 0; a disturbance enters through ``T``)."""
    return accelerations_tan(k, xp.tan(delta), v, omega, T1, T2)


def accelerations_tan(k: ModelConstants, t, v, omega, T1, T2):
    """:func:`accelerations` from ``t = tan δ``."""
    m11, m12, m22, b11, v11, v21 = reduced_matrices_tan(k, t, omega)
    r1 = b11 * T1 - v11 * v
    r2 = T2 - v21 * v
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def kinetic_energy(k: ModelConstants, delta, v, omega, xp=SCALAR):
    """``½ wᵀ M̄ w``: conserved with zero input (passivity of Eq. 15)."""
    m11, m12, m22, *_ = reduced_matrices(k, delta, omega, xp)
    return 0.5 * (m11 * v * v + 2.0 * m12 * v * omega + m22 * omega * omega)


def state_derivative(k: ModelConstants, theta, delta, v, omega, T1, T2, xp=SCALAR):
    """Full CLMR ODE: kinematics (Eq. 5) and dynamics (Eq. 19). Returns ``(ẋ, ẏ, θ̇, δ̇, v̇, ω̇)``."""
    t = xp.tan(delta)
    vdot, wdot = accelerations_tan(k, t, v, omega, T1, T2)
    return (v * xp.cos(theta), v * xp.sin(theta), v * t * k.inv_L, omega, vdot, wdot)


# --- Full 4-DOF matrices (Eq. 12, 14): used to check the closed forms, not in the loop. -------------

def full_matrices(p: RobotParams, q, w):
    """``M(q), V(q, q̇), B(q), S(q), Ṡ(q, q̇)`` of Eq. 12 and 14 as numpy arrays."""
    _, _, th, de = (float(a) for a in q)
    v, om = (float(a) for a in w)
    m, I_b, I_w, I_c, L = p.mass, p.inertia_b, p.inertia_w, p.inertia_c, p.L
    thdot = v * math.tan(de) / L
    M = np.array([[m, 0.0, I_c * math.sin(th), 0.0],
                  [0.0, m, -I_c * math.cos(th), 0.0],
                  [I_c * math.sin(th), -I_c * math.cos(th), I_b, I_w],
                  [0.0, 0.0, I_w, I_w]])
    V = np.zeros((4, 4))
    V[0, 2] = I_c * thdot * math.cos(th)
    V[1, 2] = I_c * thdot * math.sin(th)
    B = np.array([[math.cos(th), 0.0], [math.sin(th), 0.0],
                  [L * math.sin(de) * math.cos(de), 0.0], [0.0, 1.0]])
    S = np.array([[math.cos(th), 0.0], [math.sin(th), 0.0], [math.tan(de) / L, 0.0], [0.0, 1.0]])
    Sdot = np.array([[-math.sin(th) * thdot, 0.0], [math.cos(th) * thdot, 0.0],
                     [om / (L * math.cos(de) ** 2), 0.0], [0.0, 0.0]])
    return M, V, B, S, Sdot
