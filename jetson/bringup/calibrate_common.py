"""What the calibration procedures share: the procedure's config, the operator, raw counts, moves.

Every procedure drives the robot on blocks through :class:`jetson.bringup.session.Session` (the
watchdog armed, duties bounded by ``--duty``) with the motors' ``invert`` keys cleared, so the
duties go to the wire as the procedure signs them and the counts are read raw from the Feedback:
what it finds does not depend on what the config already says. The supervisor's motion limits
are loosened (the estimate is what is being calibrated); the duty cap and the Mega's watchdog bound
what can happen.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from jetson.bringup.session import RESUMABLE, Sample, Session, SessionError
from jetson.motor import count_delta, drive_encoder, steer_encoder
from jetson.runtime.configuration.robot_config import RobotConfig, robot_config

CHANNELS = ("drive", "steer")
STALL_S = 0.15  # no count change for this long while driven: the channel stands (an end stop)
STALL_COUNTS = 1


class CalibrationError(RuntimeError):
    """A procedure cannot go on (no operator answer, a fault that must be fixed first); says why."""


@dataclass
class Report:
    """What a procedure found: lines for the terminal, the overlay to keep, figures for a test."""

    name: str
    lines: list[str] = field(default_factory=list)
    overlay: dict[str, Any] = field(default_factory=dict)
    comments: list[str] = field(default_factory=list)
    findings: dict[str, Any] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)

    def say(self, line: str) -> None:
        self.lines.append(line)

    def set(self, path: str, value: Any) -> None:
        """One key of the overlay, e.g. ``set("motors.drive.invert", True)``."""
        *tables, key = path.split(".")
        node = self.overlay
        for t in tables:
            node = node.setdefault(t, {})
        node[key] = value


@contextlib.contextmanager
def kept_on_error(report: Report) -> Iterator[Report]:
    """A procedure that stops (CalibrationError, SessionError) carries what it found so far as the
    error's ``report``: the command prints it (results are never lost)."""
    try:
        yield report
    except (CalibrationError, SessionError) as exc:
        exc.report = report  # type: ignore[union-attr]
        raise


class Operator:
    """The person at the robot: watches the wheels when told, answers questions.

    ``respond(key, question) -> str`` answers; the command line's answers come from ``--answer
    KEY=VALUE`` first, then from the terminal. ``watch(text)`` tells what is about to move, then waits
    for ``ready(text)`` (the terminal's "press Enter when ready"; none without a terminal). An answer
    that is not one of the choices or not a number in range is asked again, saying why (up to
    :data:`ASKS` times in all: a responder that repeats itself ends in CalibrationError).
    """

    ASKS = 3

    def __init__(self, respond: Callable[[str, str], str], say: Callable[[str], None] = print,
                 ready: Callable[[str], None] | None = None) -> None:
        self._respond = respond
        self.say = say
        self._ready = ready

    def watch(self, text: str) -> None:
        self.say(f"watch: {text}")
        if self._ready is not None:
            self._ready(text)

    def _ask(self, key: str, question: str, parse: Callable[[str], Any]) -> Any:
        for attempt in range(self.ASKS):
            raw = self._respond(key, question).strip()
            try:
                return parse(raw)
            except CalibrationError as exc:
                if attempt == self.ASKS - 1:
                    raise
                self.say(f"{exc}: answer again")
        raise AssertionError("unreachable")

    def choice(self, key: str, question: str, choices: dict[str, str]) -> str:
        """One of ``choices`` (answer -> value, first letters accepted)."""

        def parse(raw: str) -> str:
            raw = raw.lower()
            for answer, value in choices.items():
                if raw and (raw == answer or answer.startswith(raw) or raw == value):
                    return value
            raise CalibrationError(f"{key}: {raw!r} is none of {', '.join(choices)}")

        return self._ask(key, f"{question} [{'/'.join(choices)}]", parse)

    def number(self, key: str, question: str, lo: float, hi: float) -> float:
        def parse(raw: str) -> float:
            try:
                value = float(raw)
            except ValueError:
                raise CalibrationError(f"{key}: {raw!r} is not a number") from None
            if not (math.isfinite(value) and lo <= value <= hi):
                raise CalibrationError(f"{key}: {value:g} is outside {lo:g}..{hi:g}")
            return value

        return self._ask(key, question, parse)


