"""``clmr run``: the controller against a serial port (the robot's Mega, or a bench).

    clmr run --port /dev/ttyACM0 --config robot.toml --duration 25

The run folder (``--out``, default ``runs/<UTC time>-run``) gets ``cycles.csv`` (one row per
cycle), ``summary.json``/``summary.txt`` and the plots. ``--json`` prints the summary as one JSON
object on stdout (progress goes to stderr). ``clmr sil`` uses the same options.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, to_mapping
from jetson.control import NAMES
from jetson.reference import TRAJECTORIES
from jetson.runtime.robot_config import RobotConfig, load_robot_config
from jetson.runtime.runner import Progress, Runtime
from jetson.runtime.summary import format_summary


def add_run_arguments(p: argparse.ArgumentParser, *, default_duration: float | None) -> None:
    """Options shared by ``clmr run`` and ``clmr sil``."""
    p.add_argument("--config", type=Path, default=None,
                   help="robot.toml (default: the packaged jetson/robot.toml)")
    p.add_argument("--duration", type=float, default=default_duration,
                   help="seconds of tracked reference (0: until Ctrl-C; default: loop.duration_s"
                        + (f", {default_duration:g} here" if default_duration else "") + ")")
    p.add_argument("--rate", type=float, default=None, help="control rate in Hz (loop.rate_hz, 1..1000)")
    p.add_argument("--controller", choices=NAMES, default=None, help="controller (controller.name)")
    p.add_argument("--trajectory", choices=TRAJECTORIES, default=None, help="reference.trajectory")
    p.add_argument("--mode", choices=("tracking", "velocity"), default=None,
                   help="tracking: correct the reference from the measured pose; velocity: open loop")
    p.add_argument("--udp", type=int, metavar="PORT", default=None,
                   help="take (v, omega) or (v, delta) from UDP/JSON on this port instead of a trajectory")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<UTC time>-<command>)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", default=None,
                   help="serial device or pyserial URL (e.g. /dev/ttyACM0, socket://host:port); "
                        "default: link.port of the config")
    add_run_arguments(p, default_duration=None)


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    o: dict[str, Any] = {}
    if args.rate is not None:
        o.setdefault("loop", {})["rate_hz"] = args.rate
    if args.trajectory is not None:
        o.setdefault("reference", {})["trajectory"] = args.trajectory
    if args.mode is not None:
        o.setdefault("reference", {})["mode"] = args.mode
    if args.udp is not None:
        o.setdefault("reference", {}).update({"source": "udp", "udp_port": args.udp})
    return o


def run_folder(out: Path | None, command: str) -> Path:
    if out is not None:
        return out
    return Path("runs") / f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{command}"


def _progress_printer(total: float, stream) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None
    if tqdm is not None and total > 0:
        bar = tqdm(total=round(total, 1), unit="s", file=stream, leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s {postfix}")

        def show(p: Progress) -> None:
            bar.n = round(min(p.t_ref, total), 1)
            bar.set_postfix_str(f"{p.mode} ex={p.ex * 1e3:+.1f} mm ey={p.ey * 1e3:+.1f} mm", refresh=True)

        show.close = bar.close  # type: ignore[attr-defined]
        return show

    def line(p: Progress) -> None:
        print(f"t={p.t:6.1f} s ref={p.t_ref:6.1f} s {p.mode:<12} ex={p.ex * 1e3:+7.2f} mm "
              f"ey={p.ey * 1e3:+7.2f} mm {'' if p.link_up else '(link down: ' + p.reason + ')'}",
              file=stream, flush=True)

    line.close = lambda: None  # type: ignore[attr-defined]
    return line


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def execute(cfg: RobotConfig, port: str, args: argparse.Namespace, command: str,
            extra_from: Callable[[dict[str, Any]], dict[str, Any]] | None = None) -> int:
    """Run the loop, print the summary (text or JSON), write the run folder. Returns the exit code."""
    out_dir = run_folder(args.out, command)
    info = sys.stderr if args.json else sys.stdout
    rt = Runtime(cfg, port, out_dir, log=lambda m: print(m, file=sys.stderr, flush=True))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.json").write_text(json.dumps({
        "controller": cfg.controller, "gains": to_mapping(cfg.gains), "robot": to_mapping(cfg.robot),
        "tracking": to_mapping(cfg.tracking), "motors": to_mapping(cfg.motors),
        "encoders": to_mapping(cfg.encoders), "runtime": to_mapping(cfg.runtime), "port": port,
    }, indent=2) + "\n")
    duration = cfg.runtime.loop.duration_s if args.duration is None else args.duration
    if not args.json:
        ref = cfg.runtime.reference
        source = ref.trajectory if rt.udp is None else "UDP"
        print(f"{command}: {cfg.controller} on {port}, {source} reference ({ref.mode}), "
              f"{duration:g} s at {rt.rates.rate_hz:g} Hz", file=info)
        for name, value in rt.rates.rows():
            print(f"  {name:<16} {value}", file=info)
        if rt.udp is not None:
            print(f"  UDP reference on {rt.udp.address[0]}:{rt.udp.address[1]}", file=info)
    show = None if args.quiet else _progress_printer(duration, sys.stderr)
    previous = signal.signal(signal.SIGTERM, _terminate)  # a service stop ends the run like Ctrl-C
    try:
        summary = rt.run(duration, progress=show)  # Ctrl-C ends the run with its summary
    finally:
        signal.signal(signal.SIGTERM, previous)
        if show is not None:
            show.close()
    if extra_from is not None:
        summary.update(extra_from(summary))
    summary["run_folder"] = str(out_dir)
    plots = [] if args.no_plots else rt.plots()
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary), file=info)
        print(f"run folder: {out_dir} (cycles.csv, summary.json{', plots' if plots else ''})", file=info)
    if rt.link.fatal:
        print(f"{command}: {rt.link.fatal}", file=sys.stderr)
        return 3
    return 0 if rt.stats.armed_cycles else 4


def main(args: argparse.Namespace) -> int:
    try:
        cfg = load_robot_config(args.config, args.controller, overrides_from_args(args))
    except ConfigError as exc:
        print(f"clmr run: config error: {exc}", file=sys.stderr)
        return 2
    port = args.port or cfg.runtime.link.port
    if not port:
        print("clmr run: no port: give --port /dev/ttyACM0 (or link.port in the config)", file=sys.stderr)
        return 2
    return execute(cfg, port, args, "run")
