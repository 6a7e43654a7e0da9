"""``clmr jog``: keyboard teleop on blocks at bounded duty, through the on-blocks session.

    clmr jog --port /dev/ttyACM0 --config robot.toml

The keys (:mod:`jetson.bringup.jog_keys`) are read from the terminal in cbreak mode (no Enter
needed, no echo); the terminal is restored on the way out. It arms at start (arming moves
nothing: only a key does) and each key press, or its auto-repeat while held, drives its channel
for ``--key-timeout``: no key, no motion. Duties above ``--max-duty`` are refused by the session.
Space is an e-stop (the Mega latches it); ``r`` resets it (its own act: it never arms; the Mega
takes it once its e-stop input has been closed 100 ms) and Enter arms again. An e-stop found
latched at start is never reset by the jog itself. ``q``, Ctrl-D, Ctrl-C,
SIGTERM or the end of input stop the motors and end the jog. Exit status 0; 1 if the link could
not be made; 2 for a bad option or config, or no terminal.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO

from jetson.bringup.bench_checks import model_speed
from jetson.bringup.jog_keys import HELP, Jog, KeyReader
from jetson.bringup.session import (
    DUTY_ARG,
    SECONDS_ARG,
    Session,
    SessionError,
    beside_the_loop,
    check_duties,
    sigterm_as_interrupt,
)
from jetson.config import ConfigError
from jetson.runtime.configuration.config_files import add_config_argument
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.control_loop.rates import runtime_rates

DEFAULT_MAX_DUTY = 0.3
STATUS_EVERY_S = 1.0
POLL_S = 0.02


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, metavar="URL", help="the Mega's port or any pyserial URL")
    add_config_argument(parser)
    parser.add_argument("--max-duty", type=DUTY_ARG, default=DEFAULT_MAX_DUTY,
                        help=f"hard cap on any duty sent (fraction, default {DEFAULT_MAX_DUTY:g})")
    parser.add_argument("--drive-duty", type=DUTY_ARG, default=0.2, help="drive duty of w/s (default 0.2)")
    parser.add_argument("--steer-duty", type=DUTY_ARG, default=0.15,
                        help="steering duty of a/d (default 0.15)")
    parser.add_argument("--key-timeout", type=SECONDS_ARG, default=0.6, metavar="S",
                        help="a channel stops this long after its last key (default 0.6 s: longer than a "
                             "terminal's auto-repeat delay)")


@contextmanager
def cbreak(fd: int) -> Iterator[None]:
    """The terminal in cbreak mode (keys one by one, no echo) for the block, then as it was."""
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


# the operator's keys that are requests: key -> (Session method, line when done, prefix of a refusal)
REQUESTS = {
    "estop": ("estop", "E-STOP (the Mega latches it; r resets it, then Enter arms)", ""),
    "reset": ("reset", "e-stop reset; disarmed: Enter arms", ""),
    "arm": ("arm", "armed", "not armed: "),
}


def status_line(s: Session, jog: Jog) -> str:
    st = s.latest.state if s.latest is not None else None
    sup = s.supervisor
    mode = "ARMED" if s.armed else f"{sup.mode.value} ({sup.reason})"
    meas = (f"v {st.v:+.2f} m/s, delta {math.degrees(st.delta):+.1f} deg, battery {st.battery_v:.2f} V"
            if st is not None else "no feedback")
    return f"jog: drive {jog.drive:+.2f} steer {jog.steer:+.2f} | {meas} | {mode}"


def teleop(s: Session, jog: Jog, fd: int, out: TextIO) -> None:
    """Keys -> set point until quit or the end of input; the session sends it every period."""
    reader = KeyReader()
    next_status, shown = 0.0, ""
    while True:
        ready, _, _ = select.select([fd], [], [], POLL_S)
        now = time.monotonic()
        data = os.read(fd, 64) if ready else b""
        if ready and not data:
            print("jog: end of input", file=out, flush=True)
            return
        for key in reader.feed(data):
            if key == "quit":
                return
            if key in REQUESTS:
                jog.halt()
                act, done, failed = REQUESTS[key]
                try:
                    getattr(s, act)()
                    print(f"jog: {done}", file=out, flush=True)
                except SessionError as exc:
                    print(f"jog: {failed}{exc}", file=out, flush=True)
            else:
                jog.press(key, now)
        drive, steer = jog.duties(now)
        if not s.armed:
            jog.halt()
            drive = steer = 0.0
        s.set_duty(drive, steer)
        what = f"{drive:+.2f} {steer:+.2f} {s.armed}"
        if now >= next_status or what != shown:  # on a change, else once a second
            next_status, shown = now + STATUS_EVERY_S, what
            print(status_line(s, jog), file=out, flush=True)


def main(args: argparse.Namespace) -> int:
    try:
        cfg = load_robot_config(args.config)
        runtime_rates(cfg.runtime)  # the keys at odds named before anything starts
        check_duties(args.max_duty, drive_duty=args.drive_duty, steer_duty=args.steer_duty)
        if args.key_timeout <= 0:
            raise ValueError("--key-timeout must be positive")
    except (ConfigError, ValueError) as exc:
        print(f"clmr jog: {exc}", file=sys.stderr)
        return 2
    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        print("clmr jog: needs a terminal on its input (keys are read one by one)", file=sys.stderr)
        return 2
    out = sys.stdout
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    try:
        session = Session(args.port, cfg, max_duty=args.max_duty, log=log)
        with sigterm_as_interrupt(), beside_the_loop(cfg), session as s, cbreak(fd):
            latest = s.latest
            assert latest is not None  # the session starts on a Feedback
            volts = latest.state.battery_v or cfg.runtime.actuation.nominal_battery_v
            top = model_speed(cfg.motors, args.drive_duty, volts)
            print(f"jog: {args.port}: on blocks! drive {args.drive_duty:g} (about {top:.2f} m/s at "
                  f"{volts:.1f} V), steer {args.steer_duty:g}, cap {args.max_duty:g}; stops "
                  f"{args.key_timeout:g} s after the last key", file=out, flush=True)
            print(f"jog: {HELP}", file=out, flush=True)
            try:
                s.arm()
                print("jog: armed", file=out, flush=True)
            except SessionError as exc:
                print(f"jog: not armed: {exc} (Enter tries again; r resets a latched e-stop)", file=out,
                      flush=True)
            teleop(s, Jog(args.drive_duty, args.steer_duty, args.key_timeout), fd, out)
    except SessionError as exc:
        print(f"clmr jog: {exc}", file=sys.stderr)
        return 1
    print("jog: stopped", file=out, flush=True)
    return 0
