"""``clmr run``: the controller against a serial port (the robot's Mega, or a bench).

    clmr run --port /dev/ttyACM0 --trajectory circle --duration 25          # arm with the [a] key
    clmr run --port /dev/ttyACM0 --trajectory circle --arm --duration 25    # scripted: armed at start

It moves the robot only when told what to follow (``--trajectory``, ``--udp``, or ``[reference]
source`` in the ``--config`` file) and only after an operator's arm request (a key on the
terminal, ``--arm``, or ``{"arm": true}`` on the UDP input). Without a reference it connects,
reports the link and stays disarmed.

The run folder (``--out``, default ``runs/<UTC time>-run``) gets ``cycles.csv`` (one row per
cycle), ``run.mcap`` (the same cycles for Foxglove, unless ``[loop] mcap_log = false``),
``summary.json``/``summary.txt`` and the plots. ``--json`` prints the summary as one JSON object on
stdout (progress goes to stderr). ``clmr sil`` uses the same options.

Public API (``clmr sil`` runs this same command against the SIL device through it; keep it
stable): :func:`add_run_arguments`, :func:`overrides_from_args`, :func:`execute`.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, arg_of, to_mapping
from jetson.config_doc import field_range
from jetson.control import NAMES
from jetson.reference import TRAJECTORIES
from jetson.reference.launch import FromRest
from jetson.runtime.configuration.config_files import read_merged
from jetson.runtime.configuration.robot_config import RobotConfig, load_robot_config
from jetson.runtime.configuration.settings import LoopConfig, ReferenceConfig, risky_settings
from jetson.runtime.console import HELP, Console
from jetson.runtime.control_loop.estimator import HOME_BEFORE_ARM
from jetson.runtime.control_loop.runner import Progress, Runtime
from jetson.runtime.logs.run_folder import repair_unfinished, write_summary
from jetson.runtime.logs.run_summary import format_summary
from jetson.runtime.mcu_link.link import busy_message, port_holders

# exit codes of clmr run / clmr sil
EXIT_OK, EXIT_ERROR, EXIT_CONFIG, EXIT_FATAL_LINK, EXIT_NEVER_ARMED, EXIT_TRIPPED, EXIT_SHORT = range(7)
PORT_WAIT_S = 1.5  # a port missing at start: waited for this long (a USB device enumerating), then an error
EXIT_LOG_FAILED = 7  # the run went well, but its logs failed (a full disk, an I/O error): printed from memory
MIN_TRACKED_SHARE = 0.9  # a run with a duration that tracked less of it fails


def add_run_arguments(p: argparse.ArgumentParser, *, default_duration: float | None) -> None:
    """Options shared by ``clmr run`` and ``clmr sil``."""
    p.add_argument("--config", type=Path, default=None,
                   help="robot.toml (default: the packaged jetson/robot.toml)")
    p.add_argument("--duration", type=arg_of(LoopConfig, "duration_s"), default=default_duration,
                   help="seconds of tracked reference (0: until Ctrl-C; default: loop.duration_s"
                        + (f", {default_duration:g} here" if default_duration else "") + ")")
    p.add_argument("--rate", type=arg_of(LoopConfig, "rate_hz"), default=None,
                   help=f"control rate (loop.rate_hz, {field_range(LoopConfig, 'rate_hz')})")
    p.add_argument("--controller", choices=NAMES, default=None, help="controller (controller.name)")
    p.add_argument("--trajectory", choices=TRAJECTORIES, default=None, help="reference.trajectory")
    p.add_argument("--speed", type=arg_of(ReferenceConfig, "speed"), default=None, metavar="M_PER_S",
                   help="the trajectory's top speed, same shape (reference.speed; 0: the path's own)")
    p.add_argument("--mode", choices=("tracking", "velocity"), default=None,
                   help="tracking: correct the reference from the measured pose; velocity: open loop")
    p.add_argument("--udp", type=arg_of(ReferenceConfig, "udp_port"), metavar="PORT", default=None,
                   help="take (v, omega) or (v, delta) from UDP/JSON on this port instead of a trajectory")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<UTC time>-<command>)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", default=None,
                   help="serial device or pyserial URL (e.g. /dev/ttyACM0, socket://host:port); "
                        "default: link.port of the config")
    p.add_argument("--arm", action="store_true",
                   help="arm at start, without a key press (scripted runs); otherwise press [a] on the "
                        "terminal or send {\"arm\": true} to the --udp input")
    add_run_arguments(p, default_duration=None)


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    o: dict[str, Any] = {}
    if args.rate is not None:
        o.setdefault("loop", {})["rate_hz"] = args.rate
    if args.trajectory is not None:
        o.setdefault("reference", {}).update({"source": "trajectory", "trajectory": args.trajectory})
    if args.speed is not None:
        o.setdefault("reference", {})["speed"] = args.speed
    if args.mode is not None:
        o.setdefault("reference", {})["mode"] = args.mode
    if args.udp is not None:
        o.setdefault("reference", {}).update({"source": "udp", "udp_port": args.udp})
    return o


def reference_chosen(args: argparse.Namespace) -> bool:
    """clmr run follows something only when told: --trajectory, --udp, or the --config file's
    ``[reference] source`` (the packaged template leaves it unset)."""
    if args.trajectory is not None or args.udp is not None:
        return True
    if args.config is None:
        return False
    return "source" in (read_merged(args.config).get("reference") or {})  # several files: merged


def plan(cfg: RobotConfig, rt: Runtime, duration: float) -> list[str]:
    """What the robot will do once armed, said before it first moves."""
    ref = cfg.runtime.reference
    span = f"for {duration:g} s of reference" if duration > 0 else "until Ctrl-C"
    if ref.source == "none":
        return ["reference: none (give --trajectory NAME or --udp PORT to drive): the robot stays disarmed"]
    if ref.source == "udp":
        assert rt.udp is not None  # assemble() made it for this source
        host, port = rt.udp.address[:2]
        return [f"reference: UDP input on {host}:{port} ({ref.mode}), speed clamped to {ref.max_speed:g} "
                f"m/s, steering rate to {ref.max_steer_rate:g} rad/s; a stop after {ref.udp_timeout_s:g} s "
                f"without a datagram; {span}"]
    if ref.source == "ros":
        assert rt.nav is not None  # the ROS node's input (assemble() fails without one)
        return [f"reference: {rt.nav.describe()}; a stop after {rt.nav.timeout_ns / 1e9:g} s without a "
                f"command; speed clamped to {ref.max_speed:g} m/s, steering rate to {ref.max_steer_rate:g} "
                f"rad/s; {span}"]
    traj = rt.trajectory  # the path as the loop follows it (from rest: [reference] max_accel)
    assert traj is not None  # assemble() made it for this source
    launch = (f"from rest within {ref.max_accel:g} m/s^2 over {traj.ramp_s:.2f} s"
              + (f" after {traj.steer_s:.2f} s steering to its start" if traj.steer_s else "") + ", "
              if isinstance(traj, FromRest) else "")
    horizon = duration if duration > 0 else 25.0
    samples = [traj.sample(0.1 * k) for k in range(int(horizon / 0.1) + 1)]
    top = min(max(abs(r.v) for r in samples), ref.max_speed)
    start = samples[0]
    return [f"reference: {ref.trajectory} ({ref.mode} mode) from x = {start.x:.2f} m, y = {start.y:.2f} m, "
            f"heading {start.theta:.2f} rad; {launch}speed up to {top:.2f} m/s "
            f"(clamp {ref.max_speed:g} m/s); {span}"]


def run_folder(out: Path | None, command: str) -> Path:
    if out is not None:
        return out
    return Path("runs") / f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{command}"


class LogLines:
    """The run's log lines, to ``stream``: above the progress bar while one is shown (tqdm's
    ``write`` clears the bar, prints the line and draws the bar again), never into it."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.bar: Any = None  # the tqdm bar shown now (None: plain lines)

    def __call__(self, line: str) -> None:
        if self.bar is not None:
            self.bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)


