"""The Mega firmware's behaviour on the wire, emulated: handshake, arming, watchdog, config, feedback.

:class:`FirmwareModel` is pure logic on a clock given by its caller (seconds since boot): it takes
decoded messages and returns the messages to send, and exposes what the H-bridges should do
(:attr:`outputs`). The device server feeds it bytes from the pty and sensor readings from the
plant. The semantics (protocol/PROTOCOL.md, protocol/flags.py):

* **Boot**: disarmed, outputs off (bridges open: the motors coast), an unsolicited Hello and a
  Log(BOOT). FEEDBACK streams at the feedback period from boot on, armed or not.
* **Hello** from the host: answered with the device's Hello. A compatible version sets
  ``HOST_SEEN`` and clears the latched faults; an incompatible one latches ``Faults.VERSION``
  and the device will not arm.
* **Command** (every valid one feeds the command watchdog and is echoed in
  ``Feedback.last_cmd_seq``): ``ESTOP`` disarms and latches the e-stop (outputs off);
  ``ENABLE`` rising edge (previous accepted Command without ENABLE, or the first after boot /
  Hello) arms when ``HOST_SEEN``, no e-stop, no undervoltage; ``ENABLE`` clear disarms (coast).
  Armed: the duties go to the bridges, quantised to the PWM resolution of ``16 MHz / pwm_hz``
  with the firmware's integer rounding (``pwm_ticks``). ``BRAKE`` shorts both motors while the
  Command in force asks it, armed or not (duties ignored); ESTOP and undervoltage coast whatever
  BRAKE says. After an incompatible Hello, Commands are ignored.
* **Command watchdog**: armed and no valid Command for ``watchdog_ms``: disarm, outputs off
  (coast; brake if the Command in force asked BRAKE), ``Status.WATCHDOG_TRIPPED`` (until the next
  arming), ``Faults.WATCHDOG`` latched, one ``Fault(WATCHDOG, detail)`` with detail = the
  microseconds since the last accepted Command on the MCU clock. Re-arming needs a Command
  without ENABLE first (a genuine rising edge).
* **Config**: applied only while disarmed (else ``BUSY``); values outside the firmware's limits
  are clamped (``CLAMPED``), zero counts per revolution are ``REJECTED``; always a ConfigAck.
* **Ping**: Pong with the MCU time. **Telemetry** frames: relayed unchanged to Serial1 when
  ``telemetry_relay`` is on.
* **Frame errors** (CRC, framing, length, type, range) latch ``Faults.RX_FRAME``. A Command whose
  seq is not newer than the last accepted one (serial-number arithmetic; reset by a Hello) is
  ignored and latches ``Faults.BAD_COMMAND``; it does not feed the watchdog. A feedback period
  missed entirely (the device loop preempted) is skipped and latches ``Faults.LOOP_OVERRUN``, as
  the firmware does.
* **E-stop latch** (PROTOCOL.md 6; IEC 60204-1 10.7.3, ISO 13850 4.1.3): set by ESTOP or by the
  hardware input opening (also when it is open at boot), with ``Faults.ESTOP_INPUT`` for the
  input. Releasing the input, Commands without ESTOP and a Hello never clear it. It survives an
  MCU restart (:attr:`FirmwareModel.eeprom_latch`, the firmware's EEPROM byte: the device carries
  it across ``reboot``, reset-on-open and a vanish with reboot; :meth:`FirmwareModel.boot` reads it).
* **Reset requests**: a RESET rising edge (an accepted Command with RESET whose previous accepted
  Command, since boot or the last compatible Hello, had RESET clear: a held RESET does nothing
  more) or a press of the reset button (:meth:`FirmwareModel.set_reset_button`, debounced
  ``kResetButtonDebounceMs`` as the firmware polls it). While latched, one clears the latch only
  if the input is released now and has been released continuously for ``kResetClosedMs``
  (fw_config.h), and (RESET) the same Command has ESTOP clear: ``Log(INFO, RESET, ResetSource)``;
  otherwise ``Log(WARNING, RESET_REFUSED, ResetRefusal)``. A RESET edge with ESTOP is always
  refused (WITH_ESTOP); a request while not latched does nothing. RESET never arms: a Command
  with RESET is not an arming edge and RESET | ENABLE counts as ENABLE held, so the motors move
  again only after a Command without ENABLE, then ENABLE. ``Status.ESTOP_INPUT`` is the input
  now, ``Status.RESET_READY`` latched with the input settled (as of the last :meth:`poll_inputs`).
* **Receive counters**: ``Feedback.rx_errors`` counts the frames the device's decoder rejected
  (:meth:`FirmwareModel.on_rx_errors`), ``rx_overruns`` the host bytes lost before it
  (:meth:`FirmwareModel.on_rx_overruns`, latching ``Faults.RX_OVERRUN``), both u16 since boot.
* **Encoders**: invalid quadrature transitions (both channels changing at once) counted since the
  last Feedback latch ``Faults.DRIVE_ENCODER`` / ``STEER_ENCODER``, detail = how many, at the
  Feedback. **Relay**: a telemetry frame that does not fit Serial1's ring is dropped and latches
  ``Faults.RELAY_OVERFLOW``, detail = frames dropped since boot (the caller keeps the ring).
* **Battery**: ``Status.LOW_BATTERY`` and ``Faults.UNDERVOLTAGE`` below the thresholds (the
  firmware's by default); undervoltage disarms and coasts even under BRAKE and blocks arming.
  Below 1 V the sense is taken as not wired (never an undervoltage), as on the firmware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from protocol import (
    PROTOCOL_VERSION,
    Capabilities,
    Command,
    CommandFlags,
    Config,
    ConfigAck,
    ConfigResult,
    Fault,
    FaultCode,
    Faults,
    Feedback,
    Hello,
    ImuFault,
    Log,
    LogCode,
    LogLevel,
    Ping,
    Pong,
    ResetRefusal,
    ResetSource,
    Status,
    TelemetryControl,
    TelemetryState,
)
from protocol.messages import DUTY_FULL_SCALE

from .device_config import DeviceConfig, FirmwareParams
from .fw_headers import (
    BATTERY_ABSENT_MV,
    F_CPU_HZ,
    FEEDBACK_PERIOD_US,
    PWM_HZ,
    RESET_BUTTON_DEBOUNCE_MS,
    RESET_BUTTON_FITTED,
    RESET_CLOSED_MS,
    WATCHDOG_MS,
)
from .imu_model import ImuReading

if TYPE_CHECKING:  # annotations only
    from sim.physics.plant_protocol import SilPlant

DUTY_FULL = DUTY_FULL_SCALE  # Command duty units: +-DUTY_FULL = +-100 % (duty.h's kDutyFull is the same)
BOOT_CONFIG = Config()  # the firmware's defaults at reset: the message table's defaults
BATTERY_ABSENT_V = BATTERY_ABSENT_MV * 1e-3  # below: the sense is not wired (fw_config.h)


@dataclass(frozen=True)
class Outputs:
    """What the H-bridges do: duty in [-1, 1] per channel; ``coast`` = bridge open (no current)."""

    drive_duty: float = 0.0
    steer_duty: float = 0.0
    coast: bool = True
    brake: bool = False


@dataclass(frozen=True)
class Sensors:
    """One reading of the MCU's inputs (taken by the caller from the plant)."""

    drive_count: int = 0
    steer_count: int = 0
    battery_mv: int = 0
    steer_sensor: int = 0xFFFF
    steer_at_stop: bool = False
    drive_errors: int = 0  # invalid quadrature transitions counted since reset (u16, wraps)
    steer_errors: int = 0
    imu: ImuReading | None = None  # the IMU's means since the last Feedback (None: no IMU fitted)


