"""Math namespaces that let one formula serve a float (one robot) and a numpy array (a batch).

The control laws, the reduced model and the references are written once, as pure functions of
an ``xp`` namespace: :data:`SCALAR` (``math`` on Python floats, a few hundred ns per call: what
the runtime uses at 100-1000 Hz) or :data:`ARRAY` (numpy, broadcasting over runs of shape (N,)).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _where(cond, a, b):
    return a if cond else b


def _isfinite(x: float) -> bool:
    return math.isfinite(x)


SCALAR = SimpleNamespace(
    name="scalar", sin=math.sin, cos=math.cos, tan=math.tan, atan=math.atan, atan2=math.atan2,
    sqrt=math.sqrt, exp=math.exp, abs=abs, sign=_sign, copysign=math.copysign, maximum=max,
    minimum=min, clip=_clip, where=_where, isfinite=_isfinite, zeros=lambda shape: 0.0, erf=math.erf,
)

def _aclip(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)  # 2x faster than np.clip on small arrays


ARRAY = SimpleNamespace(
    name="array", sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, atan2=np.arctan2,
    sqrt=np.sqrt, exp=np.exp, abs=np.abs, sign=np.sign, copysign=np.copysign, maximum=np.maximum,
    minimum=np.minimum, clip=_aclip, where=np.where, isfinite=np.isfinite,
    zeros=lambda shape: np.zeros(shape), erf=np.vectorize(math.erf, otypes=[float]),
)


def sig(x, gamma: float, xp=SCALAR):
    """``sig^γ(x) = |x|^γ sign(x)`` (Section 1.3 notation), elementwise; 0 at x = 0."""
    return xp.copysign(xp.abs(x) ** gamma, x)