def errors_text(p: Progress, width: int) -> str:
    """``ex=... mm ey=... mm`` of the tracking errors ('' while there are none: no reference at the
    measurement's time, a navigation input's run: never a ``nan``)."""
    if not (math.isfinite(p.ex) and math.isfinite(p.ey)):
        return ""
    return f"ex={p.ex * 1e3:+{width}.2f} mm ey={p.ey * 1e3:+{width}.2f} mm"


def progress_printer(total: float, stream: Any, logs: LogLines | None = None) -> Any:
    """The run's progress callback for ``stream``: a tqdm bar over ``total`` s of reference time
    (``logs`` prints its lines above the bar), or, without tqdm or a duration, plain lines; its
    ``close()`` ends it."""
    try:
        from tqdm import tqdm
        have_tqdm = True
    except ImportError:
        have_tqdm = False
    if have_tqdm and total > 0:
        bar = tqdm(total=round(total, 1), unit="s", file=stream, leave=False,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s {postfix}")
        if logs is not None:
            logs.bar = bar

        def show(p: Progress) -> None:
            bar.n = round(min(p.t_ref, total), 1)
            state = p.mode if p.mode == "armed" else f"{p.mode} ({p.reason})"
            bar.set_postfix_str(f"{state} {errors_text(p, 1)}".rstrip(), refresh=True)

        def close() -> None:
            if logs is not None:
                logs.bar = None
            bar.close()

        show.close = close  # type: ignore[attr-defined]  # a function's own attribute
        return show

    def line(p: Progress) -> None:
        why = "" if p.mode == "armed" else f"({p.reason})" if p.link_up else f"(link down: {p.reason})"
        text = f"t={p.t:6.1f} s ref={p.t_ref:6.1f} s {p.mode:<12} {errors_text(p, 7)} {why}"
        print(" ".join(text.split()), file=stream, flush=True)

    line.close = lambda: None  # type: ignore[attr-defined]  # a function's own attribute
    return line


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def build_runtime(cfg: RobotConfig, port: str, out_dir: Path, arm: bool,
                  log: Callable[[str], None] | None = None) -> Runtime:
    """The Runtime, or a StartError with one line (two keys at odds, a UDP port in use, ...)."""
    try:
        rt = Runtime(cfg, port, out_dir, log=log or (lambda m: print(m, file=sys.stderr, flush=True)),
                     arm=arm)
    except ConfigError as exc:
        raise StartError(f"config error: {exc}", EXIT_CONFIG) from None
    except OSError as exc:  # the UDP input could not bind
        ref = cfg.runtime.reference
        raise StartError(f"UDP reference input {ref.udp_bind}:{ref.udp_port}: {exc.strerror or exc}"
                         + (" (another process uses it: pick another --udp port, or 0 for any free one)"
                            if exc.errno == errno.EADDRINUSE else ""), EXIT_ERROR) from None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.json").write_text(json.dumps({
        "controller": cfg.controller, "gains": to_mapping(cfg.gains), "robot": to_mapping(cfg.robot),
        "tracking": to_mapping(cfg.tracking), "motors": to_mapping(cfg.motors),
            "encoders": to_mapping(cfg.encoders), "runtime": to_mapping(cfg.runtime), "port": port,
        }, indent=2) + "\n")
    except OSError as exc:
        if rt.nav is not None:
            rt.nav.close()
        why = exc.strerror or exc
        raise StartError(f"cannot write the run folder {out_dir}: {why}", EXIT_ERROR) from None
    return rt


