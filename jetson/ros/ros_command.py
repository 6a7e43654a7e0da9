"""``clmr ros``: the runtime on the robot, its reference from a ROS navigation stack's ``/cmd_vel``.

    clmr ros --port /dev/clmr-mega --config robot.toml  # remote_arm: rostopic pub -1 /clmr/arm std_msgs/Empty
    clmr ros --port /dev/clmr-mega --arm _cmd_angle_instead_rotvel:=true    # TEB, steering-angle convention

Exactly ``clmr run`` (same options, run folder, summary, exit codes) with ``[reference] source =
"ros"``: the node (:mod:`jetson.ros.ros_node`) subscribes ``/cmd_vel`` and the operator's topics
(ROS may always stop; it arms or resets only where ``[reference] remote_arm`` / ``remote_reset``
allow it) and publishes ``/odom``, tf, ``/joint_states`` and ``/diagnostics``. Trailing ``name:=value``
arguments are ROS remappings and private parameters (:mod:`jetson.ros.ros_settings`). Without rospy,
or without a ROS master, it refuses in one line (exit status 1).
"""

from __future__ import annotations

import argparse
import sys
from types import ModuleType

from jetson.config import ConfigError
from jetson.ros.ros_settings import RosConfig
from jetson.runtime import run_command
from jetson.runtime.configuration.robot_config import load_robot_config


def add_ros_arguments(p: argparse.ArgumentParser) -> None:
    """The trailing ROS arguments (shared with ``clmr sil --ros``)."""
    p.add_argument("ros_args", nargs="*", metavar="NAME:=VALUE",
                   help="ROS remappings and the node's private parameters, e.g. "
                        "_cmd_angle_instead_rotvel:=true cmd_vel:=/move_base/cmd_vel")


def configure(p: argparse.ArgumentParser) -> None:
    run_command.configure(p)
    add_ros_arguments(p)


XMLRPC_INT_MAX = 2**31 - 1  # the parameter server's integers are XML-RPC's (32 bits)


def check_ros_args(ros_args: list) -> str:
    """'' if every trailing argument is a ROS ``name:=value`` the parameter server can hold, else what
    is wrong (an integer beyond 32 bits would crash rospy's XML-RPC call with a traceback)."""
    bad = [a for a in ros_args if ":=" not in a]
    if bad:
        return f"not a ROS argument (name:=value): {' '.join(bad)}"
    for arg in ros_args:
        name, _, value = arg.partition(":=")
        digits = value.strip().lstrip("+-")
        if name.startswith("_") and digits.isdigit() and (len(digits) > 10 or int(digits) > XMLRPC_INT_MAX):
            shown = value if len(value) <= 20 else f"{value[:12]}... ({len(digits)} digits)"
            return f"ROS parameter ~{name[1:]} = {shown}: an integer beyond the parameter server's range"
    return ""


def start(ros_args: list) -> tuple[ModuleType, RosConfig]:
    """The ROS node initialised with ``ros_args`` and registered as the runtime's ``ros`` input:
    (rospy, its parameters). ConfigError (bad arguments or parameters), RosUnavailable (no rospy,
    no master). Shared with ``clmr sil --ros``."""
    why = check_ros_args(ros_args)
    if why:
        raise ConfigError(why)
    from jetson.ros.ros_node import register_input, start_node

    rospy, params = start_node(ros_args)
    register_input(rospy, params)
    return rospy, params


def main(args: argparse.Namespace) -> int:
    if args.trajectory is not None or args.udp is not None:
        print("clmr ros: the reference comes from /cmd_vel: --trajectory and --udp are clmr run's",
              file=sys.stderr)
        return run_command.EXIT_CONFIG
    why = check_ros_args(args.ros_args)
    if why:
        print(f"clmr ros: {why}", file=sys.stderr)
        return run_command.EXIT_CONFIG
    from jetson.ros.ros_node import RosUnavailable

    try:
        overrides = run_command.overrides_from_args(args)
        overrides.setdefault("reference", {})["source"] = "ros"
        cfg = load_robot_config(args.config, args.controller, overrides)
        port = args.port or cfg.runtime.link.port
        if not port:
            print("clmr ros: no port: give --port /dev/ttyACM0 (or link.port in the config)", file=sys.stderr)
            return run_command.EXIT_CONFIG
        rospy, _ = start(args.ros_args)
    except RosUnavailable as exc:
        print(f"clmr ros: {exc}", file=sys.stderr)
        return run_command.EXIT_ERROR
    except ConfigError as exc:
        print(f"clmr ros: config error: {exc}", file=sys.stderr)
        return run_command.EXIT_CONFIG
    try:
        return run_command.execute(cfg, port, args, "ros", arm=args.arm)
    finally:
        rospy.signal_shutdown("clmr ros: the run ended")
