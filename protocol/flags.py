"""Flag and code enumerations carried in messages (command flags, status and fault bits, codes).

Bit positions are part of the wire contract: never renumber, only append. ``protocol.gen`` emits
the same values into the C++ header and the MicroPython module.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class CommandFlags(IntFlag):
    """Command.flags: what the host asks of the motor stage."""

    ENABLE = 1 << 0  # drive the H-bridges with the commanded duties (else coast, duty 0)
    BRAKE = 1 << 1  # short both motor terminals (active brake); overrides the duties
    ESTOP = 1 << 2  # emergency stop: outputs off, Status.ESTOP latched until a RESET (PROTOCOL.md 6)
    RESET = 1 << 3  # its rising edge clears a latched e-stop (ESTOP clear, e-stop input closed for the
    # reset settle time, PROTOCOL.md 6); never arms by itself


class Status(IntFlag):
    """Feedback.status: the Mega's current state (not latched)."""

    ARMED = 1 << 0  # outputs follow the commanded duties (ENABLE seen, no e-stop, watchdog ok)
    ESTOP = 1 << 1  # e-stop latched (commanded or input pin)
    WATCHDOG_TRIPPED = 1 << 2  # no valid Command within watchdog_ms: outputs are off
    BRAKE = 1 << 3  # active brake applied
    CONFIGURED = 1 << 4  # a Config has been applied since reset
    HOST_SEEN = 1 << 5  # a compatible Hello has been received since reset
    TELEMETRY_RELAY = 1 << 6  # telemetry frames are relayed to Serial1 (ESP32)
    LOW_BATTERY = 1 << 7  # battery below the firmware's low threshold
    STEER_SENSOR = 1 << 8  # steer_sensor carries a valid reading
    FAULT = 1 << 9  # at least one fault bit is set
    ESTOP_INPUT = 1 << 10  # the e-stop input loop is open now (not latched)
    RESET_READY = 1 << 11  # e-stop latched, input closed for at least the reset settle time: a RESET
    # edge now would clear it


class Faults(IntFlag):
    """Feedback.faults: latched fault bits, cleared by a Hello or by re-arming (ENABLE rising edge)."""

    WATCHDOG = 1 << 0  # the command watchdog fired
    ESTOP_INPUT = 1 << 1  # hardware e-stop input asserted
    RX_OVERRUN = 1 << 2  # serial receive buffer overran (bytes lost)
    RX_FRAME = 1 << 3  # a frame was rejected (CRC, framing, length, unknown type, version)
    BAD_COMMAND = 1 << 4  # a Command was out of range and ignored
    UNDERVOLTAGE = 1 << 5  # battery below the cut-off
    OVERCURRENT = 1 << 6  # H-bridge current limit or fault pin
    DRIVE_ENCODER = 1 << 7  # drive encoder fault (impossible transition)
    STEER_ENCODER = 1 << 8  # steering encoder fault
    STEER_LIMIT = 1 << 9  # steering end stop reached
    CONFIG_REJECTED = 1 << 10  # the last Config was rejected
    LOOP_OVERRUN = 1 << 11  # the firmware missed a feedback period
    RELAY_OVERFLOW = 1 << 12  # a telemetry frame to the ESP32 was dropped (Serial1 busy)
    VERSION = 1 << 13  # the host's protocol version is incompatible
    IMU = 1 << 14  # the IMU stopped answering (no ACK), its output is stuck or saturated (ImuFault); the
    # motors keep running: the host may go on without it (PROTOCOL.md 6)


class FaultCode(IntEnum):
    """Fault.code: which fault happened; the value is the bit index in :class:`Faults`."""

    WATCHDOG = 0
    ESTOP_INPUT = 1
    RX_OVERRUN = 2
    RX_FRAME = 3
    BAD_COMMAND = 4
    UNDERVOLTAGE = 5
    OVERCURRENT = 6
    DRIVE_ENCODER = 7
    STEER_ENCODER = 8
    STEER_LIMIT = 9
    CONFIG_REJECTED = 10
    LOOP_OVERRUN = 11
    RELAY_OVERFLOW = 12
    VERSION = 13
    IMU = 14


class RunMode(IntEnum):
    """TelemetryControl.mode: the host runtime's supervisor mode."""

    DISCONNECTED = 0  # no link to the MCU
    STARTING = 1  # handshake done, zero commands until enough fresh feedback, then ARMED
    ARMED = 2  # the controller drives the motors
    ESTOP = 3  # e-stop latched (MCU or host); needs a reset and an operator's arm request
    TRIPPED = 4  # a latched supervisor trip; needs an operator's arm request
    IDLE = 5  # connected and disarmed: waiting for an operator's arm request