class StartError(Exception):
    """A run that cannot start: one line for the user and the exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _announce(cfg: RobotConfig, rt: Runtime, port: str, command: str, duration: float, console: Console,
              info) -> None:
    """The run's settings, its risky ones, what it will follow and how it is armed."""
    for warning in risky_settings(cfg.runtime):
        print(f"{command}: WARNING: {warning}", file=sys.stderr)
    print(f"{command}: {cfg.controller} on {port} at {rt.rates.rate_hz:g} Hz", file=info)
    for name, value in rt.rates.rows():
        print(f"  {name:<16} {value}", file=info)
    for line in plan(cfg, rt, duration):
        print(f"  {line}", file=info)
    if not rt.has_reference:
        return
    if rt.arm:
        homes = rt.home_before_arm and rt.estimator.homing_before_arm
        wait = (f" and the steering zero has {HOME_BEFORE_ARM} potentiometer readings at rest "
                f"({HOME_BEFORE_ARM / rt.rates.rate_hz:.2f} s)" if homes else "")
        print(f"  armed at start{' (--arm)' if command == 'run' else ''}: the robot moves as soon as the "
              f"link is up{wait}", file=info)
    elif console.active:
        print("  disarmed until you press [a]", file=info)
    else:
        hint = rt.nav.arm_hint() if rt.nav is not None else "none can come"
        print(f"  disarmed until an arm request: {hint}", file=info)
    if console.active:
        print(f"  {HELP}", file=info)


