"""Wire protocol shared by the Jetson runtime, the Mega firmware, the ESP32 and the SIL device.

``encode(msg)`` frames a message from :mod:`protocol.messages`; ``Decoder().feed(bytes)`` returns
the valid messages of a byte stream and counts what it rejects. See protocol/PROTOCOL.md.
"""

from .codec import (
    Decoder,
    DecoderStats,
    EncodeError,
    Encoder,
    IncompatiblePeer,
    check_hello,
    decode_frame,
    encode,
    encode_payload,
)
from .flags import (
    Capabilities,
    CommandFlags,
    ConfigResult,
    FaultCode,
    Faults,
    ImuFault,
    LogCode,
    LogLevel,
    ResetRefusal,
    ResetSource,
    RunMode,
    Status,
    StopReason,
)
from .messages import (
    DUTY_FULL_SCALE,
    IMU_ACCEL_FULL_SCALE_G,
    IMU_ACCEL_LSB_PER_G,
    IMU_GYRO_FULL_SCALE_DPS,
    IMU_GYRO_LSB_PER_DPS,
    MAX_FRAME_BYTES,
    MESSAGES,
    PROTOCOL_VERSION,
    Command,
    Config,
    ConfigAck,
    Fault,
    Feedback,
    Hello,
    Log,
    Ping,
    Pong,
    TelemetryControl,
    TelemetryState,
    spec_of,
)

__all__ = [
    "Capabilities", "Command", "CommandFlags", "Config", "ConfigAck", "ConfigResult", "Decoder",
    "DecoderStats", "DUTY_FULL_SCALE", "EncodeError", "Encoder", "Fault", "FaultCode", "Faults", "Feedback",
    "Hello", "IMU_ACCEL_FULL_SCALE_G", "IMU_ACCEL_LSB_PER_G", "IMU_GYRO_FULL_SCALE_DPS",
    "IMU_GYRO_LSB_PER_DPS", "ImuFault", "IncompatiblePeer", "Log", "LogCode", "LogLevel", "MAX_FRAME_BYTES",
    "MESSAGES", "PROTOCOL_VERSION",
    "Ping", "Pong", "ResetRefusal", "ResetSource", "RunMode",
    "Status", "StopReason", "TelemetryControl", "TelemetryState", "check_hello",
    "decode_frame",
    "encode", "encode_payload", "spec_of",
]
