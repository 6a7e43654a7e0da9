"""``clmr device``: start the SIL device alone, print its serial port path and what the robot does.

Open the printed path with pyserial (or ``clmr run --port PATH``) exactly like ``/dev/ttyACM0``;
relayed telemetry comes out of the second path. Then, live, what a person at the robot would see
(:mod:`sim.device.device_view`): the drive wheel's turns and which way it turns, the steering angle
and its end stops, and a line for each motion that ended (what ``clmr calibrate encoders`` asks).
``--on-blocks``: the chassis stays put while the wheels turn. ``--control`` is the machine
interface used by :class:`sim.device.process.DeviceProcess` (JSON lines on stdin/stdout).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import replace
from typing import Any

from jetson.config import ConfigError, validate
from jetson.runtime.configuration.config_files import add_config_argument, read_merged
from sim.physics.factory import make_plant, require_engine, with_engine

from .device_config import (
    DeviceConfig,
    device_config,
    fault_params,
    load_device_config,
    paper_initial_state,
    parse_assignments,
)
from .device_server import Device
from .device_view import put_on_blocks, show
from .process import serve_control


def configure(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser, "robot.toml: [robot], [motors], [encoders], [device] (default: built-in "
                        "defaults)")
    parser.add_argument("--on-blocks", action="store_true",
                        help="the robot on blocks: the chassis stays put (its pose does not move, the IMU "
                             "reads it at rest) while the wheels turn (the model plant only)")
    parser.add_argument("--quiet", action="store_true",
                        help="print the ports only, not the wheels and the steering live")
    parser.add_argument("--faults", default="", metavar="K=V,...",
                        help="[device.faults] overrides, e.g. corrupt_rate=0.01,latency_ms=2")
    parser.add_argument("--paper-initial", action="store_true",
                        help="start the plant at Section 4's initial state (v = 1 m/s, omega = 1 rad/s, "
                             "delta = delta_r of the circle)")
    parser.add_argument("--disturbance", choices=("none", "drive", "both"), default=None,
                        help="Section 4.2 disturbance on the drive channel or both (default: from config)")
    parser.add_argument("--physics", choices=("model", "mujoco"), default=None,
                        help="the plant's engine: model (the CLMR model, RK4) or mujoco (a car on contact "
                             "friction, the physics extra); default: [device.physics] engine")
    parser.add_argument("--realtime", type=int, default=None, metavar="PRIO",
                        help="SCHED_FIFO priority of the device loop (default: [device.scheduling])")
    parser.add_argument("--name", default="ttyCLMR0", help="file name of the port's stable symlink")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this many seconds (0 = until Ctrl-C)")
    parser.add_argument("--json", action="store_true", help="print the port paths as one JSON line")
    parser.add_argument("--control", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--config-json", default=None, help=argparse.SUPPRESS)


def build_config(args: argparse.Namespace) -> DeviceConfig:
    """The DeviceConfig of the command line (ConfigError on a bad value)."""
    if args.config_json:
        cfg = device_config(json.loads(args.config_json))
    else:
        cfg = device_config(read_merged(args.config)) if args.config else load_device_config(None)
    if args.faults:
        cfg = cfg.with_device(faults=fault_params(cfg.device.faults, parse_assignments(args.faults)))
    if args.disturbance is not None:
        d = cfg.device.disturbance
        on = args.disturbance != "none"
        channels = args.disturbance if on else d.channels
        cfg = cfg.with_device(disturbance=replace(d, enabled=on, channels=channels))
    if args.paper_initial:
        cfg = cfg.with_device(initial=paper_initial_state(cfg.robot))
    if args.realtime is not None:
        sched = replace(cfg.device.scheduling, realtime_priority=args.realtime)
        cfg = cfg.with_device(scheduling=validate(sched, "device.scheduling"))
    cfg = with_engine(cfg, getattr(args, "physics", None))
    require_engine(cfg.device.physics.engine)
    return cfg


def main(args: argparse.Namespace) -> int:
    try:
        cfg = build_config(args)
    except ConfigError as exc:
        print(f"clmr device: {exc}", file=sys.stderr)
        return 2
    plant = None
    if args.on_blocks:
        if cfg.device.physics.engine != "model":
            print("clmr device: --on-blocks needs the model plant (--physics model)", file=sys.stderr)
            return 2
        plant = make_plant(cfg)
        put_on_blocks(plant)
    device = Device(cfg, name=args.name, plant=plant)
    if args.control:
        return serve_control(device)
    stop = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    device.start()
    if args.json:
        print(json.dumps({"port": device.port, "telemetry_port": device.telemetry_port}), flush=True)
    else:
        print(f"SIL device on {device.port}  (pty {device.host.pty_path})", flush=True)
        print(f"telemetry relay (Serial1 -> ESP32) on {device.telemetry_port}", flush=True)
        print("open it with pyserial, e.g.  clmr run --port " + device.port + "   (Ctrl-C stops)", flush=True)
        if args.on_blocks:
            print("on blocks: the chassis stays put, the wheels turn", flush=True)
    t_end = time.monotonic() + args.duration if args.duration > 0 else None

    def done() -> bool:
        return stop["flag"] or not device.alive or (t_end is not None and time.monotonic() >= t_end)

    try:
        if args.quiet or args.json:
            while not done():
                time.sleep(0.1)
        else:
            show(device, sys.stdout, tty=sys.stdout.isatty(), until=done)
    except KeyboardInterrupt:
        pass
    finally:
        device.stop()
    if device.error is not None:
        print(f"clmr device: the device stopped: {device.error!r}", file=sys.stderr)
        return 1
    return 0
