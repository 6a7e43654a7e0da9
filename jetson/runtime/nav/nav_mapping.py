"""A navigation stack's velocity command -> the runtime's reference ``(v_r, omega_r)``.

The one mapping every navigation input uses (the UDP/JSON input, the ROS node's ``/cmd_vel``):

* a command is a speed and either a steering angle ``delta`` (TEB with
  ``cmd_angle_instead_rotvel``, AckermannDrive's ``steering_angle``), a steering rate ``omega``
  (the paper's w_r, AckermannDrive's ``steering_angle_velocity`` alone) or a yaw rate ``r``
  (a Twist's ``angular.z`` in TEB's default convention), turned into an angle by Eq. 3:
  ``r = v tan(delta) / L`` -> ``delta = atan(L r / v)``;
* an angle target is clamped to the steering limit and tracked by a steering-rate reference
  ``omega_r = (delta_target - delta) / STEER_TAU_S``, at most ``steering_angle_velocity`` when a
  command gives one (AckermannDrive: 0 = as fast as possible).

Bad input raises :class:`Rejected`, whose ``reason`` is a short key (counted per reason by the
input) and whose text says what is wrong. Pure functions, no I/O: unit-tested without ROS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from jetson.runtime.control_loop.arming import KINDS

STEER_TAU_S = 0.1  # steering-angle target -> steering-rate reference time constant
MIN_SPEED_FOR_YAW_RATE = 1e-3  # m/s: below this a yaw rate gives no steering angle (Eq. 3 is singular)
OPERATOR_KEYS = KINDS  # {"estop": true} etc.: the operator's requests, in priority order (a stop wins)


class Rejected(ValueError):
    """A command that is not accepted: ``reason`` is the counter's key, the text the detail."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


@dataclass(frozen=True)
class VelocityCommand:
    """An accepted command: speed and either a steering angle or a steering rate.

    ``slew``: the largest steering rate used to reach ``delta`` (None or 0: no limit but the
    reference clamps)."""

    v: float
    delta: float | None
    omega: float | None
    stop: bool = False
    request: str = ""  # an operator's request (one of OPERATOR_KEYS) instead of a motion
    slew: float | None = None
    stamp: float | None = None  # a request's "t": Unix time in s (the UDP input's replay guard)


STOP = VelocityCommand(0.0, None, None, stop=True)


def finite(*xs: object) -> bool:
    """True if every x is a number (not a bool) that is a finite float (a huge integer is not)."""
    for x in xs:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return False
        try:
            if not math.isfinite(x):
                return False
        except OverflowError:  # an integer beyond the float range
            return False
    return True


def steer_from_yaw_rate(v: float, yaw_rate: float, wheelbase: float) -> float:
    """Eq. 3 solved for the steering angle: ``delta = atan(L r / v)`` (0 while |v| is about 0)."""
    if abs(v) <= MIN_SPEED_FOR_YAW_RATE:
        return 0.0
    return math.atan(wheelbase * yaw_rate / v)  # Eq. 3


def twist_command(linear_x: float, angular_z: float, wheelbase: float, angle_mode: bool) -> VelocityCommand:
    """A Twist (``cmd_vel``): ``angular.z`` is the steering angle when ``angle_mode`` (TEB's
    ``cmd_angle_instead_rotvel``), else the yaw rate (Eq. 3)."""
    if not finite(linear_x):
        raise Rejected("nonfinite", "linear.x is not a finite number")
    if not finite(angular_z):
        raise Rejected("nonfinite", "angular.z is not a finite number")
    v, z = float(linear_x), float(angular_z)
    return VelocityCommand(v, z if angle_mode else steer_from_yaw_rate(v, z, wheelbase), None)


def _number(obj: Mapping[str, Any], key: str) -> float:
    x = obj[key]
    if not finite(x):
        raise Rejected("nonfinite", f"{key!r} is not a finite number")
    return float(x)