class StopReason(IntEnum):
    """TelemetryControl.reason: why the runtime is not driving (NONE while armed)."""

    NONE = 0
    NOT_CONNECTED = 1
    LINK_DOWN = 2
    STALE_FEEDBACK = 3
    MCU_WATCHDOG = 4
    MCU_NOT_ARMED = 5
    ESTOP = 6
    NONFINITE = 7
    SPEED_LIMIT = 8
    STEER_LIMIT = 9
    STEER_RATE_LIMIT = 10
    LOW_BATTERY = 11
    MCU_FAULT = 12
    BATTERY_SENSE = 13  # the config says the battery sense is wired, the MCU reads none
    AWAITING_ARM = 14  # no operator's arm request yet
    NO_REFERENCE = 15  # nothing to follow (no trajectory, no navigation input)
    OPERATOR = 16  # the operator disarmed
    COMMAND_LAG = 17  # the MCU echoes Commands too late
    LINK_FAULTS = 18  # too many rejected frames or overruns on the link
    OUTAGE = 19  # a protective stop outlasted the resume window: a new arm request is needed
    RESET = 20  # the e-stop was reset: waiting for a new arm request
    TRACTION = 21  # wheelspin outlasted [traction] trip_after_s: the floor does not hold the drive


class Capabilities(IntFlag):
    """Hello.capabilities: what the sender supports."""

    STEER_SENSOR = 1 << 0  # a steering potentiometer is wired
    BATTERY_SENSE = 1 << 1  # battery_mv is measured
    TELEMETRY_RELAY = 1 << 2  # can relay telemetry to an ESP32 on Serial1
    PING_PONG = 1 << 3  # answers Ping with Pong (not "PING": avr/io.h defines PING as a port register)
    PING = PING_PONG  # alias kept for Python callers; not emitted to C++
    ESTOP_INPUT = 1 << 4  # a hardware e-stop input is wired
    BRAKE = 1 << 5  # the H-bridges support active braking
    RESET_BUTTON = 1 << 6  # a reset push-button is wired (a press is a reset request, PROTOCOL.md 6)
    IMU = 1 << 7  # an IMU answered at boot: Feedback carries gyro_z, accel_x, accel_y


class ConfigResult(IntEnum):
    """ConfigAck.result."""

    OK = 0  # applied as sent
    CLAMPED = 1  # applied, some values clamped to the firmware's limits (the ack shows what applies)
    REJECTED = 2  # invalid: nothing changed (the ack shows the config still in force)
    BUSY = 3  # armed: config changes only while disarmed; nothing changed


class LogLevel(IntEnum):
    """Log.level."""

    DEBUG = 0
    INFO = 1
    WARNING = 2
    ERROR = 3


class LogCode(IntEnum):
    """Log.code: what the log line says; ``arg`` carries the number."""

    BOOT = 1  # arg: reset cause (MCUSR)
    HELLO = 2  # arg: peer protocol version
    CONFIG_APPLIED = 3  # arg: ConfigResult
    ARMED = 4  # arg: 0
    DISARMED = 5  # arg: Status bits at that moment
    RX_ERRORS = 6  # arg: frames rejected since the last such log
    FREE_RAM = 7  # arg: bytes
    RESET = 8  # the e-stop latch was cleared; arg: ResetSource
    RESET_REFUSED = 9  # a reset request was refused; arg: ResetRefusal


class ResetSource(IntEnum):
    """Log.arg of LogCode.RESET: what asked for the reset that cleared the e-stop latch."""

    HOST = 1  # a Command's RESET rising edge
    BUTTON = 2  # the reset push-button


class ResetRefusal(IntEnum):
    """Log.arg of LogCode.RESET_REFUSED: why a reset request left the e-stop latched."""

    INPUT_OPEN = 1  # the e-stop input is open
    NOT_SETTLED = 2  # the input has been closed for less than the reset settle time
    WITH_ESTOP = 3  # the same Command carried ESTOP


class ImuFault(IntEnum):
    """Fault.detail of FaultCode.IMU: what the firmware's IMU driver saw."""

    NO_ACK = 1  # the part did not acknowledge, or the bus hung (the read timed out)
    STUCK = 2  # every register of the burst read the same for many samples in a row (arduino/README.md)
    SATURATED = 3  # gyro z, accel x or accel y at the end of its range
    WHO_AM_I = 4  # the part answered at its address with an unknown identity