def procedure_config(cfg: RobotConfig, rate_hz: float | None = None, coast: bool = False) -> RobotConfig:
    """``cfg`` for a procedure: motor inverts cleared (raw duties at the wire), the supervisor's motion
    limits loosened and the session's estimator not homed from the pot (the estimate is what is
    calibrated), optionally another rate, coasting stops."""
    sup: dict[str, Any] = {"steer_trip_margin_deg": 45.0, "max_steer_rate": 1000.0, "max_speed": 50.0}
    if coast:
        sup["stop_mode"] = "coast"
    over: dict[str, Any] = {
        "motors": {"drive": {"invert": False}, "steer": {"invert": False}},
        "encoders": {"steer_sensor": {"present": False}},  # no homing from an uncalibrated pot
        "supervisor": sup,
        "estimator": {"steer_source": "encoder"},
    }
    if rate_hz is not None:
        over["loop"] = {"rate_hz": rate_hz}
    return robot_config(cfg.doc, cfg.controller, over)


def raw_count(sample: Sample, channel: str) -> int:
    fb = sample.feedback
    return fb.drive_count if channel == "drive" else fb.steer_count


def unwrapped(samples: Sequence[Sample], channel: str) -> list[int]:
    """Raw counts of ``channel`` relative to the first sample, across int32 wraps."""
    out, total = [0], 0
    for a, b in zip(samples, samples[1:]):
        total += count_delta(raw_count(b, channel), raw_count(a, channel))
        out.append(total)
    return out


def counts_per_unit(cfg: RobotConfig, channel: str) -> float:
    """Counts per metre (drive) or per radian (steer) of the config's encoder and gearing."""
    enc = drive_encoder if channel == "drive" else steer_encoder
    return enc(cfg.motors, cfg.encoders).counts_per_unit


def duties(channel: str, duty: float) -> tuple[float, float]:
    return (duty, 0.0) if channel == "drive" else (0.0, duty)


def run_for(s: Session, channel: str, duty: float, seconds: float) -> list[Sample]:
    """Drive one channel at ``duty`` (wire sign) for ``seconds``, then stop; the samples meanwhile."""
    s.set_duty(*duties(channel, duty))
    got = s.collect(seconds)
    s.stop()
    return got


def run_until_stall(s: Session, channel: str, duty: float, timeout_s: float) -> list[Sample]:
    """Drive one channel at ``duty`` until its count stands for STALL_S (an end stop), still driving."""
    start = s.mark()
    s.set_duty(*duties(channel, duty))
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        time.sleep(0.02)
        got = s.samples[start:]
        if got and (got[-1].host_ns - got[0].host_ns) * 1e-9 > 2 * STALL_S and stalled(got, channel):
            return got
        if not s.armed and time.monotonic() - t0 > 0.2:
            rearm(s, f"driving the {channel} channel")
            s.set_duty(*duties(channel, duty))
    s.stop()
    raise CalibrationError(
        f"the {channel} channel did not stop within {timeout_s:g} s at duty {duty:+.2f}: "
        "no end stop found (or its encoder does not count: run clmr calibrate encoders)"
    )


