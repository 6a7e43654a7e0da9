"""Torque -> PWM duty: the inverse motor model of :mod:`jetson.motor` with the measured battery.

The controller's ``T = [T_drive (N), T_steer (N m)]`` (Eq. 57) becomes the duty that makes that
force at the measured speed (back-EMF) and battery voltage, saturated by the motor model
(current limit, ``max_duty``). The steering limit ``|delta| <= delta_max`` (Section 4) is kept by
never commanding a torque that pushes further out once the limit is reached. A motor wired reversed
(``[motors.<channel>] invert``) has its duty's sign flipped here, at the wire, and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jetson.motor import MotorsConfig, drive_actuator, steer_actuator

DUTY_SCALE = 10000  # Command duties are in units of 1e-4 (+-10000 = +-100 %)


@dataclass(frozen=True)
class Duties:
    drive: float  # fraction, -1..1
    steer: float
    torque_drive: float  # torque actually requested after the steering-limit rule (N, N m)
    torque_steer: float
    saturated: bool
    signs: tuple[int, int] = (1, 1)  # -1 for a motor wired reversed ([motors.<channel>] invert)
    saturated_channels: tuple[bool, bool] = (False, False)  # (drive, steer); fed back to the controller

    @property
    def wire(self) -> tuple[int, int]:
        """The duties in Command units (1e-4), clamped to +-10000, signed for the wiring."""
        return to_wire(self.signs[0] * self.drive), to_wire(self.signs[1] * self.steer)


def to_wire(duty: float) -> int:
    if not math.isfinite(duty):
        return 0
    return int(max(-DUTY_SCALE, min(DUTY_SCALE, round(duty * DUTY_SCALE))))


def wire_duties(drive: float, steer: float, motors: MotorsConfig) -> tuple[int, int]:
    """Duties (fractions, positive = forward / left) -> Command units with each motor's ``invert``."""
    return (to_wire(-drive if motors.drive.invert else drive),
            to_wire(-steer if motors.steer.invert else steer))


def steer_limited(torque: float, delta: float, limit: float) -> float:
    """No torque pushing past the steering limit (Section 4: |delta| <= 45 deg)."""
    if delta >= limit and torque > 0.0:
        return 0.0
    if delta <= -limit and torque < 0.0:
        return 0.0
    return torque


class Actuation:
    def __init__(self, motors: MotorsConfig, steer_limit_rad: float, nominal_battery_v: float):
        self.drive = drive_actuator(motors)
        self.steer = steer_actuator(motors)
        self.limit = steer_limit_rad
        self.nominal_v = nominal_battery_v
        self.signs = (-1 if motors.drive.invert else 1, -1 if motors.steer.invert else 1)

    def battery(self, measured_v: float) -> float:
        return measured_v if measured_v > 0.0 and math.isfinite(measured_v) else self.nominal_v

    def duties(self, t_drive: float, t_steer: float, v: float, omega: float, delta: float,
               battery_v: float, drive_limit: float = math.inf) -> Duties:
        """Duties for the torques at the measured state (non-finite input gives zero duty);
        ``drive_limit``: the traction limit on ``|T_drive|`` (N, jetson.estimation.traction)."""
        vb = self.battery(battery_v)
        asked_drive = t_drive
        if math.isfinite(t_drive):  # non-finite stays so: duty_for() gives it zero duty
            t_drive = max(-drive_limit, min(drive_limit, t_drive))
        asked = t_steer
        t_steer = steer_limited(t_steer, delta, self.limit)
        d = self.drive.duty_for(t_drive, v, vb)
        s = self.steer.duty_for(t_steer, omega, vb)
        lo_d, hi_d = self.drive.force_range(v, vb)
        lo_s, hi_s = self.steer.force_range(omega, vb)
        sat_d = not lo_d <= t_drive <= hi_d or abs(t_drive) < abs(asked_drive)
        sat_s = not lo_s <= t_steer <= hi_s
        saturated = sat_d or sat_s
        # the controller's anti-windup: a channel is saturated beyond its force range, and the steering
        # also while the limit rule withholds its torque (the stop delivers nothing of it)
        return Duties(d, s, t_drive, t_steer, saturated, self.signs, (sat_d, sat_s or t_steer != asked))
