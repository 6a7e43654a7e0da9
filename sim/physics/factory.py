"""``make_plant(cfg)``: the SIL plant of ``[device.physics] engine`` (validated at load: "model" or "mujoco").

The device calls it where it builds its plant. Both plants are imported when one is made, never at
import: the MuJoCo plant only when chosen (the ``physics`` extra: a device on the model plant never
needs MuJoCo), and the model plant's package, ``sim.device``, not at all at import, so that
``sim/device/device_server.py`` can import this module at its top without an import cycle.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import TYPE_CHECKING

from jetson.config import ConfigError

if TYPE_CHECKING:
    from sim.device.device_config import DeviceConfig

    from .plant_protocol import BoardPlant

ENGINES = ("model", "mujoco")  # sim.device.device_config.PHYSICS_ENGINES (a test keeps them equal)


def make_plant(cfg: DeviceConfig, seed: int | None = None) -> BoardPlant:
    """The plant of ``cfg``: the CLMR model (``"model"``) or the MuJoCo car (``"mujoco"``); both are
    :class:`~sim.physics.plant_protocol.BoardPlant` s (the device reads its ``SilPlant`` part)."""
    engine = cfg.device.physics.engine
    if engine == "model":
        from sim.device.actuated_robot import Plant

        return Plant(cfg, seed)
    if engine == "mujoco":
        from .mujoco_plant import MujocoPlant

        return MujocoPlant(cfg, seed)
    raise ConfigError(f"device.physics.engine = {engine!r} is not allowed (one of "
                      f"{', '.join(repr(e) for e in ENGINES)})")


def with_engine(cfg: DeviceConfig, engine: str | None) -> DeviceConfig:
    """``cfg`` with ``[device.physics] engine`` replaced (``None``: ``cfg`` as it is): what ``--physics``
    does to the config file's choice. ConfigError for an engine that is not one of :data:`ENGINES`."""
    if engine is None or engine == cfg.device.physics.engine:
        return cfg
    if engine not in ENGINES:
        raise ConfigError(f"--physics {engine!r} is not allowed (one of {', '.join(ENGINES)})")
    return cfg.with_device(physics=dataclasses.replace(cfg.device.physics, engine=engine))


def require_engine(engine: str) -> None:
    """ConfigError, in one line, when the engine's package is not installed (before a device starts:
    a device process that cannot build its plant would only say that it did not start)."""
    if engine == "mujoco" and importlib.util.find_spec("mujoco") is None:
        raise ConfigError("the MuJoCo plant needs the mujoco package: pip install -e '.[physics]'")
