"""Actuator and sensor models: H-bridge + DC motor per channel, quadrature encoders, steering pot.

The one definition of the motor constants and of the models that use them:

* forward model (the SIL plant): PWM duty x battery voltage -> armature current (resistance and
  back-EMF, dead band, current limit) -> generalised force through the gearbox;
* inverse model (the runtime): the paper's input ``T`` (Eq. 57) -> duty, with the measured
  battery voltage and the measured speed for the back-EMF;
* encoders: counts <-> wheel travel / steering angle; the steering potentiometer: ADC <-> angle.

Units: the paper calls both inputs "torque"; in effect ``T[0]`` is a force along the body axis
(N) and ``T[1]`` a torque about the steering axis (N m) (errata.md). Each channel is described by
its *transmission ratio* ``n``: motor-shaft radians per unit of its generalised coordinate
(``gear_ratio / wheel_radius`` rad/m for the drive, ``gear_ratio`` rad/rad for the steering).

Departure from a full motor model (a discrete-time necessity): the armature inductance is
neglected (L/R is well under 1 ms, shorter than the plant step), so the current is quasi-static,
``i = (u V_bat - k n w) / R``; rotor inertia and gearbox friction are left to the controller's
disturbance estimate (Eq. 18).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar, get_type_hints

from jetson.config import bounded, from_mapping
from jetson.ops import SCALAR, FloatOrArray

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

INT32_SPAN = 1 << 32
STEER_SENSOR_NONE = 0xFFFF  # Feedback.steer_sensor value when no potentiometer is fitted


@dataclass(frozen=True)
class MotorParams:
    """One channel: H-bridge driver + brushed DC motor + gearbox (defaults: the drive motor)."""

    resistance_ohm: float = bounded(2.4, 0.0, 100.0, lo_open=True, unit="ohm",
                                    doc="armature (terminal) resistance")
    torque_constant: float = bounded(0.0185, 0.0, 5.0, lo_open=True, unit="N m/A",
                                     doc="torque constant = back-EMF constant in V s/rad (SI)")
    gear_ratio: float = bounded(15.0, 0.0, 10000.0, lo_open=True,
                                doc="motor revolutions per output revolution")
    efficiency: float = bounded(0.85, 0.0, 1.0, lo_open=True, doc="gearbox efficiency")
    current_limit_a: float = bounded(5.0, 0.0, 200.0, lo_open=True, unit="A",
                                     doc="H-bridge current limit (magnitude)")
    dead_band: float = bounded(0.04, 0.0, 0.5, hi_open=True,
                               doc="|duty| below which the motor gets no voltage")
    dead_band_ramp: float = bounded(0.02, 0.0, 0.5, doc="inverse model only: below this fraction of the "
                                    "battery voltage the dead-band compensation ramps linearly to zero duty "
                                    "(no +-dead_band flips for tiny torques); 0 = a plain step")
    max_duty: float = bounded(1.0, 0.0, 1.0, lo_open=True, doc="largest |duty| the driver applies")
    friction_coulomb: float = bounded(
        0.6, 0.0, 1000.0, unit="N or N m",
        doc="the channel's Coulomb friction at its output (N drive, N m steering), as clmr calibrate motors "
        "identifies it: the speed model of clmr bench and clmr jog; the controller leaves friction to its "
        "disturbance estimate (Eq. 18); the SIL plant's true friction is [device.plant]'s, whose defaults"
        " are these")
    friction_viscous: float = bounded(0.5, 0.0, 1000.0, unit="N s/m or N m s/rad",
                                      doc="the channel's viscous friction at its output, as friction_coulomb")
    invert: bool = bounded(False, doc="the motor is wired reversed: the duty's sign is flipped at the wire "
                           "(clmr calibrate encoders finds it)")


def _with_defaults(cls: type[T], name: str, doc: str, **defaults: Any) -> type[T]:
    """A frozen subclass of ``cls`` with other defaults and the same ranges (one field definition)."""
    hints = get_type_hints(cls)
    specs = [(f.name, hints[f.name], field(default=defaults.pop(f.name, f.default), metadata=f.metadata))
             for f in dataclasses.fields(cls)]
    if defaults:
        raise TypeError(f"{name}: unknown fields {sorted(defaults)}")
    new = dataclasses.make_dataclass(name, specs, bases=(cls,), frozen=True)
    new.__module__ = __name__
    new.__doc__ = doc
    return new


# A small 12 V steering servo motor with a high-ratio gearbox (same fields, other defaults).
if TYPE_CHECKING:  # the checker's view of the class made below: MotorParams' fields
    class SteerMotorParams(MotorParams):
        """The steering channel's H-bridge + DC motor + gearbox."""
