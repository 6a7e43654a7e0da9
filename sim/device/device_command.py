"""``clmr device``: start the SIL device alone and print its serial port path.

Open the printed path with pyserial (or ``clmr run --port PATH``) exactly like ``/dev/ttyACM0``;
relayed telemetry comes out of the second path. ``--control`` is the machine interface used by
:class:`sim.device.process.DeviceProcess` (JSON lines on stdin/stdout).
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
from sim.physics.factory import require_engine, with_engine

from .device_config import (
    DeviceConfig,
    device_config,
    fault_params,
    load_device_config,
    paper_initial_state,
    parse_assignments,
)
from .device_server import Device
from .process import serve_control


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="ROBOT_TOML", help="robot.toml: [robot], [motors], [encoders], "
                        "[device] (default: built-in defaults)")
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
    cfg = device_config(json.loads(args.config_json)) if args.config_json else load_device_config(args.config)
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
    device = Device(cfg, name=args.name)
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
    t_end = time.monotonic() + args.duration if args.duration > 0 else None
    try:
        while not stop["flag"] and device.alive and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        device.stop()
    if device.error is not None:
        print(f"clmr device: the device stopped: {device.error!r}", file=sys.stderr)
        return 1
    return 0
