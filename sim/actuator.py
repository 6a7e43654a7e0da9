"""The actuators between the controller and the plant in ``clmr sim --actuator motor``, and the
plant's departures from the controller's nominal model (``--plant KEY=SCALE,...``).

The controller's side is the runtime's: the torque ``T`` (Eq. 57) becomes a PWM duty through the
inverse motor model of :mod:`jetson.motor` with the *nominal* motor constants, the measured speed
(back-EMF) and the battery voltage, and a channel is *saturated* when its torque lies outside the
force range the motor has at that speed (:meth:`jetson.runtime.control_loop.actuation.Actuation.duties`,
pinned by a test). The plant's side applies the duty through the forward model (H-bridge dead band, back-EMF
at each RK4 stage's speed, current limit) with the plant's own, possibly scaled, constants.
Everything takes floats (one run) or arrays of shape (N,) (a batch, each run its own constants).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from jetson.config import ConfigError, bounded
from jetson.dynamics import RobotParams
from jetson.motor import Actuator, MotorParams, MotorsConfig, drive_actuator, steer_actuator
from jetson.ops import SCALAR


def _scale(doc: str):
    return bounded(1.0, 0.0, 100.0, lo_open=True, doc=doc)


@dataclass(frozen=True)
class PlantScale:
    """``[scenario.plant]``: the plant's parameters as multiples of the controller's nominal ones."""

    m_c: float = _scale("chassis mass")
    m_w: float = _scale("wheel mass")
    L: float = _scale("wheelbase (the plant's kinematics and inertias)")
    l: float = _scale("half track width")
    b: float = _scale("centre of mass to rear axle")
    I_bzz: float = _scale("body yaw inertia")
    I_wzz: float = _scale("wheel inertia")
    resistance: float = _scale("armature resistance, both motors")
    torque_constant: float = _scale("torque (= back-EMF) constant, both motors")
    current_limit: float = _scale("H-bridge current limit, both motors")


ROBOT_KEYS = ("m_c", "m_w", "L", "l", "b", "I_bzz", "I_wzz")
MOTOR_KEYS = {"resistance": "resistance_ohm", "torque_constant": "torque_constant",
              "current_limit": "current_limit_a"}
PLANT_KEYS = ROBOT_KEYS + tuple(MOTOR_KEYS)


def parse_plant(text: str) -> dict:
    """``"m_c=1.3,I_bzz=1.5"`` -> ``{"m_c": 1.3, "I_bzz": 1.5}`` (ConfigError naming a bad item)."""
    out = {}
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in PLANT_KEYS:
            raise ConfigError(f"--plant: expected KEY=SCALE (KEY: {', '.join(PLANT_KEYS)}), got {item!r}")
        try:
            out[key] = float(val)
        except ValueError:
            raise ConfigError(f"--plant: {key}: not a number: {val!r}") from None
    return out


def scales_of(plant: PlantScale, per_run: Mapping | None = None) -> dict:
    """Every plant scale: the config's, replaced by a run's (float or (N,) array) where given."""
    out = {k: getattr(plant, k) for k in PLANT_KEYS}
    for k in PLANT_KEYS:
        if per_run and k in per_run:
            out[k] = per_run[k]
    return out


def is_nominal(scales: Mapping) -> bool:
    """All scales are exactly 1 (floats): the plant is the controller's model."""
    return all(isinstance(v, float) and v == 1.0 for v in scales.values())


def plant_robot(robot: RobotParams, scales: Mapping) -> RobotParams:
    """The plant's parameters: ``robot`` with its fields scaled (the fields may become arrays)."""
    return dataclasses.replace(robot, **{k: getattr(robot, k) * scales[k] for k in ROBOT_KEYS
                                         if not (isinstance(scales[k], float) and scales[k] == 1.0)})


