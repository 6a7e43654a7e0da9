"""The bench checks: each drives the robot on blocks through a :class:`~jetson.bringup.session.Session`
and judges what it measured against a stated criterion (jetson/runtime/README.md, *Bench checklist
and jog*, says what each does and how to read a failure).

Order and purpose: ``link`` (handshake, configuration applied, feedback period), ``watchdog`` (the
host goes silent: the MCU stops the motors within :data:`WATCHDOG_LIMIT_MS`), ``estop`` (the latch:
plain Commands do not clear it, RESET does), ``signs`` (positive duty counts up, both channels),
``speed`` (drive counts against the motor model of :mod:`jetson.motor` at the reported battery
voltage), ``steering`` (the angle stops within ``robot.delta_max``), ``latency`` (Command ->
Feedback over the whole bench run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from jetson.bringup.bench_report import UNAVAILABLE, CheckResult, judged
from jetson.bringup.session import MoveStopped, Sample, Session, SessionError
from jetson.motor import MotorsConfig, count_delta, drive_actuator
from protocol import Capabilities, CommandFlags, FaultCode, Faults, Status
from protocol.messages import DUTY_FULL_SCALE

WATCHDOG_LIMIT_MS = 100.0  # issue 13: the motors stop at most this long after the host goes silent
ESTOP_LIMIT_MS = 50.0  # an ESTOP Command is latched (seen in Feedback) within this
LATENCY_P95_PERIODS = 1.5  # Command -> Feedback p95 within this many control periods
LATENCY_WARMUP = 20  # echoes before the MCU clock sync has settled (not counted)
FEEDBACK_PERIOD_TOL = 0.05  # the measured feedback period within 5 % of the configured one
ENABLE, RESET = int(CommandFlags.ENABLE), int(CommandFlags.RESET)
WATCHDOG_TRIPPED, ESTOP, ARMED = int(Status.WATCHDOG_TRIPPED), int(Status.ESTOP), int(Status.ARMED)
HOST_SEEN_CONFIGURED = int(Status.HOST_SEEN | Status.CONFIGURED)
ESTOP_INPUT_FAULT = int(Faults.ESTOP_INPUT)


@dataclass(frozen=True)
class BenchSettings:
    """The duties and tolerances of one bench run (the criteria are stated in each result)."""

    duty: float = 0.3  # drive duty of the sign and speed checks
    steer_duty: float = 0.15  # steering duty of the sign and sweep checks
    pulse_s: float = 0.3  # one sign pulse (half of it on the steering)
    settle_pulse_s: float = 0.3  # zero duty after it, counted with it (half of it on the steering)
    settle_s: float = 0.8  # the speed check's run-up (several mechanical time constants)
    measure_s: float = 0.5  # the speed check's averaging window
    speed_tol: float = 0.05  # measured speed within 5 % of the model's (calibrated in SIL: within 0.1 %)
    steer_short_deg: float = 1.0  # an end stop may lie this far inside robot.delta_max (quantisation, homing)
    steer_beyond_deg: float = 2.0  # and this far beyond it (calibrate sets delta_max 1 deg inside the stops)
    sweep_timeout_s: float = 3.0
    still_deg: float = 0.1  # the angle moved less than this over ``still_s``: it stopped
    still_s: float = 0.15
    operator_timeout_s: float = 20.0  # each step an operator is asked for (estop_input)
    watchdog_ms: int = 50  # the Mega's watchdog during the watchdog check (robot.toml's in the others)


def failed(name: str, criterion: str, exc: SessionError) -> CheckResult:
    """A check the session could not carry out (arming refused, a timeout): FAIL with the reason (and,
    for a move the session stopped, the stop's reason as ``stopped``)."""
    stopped = {"stopped": exc.reason} if isinstance(exc, MoveStopped) else {}
    return judged(name, False, "not completed", criterion, str(exc), **stopped)


def mcu_seconds(a: Sample, b: Sample) -> float:
    """MCU time from sample ``a`` to ``b`` (s, across a wrap of the u32 clock)."""
    return ((b.feedback.mcu_time_us - a.feedback.mcu_time_us) % (1 << 32)) * 1e-6


def pulse(s: Session, drive: float, steer: float, seconds: float, settle_s: float = 0.0) -> list[Sample]:
    """The samples of ``seconds`` at these duties, then of ``settle_s`` at zero duty (the run-down
    the move caused); SessionError if the session stopped meanwhile."""
    stops = len(s.stops)
    s.set_duty(drive, steer)
    got = s.collect(seconds)
    s.stop()
    got += s.collect(settle_s)
    stopped_during(s, stops)
    return got


def stopped_during(s: Session, since: int) -> None:
    """SessionError if the session left ARMED since its ``since``-th stop (link loss, trip, watchdog)."""
    if len(s.stops) > since or not s.armed:
        why = s.stops[since][1] if len(s.stops) > since else s.supervisor.reason
        raise MoveStopped(f"stopped during the move ({why}): {s.link.stats.last_error or 'see the log'}", why)


# -- link -------------------------------------------------------------------------------------------

def check_link(s: Session, b: BenchSettings, up_s: float = math.nan) -> CheckResult:
    crit = f"ConfigAck ok, HOST_SEEN and CONFIGURED, feedback period within {FEEDBACK_PERIOD_TOL:.0%}"
    got = s.collect(0.3)
    ack, peer = s.applied, s.peer
    if len(got) < 2 or ack is None or peer is None:
        return judged("link", False, f"{len(got)} feedbacks in 0.3 s", crit,
                      "no steady feedback after the handshake")
    period_us = mcu_seconds(got[0], got[-1]) / (len(got) - 1) * 1e6
    want_us = s.rates.feedback_period_us
    status = got[-1].status
    problems = []
    if ack.result != 0:
        problems.append(f"ConfigAck result {ack.result} (1 clamped, 2 rejected, 3 busy): applied {ack}")
    if status & HOST_SEEN_CONFIGURED != HOST_SEEN_CONFIGURED:
        problems.append(f"status 0x{status:04x} lacks HOST_SEEN/CONFIGURED")
    if abs(period_us - want_us) > FEEDBACK_PERIOD_TOL * want_us:
        problems.append(f"feedback every {period_us:.0f} us, configured {want_us} us")
    if status & ESTOP:
        problems.append("the e-stop is latched at start (is the e-stop loop open?)")
    fw = f"{peer.fw_major}.{peer.fw_minor}.{peer.fw_patch}"
    figure = (f"up in {up_s * 1e3:.0f} ms, firmware {fw}, watchdog {ack.watchdog_ms} ms, "
              f"feedback every {period_us / 1e3:.2f} ms")
    return judged("link", not problems, figure, crit, "; ".join(problems), up_ms=up_s * 1e3, firmware=fw,
                  watchdog_ms=ack.watchdog_ms, feedback_period_us=period_us, status=status)


# -- watchdog ---------------------------------------------------------------------------------------

def check_watchdog(s: Session, b: BenchSettings) -> CheckResult:
    """With the Mega's watchdog set to ``b.watchdog_ms`` for the check (robot.toml's afterwards): the
    motors driving, the host goes silent; the stop must show within WATCHDOG_LIMIT_MS."""
    crit = f"WATCHDOG_TRIPPED, disarmed, <= {WATCHDOG_LIMIT_MS:g} ms after the last Command"
    configured = s.cfg.runtime.link.watchdog_ms
    try:
        ack = s.configure(watchdog_ms=b.watchdog_ms)
        try:
            s.arm()
            stops = len(s.stops)
            s.set_duty(b.duty / 2, 0.0)  # something to stop
            s.collect(0.2)
            stopped_during(s, stops)  # a trip while the host still commands is not this check's stop
            with s.silent():
                start = s.mark()
                s.collect(1.5 * s.rates.period_us * 1e-6)  # a Command already on its way goes out first
                last = s.last_command_ns
                tripped = s.wait(lambda x: x.status & WATCHDOG_TRIPPED, 1.0, "WATCHDOG_TRIPPED in a Feedback",
                                 since=start)
        finally:
            s.configure(watchdog_ms=configured)
        if tripped.host_ns < last:
            raise SessionError("WATCHDOG_TRIPPED before the host went silent")
    except SessionError as exc:
        return failed("watchdog", crit, exc)
    ms = (tripped.host_ns - last) * 1e-6
    mcu_ms = [f.detail * 1e-3 for t, f in s.faults if f.code == FaultCode.WATCHDOG and t >= last]
    disarmed = not tripped.status & ARMED
    mcu = f" (MCU: {mcu_ms[0]:.1f} ms since the last Command it took)" if mcu_ms else ""
    problems = ([] if disarmed else ["ARMED with WATCHDOG_TRIPPED"]) + \
        ([] if ack.watchdog_ms == b.watchdog_ms else [f"the MCU applied {ack.watchdog_ms} ms"])
    return judged("watchdog", not problems and ms <= WATCHDOG_LIMIT_MS,
                  f"stop seen {ms:.1f} ms after the last Command{mcu}, watchdog {ack.watchdog_ms} ms "
                  f"(clmr run: link.watchdog_ms = {configured})", crit, "; ".join(problems), stop_ms=ms,
                  mcu_ms=mcu_ms[0] if mcu_ms else None, watchdog_ms=ack.watchdog_ms, configured_ms=configured)


# -- e-stop -----------------------------------------------------------------------------------------

def check_estop(s: Session, b: BenchSettings) -> CheckResult:
    crit = (f"ESTOP latched <= {ESTOP_LIMIT_MS:g} ms, stays latched under Commands without RESET (ENABLE "
            "too), cleared by a RESET edge, which does not arm")
    try:
        s.arm()
        n = len(s.sent)
        s.estop()
        latched = s.wait(lambda x: x.status & ESTOP, 1.0, "ESTOP in a Feedback")
        first = next(c for c in s.sent[n:] if c.flags & int(CommandFlags.ESTOP))
        held = []
        for flags in (0, ENABLE, 0):  # plain Commands, ENABLE among them: none may clear it or arm
            with s.manual(flags):
                held += s.collect(0.1)
        cleared_at = s.mark()
        s.reset()  # its own act: RESET edges, never ENABLE
        cleared = s.wait(lambda x: not x.status & ESTOP, 0.0, "ESTOP clear after RESET", since=cleared_at)
        after = s.collect(0.1)  # disarmed until a new arm request
        s.arm()
    except SessionError as exc:
        return failed("estop", crit, exc)
    ms = (latched.host_ns - first.host_ns) * 1e-6
    kept = bool(held) and all(x.status & ESTOP and not x.status & ARMED for x in held)
    reset_first = any(c.flags & RESET for c in s.sent if first.host_ns <= c.host_ns <= cleared.host_ns)
    problems = ([f"latched after {ms:.1f} ms"] if ms > ESTOP_LIMIT_MS else []) + \
        ([] if kept else ["a Command without RESET cleared the latch or armed the MCU"]) + \
        ([] if reset_first else ["cleared without a RESET"]) + \
        ([] if not any(x.status & ARMED for x in after) else ["the reset armed the MCU"])
    wired = bool(s.peer and s.peer.capabilities & Capabilities.ESTOP_INPUT)
    note = "hardware input " + ("reported (open the loop by hand to see it latch)" if wired
                                else "not reported")
    return judged("estop", not problems, f"latched {ms:.1f} ms after ESTOP; held under {len(held)} "
                  f"feedbacks of plain Commands; RESET cleared it; {note}", crit, "; ".join(problems),
                  latch_ms=ms, held_feedbacks=len(held), input_wired=wired)


def check_estop_input(s: Session, b: BenchSettings) -> CheckResult:
    """The hardware e-stop loop, with an operator at the button (asked on the log, within
    ``operator_timeout_s`` each): opening it latches; closing it again does not clear the latch;
    a RESET then does. UNAVAILABLE when the MCU reports no e-stop input."""
    crit = ("opening the loop latches ESTOP (ESTOP_INPUT) and disarms; closed again it stays latched "
            "until a RESET, which clears it")
    if not (s.peer and s.peer.capabilities & Capabilities.ESTOP_INPUT):
        return CheckResult("estop_input", UNAVAILABLE, "no e-stop input", crit,
                           "the MCU reports no hardware e-stop input (Hello capabilities): none is wired")
    t = b.operator_timeout_s
    try:
        s.arm()
        start = s.mark()
        s.log(f"bench: estop_input: OPEN the e-stop loop now (press the button); waiting {t:g} s")
        latched = s.wait(lambda x: x.status & ESTOP and x.feedback.faults & ESTOP_INPUT_FAULT, t,
                         "the e-stop input to latch (the loop opened)", since=start)
        s.log("bench: estop_input: CLOSE the e-stop loop again (release the button)")
        deadline = time.monotonic() + t
        while True:  # a RESET is refused until the loop has been closed 100 ms: try again until then
            s.collect(0.5)
            try:
                s.reset(timeout_s=1.0)
                break
            except SessionError:
                if time.monotonic() > deadline:
                    raise
        s.arm()
        i = s.samples.index(latched)
        cleared = s.wait(lambda x: not x.status & ESTOP, 0.0, "ESTOP clear after the RESET", since=i)
    except SessionError as exc:
        return failed("estop_input", crit, exc)
    between = s.samples[s.samples.index(latched):s.samples.index(cleared)]
    held = all(x.status & ESTOP for x in between)
    answered = next((c for c in reversed(s.sent) if c.seq == cleared.feedback.last_cmd_seq), None)
    by_reset = answered is not None and bool(answered.flags & RESET)
    problems = ([] if not latched.status & ARMED else ["still ARMED with the loop open"]) + \
        ([] if held else ["the latch cleared without a RESET"]) + \
        ([] if by_reset else ["cleared by a Command without RESET"])
    return judged("estop_input", not problems, f"latched with the loop open; held {len(between)} feedbacks "
                  "until a RESET with the loop closed cleared it", crit, "; ".join(problems),
                  held_feedbacks=len(between))


# -- signs ------------------------------------------------------------------------------------------

def _travel(s: Session, samples: list[Sample], channel: str) -> int:
    """Counts travelled from the first sample to the last, signed as robot.toml's ``[encoders.<channel>]
    invert`` reads them (the estimator's sign)."""
    if len(samples) < 2:
        return 0
    a, z = samples[0].feedback, samples[-1].feedback
    encoder = s.estimator.drive if channel == "drive" else s.estimator.steer
    raw = count_delta(getattr(z, f"{channel}_count"), getattr(a, f"{channel}_count"))
    return -raw if encoder.invert else raw


def sign_verdict(moves: list[tuple[float, int]]) -> str:
    """'' if every move that counted went the duty's way and both directions counted; else what is wrong
    (``moves``: (duty, counts travelled) pairs)."""
    counted = [(d, n) for d, n in moves if n != 0]
    if not counted:
        return "not counting (encoder unplugged, or the motor does not turn)"
    if all((d > 0) != (n > 0) for d, n in counted):
        return "counts the wrong way (motor or encoder reversed, or A/B swapped)"
    if any((d > 0) != (n > 0) for d, n in counted):
        return "counts both ways under one duty sign (a noisy or slipping encoder)"
    if len({d > 0 for d, _ in counted}) < 2:
        return "counted in one direction only (at an end stop?)"
    return ""


def check_signs(s: Session, b: BenchSettings) -> CheckResult:
    crit = "positive duty counts up, negative down, on the drive and the steering (with the invert keys)"
    try:
        s.arm()
        # each pulse's travel includes its run-down: a channel that still coasts from the previous
        # pulse (inertia, a lagging encoder) must not count against the next one
        drive = [(d, _travel(s, pulse(s, d, 0.0, b.pulse_s, b.settle_pulse_s), "drive"))
                 for d in (b.duty, -b.duty)]
        steer = [(d, _travel(s, pulse(s, 0.0, d, b.pulse_s / 2, b.settle_pulse_s / 2), "steer"))
                 for d in (b.steer_duty, -b.steer_duty, -b.steer_duty, b.steer_duty)]
    except SessionError as exc:
        return failed("signs", crit, exc)
    verdicts = (("drive", sign_verdict(drive)), ("steer", sign_verdict(steer)))
    why = [f"{name}: {v}" for name, v in verdicts if v]
    figure = (f"drive {' / '.join(f'{d:+.2f} -> {n:+d}' for d, n in drive)} counts; "
              f"steer {' / '.join(f'{d:+.2f} -> {n:+d}' for d, n in steer)} counts")
    return judged("signs", not why, figure, crit, "; ".join(why), drive=drive, steer=steer)


# -- encoder counts vs commanded speed --------------------------------------------------------------

def model_speed(motors: MotorsConfig, duty: float, battery_v: float) -> float:
    """The motor model's steady speed on blocks (m/s) at ``duty`` (as the wire carries it) on
    ``battery_v``: the motor's force against the configured friction (``Actuator.steady_rate``)."""
    wire = round(duty * DUTY_FULL_SCALE) / DUTY_FULL_SCALE
    return drive_actuator(motors).steady_rate(wire, battery_v)


def check_speed(s: Session, b: BenchSettings) -> CheckResult:
    crit = (f"within {b.speed_tol:.0%} of the motor model's speed on blocks (against its friction) at the "
            "reported battery voltage")
    try:
        s.arm()
        stops = len(s.stops)
        s.set_duty(b.duty, 0.0)
        s.collect(b.settle_s)
        stopped_during(s, stops)
        window = pulse(s, b.duty, 0.0, b.measure_s)
    except SessionError as exc:
        return failed("speed", crit, exc)
    volts = [x.state.battery_v for x in window if x.state.battery_v > 0]
    if len(window) < 2:
        return judged("speed", False, f"{len(window)} feedbacks", crit, "no feedback while driving")
    v = _travel(s, window, "drive") / s.estimator.drive.counts_per_unit / mcu_seconds(window[0], window[-1])
    if not volts:
        return CheckResult("speed", UNAVAILABLE, f"measured {v:.3f} m/s at duty {b.duty:g}", crit,
                           "the MCU reports no battery voltage (battery_mv = 0): the model needs it; "
                           "wire the battery sense")
    vb = float(np.mean(volts))
    want = model_speed(s.cfg.motors, b.duty, vb)
    if want <= 0.0:
        why = ("the model's friction holds the wheel at this duty: check [motors.drive] friction_coulomb and "
               "dead_band (clmr calibrate motors)")
        return judged("speed", False, f"measured {v:.3f} m/s at duty {b.duty:g}, {vb:.2f} V", crit, why,
                      speed=v, model=want, battery_v=vb)
    err = (v - want) / want
    hint = ("check [motors] (gear_ratio, wheel_radius_m; the drive's resistance, torque constant, dead band "
            "and friction) and [encoders] cpr: clmr calibrate motors / encoders")
    ok = abs(err) <= b.speed_tol
    figure = f"{v:.3f} m/s vs model {want:.3f} m/s ({err:+.1%}) at duty {b.duty:g}, {vb:.2f} V"
    return judged("speed", ok, figure, crit, "" if ok else hint, speed=v, model=want, battery_v=vb, error=err)


# -- steering limits --------------------------------------------------------------------------------

def sweep(s: Session, duty: float, b: BenchSettings) -> float:
    """Steer at ``duty`` until the angle stops; the angle there (rad). SessionError after the timeout."""
    stops = len(s.stops)
    s.set_duty(0.0, duty)
    window = max(2, round(b.still_s * 1e6 / s.rates.period_us))
    start = s.mark()
    try:
        while True:
            got = s.samples[start:]
            if len(got) > 2 * window:
                recent = [x.state.delta for x in got[-window:]]
                if max(recent) - min(recent) < math.radians(b.still_deg):
                    return got[-1].state.delta
            if mcu_seconds(got[0], got[-1]) > b.sweep_timeout_s if len(got) > 1 else False:
                raise SessionError(f"the steering did not stop within {b.sweep_timeout_s:g} s")
            s.collect(0.02)
            stopped_during(s, stops)
    finally:
        s.stop()


def steer_to(s: Session, target: float, b: BenchSettings, timeout_s: float = 2.0) -> float:
    """Proportional steering to ``target`` (rad) at most at the sweep's duty; the angle reached."""
    dead = s.cfg.motors.steer.dead_band
    end = s.mark() + round(timeout_s * 1e6 / s.rates.period_us)
    while s.mark() < end:
        latest = s.latest
        assert latest is not None  # a started session has had a Feedback
        err = target - latest.state.delta
        if abs(err) < math.radians(0.5):
            break
        s.set_duty(0.0, math.copysign(min(b.steer_duty, dead + 0.5 * abs(err)), err))
        s.collect(s.rates.period_us * 1e-6)
    s.stop()
    latest = s.latest
    assert latest is not None
    return latest.state.delta


def check_steering(s: Session, b: BenchSettings) -> CheckResult:
    limit = s.cfg.robot.delta_max
    lo, hi = limit - math.radians(b.steer_short_deg), limit + math.radians(b.steer_beyond_deg)
    crit = (f"each end stop from {b.steer_short_deg:g} deg inside to {b.steer_beyond_deg:g} deg beyond "
            f"robot.delta_max = {math.degrees(limit):g} deg")
    try:
        s.arm()
        left = sweep(s, b.steer_duty, b)
        right = sweep(s, -b.steer_duty, b)
        centre = steer_to(s, 0.0, b)
    except SessionError as exc:
        return failed("steering", crit, exc)
    off = [name for name, a in (("left", left), ("right", -right)) if not lo <= a <= hi]
    deg = math.degrees
    figure = (f"stops at {deg(left):+.2f} / {deg(right):+.2f} deg (limit +-{deg(limit):g}), "
              f"centred at {deg(centre):+.2f} deg")
    why = "" if not off else (f"the {' and '.join(off)} stop is off the configured limit: check "
                              "robot.delta_max_deg, the steering encoder's cpr and its zero "
                              "(clmr calibrate steering)")
    return judged("steering", not off, figure, crit, why, left_deg=deg(left), right_deg=deg(right),
                  centre_deg=deg(centre))


# -- latency ----------------------------------------------------------------------------------------

def check_latency(s: Session, b: BenchSettings) -> CheckResult:
    period_ms = s.rates.period_us * 1e-3
    limit = LATENCY_P95_PERIODS * period_ms
    crit = f"p95 <= {LATENCY_P95_PERIODS:g} control periods ({limit:g} ms)"
    lat = np.asarray(s.latency_us[LATENCY_WARMUP:]) * 1e-3
    if len(lat) < 10:
        return judged("latency", False, f"{len(lat)} echoes", crit, "too few Commands echoed in Feedback")
    med, p95 = float(np.median(lat)), float(np.percentile(lat, 95))
    return judged("latency", p95 <= limit, f"median {med:.2f} ms, p95 {p95:.2f} ms over {len(lat)} Commands",
                  crit, "" if p95 <= limit else "the link or the MCU's loop is slow: a USB hub, another "
                  "process on the port, a busy host", median_ms=med, p95_ms=p95, n=len(lat))


CHECKS: dict[str, Callable[[Session, BenchSettings], CheckResult]] = {
    "watchdog": check_watchdog, "estop": check_estop, "estop_input": check_estop_input, "signs": check_signs,
    "speed": check_speed, "steering": check_steering, "latency": check_latency,
}  # after "link", in this order
MOTION_CHECKS = ("signs", "speed", "steering")  # a move a loaded host's stop interrupted is done again, once
ALL_NAMES = ("link", *CHECKS)
OPERATOR_CHECKS = ("estop_input",)  # need a person at the robot: run only when asked for (--checks)
NAMES = tuple(n for n in ALL_NAMES if n not in OPERATOR_CHECKS)  # the default checklist
