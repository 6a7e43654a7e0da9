"""``clmr calibrate encoders``: each motor's and encoder's direction, counts per revolution, wiring faults.

Per channel, on blocks: a short run at ``+duty`` (the wire's sign) while the operator watches the
wheels, who says which way they went; the raw counts over that run tell the rest (pure
:func:`encoder_verdict`):

* the wheels went the wrong way (backward for the drive, right for the steering): the motor is
  wired reversed, ``[motors.<ch>] invert = true``;
* the counts ran against the motion: the encoder is reversed or its A and B are swapped (the two
  are the same in the counts of a 4x decoder: every step the other way), ``[encoders.<ch>] invert =
  true`` (or swap A and B);
* the count stood while the wheels turned: the encoder does not count (no supply, A and B both
  open); it toggled between two neighbouring values: one channel (A or B) is open;
* the wheels did not move and the counts stood: the motor gets no power (bridge, its EN/PWM pins,
  the battery).

Counts per revolution, against a reference only the operator has: the drive turns the wheel about
``--turns`` turns by the config's CPR and the operator says how many it made (a mark on the tyre);
the steering goes from end stop to end stop and the operator says the angle lock to lock. The
measured CPR (counts / (turns x gear ratio), or counts per radian x 2 pi / gear ratio) is checked
against the config and snapped to a multiple of 4 (a quadrature disc has 4 counts per line).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from jetson.bringup.calibrate_common import (
    CalibrationError,
    Operator,
    Report,
    drive_until,
    procedure_config,
    raw_count,
    run_for,
    run_until_stall,
    unwrapped,
)
from jetson.bringup.session import Session
from jetson.runtime.configuration.robot_config import RobotConfig

SNAP_TOLERANCE = 1.5  # counts: a measured CPR this close to a multiple of 4 is that multiple
MOTION = {
    "drive": ({"forward": 1, "backward": -1, "not": 0}, "forward", "backward"),
    "steer": ({"left": 1, "right": -1, "not": 0}, "left", "right"),
}


@dataclass(frozen=True)
class EncoderVerdict:
    """What one run says about a channel's wiring (None: not known from this run)."""

    motor_invert: bool | None
    encoder_invert: bool | None
    fault: str  # '' | motor_not_turning | not_counting | one_channel | wrong_way
    text: str


def encoder_verdict(channel: str, counts: Sequence[int], motion: int) -> EncoderVerdict:
    """Wiring of one channel from its raw counts (relative, unwrapped) during a run at positive duty
    and the way the operator saw the wheels go (+1 forward/left, -1 backward/right, 0 not at all)."""
    _, pos, neg = MOTION[channel]
    span = max(counts) - min(counts)
    net = counts[-1] - counts[0]
    changes = sum(1 for a, b in zip(counts, counts[1:]) if a != b)
    if motion == 0:
        if span <= 1:
            return EncoderVerdict(
                None,
                None,
                "motor_not_turning",
                f"{channel}: the wheels did not move and the count stood: the motor gets no "
                "power (the H-bridge, its EN/PWM/DIR pins, the battery, the motor's leads)",
            )
        raise CalibrationError(
            f"{channel}: the count moved by {net:+d} (span {span}) but no motion was seen: "
            "watch the wheels and run again"
        )
    motor_invert = motion < 0
    went = pos if motion > 0 else neg
    wire = f"{channel}: positive duty turned the wheels {went}" + (
        ": the motor is wired reversed (invert = true; or swap its leads)" if motor_invert else ""
    )
    if span == 0:
        return EncoderVerdict(
            motor_invert,
            None,
            "not_counting",
            f"{wire}; the encoder is not counting: the count stayed at {counts[0]} while the "
            "wheels turned (its supply, or both A and B open)",
        )
    if span <= 1 and changes >= 2:
        return EncoderVerdict(
            motor_invert,
            None,
            "one_channel",
            f"{wire}; one encoder channel (A or B) is open: the count toggled {changes} times "
            "between two neighbouring values and never advanced",
        )
    if net == 0:
        raise CalibrationError(
            f"{channel}: the count moved (span {span}) but ended where it started: run again"
        )
    encoder_invert = (net > 0) != (motion > 0)
    if encoder_invert:
        return EncoderVerdict(
            motor_invert,
            True,
            "wrong_way",
            f"{wire}; the encoder counts the wrong way: {net:+d} counts while the wheels went "
            f"{went} (reversed, or A and B swapped: the same in the counts of a 4x decoder): "
            "invert = true (or swap A and B)",
        )
    return EncoderVerdict(motor_invert, False, "", f"{wire}; the encoder counted {net:+d}: its sign is right")


def snap_cpr(measured: float) -> tuple[int, bool]:
    """The CPR a measurement stands for: the nearest multiple of 4 if within SNAP_TOLERANCE, else
    the rounded measurement (False: not a whole number of lines; measure again)."""
    four = 4 * round(measured / 4.0)
    if four > 0 and abs(measured - four) <= SNAP_TOLERANCE:
        return int(four), True
    return max(1, int(round(measured))), False


