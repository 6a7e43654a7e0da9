"""Math namespaces that let one formula serve a float (one robot) and a numpy array (a batch).

The control laws, the reduced model and the references are written once, as pure functions of
an ``xp`` namespace: :data:`SCALAR` (``math`` on Python floats, a few hundred ns per call: what
the runtime uses at 100-1000 Hz) or :data:`ARRAY` (numpy, broadcasting over runs of shape (N,)).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

# A value of a formula written once for both namespaces: a float with SCALAR, an array of runs with
# ARRAY (which one is the caller's ``xp``: the checker cannot tell them apart).
FloatOrArray = Any


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _maximum(a: float, b: float) -> float:
    return b if b > a else a  # the builtin max(a, b) exactly (NaN included), 3x faster for two floats


def _minimum(a: float, b: float) -> float:
    return b if b < a else a  # the builtin min(a, b) exactly


def _where(cond, a, b):
    return a if cond else b


def _isfinite(x: float) -> bool:
    return math.isfinite(x)


SCALAR = SimpleNamespace(
    name="scalar", sin=math.sin, cos=math.cos, tan=math.tan, atan=math.atan, atan2=math.atan2,
    sqrt=math.sqrt, exp=math.exp, abs=abs, sign=_sign, copysign=math.copysign, maximum=_maximum,
    minimum=_minimum, clip=_clip, where=_where, isfinite=_isfinite, zeros=lambda shape: 0.0, erf=math.erf,
)

try:  # the clip ufunc itself: one ufunc call (np.clip adds a Python wrapper; min(max()) is two calls)
    from numpy._core.umath import clip as _uclip  # type: ignore[attr-defined]  # numpy >= 2: not in its stubs
except ImportError:  # pragma: no cover - numpy 1.x
    try:
        from numpy.core.umath import clip as _uclip  # type: ignore[no-redef]  # numpy 1.x's place of the same
    except ImportError:
        _uclip = None


def _aclip(x, lo, hi):
    if _uclip is not None:
        return _uclip(x, lo, hi)  # NaN propagates, as with min(max())
    return np.minimum(np.maximum(x, lo), hi)  # pragma: no cover


ARRAY = SimpleNamespace(
    name="array", sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, atan2=np.arctan2,
    sqrt=np.sqrt, exp=np.exp, abs=np.abs, sign=np.sign, copysign=np.copysign, maximum=np.maximum,
    minimum=np.minimum, clip=_aclip, where=np.where, isfinite=np.isfinite,
    zeros=lambda shape: np.zeros(shape), erf=np.vectorize(math.erf, otypes=[float]),
)


def sig(x, gamma: float, xp=SCALAR):
    """``sig^γ(x) = |x|^γ sign(x)`` (Section 1.3 notation), elementwise; 0 at x = 0."""
    return xp.copysign(xp.abs(x) ** gamma, x)
