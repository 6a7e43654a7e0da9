"""``clmr calibrate steering``: the end stops, the centre, the potentiometer's scale and zero.

On blocks, at low duty: steer left until the angle stops (an end stop: the steering count stands
for ``STALL_S`` while driven; the Mega reports no motor current, so a stall is the only sign of a
stop), hold there while the pot is read, then the same to the right. With the config's encoder
(CPR, gear ratio, invert: run ``clmr calibrate encoders`` first) the counts give the angles
(:func:`steering_geometry`, pure): the centre is midway between the stops (a symmetric linkage),
each limit is its stop's angle from the centre, and the pot's readings at the two stops (at rest:
an ADC read at 50 Hz lags a moving wheel) give its counts per radian and its reading at the centre
(``[encoders.steer_sensor] center_adc, counts_per_rad``). At the end the wheels are left near the
centre.

Homing (the runtime, :mod:`jetson.runtime.control_loop.estimator`): every port open resets the Mega, whose
steering count restarts at 0 wherever the wheels point. With a pot the runtime takes the zero
from it at every connection. Without one (``steer_sensor`` reads 0xFFFF) the angle at the Mega's
reset is the centre: the wheels must be centred by hand before each start; this procedure leaves
them centred, so a run started right after it starts right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jetson.bringup.calibrate_common import (
    Operator,
    Report,
    counts_per_unit,
    kept_on_error,
    mean_pot,
    move_to,
    procedure_config,
    raw_count,
    run_until_stall,
)
from jetson.bringup.session import Session
from jetson.runtime.configuration.robot_config import RobotConfig

HOLD_S = 0.25  # pushed against a stop this long while the pot is read
CENTRE_TOLERANCE_DEG = 1.0  # the wheels are left this close to the centre


@dataclass(frozen=True)
class SteeringGeometry:
    """The stops and the centre in the encoder's signed counts since the Mega's last reset."""

    left_count: float
    right_count: float
    centre_count: float
    left_deg: float
    right_deg: float  # negative: right of the centre
    centre_offset_deg: float  # the centre's angle from the count's zero (where the wheels were at reset)
    pot_counts_per_rad: float | None
    pot_center_adc: float | None


def steering_geometry(
    left: float, right: float, per_rad: float, pot_left: float | None, pot_right: float | None
) -> SteeringGeometry:
    """Stops (signed counts, left > right) and pot readings there -> limits, centre and pot scale."""
    centre = 0.5 * (left + right)
    l_rad, r_rad = (left - centre) / per_rad, (right - centre) / per_rad
    scale = zero = None
    if pot_left is not None and pot_right is not None and l_rad != r_rad:
        scale = (pot_left - pot_right) / (l_rad - r_rad)
        zero = pot_left - scale * l_rad
    return SteeringGeometry(
        left,
        right,
        centre,
        math.degrees(l_rad),
        math.degrees(r_rad),
        math.degrees(centre / per_rad),
        scale,
        zero,
    )


def calibrate_steering(port: str, cfg: RobotConfig, op: Operator, *, duty: float = 0.2, log=print) -> Report:
    report = Report("steering")
    enc_sign = -1 if cfg.encoders.steer.invert else 1
    wire_left = -1 if cfg.motors.steer.invert else 1  # the wire's sign of a duty that steers left
    per_rad = counts_per_unit(cfg, "steer")
    with kept_on_error(report), Session(port, procedure_config(cfg), max_duty=duty, log=log) as s:
        s.arm()
        op.watch("the steering goes to its left end stop, then to its right one")
        stops = []
        for side in (1, -1):
            got = run_until_stall(s, "steer", side * wire_left * duty, 5.0)
            held = s.collect(HOLD_S)
            s.stop()
            stops.append((enc_sign * raw_count((held or got)[-1], "steer"), mean_pot(held)))
        (left, pot_l), (right, pot_r) = stops
        if left <= right:
            report.faults.append("steer: the left stop counts below the right one")
            report.say(
                "steer: the left stop counted below the right one: the encoder's or the motor's invert is "
                "wrong (run clmr calibrate encoders first)"
            )
            return report
        g = steering_geometry(left, right, per_rad, pot_l, pot_r)
        centre_raw = round(enc_sign * g.centre_count)
        moved = move_to(
            s,
            "steer",
            enc_sign * wire_left,
            centre_raw,
            duty * 0.6,
            tolerance=round(math.radians(CENTRE_TOLERANCE_DEG) * per_rad),
        )
    report.findings.update(g.__dict__)
    left_deg = math.degrees(enc_sign * (moved.count - centre_raw) / per_rad)
    report.findings["left_at_deg"] = left_deg
    centred = abs(left_deg) <= CENTRE_TOLERANCE_DEG + 0.5 * math.degrees(1.0 / per_rad)
    report.say(
        f"steering: the wheels are left {left_deg:+.2f} deg from the centre (corrections at duty "
        f"{moved.duty:.3f})" + ("" if centred else f": not centred, beyond {CENTRE_TOLERANCE_DEG:g} deg: "
                                "centre them by hand before a start without a potentiometer")
    )
    report.say(
        f"steering: end stops at {g.left_deg:+.2f} deg (left) and {g.right_deg:+.2f} deg (right) of the "
        f"centre (found by the angle stopping: the Mega reports no motor current); the centre is "
        f"{g.centre_offset_deg:+.2f} deg from where the wheels were at the Mega's reset"
    )
    limit = min(g.left_deg, -g.right_deg)
    if cfg.robot.delta_max_deg > limit:
        report.say(
            f"robot.delta_max_deg = {cfg.robot.delta_max_deg:g} is beyond the nearer stop ({limit:.2f} deg):"
            " the overlay lowers it to stay 1 deg inside"
        )
        report.set("robot.delta_max_deg", round(limit - 1.0, 2))
    else:
        report.comments.append(
            f"end stops at {g.left_deg:+.2f} / {g.right_deg:+.2f} deg; robot.delta_max_deg "
            f"= {cfg.robot.delta_max_deg:g} is inside them"
        )
    if g.pot_counts_per_rad is None:
        report.say(
            "no steering potentiometer (steer_sensor 0xFFFF): the steering zero after every Mega reset (each "
            "port open) is where the wheels point then; they are left centred now: keep them so until "
            "clmr run starts, or centre them by hand before each start"
        )
        report.set("encoders.steer_sensor.present", False)
    else:
        assert g.pot_center_adc is not None  # found with the scale
        report.say(
            f"potentiometer: {g.pot_counts_per_rad:.2f} ADC counts per rad, {g.pot_center_adc:.1f} at the "
            "centre; the runtime homes the steering from it at every connection"
        )
        report.set("encoders.steer_sensor.present", True)
        report.set("encoders.steer_sensor.center_adc", round(g.pot_center_adc, 1))
        report.set("encoders.steer_sensor.counts_per_rad", round(g.pot_counts_per_rad, 2))
    return report
