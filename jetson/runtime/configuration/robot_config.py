"""The whole robot.toml as one validated object: every section through its owner's dataclass.

``[robot]`` -> :class:`jetson.dynamics.RobotParams`; ``[controller]`` (``name``, ``predictor`` and one
optional table of gains per controller, e.g. ``[controller.adaptive-nftsmc]``) -> :mod:`jetson.control`;
``[tracking]`` -> :class:`jetson.reference.TrackingGains` (its wheelbase and steering limit are
taken from ``[robot]``, never given twice); ``[motors]``/``[encoders]`` -> :mod:`jetson.motor`;
the runtime's own sections -> :mod:`jetson.runtime.configuration.settings`. ``[device]`` is the SIL device's
and is only checked by it. The defaults are the code's (``robot_config({})``); the packaged
robot.toml is a template generated from them (:mod:`jetson.runtime.configuration.robot_template`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from jetson.config import ConfigError, bounded, from_mapping
from jetson.control import NAMES, gains_from_mapping
from jetson.dynamics import RobotParams
from jetson.motor import EncodersConfig, MotorsConfig, load_encoders, load_motors
from jetson.reference import TrackingGains
from jetson.runtime.configuration.config_files import ConfigPaths, merge_tables
from jetson.runtime.configuration.settings import RuntimeSections, read_robot_toml, runtime_sections

# The robot's one departure from the controllers' defaults (jetson.control.gains, the paper's, which
# the simulator uses): Eq. 33's e_dot, a backward difference of velocities from quantised encoder
# counts, is low-passed on hardware. A [controller.<name>.limits] table of the file wins.
HARDWARE_GAINS = {"limits": {"edot_filter_tau": 0.005}}  # s
PREDICTORS = ("auto", "off")  # [controller] predictor (the simulator's [scenario] predictor)


@dataclass(frozen=True)
class ControllerChoice:
    name: str = bounded("adaptive-nftsmc", choices=NAMES, doc="the velocity controller")
    predictor: str = bounded("auto", choices=PREDICTORS, doc="auto: the tracking law acts on the pose "
                             "predicted by the nominal model over the commands in flight to when this "
                             "cycle's command takes effect (the feedback's age plus the Mega's measured "
                             "command lag), with the reference of that moment (jetson/control/predictor.py; "
                             "with [estimator] predict on); off: the pose extrapolated at constant speed "
                             "over the feedback's age")


@dataclass(frozen=True)
class RobotConfig:
    robot: RobotParams
    controller: str
    gains: Any
    tracking: TrackingGains
    motors: MotorsConfig
    encoders: EncodersConfig
    runtime: RuntimeSections
    doc: Mapping[str, Any]  # the parsed file, for the SIL device's [device] section
    predictor: str = "auto"  # [controller] predictor: "auto" (the state predictor) or "off"


def _controller(table: Mapping[str, Any] | None, name: str | None) -> tuple[str, Any, ControllerChoice]:
    table = dict(table or {})
    per = {k: table.pop(k) for k in list(table) if k in NAMES}
    choice = from_mapping(ControllerChoice, table, "controller")
    name = name or choice.name
    if name not in NAMES:
        raise ConfigError(f"controller {name!r} is unknown (one of {', '.join(NAMES)})")
    table = per.get(name) or {}
    if not isinstance(table, Mapping):
        raise ConfigError(f"controller.{name}: expected a table")
    return name, gains_from_mapping(name, merge_tables(HARDWARE_GAINS, table), f"controller.{name}"), choice


def _tracking(table: Mapping[str, Any] | None, robot: RobotParams) -> TrackingGains:
    table = dict(table or {})
    for key in ("L", "delta_max_deg"):
        if key in table:
            raise ConfigError(f"tracking.{key}: set it once, in [robot] (robot.L, robot.delta_max_deg)")
    g = from_mapping(TrackingGains, table, "tracking")
    return replace(g, L=robot.L, delta_max_deg=robot.delta_max_deg)


def robot_config(doc: Mapping[str, Any], controller: str | None = None,
                 overrides: Mapping[str, Any] | None = None) -> RobotConfig:
    """RobotConfig from a parsed robot.toml; ``overrides`` (same shape) win over the file."""
    doc = merge_tables(doc, overrides or {})
    robot = RobotParams.from_mapping(doc.get("robot"), "robot")
    name, gains, choice = _controller(doc.get("controller"), controller)
    return RobotConfig(robot=robot, controller=name, gains=gains,
                       tracking=_tracking(doc.get("tracking"), robot), motors=load_motors(doc.get("motors")),
                       encoders=load_encoders(doc.get("encoders")),
                       runtime=runtime_sections(doc), doc=doc, predictor=choice.predictor)


def load_robot_config(path: ConfigPaths | None = None, controller: str | None = None,
                      overrides: Mapping[str, Any] | None = None) -> RobotConfig:
    """Read and validate robot.toml (None: the packaged ``jetson/robot.toml``; several files: merged
    in order, the later winning)."""
    return robot_config(read_robot_toml(path), controller, overrides)
