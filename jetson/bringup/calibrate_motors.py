"""``clmr calibrate motors``: step and chirp responses per channel -> the motor model of jetson.motor.

On blocks, with the Feedback at ``--rate`` (500 Hz by default: the steering's time constant is a
few tens of milliseconds) and stops that coast (the bridge open: the coast-downs show the
friction alone), each channel runs a programme of duty steps (two levels, a reversal, a coast, a
brake) and a chirp (a sine of rising frequency about an offset), bounded by ``--duty``. The
steering first finds its end stops, and the samples near them are left out. The samples (MCU time,
raw counts, the duty the Mega echoed as in force, whether it was armed, the battery) go to
:func:`jetson.bringup.identify.identify`: resistance, torque constant, dead band, friction and
time constant of the model the controller inverts, with the fit's residual.

The resistance and the friction scale with the inertia the motor moves: the steering's is
``[robot]``'s ``I_w``; the drive's is the robot's mass on the floor, or on blocks the drivetrain's
mass-equivalent (wheels and rotor through the gearbox, ``--drive-inertia``); the torque constant,
the dead band and the time constant do not depend on it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from jetson.bringup.calibrate_common import (
    CHANNELS,
    Report,
    counts_per_unit,
    kept_on_error,
    move_to,
    procedure_config,
    raw_count,
    rearm,
    run_until_stall,
    unwrapped,
)
from jetson.bringup.identify import Fit, Series, identify
from jetson.bringup.session import Sample, Session
from jetson.motor import drive_actuator, steer_actuator
from jetson.runtime.configuration.robot_config import RobotConfig
from protocol import Status

MCU_ARMED = int(Status.ARMED)
STOP_MARGIN_DEG = 3.0  # steering samples this close to an end stop are left out
V_MIN = {"drive": 0.03, "steer": 0.15}  # m/s, rad/s: below, the friction's sign is not known
WIDTH = {"drive": 20, "steer": 10}  # feedback intervals per window of the fit


def programme(quick: bool) -> list[tuple[float, float | None]]:
    """(seconds, duty as a fraction of the cap; None = coast) of the drive's steps: coast-downs both ways
    (the viscous friction is told from the back-EMF by them alone; with one, the dead band, the
    viscous friction and R traded off: R +2-4 %)."""
    k = 0.6 if quick else 1.0
    return [(0.6 * k, 0.5), (0.6 * k, 1.0), (0.9, None), (0.5 * k, 1.0), (0.6 * k, -0.7), (0.9, None),
            (0.4 * k, 0.0)]


def steer_programme(quick: bool) -> list[tuple[float, float | None]]:
    """The steering's steps from its right stop (fractions of the cap; None = coast): across slowly and
    fast both ways, coasts mid-travel both ways, a reversal mid-travel (a duty against the motion), a
    brake; it ends at the left stop."""
    steps = [
        (0.6, 0.5),
        (0.3, 1.0),
        (0.6, -0.5),
        (0.3, -1.0),
        (0.1, 1.0),
        (0.25, None),
        (0.4, -1.0),
        (0.15, 1.0),
        (0.35, -0.5),
        (0.1, 1.0),
        (0.15, 0.0),
        (0.3, 1.0),
        (0.1, -1.0),
        (0.25, None),
        (0.4, 1.0),
    ]
    return steps if quick else steps + [(0.5, -1.0)] + steps


def chirp(t: float, span: float, f0: float, f1: float) -> float:
    """A unit sine whose frequency rises linearly from f0 to f1 over ``span`` s."""
    return math.sin(2.0 * math.pi * (f0 * t + 0.5 * (f1 - f0) / span * t * t))


def _play(
    s: Session, channel: str, sign: int, duty: float, steps: Sequence[tuple[float, float | None]]
) -> None:
    for seconds, level in steps:
        if level is None:
            s.disarm()
            s.collect(seconds)
            s.arm()
            continue
        if not s.armed:
            rearm(s, f"the {channel} channel's programme")
        s.set_duty(*(_pair(channel, sign * level * duty)))
        s.collect(seconds)
    s.stop()


def _play_chirp(
    s: Session, channel: str, sign: int, offset: float, amp: float, span: float, f0: float, f1: float
) -> None:
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < span:
        if not s.armed:
            rearm(s, f"the {channel} channel's chirp")
        s.set_duty(*_pair(channel, sign * (offset + amp * chirp(t, span, f0, f1))))
        time.sleep(0.002)
    s.stop()


def _pair(channel: str, d: float) -> tuple[float, float]:
    return (d, 0.0) if channel == "drive" else (0.0, d)


def series(
    samples: Sequence[Sample],
    sent: dict[int, tuple[int, int]],
    channel: str,
    cfg: RobotConfig,
    keep_angle: tuple[float, float] | None = None,
) -> Series:
    """The samples as the identification's arrays, in the robot's signs (invert keys of ``cfg``)."""
    ch = CHANNELS.index(channel)
    enc_sign = -1 if getattr(cfg.encoders, channel).invert else 1
    motor_sign = -1 if getattr(cfg.motors, channel).invert else 1
    t, total = [], 0.0
    for a, b in zip(samples, samples[1:]):
        total += ((b.feedback.mcu_time_us - a.feedback.mcu_time_us) % (1 << 32)) * 1e-6
        t.append(total)
    t = [0.0] + t
    p = np.array(unwrapped(samples, channel), float) * enc_sign / counts_per_unit(cfg, channel)
    armed = np.array([bool(x.feedback.status & MCU_ARMED) for x in samples])
    u = np.array([motor_sign * sent.get(x.feedback.last_cmd_seq, (0, 0))[ch] * 1e-4 for x in samples])
    u = np.where(armed, u, 0.0)
    nominal = cfg.runtime.actuation.nominal_battery_v
    v_bat = np.array(
        [x.feedback.battery_mv * 1e-3 if x.feedback.battery_mv > 0 else nominal for x in samples]
    )
    keep = np.ones(len(samples), bool)
    if keep_angle is not None:
        start = enc_sign * raw_count(samples[0], channel) / counts_per_unit(cfg, channel)
        ang = start + p
        lo, hi = keep_angle
        keep = (ang > lo) & (ang < hi)
    return Series(np.array(t), p, u, armed, v_bat, keep)


def _fit(channel: str, ser: Series, cfg: RobotConfig, drive_inertia: float | None) -> Fit:
    act = drive_actuator(cfg.motors) if channel == "drive" else steer_actuator(cfg.motors)
    inertia = (drive_inertia or cfg.robot.mass) if channel == "drive" else cfg.robot.inertia_w
    return identify(
        ser,
        ratio=act.ratio,
        inertia=inertia,
        efficiency=act.motor.efficiency,
        current_limit_a=act.motor.current_limit_a,
        v_min=V_MIN[channel],
        width=WIDTH[channel],
    )


def _steer_stops(s: Session, cfg: RobotConfig, duty: float) -> tuple[float, float]:
    """The end stops' angles (rad, from the count's zero) and the steering left at the right stop."""
    wire_left = -1 if cfg.motors.steer.invert else 1
    enc_sign = -1 if cfg.encoders.steer.invert else 1
    per = counts_per_unit(cfg, "steer")
    left = enc_sign * raw_count(run_until_stall(s, "steer", wire_left * duty, 5.0)[-1], "steer") / per
    right = enc_sign * raw_count(run_until_stall(s, "steer", -wire_left * duty, 5.0)[-1], "steer") / per
    s.stop()
    return left, right


def calibrate_motors(
    port: str,
    cfg: RobotConfig,
    *,
    duty: float = 0.3,
    rate_hz: float = 500.0,
    quick: bool = False,
    channels: Sequence[str] = CHANNELS,
    drive_inertia: float | None = None,
    log=print,
    watch: Callable[[str], None] | None = None,
) -> Report:
    """The procedure (see the module's doc). ``watch(text)`` is told what moves before it starts (the
    terminal's operator waits for Enter); ``log`` gets a progress line at each part of the programme."""
    report = Report("motors")
    pcfg = procedure_config(cfg, rate_hz=rate_hz, coast=True)
    drive_chirp, steer_chirp = (1.2, 1.0) if quick else (2.0, 1.5)
    drive_steps, steer_steps = programme(quick), steer_programme(quick)
    drive_s, steer_s = sum(t for t, _ in drive_steps), sum(t for t, _ in steer_steps)
    planned = {"drive": drive_s + drive_chirp + 0.3, "steer": 2.0 + steer_s + 1.0 + steer_chirp + 0.3}
    total = sum(planned[c] for c in channels)
    if watch is not None:
        watch(f"the {' and the '.join(channels)} run duty steps, coast-downs and a chirp (about {total:.0f} s"
              f"{'; the steering goes to both end stops' if 'steer' in channels else ''})")
    t0 = time.monotonic()

    def progress(channel: str, part: str) -> None:
        log(f"calibrate motors: {channel}: {part} ({time.monotonic() - t0:.0f} of about {total:.0f} s)")

    with kept_on_error(report), Session(port, pcfg, max_duty=duty, log=log, sweep_phase=True) as s:
        s.arm()
        for channel in channels:
            sign = -1 if getattr(cfg.motors, channel).invert else 1
            keep = None
            if channel == "steer":
                progress(channel, "finding the end stops")
                left, right = _steer_stops(s, cfg, duty * 0.7)
                margin = math.radians(STOP_MARGIN_DEG)
                keep = (right + margin, left - margin)
            start = s.mark()
            if channel == "drive":
                progress(channel, f"duty steps and coast-downs, {drive_s:.1f} s")
                _play(s, channel, sign, duty, drive_steps)
                progress(channel, f"chirp, {drive_chirp:g} s")
                _play_chirp(s, channel, sign, 0.55 * duty, 0.4 * duty, drive_chirp, 0.5, 4.0)
            else:
                progress(channel, f"duty steps between the stops, {steer_s:.1f} s")
                _play(s, channel, sign, duty, steer_steps)
                enc_sign = -1 if cfg.encoders.steer.invert else 1
                centre = round(enc_sign * 0.5 * (left + right) * counts_per_unit(cfg, "steer"))
                move_to(s, channel, enc_sign * sign, centre, 0.5 * duty)
                progress(channel, f"chirp about the centre, {steer_chirp:g} s")
                _play_chirp(s, channel, sign, 0.0, duty, steer_chirp, 2.0, 6.0)
            s.collect(0.3)
            progress(channel, "fitting the model")
            samples = s.samples[start:]
            sent = {c.seq: (c.drive, c.steer) for c in s.sent}
            fit = _fit(channel, series(samples, sent, channel, cfg, keep), cfg, drive_inertia)
            _lines(report, channel, fit, getattr(cfg.motors, channel))
    return report


def _lines(report: Report, channel: str, fit: Fit, configured) -> None:
    units = ("N", "N s/m") if channel == "drive" else ("N m", "N m s/rad")
    report.say(
        f"{channel}: R = {fit.resistance_ohm:.3f} ohm (config {configured.resistance_ohm:g}), "
        f"k = {fit.torque_constant:.5f} N m/A (config {configured.torque_constant:g}), dead band "
        f"{fit.dead_band:.3f} (config {configured.dead_band:g}), time constant {fit.tau_s * 1e3:.1f} ms, "
        f"friction {fit.coulomb:.4f} {units[0]} + {fit.viscous:.4f} {units[1]}; fit residual "
        f"{fit.residual_rms:.4f} ({100 * fit.residual_ratio:.1f} % of the speed changes, "
        f"{fit.windows} windows)"
    )
    report.findings[channel] = dict(fit.__dict__)
    report.set(f"motors.{channel}.resistance_ohm", round(fit.resistance_ohm, 4))
    report.set(f"motors.{channel}.torque_constant", round(fit.torque_constant, 6))
    report.set(f"motors.{channel}.dead_band", round(fit.dead_band, 4))
    # the speed model of clmr bench and clmr jog; a fit's negative friction (noise about none) is none
    report.set(f"motors.{channel}.friction_coulomb", round(max(0.0, fit.coulomb), 5))
    report.set(f"motors.{channel}.friction_viscous", round(max(0.0, fit.viscous), 5))
    report.comments.append(
        f"{channel}: time constant {fit.tau_s * 1e3:.1f} ms, friction {fit.coulomb:.4g} "
        f"{units[0]} + {fit.viscous:.4g} {units[1]}, residual {100 * fit.residual_ratio:.1f} %"
    )