def ackermann_command(obj: Mapping[str, Any]) -> VelocityCommand:
    """AckermannDrive field names: ``speed`` with ``steering_angle`` (and optionally
    ``steering_angle_velocity``, the slew limit) or with ``steering_angle_velocity`` alone (a
    steering rate)."""
    v = _number(obj, "speed")
    rate = _number(obj, "steering_angle_velocity") if "steering_angle_velocity" in obj else None
    if "steering_angle" in obj:
        slew = abs(rate) if rate else None
        return VelocityCommand(v, _number(obj, "steering_angle"), None, slew=slew)
    if rate is None:
        raise Rejected("incomplete", "'speed' needs 'steering_angle' or 'steering_angle_velocity'")
    return VelocityCommand(v, None, rate)


def command_from_fields(obj: Any, wheelbase: float) -> VelocityCommand:
    """One JSON-like object -> VelocityCommand (forms: see :mod:`jetson.runtime.nav.udp_reference`).

    A Twist's ``angular.z`` here is always the yaw rate (a sender in the steering-angle convention
    sends ``delta`` or ``steering_angle``)."""
    if not isinstance(obj, dict):
        raise Rejected("not_object", "not a JSON object")
    request = operator_request(obj)
    if request is not None:
        return request
    if obj.get("stop") is True:
        return STOP
    if isinstance(obj.get("linear"), dict) and isinstance(obj.get("angular"), dict):
        return twist_command(obj["linear"].get("x"), obj["angular"].get("z"), wheelbase, angle_mode=False)
    if "speed" in obj:
        return ackermann_command(obj)
    if "v" not in obj:
        raise Rejected("incomplete", "'v' (or 'speed', or a Twist) missing")
    v = _number(obj, "v")
    for key in ("delta", "omega", "yaw_rate"):
        if key in obj:
            x = _number(obj, key)
            if key == "delta":
                return VelocityCommand(v, x, None)
            if key == "omega":
                return VelocityCommand(v, None, x)
            return VelocityCommand(v, steer_from_yaw_rate(v, x, wheelbase), None)
    raise Rejected("incomplete", "needs one of 'delta', 'omega', 'yaw_rate' (or a Twist)")


def operator_request(obj: Mapping[str, Any]) -> VelocityCommand | None:
    """An object's operator request, or None if it carries none. Each key present must be ``true`` or
    ``1`` (else :class:`Rejected`); of several, the first in :data:`OPERATOR_KEYS` wins (a stop over
    an arm). ``"t"``, when present, is the request's stamp (a finite Unix time in s)."""
    present = [k for k in OPERATOR_KEYS if k in obj]
    if not present:
        return None
    for key in present:
        value = obj[key]
        if not (value is True or (type(value) is int and value == 1)):
            raise Rejected("bad_request", f"{key!r} must be true or 1, got {value!r}")
    stamp = obj.get("t")
    if stamp is not None and not finite(stamp):
        raise Rejected("bad_stamp", f"'t' must be a finite Unix time in s, got {stamp!r}")
    return VelocityCommand(0.0, None, None, stop=True, request=present[0],
                           stamp=None if stamp is None else float(stamp))


def steer_reference(cmd: VelocityCommand, delta: float, steer_limit: float) -> tuple[float, float]:
    """``(v_r, omega_r)`` of an accepted motion command for the measured steering angle ``delta``.

    Not clamped here: the runtime clamps every reference source in one place."""
    if cmd.stop:
        return 0.0, 0.0
    if cmd.delta is None:
        return cmd.v, cmd.omega or 0.0
    target = max(-steer_limit, min(steer_limit, cmd.delta))
    # departure: the paper's reference is the steering rate w_r; an angle target is tracked at tau
    omega = (target - delta) / STEER_TAU_S
    if cmd.slew:
        omega = max(-cmd.slew, min(cmd.slew, omega))
    return cmd.v, omega