else:
    SteerMotorParams = _with_defaults(
        MotorParams, "SteerMotorParams", "The steering channel's H-bridge + DC motor + gearbox.",
        resistance_ohm=4.0, torque_constant=0.012, gear_ratio=50.0, efficiency=0.7,
        current_limit_a=2.0, dead_band=0.05, friction_coulomb=0.002, friction_viscous=0.001)


@dataclass(frozen=True)
class MotorsConfig:
    """``[motors]``: the drive and steering actuators and the wheel they drive."""

    wheel_radius_m: float = bounded(0.033, 0.0, 1.0, lo_open=True, unit="m", doc="rear wheel radius")
    drive: MotorParams = field(default_factory=MotorParams)
    steer: SteerMotorParams = field(default_factory=SteerMotorParams)


# Default encoders: 48 lines (e.g. a CUI AMT102 set to 48 PPR, or a 48-line optical disc), 4x
# decoding = 192 counts per motor revolution, on both channels. At the robot's top speed (no load
# on a full 12.6 V pack, see top_rate: drive 1.50 m/s, steering 21 rad/s) that is 20.8 k edges/s
# on the drive (13.9 k counts/m) and 32 k edges/s on the steering (1528 counts/rad). The Mega's
# one interrupt per edge counts ~67 k edges/s on each of both encoders at once, ~85 k/s on one with
# the link and PWM busy (bench/firmware.py): margin 3.2x on the drive, 2.1x on the steering.
DEFAULT_CPR = 192


@dataclass(frozen=True)
class EncoderParams:
    """A quadrature encoder on a motor shaft."""

    cpr: int = bounded(DEFAULT_CPR, 1, 65535, doc="quadrature counts per motor-shaft revolution (4x lines)")
    invert: bool = bounded(False, doc="the encoder counts the wrong way (reversed, or A/B swapped): its "
                           "counts' sign is flipped as they are read (clmr calibrate encoders finds it)")


@dataclass(frozen=True)
class SteerSensorParams:
    """A steering potentiometer read by the MCU's ADC."""

    present: bool = bounded(True, doc="false: the MCU reports 0xFFFF")
    adc_bits: int = bounded(10, 8, 16, doc="ADC resolution")
    center_adc: float = bounded(512.0, 0.0, 65534.0, doc="ADC reading at delta = 0")
    counts_per_rad: float = bounded(217.3, -10000.0, 10000.0, doc="ADC counts per steering radian "
                                    "(sign = mounting); 10 bits over a 270 deg pot by default")


@dataclass(frozen=True)
class EncodersConfig:
    """``[encoders]``: drive and steering encoders and the steering potentiometer."""

    drive: EncoderParams = field(default_factory=EncoderParams)
    steer: EncoderParams = field(default_factory=EncoderParams)
    steer_sensor: SteerSensorParams = field(default_factory=SteerSensorParams)


def load_motors(table: Mapping[str, Any] | None) -> MotorsConfig:
    """``[motors]`` of robot.toml -> MotorsConfig (ConfigError names the key and range)."""
    return from_mapping(MotorsConfig, table, "motors")


def load_encoders(table: Mapping[str, Any] | None) -> EncodersConfig:
    """``[encoders]`` of robot.toml -> EncodersConfig."""
    return from_mapping(EncodersConfig, table, "encoders")


# --- H-bridge + DC motor ---------------------------------------------------------------------

def effective_duty(duty: FloatOrArray, p: MotorParams, xp=SCALAR) -> FloatOrArray:
    """Fraction of V_bat across the motor for a commanded duty: saturation, then dead band.
    Floats, or arrays of runs with ``xp=ARRAY`` (:mod:`jetson.ops`); non-finite duty gives 0."""
    if xp is SCALAR:
        if not math.isfinite(duty):
            return 0.0
        d = min(max(duty, -p.max_duty), p.max_duty)
        mag = abs(d) - p.dead_band
        if mag <= 0.0:
            return 0.0
        return math.copysign(mag / (1.0 - p.dead_band), d)
    d = xp.clip(xp.where(xp.isfinite(duty), duty, 0.0), -p.max_duty, p.max_duty)
    mag = xp.abs(d) - p.dead_band
    return xp.where(mag > 0.0, xp.copysign(mag / (1.0 - p.dead_band), d), 0.0)


