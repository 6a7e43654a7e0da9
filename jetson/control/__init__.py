"""Velocity controllers for the CLMR: Adaptive-NFTSMC (the paper's) and baselines.

Usage (robot runtime, simulator, tests alike)::

    from jetson.control import make_controller
    ctrl = make_controller("adaptive-nftsmc")          # Table 3 gains, Table 2 robot
    ctrl.reset()                                        # at every (re-)arm
    r = ctrl.update(t, v, omega, delta, v_r, omega_r, vdot_r, omegadot_r)  # the one entry point
    r.torque_drive, r.torque_steer   # Eq. 57 (N, N m); floats, or arrays of runs (xp=ARRAY)
    r.s_v, r.s_omega, r.k1_v, ..., r.eps_hat, r.rejected   # a ControlResult (NamedTuple)

``update`` sanitises (non-finite input: ``rejected``, zero torque, state untouched) and is a
sampled-data step: once per control cycle (it commits the sample), or with ``advance=False`` to
evaluate without committing (RK4 stages). Integrators use the trapezoidal rule; ``ė`` is a
backward difference (see :mod:`jetson.control.controllers`).

Names: ``adaptive-nftsmc``, ``nftsmc``, ``anftsmc``, ``smc``. Gains: :mod:`jetson.control.gains`
(frozen dataclasses; ``gains_from_mapping(name, toml_table)`` validates a TOML table).

Submodules are imported lazily so that importing this package stays cheap.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from jetson.control.controllers import Controller

NAMES = ("adaptive-nftsmc", "nftsmc", "anftsmc", "smc")


def _table():
    from jetson.control.controllers import CONTROLLERS
    return CONTROLLERS


def gains_from_mapping(name: str, table: Mapping[str, Any] | None, where: str = "controller"):
    """Gains dataclass of controller ``name`` from a TOML table (ConfigError on bad keys/values)."""
    from jetson.config import from_mapping
    return from_mapping(_gains_class(name), table, where)


def _gains_class(name: str):
    try:
        return _table()[name][1]
    except KeyError:
        raise ValueError(f"unknown controller {name!r} (choose from {', '.join(NAMES)})") from None


def make_controller(name: str, gains=None, robot=None, xp=None) -> Controller:
    """Build controller ``name`` with ``gains`` (default: its dataclass defaults) for ``robot``.

    ``xp`` is the math namespace (:data:`jetson.ops.SCALAR` by default; ``ARRAY`` to run a
    batch of runs with array inputs of shape (N,)).
    """
    from jetson.ops import SCALAR
    cls = _table()[name][0] if name in NAMES else None
    if cls is None:
        raise ValueError(f"unknown controller {name!r} (choose from {', '.join(NAMES)})")
    if gains is None:
        gains = _gains_class(name)()
    elif isinstance(gains, Mapping):
        gains = gains_from_mapping(name, gains)
    return cls(gains, robot=robot, xp=xp or SCALAR)


def __getattr__(attr: str):
    if attr in ("ControlResult", "Controller", "SampledController", "AdaptiveNftsmc", "Nftsmc", "Anftsmc",
                "Smc"):
        from jetson.control import controllers
        return getattr(controllers, attr)
    raise AttributeError(attr)
