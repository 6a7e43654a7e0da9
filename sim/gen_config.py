"""Writes the configuration documents generated from the code's defaults; ``--check`` fails when one
is stale.

    python -m sim.gen_config           # regenerate
    python -m sim.gen_config --check   # exit 1 (and name the file) if a generated file differs

Outputs: the robot.toml template (``jetson/robot.toml``), the key tables of
``jetson/runtime/README.md``, ``sim/device/README.md`` and ``sim/README.md`` (between their
markers). Every default, range, unit and meaning comes from the dataclass fields
(``jetson.config.bounded``). The sibling of
``python -m protocol.gen``; it lives in ``sim`` because only ``sim`` may import all three of
``protocol``, ``jetson`` and ``sim`` (the device's keys are ``sim.device.device_config``'s), and the robot,
which ships ``jetson`` and ``protocol`` only, never regenerates anything.
"""

from __future__ import annotations

import sys
from pathlib import Path

from jetson.config_doc import HEADER, key_table, row, splice, summary
from jetson.control import gains_from_mapping
from jetson.motor import EncodersConfig, MotorsConfig
from jetson.runtime.configuration import robot_template
from protocol.gen import Targets
from protocol.gen import main as generate
from sim.device.device_config import DeviceSection
from sim.scenario import ScenarioConfig

DEVICE_README = Path("sim/device/README.md")
SIM_README = Path("sim/README.md")
SCENARIO_NOTES = {"scenario.waypoints": '`[[x, y], ...]` for `trajectory = "waypoints"`',
                  "scenario.channels": "disturbed channels: drive (errata.md) or both (the literal reading)",
                  "scenario.seed": "of the disturbance"}


def device_tables() -> str:
    """The device's keys: the shared [motors], [encoders] and its own [device.*] tables."""
    rows = [*HEADER]
    shown = {"motors": MotorsConfig(), "encoders": EncodersConfig(), "device": DeviceSection()}
    for name, obj in shown.items():
        rows += [row(f"**`[{name}]`**", "", "", summary(obj)), *key_table(obj, name)]
    return "\n".join(rows) + "\n"


def scenario_tables() -> str:
    """``clmr sim --config``'s keys: ``[scenario]`` and the default controller's ``[gains]``."""
    sc = ScenarioConfig()
    skip = {f"scenario.tracking.{k}" for k in robot_template.TRACKING_FROM_ROBOT}
    gains = gains_from_mapping(sc.controller, None)
    return "\n".join([*HEADER, row("**`[scenario]`**", "", "", summary(sc)),
                      *key_table(sc, "scenario", skip=skip, notes=SCENARIO_NOTES),
                      row("**`[gains]`**", "", "", f"{sc.controller}: {summary(gains)}"),
                      *key_table(gains, "gains")]) + "\n"


def targets() -> Targets:
    """Generated file -> function of its current text returning its wanted text."""
    return {
        Path(robot_template.TEMPLATE): lambda _old: robot_template.render(),
        Path(robot_template.README): lambda old: splice(old, robot_template.readme_tables(),
                                                        robot_template.README),
        DEVICE_README: lambda old: splice(old, device_tables(), str(DEVICE_README)),
        SIM_README: lambda old: splice(old, scenario_tables(), str(SIM_README)),
    }


def main(argv: list[str] | None = None) -> int:
    return generate(argv, prog="sim.gen_config", made=targets(), about=__doc__.splitlines()[0])


if __name__ == "__main__":
    sys.exit(main())