def _arm_source_check(rt: Runtime, console: Console) -> None:
    if rt.has_reference and not rt.arm and not console.active and rt.nav is None:
        raise StartError("nothing can arm the robot: stdin is not a terminal (no [a] key) and there is no "
                         "navigation input (--udp, clmr ros); give --arm for a scripted run", EXIT_CONFIG)


def outcome(summary: dict[str, Any], rt: Runtime, duration: float) -> tuple[int, str]:
    """The exit code of a finished run and, when it failed, why (one line)."""
    if rt.link.fatal:
        return EXIT_FATAL_LINK, rt.link.fatal
    if rt.gave_up:
        return EXIT_ERROR, rt.gave_up
    if rt.start_refused and not summary.get("armed_cycles"):
        return EXIT_NEVER_ARMED, ("the robot was never armed: the e-stop was latched at the Mega at start "
                                  "(reset it with r, clmr reset or the reset button; start-up never resets)")
    if rt.ended_by:
        return EXIT_TRIPPED, f"stopped by a supervisor trip: {rt.ended_by} (latched)"
    if not rt.has_reference:
        ok = rt.link.stats.handshakes > 0
        return (EXIT_OK, "") if ok else (EXIT_ERROR, f"the link never came up: {rt.link.stats.last_error}")
    if rt.interrupted and summary.get("armed_cycles"):
        return EXIT_OK, ""
    if not summary.get("armed_cycles"):
        why = rt.link.stats.last_error if not rt.link.stats.handshakes else \
            f"{rt.supervisor.mode.value}: {rt.supervisor.reason}"
        return EXIT_NEVER_ARMED, f"the robot was never armed ({why})"
    tracked = summary.get("reference_time_s", 0.0)
    if duration > 0 and tracked < MIN_TRACKED_SHARE * duration:
        trips = ", ".join(f"{k} x{v}" for k, v in summary.get("supervisor_trips", {}).items()) or "none"
        return EXIT_SHORT, (f"tracked {tracked:.1f} s of {duration:g} s ({100 * tracked / duration:.0f} %, "
                            f"under {MIN_TRACKED_SHARE:.0%}): stops {trips}; now {rt.supervisor.mode.value} "
                            f"({rt.supervisor.reason})")
    return EXIT_OK, ""


def free_space_check(out_dir: Path, min_free_mb: float) -> None:
    """A StartError (exit 2) when the run folder's file system has less than ``min_free_mb`` free."""
    if min_free_mb <= 0:
        return
    where = out_dir.resolve()
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return
    if free < min_free_mb * 1e6:
        raise StartError(f"only {free / 1e6:.1f} MB free on the file system of {where} (loop.min_free_mb = "
                         f"{min_free_mb:g}): free some space or choose another --out", EXIT_CONFIG)


def repair_beside(out_dir: Path, command: str) -> None:
    """The unfinished run folders beside this run's (a killed run, a full disk) repaired, in one line."""
    try:
        line = repair_unfinished(out_dir.parent, skip=[out_dir])
    except OSError as exc:
        line = f"repairing the unfinished run folders under {out_dir.parent}: {exc.strerror or exc}"
    if line:
        print(f"{command}: {line}", file=sys.stderr)


