"""The ROS node's parameters: each is a private parameter ``~name`` (a launch file's ``<param>``, or
``_name:=value`` on the command line), with its default, range and meaning here, validated at start
(a bad value is a one-line error naming ``~name`` and the allowed range)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from jetson.config import ConfigError, bounded, from_mapping


@dataclass(frozen=True)
class RosConfig:
    """``clmr ros``'s private parameters."""

    cmd_angle_instead_rotvel: bool = bounded(False, doc="cmd_vel's angular.z is the steering angle (TEB's "
                                             "parameter of that name), not the yaw rate")
    cmd_timeout_s: float = bounded(0.5, 0.05, 10.0, unit="s", doc="no cmd_vel for this long: stop (v = 0)")
    publish_hz: float = bounded(50.0, 1.0, 500.0, unit="Hz", doc="/odom, the odom -> base_link tf and "
                                "/joint_states are published this often")
    diagnostics_hz: float = bounded(2.0, 0.1, 50.0, unit="Hz", doc="/diagnostics is published this often")
    odom_frame: str = bounded("odom", doc="the odometry's fixed frame (REP-105)")
    base_frame: str = bounded("base_link", doc="the robot's frame: rear-axle midpoint, x forward (REP-103)")
    steering_joint: str = bounded("steering", doc="joint name of the steering angle in /joint_states")
    queue: int = bounded(64, 2, 100000, doc="records waiting for the publisher thread (when it is full the "
                         "oldest is dropped and counted)")
    publish_tf: bool = bounded(True, doc="broadcast odom -> base_link (false when a filter such as "
                               "robot_localization publishes it)")


def ros_config(get_param: Callable[[str, Any], Any]) -> RosConfig:
    """The node's parameters read with ``get_param(name, default)`` (rospy.get_param), validated."""
    defaults = RosConfig()
    table = {f.name: get_param(f"~{f.name}", getattr(defaults, f.name)) for f in fields(RosConfig)}
    try:
        params = from_mapping(RosConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"ROS parameter ~{exc}") from None
    why = frame_problem(params)
    if why:
        raise ConfigError(f"ROS parameter {why}")
    return params


def frame_problem(p: RosConfig) -> str:
    """What is wrong with the frame and joint names ('' if nothing): each must be a non-empty tf2
    frame id without a leading '/' (tf2 refuses one), and the two frames must differ."""
    for name in ("odom_frame", "base_frame", "steering_joint"):
        value = getattr(p, name)
        if not value.strip() or value != value.strip():
            return f"~{name} = {value!r}: expected a name (not empty, no surrounding spaces)"
        if value.startswith("/"):
            return f"~{name} = {value!r}: a tf2 frame id has no leading '/' (use {value.lstrip('/')!r})"
    if p.odom_frame == p.base_frame:
        return f"~odom_frame and ~base_frame are both {p.odom_frame!r}: the transform needs two frames"
    return ""
