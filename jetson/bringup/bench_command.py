"""``clmr bench``: the bring-up checklist, on blocks, against a Mega (or a stand-in behind a port).

    clmr bench --port /dev/ttyACM0 --config robot.toml         # wheels lifted, e-stop loop closed

Runs the checks of :mod:`jetson.bringup.bench_checks` in order through one
:class:`~jetson.bringup.session.Session` (duties capped by ``--max-duty``, the Mega's watchdog at
``--watchdog-ms`` during the watchdog check, robot.toml's ``link.watchdog_ms`` in the others),
prints one line per check (PASS / FAIL / UNAVAILABLE, the figure, the criterion) and writes
``bench.md`` and ``bench.json`` to the run folder (``--out``, default ``runs/<UTC time>-bench``).
``--json`` prints the report as one JSON object on stdout. Exit status 0 only when every check
passed; 1 otherwise; 2 for a bad configuration or option; 130 when interrupted (Ctrl-C, SIGTERM:
the motors stopped first, the results so far written).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from jetson.bringup.bench_checks import (
    ALL_NAMES,
    CHECKS,
    MOTION_CHECKS,
    NAMES,
    OPERATOR_CHECKS,
    WATCHDOG_LIMIT_MS,
    BenchSettings,
    check_link,
)
from jetson.bringup.bench_report import UNAVAILABLE, CheckResult, Report, judged
from jetson.bringup.session import (
    DUTY_ARG,
    RESUMABLE,
    SECONDS_ARG,
    START_TIMEOUT_S,
    Session,
    SessionError,
    beside_the_loop,
    check_duties,
    sigterm_as_interrupt,
)
from jetson.config import ConfigError, arg_of
from jetson.runtime.configuration.config_files import add_config_argument
from jetson.runtime.configuration.config_files import label as config_label
from jetson.runtime.configuration.robot_config import RobotConfig, load_robot_config
from jetson.runtime.configuration.settings import LinkConfig
from jetson.runtime.control_loop.rates import runtime_rates
from jetson.runtime.run_command import run_folder

DEFAULT_MAX_DUTY = 0.4
EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, metavar="URL",
                        help="the Mega's port or any pyserial URL (e.g. /dev/ttyACM0, a SIL device's pty)")
    add_config_argument(parser)
    parser.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<UTC time>-bench)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object on stdout")
    parser.add_argument("--max-duty", type=DUTY_ARG, default=DEFAULT_MAX_DUTY,
                        help=f"hard cap on any duty sent (fraction, default {DEFAULT_MAX_DUTY:g})")
    parser.add_argument("--duty", type=DUTY_ARG, default=BenchSettings.duty,
                        help=f"drive duty of the sign and speed checks (default {BenchSettings.duty:g})")
    parser.add_argument("--steer-duty", type=DUTY_ARG, default=BenchSettings.steer_duty,
                        help="steering duty of the sign and sweep checks "
                             f"(default {BenchSettings.steer_duty:g})")
    parser.add_argument("--watchdog-ms", type=arg_of(LinkConfig, "watchdog_ms"),
                        default=BenchSettings.watchdog_ms,
                        help="the Mega's command watchdog during the watchdog check (default "
                             f"{BenchSettings.watchdog_ms} ms; the other checks run with link.watchdog_ms)")
    parser.add_argument("--connect-timeout", type=SECONDS_ARG, default=START_TIMEOUT_S, metavar="S",
                        help=f"give up on the link after this long (default {START_TIMEOUT_S:g} s: a Mega "
                             "boots about 1.5 s after its port opens)")
    parser.add_argument("--checks", default=",".join(NAMES),
                        help=f"comma-separated, run in the fixed order (default: {','.join(NAMES)}; with an "
                             f"operator at the robot also {','.join(OPERATOR_CHECKS)}; 'all': every one)")
    parser.add_argument("--operator-timeout", type=SECONDS_ARG, default=BenchSettings.operator_timeout_s,
                        metavar="S",
                        help="how long an operator check waits for each step asked for (default "
                             f"{BenchSettings.operator_timeout_s:g} s)")


def selected(text: str) -> list[str]:
    """The checks named in ``text`` (ValueError naming an unknown one)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(ALL_NAMES)
    unknown = sorted(set(names) - set(ALL_NAMES))
    if unknown:
        raise ValueError(f"unknown check(s) {', '.join(unknown)} (known: {', '.join(ALL_NAMES)}, all)")
    return [n for n in ALL_NAMES if n in names]


