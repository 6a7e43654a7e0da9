"""``clmr calibrate encoders|steering|motors|odometry``: measure the robot and print a robot.toml overlay.

Each subcommand drives the robot through the bring-up session (the watchdog armed, ``--duty`` the
largest duty it may send), prints what it found and a TOML overlay of the keys to keep, also
written to ``--out DIR`` as ``calibrate-<procedure>.toml``. Run them in this order, merging each
overlay into robot.toml before the next: on blocks (wheels lifted) encoders (directions, CPR),
steering (stops, centre, pot), motors (the motor model); then on the floor odometry ``--distance
D`` (the rolling radius, the steering trim: ``calibrate-odometry-distance.toml``) and odometry
``--circle`` (the effective wheelbase, the understeer gradient: ``calibrate-odometry-circle.toml``).
Questions to the operator (which way the wheels went, how many turns, the steering's lock-to-lock
angle, the distance travelled) are asked on the terminal, or answered beforehand with ``--answer
KEY=VALUE`` (keys: drive_motion, steer_motion, drive_turns, steer_span_deg, true_distance_m);
without a terminal every question must be answered so, which is checked before anything moves. A
mistyped answer is asked again (an ``--answer`` that is not accepted: on the terminal, or an error
without one). A measured CPR far from the usual ones is confirmed (drive_cpr, steer_cpr:
standard, measured or again; unanswered: not written). Before each motion the terminal waits for
Enter (``--no-wait``: not).
Exit status: 0 done, 1 could not run (link, arming, an answer missing), 3 a wiring fault found.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jetson.bringup.calibrate_common import CalibrationError, Operator, Report
from jetson.bringup.session import DUTY_ARG, SessionError
from jetson.config import ConfigError, arg_of, arg_range
from jetson.runtime.configuration.config_files import add_config_argument
from jetson.runtime.configuration.config_write import write_merged
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import LoopConfig

EXIT_FAULT = 3
QUESTIONS = {
    "encoders": ("drive_motion", "drive_turns", "steer_motion", "steer_span_deg"),
    "odometry": ("true_distance_m",),  # --distance; --circle asks nothing
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("procedure", choices=("encoders", "steering", "motors", "odometry"))
    parser.add_argument("--port", required=True, help="pyserial URL or device path of the Mega")
    add_config_argument(parser, "robot.toml (default: the packaged template)")
    parser.add_argument("--out", help="folder to write calibrate-<procedure>.toml into")
    parser.add_argument("--duty", type=DUTY_ARG,
                        help="largest duty sent, a fraction of full scale in (0, 1] (default: 0.2, "
                             "motors 0.3, odometry 0.5)")
    parser.add_argument("--turns", type=arg_range(0.0, 100.0, lo_open=True), default=4.0,
                        help="encoders: wheel turns to count (default 4)")
    parser.add_argument("--rate", type=arg_of(LoopConfig, "rate_hz"), default=500.0,
                        help="motors: feedback rate, Hz (default 500)")
    parser.add_argument("--channel", choices=("drive", "steer", "both"), default="both", help="motors: which")
    parser.add_argument(
        "--drive-inertia",
        type=arg_range(0.0, 1000.0, lo_open=True, unit="kg"),
        help="motors: the mass-equivalent (kg) the drive moves (default: [robot] mass; on "
        "blocks the drivetrain's)",
    )
    parser.add_argument("--quick", action="store_true", help="motors: shorter programmes")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--distance", type=arg_range(0.0, 100.0, lo_open=True, unit="m"), metavar="D",
                      help="odometry: drive D m straight, the operator tapes the distance: rolling radius, "
                           "steering trim")
    mode.add_argument("--circle", action="store_true",
                      help="odometry: circles at held steering: effective wheelbase, understeer gradient")
    parser.add_argument("--speed", type=arg_range(0.0, 5.0, lo_open=True, unit="m/s"), default=0.3,
                        help="odometry --distance: the cruise speed (default 0.3 m/s)")
    parser.add_argument("--speeds", type=_speeds, default=(0.25, 0.5), metavar="V1,V2",
                        help="odometry --circle: one or two speeds, m/s (default 0.25,0.5)")
    parser.add_argument("--steer-deg", type=arg_range(-80.0, 80.0, unit="deg"), default=25.0,
                        help="odometry --circle: the held steering angle, + left (default 25)")
    parser.add_argument("--no-wait", action="store_true",
                        help="start each motion at once, without waiting for Enter (without a terminal it "
                             "never waits)")
    parser.add_argument(
        "--answer",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="the operator's answer to a question, given beforehand (repeatable)",
    )
    parser.add_argument("--write", type=Path, metavar="ROBOT_TOML",
                        help="merge the overlay into this robot.toml (its comments kept, a dated backup "
                             "beside it, the diff printed); never a partial result or one with faults")


def _speeds(text: str) -> tuple[float, ...]:
    one = arg_range(0.0, 5.0, lo_open=True, unit="m/s")
    values = tuple(one(v) for v in text.split(",") if v.strip())
    if not 1 <= len(values) <= 2:
        raise argparse.ArgumentTypeError(f"{text!r}: one or two speeds, comma-separated")
    return values


def render_overlay(overlay: Mapping[str, Any], comments: list[str] | None = None, title: str = "") -> str:
    """A TOML overlay: one table per nested mapping of scalars (robot.toml's shape)."""
    lines = [f"# {title}"] if title else []
    lines += [f"# {c}" for c in comments or []]

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(v)

    def table(path: str, node: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in node.items() if not isinstance(v, Mapping)}
        if scalars:
            lines.append(f"\n[{path}]")
            lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in node.items():
            if isinstance(v, Mapping):
                table(f"{path}.{k}" if path else k, v)

    table("", overlay)
    return "\n".join(lines).strip() + "\n"


def terminal_operator(answers: Mapping[str, str], wait: bool = True) -> Operator:
    """Answers from ``--answer`` first, then from the terminal (CalibrationError without one); before
    each motion, on a terminal and with ``wait``, "press Enter when ready"."""

    given = dict(answers)

    def respond(key: str, question: str) -> str:
        if key in given:  # used once: asked again (not accepted), the terminal answers
            answer = given.pop(key)
            print(f"{question} {answer}  (--answer {key})")
            return answer
        if not sys.stdin.isatty():
            again = " again" if key in answers else ""
            raise CalibrationError(f"the operator must answer{again}: {question} (give --answer {key}=...)")
        return input(f"{question} ")

    def ready(text: str) -> None:
        if wait and sys.stdin.isatty():
            input("press Enter when ready (it moves at once; Ctrl-C stops) ")

    return Operator(respond, ready=ready)


def parse_answers(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise CalibrationError(f"--answer {item!r}: expected KEY=VALUE")
        out[key.strip()] = val.strip()
    return out


def run(args: argparse.Namespace, op: Operator | None = None, log=print) -> Report:
    """The chosen procedure; the operator is the terminal's unless given (tests give one)."""
    if args.procedure == "odometry" and not args.circle and args.distance is None:
        raise CalibrationError("odometry: give --distance D (metres, straight) or --circle")
    cfg = load_robot_config(args.config)
    if op is None:
        answers = parse_answers(args.answer)
        asked = () if args.procedure == "odometry" and args.circle else QUESTIONS.get(args.procedure, ())
        missing = [k for k in asked if k not in answers]
        if missing and not sys.stdin.isatty():  # refused before anything moves
            raise CalibrationError(f"no terminal to ask on: give --answer for {', '.join(missing)}")
        op = terminal_operator(answers, wait=not args.no_wait)
    if args.procedure == "encoders":
        from jetson.bringup.calibrate_encoders import calibrate_encoders

        return calibrate_encoders(args.port, cfg, op, duty=args.duty or 0.2, turns=args.turns, log=log)
    if args.procedure == "steering":
        from jetson.bringup.calibrate_steering import calibrate_steering

        return calibrate_steering(args.port, cfg, op, duty=args.duty or 0.2, log=log)
    if args.procedure == "odometry":
        from jetson.bringup.calibrate_odometry import calibrate_circle, calibrate_distance

        duty = args.duty or 0.5
        if args.circle:
            return calibrate_circle(args.port, cfg, op, steer_deg=args.steer_deg, speeds=args.speeds,
                                    duty=duty, log=log)
        return calibrate_distance(args.port, cfg, op, distance=args.distance, speed=args.speed, duty=duty,
                                  log=log)
    from jetson.bringup.calibrate_motors import calibrate_motors

    channels = ("drive", "steer") if args.channel == "both" else (args.channel,)
    return calibrate_motors(
        args.port,
        cfg,
        duty=args.duty or 0.3,
        rate_hz=args.rate,
        quick=args.quick,
        channels=channels,
        drive_inertia=args.drive_inertia,
        log=log,
        watch=op.watch,
    )


def main(args: argparse.Namespace, op: Operator | None = None) -> int:
    if args.duty is not None and not 0.0 < args.duty <= 0.5:
        print("clmr calibrate: --duty must be in (0, 0.5]: calibration runs at low duty", file=sys.stderr)
        return 1
    try:
        report = run(args, op)
    except (CalibrationError, SessionError, ConfigError) as exc:
        found = getattr(exc, "report", None)
        if found is not None and (found.lines or found.overlay):
            print_found(found, args.out, partial=True)
        print(f"clmr calibrate {args.procedure}: {exc}", file=sys.stderr)
        return 1
    print_found(report, args.out)
    if report.faults:
        if args.write:
            print(f"clmr calibrate {args.procedure}: not written to {args.write}: a fault was found",
                  file=sys.stderr)
        return EXIT_FAULT
    if args.write and report.overlay:
        try:
            diff, backup = write_merged(args.write, report.overlay)
        except (ConfigError, OSError) as exc:
            print(f"clmr calibrate {args.procedure}: not written to {args.write}: {exc}", file=sys.stderr)
            return 1
        print(diff or f"{args.write}: already holds these values", end="" if diff else "\n")
        print(f"written: {args.write}" + (f" (the previous one: {backup})" if backup else ""))
    return 0


def print_found(report: Report, out_dir: str | None, partial: bool = False) -> None:
    """The report's lines and its overlay, also written to ``out_dir`` (``-partial`` when the procedure
    stopped before its end: what it found so far, never merged by mistake as a whole)."""
    if partial:
        print(f"clmr calibrate {report.name}: stopped before the end; found so far:")
    for line in report.lines:
        print(line)
    title = (f"clmr calibrate {report.name}: stopped before the end, the keys found so far" if partial
             else f"clmr calibrate {report.name}: merge into robot.toml")
    text = render_overlay(report.overlay, report.comments, title)
    print("\n" + text, end="")
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        name = f"calibrate-{report.name}{'-partial' if partial else ''}.toml"
        (out / name).write_text(text)
        print(f"written: {out / name}")
