"""``make_plant(cfg)``: the SIL plant of ``[device.physics] engine`` (validated at load: "model" or "mujoco").

The device calls it where it builds its plant. Both plants are imported when one is made, never at
import: the MuJoCo plant only when chosen (the ``physics`` extra: a device on the model plant never
needs MuJoCo), and the model plant's package, ``sim.device``, not at all at import, so that
``sim/device/server.py`` can import this module at its top without an import cycle.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from jetson.config import ConfigError

if TYPE_CHECKING:
    from sim.device.device_config import DeviceConfig

    from .plant_protocol import SilPlant

ENGINES = ("model", "mujoco")  # sim.device.device_config.PHYSICS_ENGINES (a test keeps them equal)


def make_plant(cfg: DeviceConfig, seed: int | None = None) -> SilPlant:
    """The plant of ``cfg``: the CLMR model (``"model"``) or the MuJoCo car (``"mujoco"``)."""
    engine = cfg.device.physics.engine
    if engine == "model":
        from sim.device.actuated_robot import Plant

        return Plant(cfg, seed)
    if engine == "mujoco":
        from .mujoco_plant import MujocoPlant

        return MujocoPlant(cfg, seed)
    raise ConfigError(f"device.physics.engine = {engine!r} is not allowed (one of "
                      f"{', '.join(repr(e) for e in ENGINES)})")