def duty_for_effective(u: float, p: MotorParams, xp=SCALAR) -> float:
    """Inverse of :func:`effective_duty` (dead-band compensation), saturated to ``max_duty``.

    Departure from an exact inverse (a discrete-time necessity): for ``|u| < dead_band_ramp`` the
    duty ramps linearly from 0 to the compensated duty at the ramp's end, so that tiny torques of
    alternating sign (a controller holding still) give tiny duties instead of +-dead_band flips.
    Inside the ramp the motor delivers less than asked (nothing below ~the dead band's share of it).
    """
    if xp is not SCALAR:  # arrays of runs: the same formula elementwise
        u = xp.where(xp.isfinite(u), u, 0.0)
        mag = xp.minimum(xp.abs(u), 1.0)
        full = p.dead_band + (1.0 - p.dead_band) * mag
        if p.dead_band_ramp > 0.0:
            ramp = p.dead_band_ramp
            full = xp.where(mag < ramp, mag / ramp * (p.dead_band + (1.0 - p.dead_band) * ramp), full)
        return xp.where(u == 0.0, 0.0, xp.copysign(xp.minimum(full, p.max_duty), u))
    if not math.isfinite(u) or u == 0.0:
        return 0.0
    mag = min(abs(u), 1.0)
    ramp = p.dead_band_ramp
    if mag < ramp:
        mag_duty = mag / ramp * (p.dead_band + (1.0 - p.dead_band) * ramp)
    else:
        mag_duty = p.dead_band + (1.0 - p.dead_band) * mag
    return math.copysign(min(mag_duty, p.max_duty), u)


@dataclass(frozen=True)
class Actuator:
    """One channel with its transmission ratio ``n`` (motor rad per m of travel or per rad of steer)."""

    motor: MotorParams
    ratio: float

    @property
    def force_per_amp(self) -> float:
        """Generalised force (N or N m) per armature ampere: ``eta n k``."""
        return self.motor.efficiency * self.ratio * self.motor.torque_constant

    def back_emf(self, rate: float) -> float:
        """Back-EMF in V at generalised rate ``rate`` (m/s or rad/s): ``k n w``."""
        return self.motor.torque_constant * self.ratio * rate

    def current(self, duty: float, rate: float, v_bat: float, coast: bool = False) -> float:
        """Armature current (A) for a duty at a speed: ``(u V_bat - k n w) / R``, clamped to the limit.

        ``coast`` is an open bridge (no current). Duty 0 with the bridge enabled shorts the
        motor (dynamic braking through R).
        """
        if coast or not (math.isfinite(rate) and math.isfinite(v_bat)):
            return 0.0
        i = (effective_duty(duty, self.motor) * v_bat - self.back_emf(rate)) / self.motor.resistance_ohm
        lim = self.motor.current_limit_a
        return min(max(i, -lim), lim)

    def force(self, duty: float, rate: float, v_bat: float, coast: bool = False) -> float:
        """Forward model: generalised force (N drive, N m steer) delivered at the output."""
        return self.force_per_amp * self.current(duty, rate, v_bat, coast)

    def linear(self, duty: float, v_bat: float, coast: bool = False, xp=SCALAR) -> tuple[float, float, float]:
        """The forward model at a held duty and battery as ``(a, b, lim)``:
        ``force(rate) = clamp(a - b rate, -lim, lim)`` (the same model as :meth:`force`, for a
        plant that evaluates it at every integration stage). ``xp=ARRAY``: arrays of runs (the
        motor's constants may be arrays too); a non-finite duty or battery gives ``a = 0``."""
        if xp is SCALAR and (coast or not (math.isfinite(duty) and math.isfinite(v_bat))):
            return 0.0, 0.0, 0.0
        g = self.force_per_amp / self.motor.resistance_ohm
        a = g * effective_duty(duty, self.motor, xp) * v_bat
        if xp is not SCALAR:
            a = xp.where(xp.isfinite(a), a, 0.0)
        return (a, g * self.motor.torque_constant * self.ratio,
                self.force_per_amp * self.motor.current_limit_a)

    def duty_for(self, force: float, rate: float, v_bat: float, xp=SCALAR) -> float:
        """Inverse model: the duty that makes ``force`` at ``rate`` with battery ``v_bat``.

        The current is clamped to the limit and the duty to ``max_duty``; non-finite input or a
        flat battery gives 0 (never a motion). ``xp=ARRAY``: arrays of runs, elementwise.
        """
        lim = self.motor.current_limit_a
        if xp is not SCALAR:
            i = xp.clip(force / self.force_per_amp, -lim, lim)
            ok = xp.isfinite(force + rate + v_bat) & (v_bat > 0.0)
            u = (self.motor.resistance_ohm * i + self.back_emf(rate)) / xp.where(ok, v_bat, math.nan)
            return duty_for_effective(u, self.motor, xp)  # NaN (bad input, flat battery) -> 0
        if not (math.isfinite(force) and math.isfinite(rate) and math.isfinite(v_bat)) or v_bat <= 0.0:
            return 0.0
        i = min(max(force / self.force_per_amp, -lim), lim)
        volts = self.motor.resistance_ohm * i + self.back_emf(rate)
        return duty_for_effective(volts / v_bat, self.motor)

    def steady_rate(self, duty: float, v_bat: float) -> float:
        """The steady unloaded rate (m/s or rad/s) at a held ``duty``: the motor's force equals the
        configured friction, ``g (u V - k n w) = c + b w`` with ``g = eta n k / R``, so
        ``w = (g u V - c) / (g k n + b)``; 0 where the Coulomb friction holds the output."""
        g = self.force_per_amp / self.motor.resistance_ohm
        drive = g * effective_duty(duty, self.motor) * v_bat
        moving = max(0.0, abs(drive) - self.motor.friction_coulomb)
        return math.copysign(moving / (g * self.back_emf(1.0) + self.motor.friction_viscous), drive)

    def top_rate(self, v_bat: float) -> float:
        """No-load speed (m/s or rad/s) at full duty: back-EMF = the effective voltage."""
        return effective_duty(self.motor.max_duty, self.motor) * v_bat / self.back_emf(1.0)

    def force_range(self, rate: float, v_bat: float) -> tuple[float, float]:
        """(min, max) force reachable at this speed and battery voltage (saturation bounds)."""
        return (self.force(-self.motor.max_duty, rate, v_bat), self.force(self.motor.max_duty, rate, v_bat))