def plant_motor(p: MotorParams, scales: Mapping) -> MotorParams:
    """One channel's plant motor: ``p`` with resistance, torque constant and current limit scaled."""
    return dataclasses.replace(p, **{f: getattr(p, f) * scales[k] for k, f in MOTOR_KEYS.items()})


def stall_limits(motors: MotorsConfig) -> tuple[float, float]:
    """The largest force (N) and steering torque (N m) the nominal motors give: current limit."""
    d, s = drive_actuator(motors), steer_actuator(motors)
    return d.force_per_amp * d.motor.current_limit_a, s.force_per_amp * s.motor.current_limit_a


def top_speed(motors: MotorsConfig, battery_v: float) -> float:
    """No-load drive speed (m/s) of the nominal drive at full duty on ``battery_v``."""
    return drive_actuator(motors).top_rate(battery_v)


class MotorLoop:
    """Both channels between controller and plant (floats, or arrays of runs with ``xp=ARRAY``)."""

    def __init__(self, motors: MotorsConfig, scales: Mapping, battery_v, steer_limit: float, xp=SCALAR):
        self.xp = xp
        self.drive, self.steer = drive_actuator(motors), steer_actuator(motors)  # the controller's model
        self.plant_drive = Actuator(plant_motor(motors.drive, scales), self.drive.ratio)
        self.plant_steer = Actuator(plant_motor(motors.steer, scales), self.steer.ratio)
        self.battery_v = battery_v
        self.limit = steer_limit

    def command(self, t_drive, t_steer, v, omega, delta) -> tuple:
        """``(duty_drive, duty_steer, saturated_drive, saturated_steer)`` for the controller's torques at
        the measured state: the runtime's :class:`~jetson.runtime.control_loop.actuation.Actuation`
        (steering-limit rule, inverse model, ``Duties.saturated_channels``: beyond the force range at this
        speed, or the steering torque withheld at the limit)."""
        xp, vb = self.xp, self.battery_v
        push_out = ((delta >= self.limit) & (t_steer > 0.0)) | ((delta <= -self.limit) & (t_steer < 0.0))
        t_steer = xp.where(push_out, 0.0, t_steer)
        dd = self.drive.duty_for(t_drive, v, vb, xp)
        ds = self.steer.duty_for(t_steer, omega, vb, xp)
        sat_s = self._outside(self.steer, t_steer, omega) | push_out
        return dd, ds, self._outside(self.drive, t_drive, v), sat_s

    def _outside(self, act: Actuator, force, rate):
        """``force`` beyond :meth:`Actuator.force_range` at ``rate`` (the runtime's saturation test)."""
        xp, full = self.xp, act.motor.max_duty
        a, b, lim = act.linear(full, self.battery_v, xp=xp)
        lo_a, _, _ = act.linear(-full, self.battery_v, xp=xp)
        hi = xp.clip(a - b * rate, -lim, lim)
        lo = xp.clip(lo_a - b * rate, -lim, lim)
        return (force < lo) | (force > hi)

    def plant_linear(self, duty_drive, duty_steer) -> tuple:
        """The plant's forward model at held duties: ``(a_d, b_d, lim_d, a_s, b_s, lim_s, −lim_d, −lim_s)``
        (the negated limits once per step, not at each of :meth:`forces`' four RK4 stages)."""
        xp, vb = self.xp, self.battery_v
        ad, bd, ld = self.plant_drive.linear(duty_drive, vb, xp=xp)
        as_, bs, ls = self.plant_steer.linear(duty_steer, vb, xp=xp)
        return ad, bd, ld, as_, bs, ls, -ld, -ls

    def forces(self, lin: tuple, v, omega) -> tuple:
        """``(F_drive, τ_steer)`` delivered at a stage's speeds: ``clamp(a − b·rate, ±lim)``."""
        ad, bd, ld, as_, bs, ls, nld, nls = lin
        clip = self.xp.clip
        return clip(ad - bd * v, nld, ld), clip(as_ - bs * omega, nls, ls)
