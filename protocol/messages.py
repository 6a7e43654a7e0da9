"""The message table: the one definition of every message of the wire protocol.

Each message is a frozen dataclass; ``seq`` (the header's sequence number) comes first, then the
payload fields in wire order, each declared with :func:`wire` (its wire type, unit, allowed range).
``@message(type_id, direction)`` registers the class in :data:`MESSAGES`. The Python codec, the
generated C++ header and the generated MicroPython module are all built from this table
(``python -m protocol.gen``). To change the protocol, edit this file, bump
:data:`PROTOCOL_VERSION` when a layout changes, and regenerate.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from . import flags as F

PROTOCOL_VERSION = 5  # 5: the duties sent (duty_drive, duty_steer, % of full PWM) in TelemetryState.
# 4: the IMU's gyro z and accel x/y in Feedback, Capabilities.IMU, Faults.IMU; type ids
# spread (pairwise 4 bits apart) for the recovery guard.
# 3: RESET honoured only on a rising edge after the e-stop input was closed 100 ms;
# Feedback rx counters; reset button. 2: latched e-stop cleared by CommandFlags.RESET; TelemetryControl
# mode, reason
MAX_FRAME_BYTES = 64  # a whole frame on the wire, delimiter included: the Mega's RX buffer
HEADER_BYTES = 4  # version u8, type u8, seq u16
TRAILER_BYTES = 3  # the CRC-16 in three zero-free bytes (protocol.crc.trailer)
# wire = COBS(header | payload) | trailer | 0x00; COBS adds one byte per started 254 (one here).
MAX_RAW_BYTES = MAX_FRAME_BYTES - 1 - TRAILER_BYTES - 1  # header + payload
MAX_PAYLOAD_BYTES = MAX_RAW_BYTES - HEADER_BYTES
DUTY_FULL_SCALE = 10000  # Command duties: +-DUTY_FULL_SCALE = +-100 % PWM (units of 1e-4)

# The IMU's full-scale settings (MPU-6050 / ICM-20600 class): the firmware configures the part with
# them, the host scales Feedback's raw gyro_z, accel_x, accel_y with them. One definition for both.
IMU_GYRO_FULL_SCALE_DPS = 500  # +-500 deg/s (MPU-6050 GYRO_CONFIG FS_SEL = 1)
IMU_GYRO_LSB_PER_DPS = 65.5  # raw LSB per deg/s at that range (datasheet)
IMU_ACCEL_FULL_SCALE_G = 4  # +-4 g (ACCEL_CONFIG AFS_SEL = 1)
IMU_ACCEL_LSB_PER_G = 8192  # raw LSB per g at that range (datasheet)
# name -> (value, C type, meaning): emitted into the C++ header and PROTOCOL.md
CONSTANTS: dict[str, tuple[float, str, str]] = {
    "IMU_GYRO_FULL_SCALE_DPS": (IMU_GYRO_FULL_SCALE_DPS, "uint16_t", "gyro range, +- deg/s"),
    "IMU_GYRO_LSB_PER_DPS": (IMU_GYRO_LSB_PER_DPS, "float", "gyro raw LSB per deg/s"),
    "IMU_ACCEL_FULL_SCALE_G": (IMU_ACCEL_FULL_SCALE_G, "uint8_t", "accelerometer range, +- g"),
    "IMU_ACCEL_LSB_PER_G": (IMU_ACCEL_LSB_PER_G, "uint16_t", "accelerometer raw LSB per g"),
}

# wire type -> (struct code, byte size, C type, lowest, highest)
WIRE_TYPES: dict[str, tuple[str, int, str, float, float]] = {
    "u8": ("B", 1, "uint8_t", 0, 0xFF),
    "i8": ("b", 1, "int8_t", -0x80, 0x7F),
    "u16": ("H", 2, "uint16_t", 0, 0xFFFF),
    "i16": ("h", 2, "int16_t", -0x8000, 0x7FFF),
    "u32": ("I", 4, "uint32_t", 0, 0xFFFFFFFF),
    "i32": ("i", 4, "int32_t", -0x80000000, 0x7FFFFFFF),
    "f32": ("f", 4, "float", float("-inf"), float("inf")),
}


@dataclass(frozen=True)
class FieldSpec:
    """One payload field: name, wire type, allowed range (checked by encoders and decoders), unit, doc."""

    name: str
    kind: str
    lo: float | None
    hi: float | None
    unit: str
    doc: str
    enum: type[Enum] | None = None  # the flag/code enum whose values the field carries

    @property
    def is_float(self) -> bool:
        return self.kind == "f32"


@dataclass(frozen=True)
class MessageSpec:
    """One message type: id, class, direction, payload fields, struct layout."""

    type_id: int
    name: str
    cls: type
    direction: str
    doc: str
    fields: tuple[FieldSpec, ...]
    fmt: str  # struct format of the payload, little-endian
    size: int  # payload bytes

    @property
    def wire_bytes(self) -> int:
        """Bytes on the wire for one frame of this type (COBS overhead and delimiter included)."""
        raw = HEADER_BYTES + self.size
        return raw + (raw // 254) + 1 + TRAILER_BYTES + 1


MESSAGES: dict[int, MessageSpec] = {}  # type id -> spec, in id order
# Any two type ids differ in at least this many bits: the recovery guard (protocol.recovery) then never
# takes a truncated frame of one type for a corrupted frame of another (its GUARD_FLIPS is 3)
TYPE_ID_DISTANCE = 4
BY_CLASS: dict[type, MessageSpec] = {}


def wire(kind: str, default: Any = None, *, lo: float | None = None, hi: float | None = None,
         unit: str = "", doc: str = "", enum: type[Enum] | None = None) -> Any:
    """A payload field of wire type ``kind`` (u8, i8, u16, i16, u32, i32, f32)."""
    if kind not in WIRE_TYPES:
        raise ValueError(f"unknown wire type {kind!r}")
    if default is None:
        default = 0.0 if kind == "f32" else 0
    meta = {"wire": kind, "lo": lo, "hi": hi, "unit": unit, "doc": doc, "enum": enum}
    return dataclasses.field(default=default, metadata=meta)


def message(type_id: int, direction: str) -> Callable[[type], type]:
    """Register a message dataclass under ``type_id`` (checks layout, size and uniqueness)."""

    def register(cls: type) -> type:
        if type_id in MESSAGES or not 0 < type_id < 0x100:
            raise ValueError(f"type id 0x{type_id:02X} of {cls.__name__} is taken or out of range")
        near = [t for t in MESSAGES if bin(t ^ type_id).count("1") < TYPE_ID_DISTANCE]
        if near:
            raise ValueError(f"type id 0x{type_id:02X} of {cls.__name__} is fewer than "
                             f"{TYPE_ID_DISTANCE} bits from 0x{near[0]:02X}")
        dc_fields = dataclasses.fields(cls)
        if not dc_fields or dc_fields[0].name != "seq" or "wire" in dc_fields[0].metadata:
            raise ValueError(f"{cls.__name__}: the first field must be 'seq: int = 0'")
        specs = []
        for f in dc_fields[1:]:
            m = f.metadata
            if "wire" not in m:
                raise ValueError(f"{cls.__name__}.{f.name}: declare it with wire(...)")
            specs.append(FieldSpec(f.name, m["wire"], m["lo"], m["hi"], m["unit"], m["doc"], m["enum"]))
        fmt = "<" + "".join(WIRE_TYPES[s.kind][0] for s in specs)
        size = struct.calcsize(fmt)
        if size > MAX_PAYLOAD_BYTES:
            raise ValueError(f"{cls.__name__}: payload {size} B exceeds {MAX_PAYLOAD_BYTES} B")
        doc = " ".join((cls.__doc__ or "").split())
        spec = MessageSpec(type_id, cls.__name__, cls, direction, doc, tuple(specs), fmt, size)
        MESSAGES[type_id] = spec
        BY_CLASS[cls] = spec
        cls.TYPE_ID = type_id  # type: ignore[attr-defined]  # every message's class attribute, added here
        return cls

    return register


# ---------------------------------------------------------------- the table

@message(0x01, "both")
@dataclass(frozen=True)
class Hello:
    """Handshake. The host sends it; the device answers with its own. Its id and layout are frozen
    across protocol versions, so an incompatible peer can always be told apart and refused."""

    seq: int = 0
    protocol_version: int = wire("u8", PROTOCOL_VERSION, doc="the sender's PROTOCOL_VERSION")
    fw_major: int = wire("u8", doc="firmware (or host software) version, major")
    fw_minor: int = wire("u8", doc="version, minor")
    fw_patch: int = wire("u8", doc="version, patch")
    build_id: int = wire("u32", doc="build identifier (e.g. the first 8 hex digits of the git commit)")
    capabilities: int = wire("u32", doc="Capabilities bits", enum=F.Capabilities)


@message(0x3D, "host->mcu")
@dataclass(frozen=True)
class Command:
    """Motor command; the header seq is the command sequence number (echoed in Feedback)."""

    seq: int = 0
    drive_duty: int = wire("i16", lo=-DUTY_FULL_SCALE, hi=DUTY_FULL_SCALE, unit="1e-4",
                           doc="rear drive PWM duty, +-10000 = +-100 %, sign = direction")
    steer_duty: int = wire("i16", lo=-DUTY_FULL_SCALE, hi=DUTY_FULL_SCALE, unit="1e-4",
                           doc="steering PWM duty, +-10000 = +-100 %, sign = direction")
    flags: int = wire("u8", hi=0x0F, doc="CommandFlags: bit0 ENABLE, bit1 BRAKE, bit2 ESTOP, bit3 RESET",
                      enum=F.CommandFlags)


@message(0x54, "mcu->host")
@dataclass(frozen=True)
class Feedback:
    """State of the Mega, sent every feedback period."""

    seq: int = 0
    mcu_time_us: int = wire("u32", unit="us", doc="MCU clock (micros(), wraps every 71.6 min)")
    drive_count: int = wire("i32", unit="count", doc="drive encoder, quadrature counts since reset")
    steer_count: int = wire("i32", unit="count", doc="steering encoder, quadrature counts since reset")
    last_cmd_seq: int = wire("u16", doc="seq of the last Command accepted")
    battery_mv: int = wire("u16", unit="mV", doc="battery voltage (0 = not measured)")
    steer_sensor: int = wire("u16", 0xFFFF, doc="raw ADC of a steering potentiometer; 0xFFFF = none")
    status: int = wire("u16", doc="Status bits", enum=F.Status)
    faults: int = wire("u16", doc="Faults bits (latched)", enum=F.Faults)
    rx_errors: int = wire("u16", doc="frames rejected by the Mega's decoder since boot: every reject "
                          "counter of section 2 summed (wraps at 2^16)")
    rx_overruns: int = wire("u16", doc="receive overrun events since boot: bytes lost before the "
                            "decoder (wraps at 2^16)")
    gyro_z: int = wire("i16", unit="LSB", doc="IMU gyro z (the part's own axis), the mean of the samples "
                       "since the previous Feedback; deg/s = gyro_z / IMU_GYRO_LSB_PER_DPS")
    accel_x: int = wire("i16", unit="LSB", doc="IMU accel x (the part's axis), mean as gyro_z; g = accel_x / "
                        "IMU_ACCEL_LSB_PER_G")
    accel_y: int = wire("i16", unit="LSB", doc="IMU accel y (the part's axis), mean as gyro_z")
    imu_samples: int = wire("u8", doc="IMU samples averaged into gyro_z, accel_x, accel_y (0: no IMU, or "
                            "none since the previous Feedback: the three are 0)")


@message(0x5B, "host->mcu")
@dataclass(frozen=True)
class Config:
    """Link and motor-stage configuration; answered by ConfigAck. Applied only while disarmed."""

    seq: int = 0
    watchdog_ms: int = wire("u16", 100, unit="ms", doc="command watchdog timeout")
    feedback_period_us: int = wire("u32", 10000, unit="us", doc="Feedback period")
    pwm_hz: int = wire("u32", 20000, unit="Hz", doc="H-bridge PWM frequency")
    drive_cpr: int = wire("u16", 2048, unit="count/rev", doc="drive encoder counts per revolution")
    steer_cpr: int = wire("u16", 2048, unit="count/rev", doc="steering encoder counts per revolution")
    telemetry_relay: int = wire("u8", 1, hi=1, doc="1 = relay telemetry frames to Serial1 (ESP32)")


@message(0x67, "mcu->host")
@dataclass(frozen=True)
class ConfigAck:
    """The configuration in force after a Config, and the result."""

    seq: int = 0
    watchdog_ms: int = wire("u16", unit="ms", doc="as applied")
    feedback_period_us: int = wire("u32", unit="us", doc="as applied")
    pwm_hz: int = wire("u32", unit="Hz", doc="as applied")
    drive_cpr: int = wire("u16", unit="count/rev", doc="as applied")
    steer_cpr: int = wire("u16", unit="count/rev", doc="as applied")
    telemetry_relay: int = wire("u8", doc="as applied")
    result: int = wire("u8", doc="ConfigResult: 0 ok, 1 clamped, 2 rejected, 3 busy", enum=F.ConfigResult)


@message(0x97, "host->mcu->esp32")
@dataclass(frozen=True)
class TelemetryState:
    """Telemetry, first half: pose, velocities, references and the duties sent of one control sample."""

    seq: int = 0
    sample: int = wire("u32", doc="control sample index")
    t_ms: int = wire("u32", unit="ms", doc="run time of the sample")
    x: float = wire("f32", unit="m")
    y: float = wire("f32", unit="m")
    theta: float = wire("f32", unit="rad")
    v: float = wire("f32", unit="m/s", doc="rear-axle speed")
    omega: float = wire("f32", unit="rad/s", doc="steering rate")
    delta: float = wire("f32", unit="rad", doc="steering angle")
    x_r: float = wire("f32", unit="m", doc="reference")
    y_r: float = wire("f32", unit="m", doc="reference")
    v_r: float = wire("f32", unit="m/s", doc="reference")
    omega_r: float = wire("f32", unit="rad/s", doc="reference")
    duty_drive: int = wire("i8", lo=-100, hi=100, unit="%",
                           doc="rear drive PWM duty of the sample's Command, % of full PWM "
                           "(Command.drive_duty / 100, rounded), sign = direction; 0 when none was sent")
    duty_steer: int = wire("i8", lo=-100, hi=100, unit="%",
                           doc="steering PWM duty of the sample's Command, as duty_drive")


@message(0xAB, "host->mcu->esp32")
@dataclass(frozen=True)
class TelemetryControl:
    """Telemetry, second half: errors, torques, adaptive gains and loop statistics of one sample."""

    seq: int = 0
    sample: int = wire("u32", doc="control sample index (matches TelemetryState.sample)")
    e_v: float = wire("f32", unit="m/s", doc="velocity error")
    e_omega: float = wire("f32", unit="rad/s", doc="steering-rate error")
    torque_drive: float = wire("f32", unit="N",
                               doc="drive input T1, the paper's 'torque': a force (errata.md)")
    torque_steer: float = wire("f32", unit="N m", doc="steering input T2")
    k1_v: float = wire("f32", doc="adaptive gain k1_hat, drive")
    k1_omega: float = wire("f32", doc="adaptive gain k1_hat, steering")
    k2_v: float = wire("f32", doc="adaptive gain k2_hat, drive")
    k2_omega: float = wire("f32", doc="adaptive gain k2_hat, steering")
    eps_hat: float = wire("f32", doc="adaptive estimate eps_hat")
    period_error_us: int = wire("i16", unit="us", doc="actual minus nominal loop period (saturated)")
    compute_us: int = wire("u16", unit="us", doc="controller compute time (saturated)")
    deadline_misses: int = wire("u16", doc="missed deadlines since start (saturated)")
    battery_mv: int = wire("u16", unit="mV")
    status: int = wire("u16", doc="Status bits of the last Feedback", enum=F.Status)
    faults: int = wire("u16", doc="Faults bits of the last Feedback", enum=F.Faults)
    # mode and reason are not range-checked: a host with a newer code must not make the Mega and
    # the ESP32 drop the whole sample (readers show an unknown code by its number)
    mode: int = wire("u8", doc="RunMode: the runtime's supervisor mode", enum=F.RunMode)
    reason: int = wire("u8", doc="StopReason: why it is not driving (0 while armed)", enum=F.StopReason)


@message(0xC2, "host->mcu")
@dataclass(frozen=True)
class Ping:
    """Latency probe; answered by Pong."""

    seq: int = 0
    host_time_us: int = wire("u32", unit="us", doc="host clock, echoed")


@message(0xCD, "mcu->host")
@dataclass(frozen=True)
class Pong:
    """Answer to Ping."""

    seq: int = 0
    host_time_us: int = wire("u32", unit="us", doc="echo of Ping.host_time_us")
    mcu_time_us: int = wire("u32", unit="us", doc="MCU clock when the Ping was handled")


@message(0xF1, "mcu->host")
@dataclass(frozen=True)
class Fault:
    """A fault event (sent once when a fault bit rises)."""

    seq: int = 0
    code: int = wire("u16", doc="FaultCode", enum=F.FaultCode)
    detail: int = wire("u32", doc="code-specific detail")
    mcu_time_us: int = wire("u32", unit="us")


@message(0xFE, "both")
@dataclass(frozen=True)
class Log:
    """A coded log line."""

    seq: int = 0
    level: int = wire("u8", doc="LogLevel", enum=F.LogLevel)
    code: int = wire("u16", doc="LogCode", enum=F.LogCode)
    arg: int = wire("i32", doc="code-specific number")


def spec_of(msg_or_cls: Any) -> MessageSpec:
    """The MessageSpec of a message instance or class (KeyError if it is not a message)."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    return BY_CLASS[cls]


# Enums no field carries by type (a Log's arg carries them as a number), emitted all the same:
# enum -> the wire type of the field that carries them
EXTRA_ENUMS: dict[type[Enum], str] = {
    F.ResetSource: "i32",  # Log.arg of LogCode.RESET
    F.ResetRefusal: "i32",  # Log.arg of LogCode.RESET_REFUSED
    F.ImuFault: "u32",  # Fault.detail of FaultCode.IMU
}


def enums() -> dict[type[Enum], str]:
    """Every flag/code enum carried by a field -> the wire type of that field (first use), then the
    :data:`EXTRA_ENUMS`."""
    out: dict[type[Enum], str] = {}
    for spec in MESSAGES.values():
        for f in spec.fields:
            if f.enum is not None:
                if out.setdefault(f.enum, f.kind) != f.kind:
                    raise ValueError(f"{f.enum.__name__} is carried by fields of different wire types")
    for cls, kind in EXTRA_ENUMS.items():
        if out.setdefault(cls, kind) != kind:
            raise ValueError(f"{cls.__name__} is carried by fields of different wire types")
    return out