def drive_until(
    s: Session, channel: str, duty: float, done: Callable[[Sample], bool], timeout_s: float, what: str
) -> None:
    """Drive one channel at ``duty`` until a sample satisfies ``done`` (re-arming after a recoverable
    stop, which forgets the duty), then stop; SessionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    since = s.mark()
    try:
        while True:
            if not s.armed:
                rearm(s, what)
            s.set_duty(*duties(channel, duty))
            chunk = min(deadline - time.monotonic(), 0.25)
            if chunk <= 0:
                raise SessionError(f"timed out after {timeout_s:g} s: {what}")
            try:
                s.wait(done, chunk, what, since=since)
                return
            except SessionError:
                since = s.mark()  # those did not satisfy it
    finally:
        s.stop()


def rearm(s: Session, doing: str) -> None:
    """After a recoverable stop (a late feedback or command on a loaded host: the watchdog did its job),
    arm again; any other stop ends the procedure. A supervisor that is armed while the MCU's feedback
    does not say so yet is given a moment to agree."""
    for _ in range(2):
        if s.supervisor.armed:
            try:
                s.wait(lambda x: s.armed, 0.5, "the MCU's feedback to say ARMED")
                return
            except SessionError:
                continue
        reason = s.supervisor.reason
        if reason not in RESUMABLE:
            raise CalibrationError(f"the session stopped while {doing} ({reason})")
        s.log(f"calibrate: re-arming after {reason} while {doing}")
        s.arm()
        return
    raise CalibrationError(f"the MCU did not arm while {doing} ({s.supervisor.reason})")


def stalled(samples: Sequence[Sample], channel: str) -> bool:
    """The count changed by at most STALL_COUNTS over the last STALL_S."""
    end = samples[-1].host_ns
    recent = [x for x in samples if (end - x.host_ns) * 1e-9 <= STALL_S]
    counts = unwrapped(recent, channel)
    return len(recent) >= 3 and max(counts) - min(counts) <= STALL_COUNTS


def mean_pot(samples: Sequence[Sample]) -> float | None:
    """The pot's mean reading, None if it reports none (0xFFFF)."""
    vals = [x.feedback.steer_sensor for x in samples if x.feedback.steer_sensor != 0xFFFF]
    return sum(vals) / len(vals) if vals else None


@dataclass(frozen=True)
class Moved:
    """Where :func:`move_to` left a channel: its raw count, and the duty of its last correction."""

    count: int
    duty: float


CORRECTION_UP, CORRECTION_DOWN = 1.5, 0.7  # a correction that did not move / overshot: its duty next


def move_to(
    s: Session, channel: str, sign: int, target: int, duty: float, tolerance: int = 0, tries: int = 10
) -> Moved:
    """Drive one channel (``sign`` = the wire duty's sign that raises its raw count) to about raw count
    ``target``: a run that stops once past it (it overshoots by what it rolls on), then shorter runs
    back towards it while it is more than ``tolerance`` counts off, from half the duty: a correction
    that did not move (a duty within the motor's dead band) raises the next one's duty (1.5 times, up
    to ``duty``), one that overshot past the tolerance lowers it (0.7 times); once both are known the
    duty is halved between the highest that stood and the lowest that overshot. Returns where it
    stopped and the last correction's duty."""
    now = raw_count(s.wait(lambda x: True, 1.0, "a feedback"), channel)
    fix = 0.5 * duty
    stood, overshot = 0.0, duty  # the correction duties known too small / too large
    for i in range(tries):
        err = target - now
        if abs(err) <= tolerance:
            break
        d = 1 if err > 0 else -1

        def reached(x: Sample, d: int = d) -> bool:
            return (raw_count(x, channel) - target) * d >= 0

        try:
            drive_until(
                s,
                channel,
                d * sign * (duty if i == 0 else fix),
                reached,
                3.0 if i == 0 else 0.3,
                f"the {channel} to reach count {target}",
            )
        except SessionError:
            if i == 0:
                raise
        s.collect(0.15)
        before, now = now, raw_count(s.samples[-1], channel)
        if i > 0 and abs(now - before) <= STALL_COUNTS:
            stood = max(stood, fix)
            fix = 0.5 * (stood + overshot) if overshot < duty else min(duty, fix * CORRECTION_UP)
        elif i > 0 and (target - now) * d < -tolerance:
            overshot = min(overshot, fix)
            fix = 0.5 * (stood + overshot) if stood > 0.0 else fix * CORRECTION_DOWN
    return Moved(now, fix)
