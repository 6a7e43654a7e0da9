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
measured CPR (counts / (turns x gear ratio), or counts per radian x 2 pi / gear ratio) is snapped to
the nearest of the encoders' usual counts (:data:`STANDARD_CPR`: 4 counts per line of the usual line
counts) when within :data:`STANDARD_TOLERANCE` of it, saying from what to what. Further off, a turn
miscounted or an angle misread is likelier than an unusual encoder: the operator is asked to
confirm (the standard value, the measured one when it is a whole number of lines, or measure
again); a value to measure again is never written to the overlay.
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
    kept_on_error,
    procedure_config,
    raw_count,
    run_for,
    run_until_stall,
    unwrapped,
)
from jetson.bringup.session import Session
from jetson.runtime.configuration.robot_config import RobotConfig

SNAP_TOLERANCE = 1.5  # counts: a measured CPR this close to a multiple of 4 is that multiple
STANDARD_TOLERANCE = 0.02  # a measured CPR this close (relative) to a standard one is that one
# lines (pulses) per revolution of the usual motor encoders (hall magnets, optical discs); 4x decoded
STANDARD_LINES = (1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 13, 14, 16, 20, 24, 25, 30, 32, 40, 48, 50, 60, 64,
                  80, 96, 100, 120, 128, 150, 160, 180, 192, 200, 250, 256, 300, 360, 400, 500, 512, 600,
                  720, 800, 1000, 1024, 1200, 1250, 2000, 2048, 2500, 4000, 4096, 5000, 8192)
STANDARD_CPR = tuple(4 * n for n in STANDARD_LINES)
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


@dataclass(frozen=True)
class CprSnap:
    """What a measured CPR stands for."""

    measured: float
    standard: int  # the nearest of STANDARD_CPR
    off: float  # (measured - standard) / standard
    lines: int | None  # the nearest multiple of 4 within SNAP_TOLERANCE counts (None: not whole lines)

    @property
    def confident(self) -> bool:
        """Within STANDARD_TOLERANCE of the standard value: snapped to it without asking."""
        return abs(self.off) <= STANDARD_TOLERANCE


def snap_cpr(measured: float) -> CprSnap:
    """The nearest standard CPR (relative distance) and the nearest whole number of lines."""
    standard = min(STANDARD_CPR, key=lambda c: abs(measured - c) / c)
    four = 4 * round(measured / 4.0)
    lines = int(four) if four > 0 and abs(measured - four) <= SNAP_TOLERANCE else None
    return CprSnap(measured, standard, (measured - standard) / standard, lines)


def cpr_lines(report: Report, op: Operator, channel: str, measured: float, configured: int,
              reading: str) -> int | None:
    """Snap, or ask; the CPR kept (written when not the config's), None: measure again (not written)."""
    snap = snap_cpr(measured)
    report.findings[f"{channel}_cpr_measured"] = measured
    head = f"{channel}: {measured:.2f} counts per motor revolution measured"
    if snap.confident:
        cpr: int | None = snap.standard
        report.say(f"{head}, snapped from {measured:.2f} to {snap.standard} (the nearest standard count, "
                   f"{100 * snap.off:+.1f} %)")
    else:
        report.say(f"{head}: {100 * snap.off:+.1f} % from the nearest standard count, {snap.standard} "
                   f"({reading}?)")
        choices, offered = {"standard": str(snap.standard)}, f"{snap.standard} (standard)"
        if snap.lines is not None and snap.lines != snap.standard:
            choices["measured"], offered = str(snap.lines), f"{offered}, {snap.lines} (as measured)"
        choices["again"] = "0"
        try:
            answer = int(op.choice(f"{channel}_cpr", f"{channel}: write cpr = {offered} or measure again?",
                                   choices))
        except CalibrationError as exc:  # no one to ask: the results so far are kept, this one is not
            report.say(f"{channel}: {exc}")
            answer = 0
        cpr = answer or None
        report.say(f"{channel}: cpr = {cpr} confirmed" if cpr else
                   f"{channel}: cpr not written: measure again (clmr calibrate encoders)")
    report.findings[f"{channel}_cpr"] = cpr
    if cpr is None:
        report.comments.append(f"{channel}: cpr not written ({measured:.2f} measured): measure again")
        return None
    report.say(f"{channel}: cpr = {cpr} " + ("(as configured)" if cpr == configured
                                            else f"(the config says {configured})"))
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
    cpr_lines(report, op, "drive", counted / (seen * gear), cfg.encoders.drive.cpr,
              f"{seen:g} turns miscounted")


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
    measured = per_rad * 2.0 * math.pi / cfg.motors.steer.gear_ratio
    cpr_lines(report, op, "steer", measured, cfg.encoders.steer.cpr, f"{span:g} deg lock to lock misread")


def calibrate_encoders(
    port: str, cfg: RobotConfig, op: Operator, *, duty: float = 0.2, turns: float = 4.0, log=print
) -> Report:
    """The procedure (see the module's doc); the overlay holds the invert keys and any other CPR."""
    report = Report("encoders")
    with kept_on_error(report), Session(port, procedure_config(cfg), max_duty=duty, log=log) as s:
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