def drive_actuator(motors: MotorsConfig) -> Actuator:
    """The drive channel: ``n = gear_ratio / wheel_radius`` (rad/m), force in N along the body axis."""
    return Actuator(motors.drive, motors.drive.gear_ratio / motors.wheel_radius_m)


def steer_actuator(motors: MotorsConfig) -> Actuator:
    """The steering channel: ``n = gear_ratio`` (rad/rad), torque in N m about the steering axis."""
    return Actuator(motors.steer, motors.steer.gear_ratio)


# --- encoders and steering sensor ---------------------------------------------------------------

@dataclass(frozen=True)
class Encoder:
    """Counts <-> generalised position for an encoder on a motor shaft of ratio ``ratio``."""

    cpr: int
    ratio: float
    invert: bool = False  # the runtime flips the sign of the raw counts (the estimator); the plant ignores it

    @property
    def counts_per_unit(self) -> float:
        """Counts per metre (drive) or per radian (steer): ``cpr n / 2 pi``."""
        return self.cpr * self.ratio / (2.0 * math.pi)

    def counts(self, position: float) -> int:
        """Quantised count at a position, wrapped to int32: the count whose centre is nearest (the
        counter's edges half a count either side of ``position(count)``). A count then reads the
        centre of the positions it stands for; a floor would read them half a count low on average,
        which on the steering is a bias of the absolute angle (0.02 deg at the default 1528 counts/rad:
        1.9 deg of heading per circle of the SIL demo)."""
        return wrap_int32(math.floor(position * self.counts_per_unit + 0.5))

    def position(self, counts: int) -> float:
        """Position (m or rad) at a count (no unwrapping)."""
        return counts / self.counts_per_unit


def drive_encoder(motors: MotorsConfig, encoders: EncodersConfig) -> Encoder:
    """Drive encoder: counts <-> wheel travel (m)."""
    return Encoder(encoders.drive.cpr, drive_actuator(motors).ratio, encoders.drive.invert)


def steer_encoder(motors: MotorsConfig, encoders: EncodersConfig) -> Encoder:
    """Steering encoder: counts <-> steering angle (rad), zero at the centred (homed) position."""
    return Encoder(encoders.steer.cpr, steer_actuator(motors).ratio, encoders.steer.invert)


def wrap_int32(value: int) -> int:
    """Two's-complement wrap of an integer to int32 (a 32-bit MCU counter)."""
    return ((int(value) + (1 << 31)) % INT32_SPAN) - (1 << 31)


def count_delta(new: int, old: int) -> int:
    """Signed difference of two int32 counter readings across a wrap."""
    return wrap_int32(new - old)


def steer_sensor_adc(delta: float, p: SteerSensorParams) -> int:
    """ADC reading of the steering pot at angle ``delta`` (rounded, clipped to the ADC range)."""
    if not p.present:
        return STEER_SENSOR_NONE
    top = (1 << p.adc_bits) - 1
    raw = p.center_adc + p.counts_per_rad * delta if math.isfinite(delta) else p.center_adc
    return int(min(max(round(raw), 0), top))


def steer_sensor_angle(adc: int, p: SteerSensorParams) -> float | None:
    """Steering angle (rad) from the pot's ADC reading; None when absent or no pot fitted."""
    if not p.present or adc == STEER_SENSOR_NONE or p.counts_per_rad == 0.0:
        return None
    return (adc - p.center_adc) / p.counts_per_rad