@dataclass
class FirmwareCounters:
    commands: int = 0
    ignored_commands: int = 0
    stale_commands: int = 0
    watchdog_trips: int = 0
    arms: int = 0
    configs: int = 0
    pings: int = 0
    hellos: int = 0
    relayed: int = 0
    feedbacks: int = 0
    feedback_overruns: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def clamp_config(cfg: Config) -> tuple[Config, ConfigResult]:
    """The Config the firmware would apply, and the result code."""
    if cfg.drive_cpr == 0 or cfg.steer_cpr == 0:
        return cfg, ConfigResult.REJECTED

    def clip(v: int, lims: tuple[int, int]) -> int:
        return min(max(v, lims[0]), lims[1])

    applied = Config(seq=cfg.seq, watchdog_ms=clip(cfg.watchdog_ms, WATCHDOG_MS),
                     feedback_period_us=clip(cfg.feedback_period_us, FEEDBACK_PERIOD_US),
                     pwm_hz=clip(cfg.pwm_hz, PWM_HZ), drive_cpr=cfg.drive_cpr, steer_cpr=cfg.steer_cpr,
                     telemetry_relay=cfg.telemetry_relay)
    return applied, (ConfigResult.OK if applied == cfg else ConfigResult.CLAMPED)


def pwm_ticks(duty_units: int, pwm_hz: int) -> tuple[int, int]:
    """The firmware's integer duty mapping (duty.cpp, bit for bit): ``(high ticks, period ticks)``.

    period = round(F_CPU / f) (= TOP + 1), scale = round(period 2^20 / 10000),
    ticks = min(period, (|d| scale + 2^19) >> 20).
    """
    period = (F_CPU_HZ + pwm_hz // 2) // pwm_hz
    scale = ((period << 20) + DUTY_FULL // 2) // DUTY_FULL
    mag = min(abs(duty_units), DUTY_FULL)
    return min(period, (mag * scale + (1 << 19)) >> 20), period


def pwm_quantise(duty_units: int, pwm_hz: int) -> float:
    """Command duty (1e-4) -> the duty the timer produces (``pwm_ticks``: high ticks / period)."""
    ticks, period = pwm_ticks(duty_units, pwm_hz)
    return math.copysign(ticks / period, duty_units)


@dataclass
class FirmwareModel:
    """The firmware's state machine. Times are seconds since boot on the device's clock."""

    params: FirmwareParams
    steer_sensor_fitted: bool = True
    imu_fitted: bool = False  # an IMU answered at boot (Capabilities.IMU)
    clock_scale: float = 1.0  # MCU clock rate / true rate (crystal error)
    config: Config = BOOT_CONFIG
    armed: bool = False
    estop: bool = False
    brake: bool = False
    host_seen: bool = False
    watchdog_tripped: bool = False
    faults: int = 0
    undervoltage: bool = False
    low_battery: bool = False
    last_cmd_seq: int = 0
    last_cmd_t: float = 0.0
    prev_enable: bool = False
    have_cmd_seq: bool = False
    estop_input: bool = False  # the hardware e-stop input (True = pressed / loop open)
    drive_units: int = 0
    steer_units: int = 0
    next_feedback_t: float = 0.0
    enc_errors_seen: tuple[int, int] = (0, 0)  # the encoders' error counts at the last feedback
    boot_t: float = 0.0  # device time of the last reset (micros() restarts there)
    tripped_t: float = -1.0  # device time of the last watchdog trip
    eeprom_latch: bool = False  # the e-stop latch's EEPROM byte: survives a restart (boot reads it)
    prev_reset: bool = False  # the previous accepted Command had RESET (edge detection)
    closed_since_t: float = 0.0  # the e-stop input was last released (or boot)
    input_settled: bool = False  # released for the reset settle time (as of the last poll_inputs)
    reset_button: bool = False  # the reset button's level (pressed), as last set
    button_pressed: bool = False  # its debounced state
    button_since_t: float = 0.0  # its level last changed
    rx_rejected: int = 0  # frames the decoder rejected since boot
    rx_overruns: int = 0  # host bytes lost before the decoder since boot
    counters: FirmwareCounters = field(default_factory=FirmwareCounters)

    # -- time -------------------------------------------------------------------------------------

    @classmethod
    def of(cls, cfg: DeviceConfig) -> FirmwareModel:
        """The firmware of a device config: its parameters, the sensors fitted, its crystal's error
        (one definition for the pty device and the in-process board)."""
        d = cfg.device
        return cls(d.firmware, steer_sensor_fitted=cfg.encoders.steer_sensor.present, imu_fitted=d.imu.fitted,
                   clock_scale=1.0 + d.plant.clock_ppm * 1e-6)

    def mcu_time_us(self, t: float) -> int:
        """``micros()``: 32-bit microseconds since boot."""
        return int((t - self.boot_t) * 1e6 * self.clock_scale) & 0xFFFFFFFF

    def _elapsed_us(self, since: float, t: float) -> int:
        """Microseconds on the MCU clock from ``since`` to ``t``, rounded (the firmware's integer
        differences of micros() readings; a float difference may fall a hair short)."""
        return round((t - since) * 1e6 * self.clock_scale)

    @property
    def feedback_period_s(self) -> float:
        return self.config.feedback_period_us * 1e-6 / self.clock_scale

    @property
    def watchdog_s(self) -> float:
        return self.config.watchdog_ms * 1e-3 / self.clock_scale

    def boot(self, t: float = 0.0, estop_input: bool | None = None) -> list:
        """Reset state; the messages sent at boot. ``estop_input`` sets the hardware input (None:
        as it is); pressed at boot, the e-stop starts latched."""
        self.boot_t = self.last_cmd_t = t
        self.enc_errors_seen = (0, 0)
        self.next_feedback_t = t + self.feedback_period_s
        self.estop = self.eeprom_latch  # the latch as it was before the restart
        self.closed_since_t = self.button_since_t = t  # a released input counts from boot on
        self.input_settled = False
        out: list[Any] = [Log(level=LogLevel.INFO, code=LogCode.BOOT, arg=0)]
        if self.params.boot_hello:
            out.insert(0, self.hello())
        if estop_input is not None:
            self.estop_input = estop_input
        if self.estop_input:  # the loop is open at boot: latched from the start
            self._set_latch(True)
            out += self._fault(FaultCode.ESTOP_INPUT, t)
        return out

    def hello(self) -> Hello:
        caps = (Capabilities.BATTERY_SENSE | Capabilities.TELEMETRY_RELAY | Capabilities.PING_PONG
                | Capabilities.ESTOP_INPUT | Capabilities.BRAKE)
        if RESET_BUTTON_FITTED:
            caps |= Capabilities.RESET_BUTTON
        if self.steer_sensor_fitted:
            caps |= Capabilities.STEER_SENSOR
        if self.imu_fitted:
            caps |= Capabilities.IMU
        p = self.params
        return Hello(protocol_version=PROTOCOL_VERSION, fw_major=p.fw_major, fw_minor=p.fw_minor,
                     fw_patch=p.fw_patch, build_id=p.build_id, capabilities=int(caps))

    # -- outputs and status ----------------------------------------------------------------------

    @property
    def outputs(self) -> Outputs:
        if self.estop or self.undervoltage:
            return Outputs(coast=True, brake=False)
        if self.brake:  # BRAKE shorts the motors while set, armed or not (duties ignored)
            return Outputs(coast=False, brake=True)
        if not self.armed:
            return Outputs(coast=True, brake=False)
        hz = self.config.pwm_hz
        return Outputs(pwm_quantise(self.drive_units, hz), pwm_quantise(self.steer_units, hz), coast=False)

    @property
    def status(self) -> int:
        s = Status(0)
        for on, bit in ((self.armed, Status.ARMED), (self.estop, Status.ESTOP),
                        (self.watchdog_tripped, Status.WATCHDOG_TRIPPED),
                        (self.outputs.brake, Status.BRAKE),
                        (self.config is not BOOT_CONFIG, Status.CONFIGURED),
                        (self.host_seen, Status.HOST_SEEN),
                        (bool(self.config.telemetry_relay), Status.TELEMETRY_RELAY),
                        (self.low_battery, Status.LOW_BATTERY),
                        (self.steer_sensor_fitted, Status.STEER_SENSOR),
                        (bool(self.faults), Status.FAULT),
                        (self.estop_input, Status.ESTOP_INPUT),
                        (self.estop and not self.estop_input and self.input_settled, Status.RESET_READY)):
            if on:
                s |= bit
        return int(s)

    def _fault(self, code: FaultCode, t: float, detail: int = 0) -> list:
        bit = 1 << int(code)
        if self.faults & bit:
            return []
        self.faults |= bit
        return [Fault(code=int(code), detail=detail & 0xFFFFFFFF, mcu_time_us=self.mcu_time_us(t))]

    def _disarm(self, t: float) -> list:
        if not self.armed:
            return []
        self.armed = False
        return [Log(level=LogLevel.INFO, code=LogCode.DISARMED, arg=self.status)]

    # -- inputs ----------------------------------------------------------------------------------

    def on_rx_errors(self, count: int, t: float) -> list:
        """``count`` frames were rejected by the decoder since the last call."""
        self.rx_rejected += max(0, count)
        return self._fault(FaultCode.RX_FRAME, t, count) if count > 0 else []

    def on_rx_overruns(self, count: int, t: float) -> list:
        """``count`` host bytes were lost before the decoder (the receive ring was full) since the
        last call: RX_OVERRUN, detail = how many (u16), as the firmware's poll."""
        self.rx_overruns += max(0, count)
        return self._fault(FaultCode.RX_OVERRUN, t, count & 0xFFFF) if count > 0 else []

    def on_message(self, msg: Any, t: float) -> list:
        """A valid decoded message at time ``t``; returns what to send to the host."""
        if isinstance(msg, Command):
            return self._command(msg, t)
        if isinstance(msg, Hello):
            return self._hello(msg, t)
        if isinstance(msg, Config):
            return self._config(msg, t)
        if isinstance(msg, Ping):
            self.counters.pings += 1
            return [Pong(host_time_us=msg.host_time_us, mcu_time_us=self.mcu_time_us(t))]
        return []  # telemetry is relayed by the caller (see relays); others are not for the MCU

    def relays(self, msg: Any) -> bool:
        """Whether this message goes out on Serial1 to the ESP32."""
        ok = isinstance(msg, (TelemetryState, TelemetryControl)) and bool(self.config.telemetry_relay)
        if ok:
            self.counters.relayed += 1
        return ok

    def relay_overflow(self, dropped: int, t: float) -> list:
        """A telemetry frame could not go out on Serial1 (``dropped`` so far): RELAY_OVERFLOW."""
        return self._fault(FaultCode.RELAY_OVERFLOW, t, dropped)

    def _hello(self, msg: Hello, t: float) -> list:
        self.counters.hellos += 1
        if msg.protocol_version != PROTOCOL_VERSION:
            self.host_seen = False
            return [*self._disarm(t), *self._fault(FaultCode.VERSION, t, msg.protocol_version), self.hello()]
        self.host_seen = True
        self.faults = 0
        self.prev_enable = False  # a new session: its first ENABLE is an arming edge
        self.prev_reset = False  # and its first RESET a reset edge
        self.have_cmd_seq = False  # and its command numbering starts afresh
        return [self.hello(), Log(level=LogLevel.INFO, code=LogCode.HELLO, arg=msg.protocol_version)]

    def _command(self, cmd: Command, t: float) -> list:
        if self.faults & Faults.VERSION:  # PROTOCOL.md 5: after an incompatible Hello, Commands are ignored
            self.counters.ignored_commands += 1
            return []
        if self.have_cmd_seq and ((cmd.seq - self.last_cmd_seq + 0x8000) & 0xFFFF) - 0x8000 <= 0:
            self.counters.stale_commands += 1  # only a newer seq counts (serial-number arithmetic)
            return self._fault(FaultCode.BAD_COMMAND, t, cmd.seq)
        self.counters.commands += 1
        self.have_cmd_seq = True
        self.last_cmd_seq = cmd.seq
        self.last_cmd_t = t
        flags = CommandFlags(cmd.flags)
        enable = bool(flags & CommandFlags.ENABLE)
        reset = bool(flags & CommandFlags.RESET)
        reset_edge = reset and not self.prev_reset  # consumed whether honoured or not
        self.prev_reset = reset
        out: list[Any] = []
        if flags & CommandFlags.ESTOP:
            out += self._latch(t)
            if reset_edge:
                out.append(Log(level=LogLevel.WARNING, code=LogCode.RESET_REFUSED,
                               arg=int(ResetRefusal.WITH_ESTOP)))
        else:
            if reset_edge and self.estop:
                out += self._reset_request(ResetSource.HOST, t)
            if not enable:
                out += self._disarm(t)
            elif not reset and not self.armed and not self.prev_enable:  # RESET is never an arming edge
                out += self._arm(t)
        self.prev_enable = enable and not (flags & CommandFlags.ESTOP)
        self.brake = bool(flags & CommandFlags.BRAKE)
        self.drive_units, self.steer_units = cmd.drive_duty, cmd.steer_duty
        return out

    def _arm(self, t: float) -> list:
        """An ENABLE rising edge: arm if nothing forbids it."""
        if self.estop or not self.host_seen or self.undervoltage or self.faults & Faults.VERSION:
            return []
        self.armed = True
        self.watchdog_tripped = False
        self.faults = 0
        self.counters.arms += 1
        return [Log(level=LogLevel.INFO, code=LogCode.ARMED, arg=0)]

    def _config(self, cfg: Config, t: float) -> list:
        self.counters.configs += 1
        if self.armed:
            return [self._ack(self.config, ConfigResult.BUSY, cfg.seq)]
        applied, result = clamp_config(cfg)
        if result == ConfigResult.REJECTED:
            return [*self._fault(FaultCode.CONFIG_REJECTED, t), self._ack(self.config, result, cfg.seq)]
        period_changed = applied.feedback_period_us != self.config.feedback_period_us
        self.config = applied
        if period_changed:
            self.next_feedback_t = t + self.feedback_period_s
        return [self._ack(applied, result, cfg.seq),
                Log(level=LogLevel.INFO, code=LogCode.CONFIG_APPLIED, arg=int(result))]

    def _ack(self, c: Config, result: ConfigResult, seq: int) -> ConfigAck:
        return ConfigAck(watchdog_ms=c.watchdog_ms, feedback_period_us=c.feedback_period_us, pwm_hz=c.pwm_hz,
                         drive_cpr=c.drive_cpr, steer_cpr=c.steer_cpr, telemetry_relay=c.telemetry_relay,
                         result=int(result))

    # -- time-driven work -------------------------------------------------------------------------

    def next_event(self) -> float:
        """The next time :meth:`tick` has work (feedback due or watchdog deadline)."""
        t = self.next_feedback_t
        if self.armed:
            t = min(t, self.last_cmd_t + self.watchdog_s)
        return t

    def check_watchdog(self, t: float) -> list:
        """Trip the command watchdog if it is due at ``t``."""
        if self.armed and t - self.last_cmd_t >= self.watchdog_s:
            self.watchdog_tripped = True
            self.tripped_t = t
            self.counters.watchdog_trips += 1
            self.prev_enable = True  # re-arming needs a Command without ENABLE first
            # detail: us on the MCU clock since the last accepted Command, as the firmware sends
            elapsed = round((t - self.last_cmd_t) * 1e6 * self.clock_scale) & 0xFFFFFFFF
            return [*self._disarm(t), *self._fault(FaultCode.WATCHDOG, t, elapsed)]
        return []

    def set_estop_input(self, pressed: bool, t: float) -> list:
        """The hardware e-stop input: pressing it latches the e-stop (outputs off at once); releasing
        it does not clear the latch (a reset request does, once it has stayed released for the
        reset settle time)."""
        out: list[Any] = []
        if pressed:
            if not self.estop_input:
                out = [*self._latch(t), *self._fault(FaultCode.ESTOP_INPUT, t)]
            self.input_settled = False
        elif self.estop_input:
            self.closed_since_t = t  # the settle time starts
        self.estop_input = pressed
        return out

    def set_reset_button(self, pressed: bool, t: float) -> list:
        """The reset push-button's level at ``t`` (as the firmware's poll sees it): a press counts
        once it has been held ``RESET_BUTTON_DEBOUNCE_MS`` (:meth:`poll_inputs`)."""
        if pressed != self.reset_button:
            self.reset_button = pressed
            self.button_since_t = t
        return []

    def poll_inputs(self, t: float) -> list:
        """The firmware's poll of its inputs at ``t``: the reset settle time, the button's debounce
        (a press is a reset request)."""
        out: list[Any] = []
        if not self.estop_input and self._elapsed_us(self.closed_since_t, t) >= RESET_CLOSED_MS * 1000:
            self.input_settled = True
        if (RESET_BUTTON_FITTED and self.reset_button != self.button_pressed
                and self._elapsed_us(self.button_since_t, t) >= RESET_BUTTON_DEBOUNCE_MS * 1000):
            self.button_pressed = self.reset_button
            if self.button_pressed and self.estop:
                out += self._reset_request(ResetSource.BUTTON, t)
        return out

    def input_deadline(self) -> float | None:
        """When :meth:`poll_inputs` next has work (the settle time or a debounce ends), or None."""
        times = []
        if not self.estop_input and not self.input_settled:
            times.append(self.closed_since_t + RESET_CLOSED_MS * 1e-3 / self.clock_scale)
        if RESET_BUTTON_FITTED and self.reset_button != self.button_pressed:
            times.append(self.button_since_t + RESET_BUTTON_DEBOUNCE_MS * 1e-3 / self.clock_scale)
        return min(times) if times else None

    def _reset_request(self, source: ResetSource, t: float) -> list:
        """A reset request while latched: cleared if the input is released and settled, else refused."""
        if self.estop_input:
            refusal: ResetRefusal | None = ResetRefusal.INPUT_OPEN
        elif not self.input_settled and self._elapsed_us(self.closed_since_t, t) < RESET_CLOSED_MS * 1000:
            refusal = ResetRefusal.NOT_SETTLED
        else:
            refusal = None
        if refusal is not None:
            return [Log(level=LogLevel.WARNING, code=LogCode.RESET_REFUSED, arg=int(refusal))]
        self._set_latch(False)
        return [Log(level=LogLevel.INFO, code=LogCode.RESET, arg=int(source))]

    def _latch(self, t: float) -> list:
        """Latch the e-stop: disarmed (its Log shows ESTOP, as the firmware's), outputs off, the
        EEPROM byte set."""
        self.estop = True
        out = self._disarm(t)
        self._set_latch(True)
        return out

    def _set_latch(self, latched: bool) -> None:
        self.estop = self.eeprom_latch = latched

    def battery(self, volts: float, t: float) -> list:
        """Battery thresholds: LOW_BATTERY status, UNDERVOLTAGE fault (disarmed, coasting even under
        BRAKE, no arming). Below ``BATTERY_ABSENT_V`` the sense is not wired: neither."""
        wired = volts >= BATTERY_ABSENT_V
        self.low_battery = wired and volts < self.params.low_battery_v
        under, was = wired and volts < self.params.undervoltage_v, self.undervoltage
        self.undervoltage = under
        if under and not was:  # the fault on the crossing, as the firmware
            return [*self._disarm(t), *self._fault(FaultCode.UNDERVOLTAGE, t, int(volts * 1000))]
        return []

    def _encoder_faults(self, s: Sensors, t: float) -> list:
        """DRIVE_ENCODER / STEER_ENCODER when an encoder counted invalid transitions since the last
        feedback; detail = how many (u16)."""
        out: list[Any] = []
        counts = (s.drive_errors & 0xFFFF, s.steer_errors & 0xFFFF)
        for code, count, seen in zip((FaultCode.DRIVE_ENCODER, FaultCode.STEER_ENCODER), counts,
                                     self.enc_errors_seen, strict=True):
            if count != seen:
                out += self._fault(code, t, (count - seen) & 0xFFFF)
        self.enc_errors_seen = counts
        return out

    def feedback_due(self, t: float) -> bool:
        return t >= self.next_feedback_t

    def time_driven(self, t: float) -> list:
        """The loop's time-driven work at ``t``: the inputs (e-stop, reset button), then the watchdog."""
        return self.poll_inputs(t) + self.check_watchdog(t)

    def sample(self, t: float, plant: SilPlant) -> list:
        """A Feedback sampled at ``t``: ``plant`` brought there under the outputs in force, then the
        battery and the sensors read (the SIL device's loop and the in-process port's alike)."""
        plant.advance(t, self.outputs)
        return self.battery(plant.battery_v, t) + self.feedback(t, plant.sensors())

    def feedback(self, t: float, s: Sensors) -> list:
        """The Feedback sampled at ``t`` (and a LOOP_OVERRUN fault if periods were skipped); advances
        the schedule."""
        period = self.feedback_period_s
        self.next_feedback_t += period
        scheduled, missed = self.next_feedback_t, 0
        if self.next_feedback_t <= t:  # fell behind by a whole period: skip, count, keep the grid
            missed = int((t - self.next_feedback_t) // period) + 1
            self.next_feedback_t += missed * period
            self.counters.feedback_overruns += missed
        out = self._fault(FaultCode.LOOP_OVERRUN, t, missed) if self.next_feedback_t != scheduled else []
        out += self._encoder_faults(s, t)
        imu = s.imu if s.imu is not None and self.imu_fitted else ImuReading()
        if imu.saturated:  # reported, never disarms (imu.h)
            out += self._fault(FaultCode.IMU, t, ImuFault.SATURATED)
        self.counters.feedbacks += 1
        fb = Feedback(mcu_time_us=self.mcu_time_us(t), drive_count=s.drive_count, steer_count=s.steer_count,
                      last_cmd_seq=self.last_cmd_seq, battery_mv=max(0, min(0xFFFF, s.battery_mv)),
                      steer_sensor=s.steer_sensor, status=self.status, faults=self.faults & 0xFFFF,
                      rx_errors=self.rx_rejected & 0xFFFF, rx_overruns=self.rx_overruns & 0xFFFF,
                      gyro_z=imu.gyro_z, accel_x=imu.accel_x, accel_y=imu.accel_y, imu_samples=imu.samples)
        return [*out, fb]