def _cpr_lines(report: Report, channel: str, measured: float, configured: int) -> int:
    cpr, snapped = snap_cpr(measured)
    same = "as configured" if cpr == configured else f"the config says {configured}"
    report.say(
        f"{channel}: {measured:.2f} counts per motor revolution measured -> cpr = {cpr} ({same})"
        + ("" if snapped else "; not a multiple of 4: measure again")
    )
    report.findings[f"{channel}_cpr"] = cpr
    report.findings[f"{channel}_cpr_measured"] = measured
    if cpr != configured:
        report.set(f"encoders.{channel}.cpr", cpr)
    return cpr


def _direction(
    s: Session, op: Operator, report: Report, channel: str, duty: float, seconds: float
) -> EncoderVerdict:
    choices, pos, neg = MOTION[channel]
    op.watch(f"the {channel} channel moves for {seconds:g} s at duty {duty:+.2f}")
    got = run_for(s, channel, duty, seconds)
    s.collect(0.15)
    motion = op.choice(
        f"{channel}_motion",
        f"Which way did the wheels {'turn' if channel == 'drive' else 'steer'}?",
        {k: str(v) for k, v in choices.items()},
    )
    verdict = encoder_verdict(channel, unwrapped(got, channel), int(motion))
    report.say(verdict.text)
    if verdict.fault and verdict.fault != "wrong_way":
        report.faults.append(f"{channel}: {verdict.fault}")
    report.findings[f"{channel}_fault"] = verdict.fault
    if verdict.motor_invert is not None:
        report.set(f"motors.{channel}.invert", verdict.motor_invert)
        report.findings[f"{channel}_motor_invert"] = verdict.motor_invert
    if verdict.encoder_invert is not None:
        report.set(f"encoders.{channel}.invert", verdict.encoder_invert)
        report.findings[f"{channel}_encoder_invert"] = verdict.encoder_invert
    return verdict


def _drive_cpr(
    s: Session, op: Operator, report: Report, cfg: RobotConfig, v: EncoderVerdict, duty: float, turns: float
) -> None:
    gear = cfg.motors.drive.gear_ratio
    target = round(turns * cfg.encoders.drive.cpr * gear)
    sign = -1 if v.motor_invert else 1
    op.watch(f"mark the tyre: the drive turns the wheel forward about {turns:g} turns")
    start = s.mark()
    first = raw_count(s.wait(lambda x: True, 1.0, "a feedback"), "drive")
    drive_until(
        s,
        "drive",
        sign * duty,
        lambda x: abs(raw_count(x, "drive") - first) >= target,
        60.0,
        f"{target} drive counts",
    )
    s.collect(0.4)
    counted = abs(unwrapped(s.samples[start:], "drive")[-1])
    seen = op.number("drive_turns", "How many turns did the wheel make (e.g. 4 or 3.75)?", 0.05, 1000.0)
    _cpr_lines(report, "drive", counted / (seen * gear), cfg.encoders.drive.cpr)


def _steer_cpr(
    s: Session, op: Operator, report: Report, cfg: RobotConfig, v: EncoderVerdict, duty: float
) -> None:
    sign = -1 if v.motor_invert else 1
    op.watch("the steering goes to one end stop, then to the other")
    a = raw_count(run_until_stall(s, "steer", sign * duty, 5.0)[-1], "steer")
    b = raw_count(run_until_stall(s, "steer", -sign * duty, 5.0)[-1], "steer")
    s.stop()
    s.collect(0.1)
    span = op.number(
        "steer_span_deg",
        "What is the steering angle from stop to stop (lock to lock), in degrees?",
        1.0,
        170.0,
    )
    per_rad = abs(a - b) / math.radians(span)
    _cpr_lines(report, "steer", per_rad * 2.0 * math.pi / cfg.motors.steer.gear_ratio, cfg.encoders.steer.cpr)


def calibrate_encoders(
    port: str, cfg: RobotConfig, op: Operator, *, duty: float = 0.2, turns: float = 4.0, log=print
) -> Report:
    """The procedure (see the module's doc); the overlay holds the invert keys and any other CPR."""
    report = Report("encoders")
    with Session(port, procedure_config(cfg), max_duty=duty, log=log) as s:
        s.arm()
        for channel in ("drive", "steer"):
            v = _direction(s, op, report, channel, duty, 0.5 if channel == "drive" else 0.2)
            if v.fault in ("", "wrong_way"):
                (
                    _drive_cpr(s, op, report, cfg, v, duty, turns)
                    if channel == "drive"
                    else _steer_cpr(s, op, report, cfg, v, duty)
                )
    report.say(
        "sign conventions (REP-103): positive duty drives forward and steers left, the counts rise "
        "forward and left once the overlay's invert keys are applied"
        if not report.faults
        else "fix the wiring faults above, then run again"
    )
    return report