def run_checks(report: Report, cfg: RobotConfig, settings: BenchSettings, max_duty: float, names: list[str],
               log: Callable[[str], None] = print, connect_timeout_s: float = START_TIMEOUT_S) -> Report:
    """The checklist against ``report.port``: one result per selected check, added to ``report`` as
    each ends (an interrupted run keeps the results so far)."""
    t0 = time.monotonic()
    try:
        session = Session(report.port, cfg, max_duty=max_duty, log=log).start(connect_timeout_s)
    except SessionError as exc:
        report.checks.append(judged("link", False, "no link", "handshake and a first Feedback", str(exc)))
        report.checks += [CheckResult(n, UNAVAILABLE, "not run", "", "no link") for n in names if n != "link"]
        return report
    with session:
        up_s = time.monotonic() - t0
        peer, ack = session.peer, session.applied
        if peer is not None:
            report.mcu = {"firmware": f"{peer.fw_major}.{peer.fw_minor}.{peer.fw_patch}",
                          "build_id": f"0x{peer.build_id:08x}", "capabilities": f"0x{peer.capabilities:02x}",
                          "watchdog_ms": ack.watchdog_ms if ack else None}
        if "link" in names:
            report.checks.append(check_link(session, settings, up_s))
        for name in names:
            if name in CHECKS:
                log(f"bench: {name} ...")
                report.checks.append(run_check(session, settings, name, log))
    return report


def run_check(session: Session, settings: BenchSettings, name: str,
              log: Callable[[str], None]) -> CheckResult:
    """One check from disarmed. A move (signs, speed, steering) that a stop of a loaded host's
    (``RESUMABLE``: a late feedback or command, the watchdogs doing their job) interrupted is done
    again once, the first attempt's stop named in the result: it says nothing of the motors."""
    session.disarm()
    result = CHECKS[name](session, settings)
    stopped = result.values.get("stopped")
    if name not in MOTION_CHECKS or stopped not in RESUMABLE:
        return result
    log(f"bench: {name}: the move stopped ({stopped}); once more")
    session.disarm()
    again = CHECKS[name](session, settings)
    note = f"the first attempt stopped ({stopped}: a late feedback or command), this is the second"
    return replace(again, detail=f"{again.detail}; {note}" if again.detail else note,
                   values={**again.values, "first_attempt_stopped": stopped})


def main(args: argparse.Namespace) -> int:
    try:
        names = selected(args.checks)
        cfg = load_robot_config(args.config)
        shortest = 3 * runtime_rates(cfg.runtime).period_us / 1000  # (ConfigError: the keys at odds)
        settings = BenchSettings(duty=args.duty, steer_duty=args.steer_duty,
                                 operator_timeout_s=args.operator_timeout, watchdog_ms=args.watchdog_ms)
        check_duties(args.max_duty, duty=args.duty, steer_duty=args.steer_duty)
        if not shortest <= args.watchdog_ms <= WATCHDOG_LIMIT_MS:
            raise ValueError(f"--watchdog-ms {args.watchdog_ms} must be from 3 control periods "
                             f"({shortest:g} ms) to the check's criterion ({WATCHDOG_LIMIT_MS:g} ms)")
    except (ConfigError, ValueError) as exc:
        print(f"clmr bench: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    info = sys.stderr if args.json else sys.stdout
    print(f"clmr bench: {args.port}: on blocks (wheels lifted), duties capped at {args.max_duty:g}; "
          f"checks: {', '.join(names)}", file=info, flush=True)
    report = Report(args.port, config_label(args.config))
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    try:
        with sigterm_as_interrupt(), beside_the_loop(cfg) as problems:
            for problem in problems:
                log(f"bench: realtime setup: {problem}")
            run_checks(report, cfg, settings, args.max_duty, names, log=log,
                       connect_timeout_s=args.connect_timeout)
    except KeyboardInterrupt:  # the session has stopped the motors; the results so far are kept
        report.interrupted = True
    folder = run_folder(args.out, "bench")
    md, js = report.write(folder)
    if args.json:
        print(json.dumps({**report.as_dict(), "run_folder": str(folder)}))
    else:
        print(report.text(), file=info)
        print(f"report: {md} and {js.name}", file=info)
    if report.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if report.passed else EXIT_FAILED