def port_problem(port: str, wait_s: float = PORT_WAIT_S) -> str:
    """Why ``port`` cannot be the run's, before anything starts ('' if it can): a device path that does
    not appear within ``wait_s`` (a USB device still enumerating), one this user may not read and
    write, or one another process holds (its exclusive lock, :func:`port_holders`: read from
    /proc/locks, the port not opened: an open resets the Mega). A URL (``socket://``,
    ``clmr-sim://``, ``rfc2217://``) is the link's to open. A port that vanishes during a run is the
    link's too: it retries (``[link]``)."""
    if "://" in port:
        return ""
    deadline = time.monotonic() + wait_s
    while not os.path.exists(port):
        if time.monotonic() >= deadline:
            return (f"no such port {port} (waited {wait_s:g} s): is the Mega plugged in and powered? "
                    "(ls /dev/ttyACM* /dev/clmr-*)")
        time.sleep(0.05)  # the device's enumeration poll
    if not os.access(port, os.R_OK | os.W_OK):
        return (f"{port}: permission denied: join the dialout group, or install jetson/deploy/99-clmr.rules "
                "(README, Install and udev)")
    return busy_message(port) if port_holders(port) else ""


def execute(cfg: RobotConfig, port: str, args: argparse.Namespace, command: str,
            extra_from: Callable[[dict[str, Any]], dict[str, Any]] | None = None, arm: bool = True) -> int:
    """Run the loop, print the summary (text or JSON), write the run folder. Returns the exit code."""
    out_dir = run_folder(args.out, command)
    info = sys.stderr if args.json else sys.stdout
    duration = cfg.runtime.loop.duration_s if args.duration is None else args.duration
    console = Console()
    logs = LogLines(sys.stderr)
    try:
        why = port_problem(port)
        if why:  # at once, exit 1, and no run folder left behind
            raise StartError(why, EXIT_ERROR)
        free_space_check(out_dir, cfg.runtime.loop.min_free_mb)
        repair_beside(out_dir, command)
        rt = build_runtime(cfg, port, out_dir, arm, logs)
        rt.home_before_arm = command == "sil"  # the demo starts on a steering zero of 0.01 deg (estimator.py)
        try:
            _arm_source_check(rt, console)
        except StartError:
            if rt.nav is not None:
                rt.nav.close()
            raise
    except StartError as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return exc.code
    _announce(cfg, rt, port, command, duration, console, info)
    show = None if args.quiet else progress_printer(duration, sys.stderr, logs)
    previous = signal.signal(signal.SIGTERM, _terminate)  # a service stop ends the run like Ctrl-C
    try:
        with console:  # Ctrl-C ends the run with its summary
            summary = rt.run(duration, progress=show, operator=console.poll if console.active else None)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if show is not None:
            show.close()
    summary["run_folder"] = str(out_dir)  # (extra_from may read the folder's logs)
    if extra_from is not None:
        summary.update(extra_from(summary))
    problems = list(getattr(rt, "log_problems", []))
    try:
        plots = [] if args.no_plots else rt.plots()
    except OSError as exc:
        plots = []
        problems.append(f"plots: {exc.strerror or exc}")
        print(f"{command}: {problems[-1]}", file=sys.stderr)
    if not any(p.startswith("summary.json") for p in problems):  # (not twice on a full disk)
        problem = write_summary(out_dir, summary)
        if problem:
            problems.append(problem)
            print(f"{command}: {problem}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary), file=info)
        files = "cycles.csv, run.mcap" if cfg.runtime.loop.mcap_log else "cycles.csv"
        print(f"run folder: {out_dir} ({files}, summary.json{', plots' if plots else ''})", file=info)
    code, why = outcome(summary, rt, duration)
    if code == EXIT_OK and problems:
        code, why = EXIT_LOG_FAILED, (f"the run's logs failed ({'; '.join(problems)}); control went on, the "
                                      "summary above is from memory")
    if why:
        print(f"{command}: {why}", file=sys.stderr)
    return code


def main(args: argparse.Namespace) -> int:
    try:
        overrides = overrides_from_args(args)
        if not reference_chosen(args):
            overrides.setdefault("reference", {})["source"] = "none"
        cfg = load_robot_config(args.config, args.controller, overrides)
    except ConfigError as exc:
        print(f"clmr run: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    port = args.port or cfg.runtime.link.port
    if not port:
        print("clmr run: no port: give --port /dev/ttyACM0 (or link.port in the config)", file=sys.stderr)
        return EXIT_CONFIG
    return execute(cfg, port, args, "run", arm=args.arm)
