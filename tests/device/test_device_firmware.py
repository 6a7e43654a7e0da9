"""The emulated firmware's state machine (PROTOCOL.md section 5-6 semantics), without a pty."""

from __future__ import annotations

import pytest

from protocol import (
    PROTOCOL_VERSION,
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
    Log,
    LogCode,
    LogLevel,
    Ping,
    Pong,
    ResetRefusal,
    ResetSource,
    Status,
    TelemetryState,
)
from sim.device.device_config import FirmwareParams
from sim.device.firmware_model import FirmwareModel, Sensors, clamp_config, pwm_quantise
from sim.device.fw_headers import RESET_BUTTON_DEBOUNCE_MS, RESET_CLOSED_MS

pytestmark = pytest.mark.unit

EN = int(CommandFlags.ENABLE)


def fresh(t: float = 0.0) -> FirmwareModel:
    fw = FirmwareModel(FirmwareParams())
    fw.boot(t)
    return fw


def of(msgs: list, cls: type) -> list:
    return [m for m in msgs if isinstance(m, cls)]


def armed_fw() -> FirmwareModel:
    fw = fresh()
    fw.on_message(Hello(), 0.0)
    fw.on_message(Command(seq=1, flags=0), 0.01)
    fw.on_message(Command(seq=2, flags=EN), 0.02)
    assert fw.armed
    return fw


def test_boot_sends_hello_and_streams_feedback_disarmed():
    fw = FirmwareModel(FirmwareParams())
    out = fw.boot(0.0)
    assert of(out, Hello) and of(out, Hello)[0].protocol_version == PROTOCOL_VERSION
    assert not fw.armed and fw.outputs.coast
    assert fw.next_event() == pytest.approx(0.01)  # the default 10 ms period
    fb = of(fw.feedback(0.01, Sensors()), Feedback)[0]
    assert not fb.status & Status.ARMED and not fb.status & Status.HOST_SEEN


def test_no_arming_before_a_compatible_hello():
    fw = fresh()
    fw.on_message(Command(seq=1, flags=EN, drive_duty=5000), 0.01)
    assert not fw.armed and fw.outputs.coast
    out = fw.on_message(Hello(), 0.02)
    assert of(out, Hello) and fw.host_seen
    fw.on_message(Command(seq=2, flags=EN, drive_duty=5000), 0.03)  # first ENABLE after a Hello arms
    assert fw.armed and fw.outputs.drive_duty == pytest.approx(0.5)


def test_incompatible_hello_latches_version_and_ignores_commands():
    fw = fresh()
    out = fw.on_message(Hello(protocol_version=PROTOCOL_VERSION + 1), 0.01)
    assert of(out, Hello), "the device still answers"
    assert fw.faults & Faults.VERSION and of(out, Fault)[0].code == FaultCode.VERSION
    fw.on_message(Command(seq=7, flags=EN), 0.02)
    assert not fw.armed and fw.last_cmd_seq == 0 and fw.counters.ignored_commands == 1


def test_command_sequence_is_echoed_and_duties_quantised_to_pwm():
    fw = armed_fw()
    fw.on_message(Command(seq=321, flags=EN, drive_duty=1234, steer_duty=-10000), 0.03)
    fb = of(fw.feedback(0.04, Sensors()), Feedback)[0]
    assert fb.last_cmd_seq == 321 and fb.status & Status.ARMED
    top = 16_000_000 // fw.config.pwm_hz
    assert fw.outputs.drive_duty == pytest.approx(round(0.1234 * top) / top)
    assert fw.outputs.steer_duty == -1.0


def test_watchdog_trips_at_timeout_and_rearming_needs_a_rising_edge():
    fw = armed_fw()
    t_last = 0.02
    assert fw.check_watchdog(t_last + 0.099) == []
    assert fw.next_event() == pytest.approx(min(fw.next_feedback_t, t_last + 0.1))
    out = fw.check_watchdog(t_last + 0.1)
    assert not fw.armed and fw.outputs.coast and fw.watchdog_tripped
    fault = of(out, Fault)[0]
    assert fault.code == FaultCode.WATCHDOG and abs(fault.detail - 100_000) <= 1  # us since the last Command
    assert fw.check_watchdog(t_last + 0.2) == [], "one Fault per trip"
    fw.on_message(Command(seq=3, flags=EN, drive_duty=3000), 0.3)  # link back: must not restart by itself
    assert not fw.armed
    fw.on_message(Command(seq=4, flags=0), 0.31)
    fw.on_message(Command(seq=5, flags=EN, drive_duty=3000), 0.32)
    assert fw.armed and not fw.watchdog_tripped and fw.faults == 0


def test_watchdog_keeps_brake_when_the_command_in_force_asked_it():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN | int(CommandFlags.BRAKE)), 0.03)
    fw.check_watchdog(0.2)
    assert not fw.armed and fw.outputs.brake and not fw.outputs.coast
    assert fw.status & Status.BRAKE and fw.status & Status.WATCHDOG_TRIPPED
    fw.on_message(Command(seq=4, flags=0), 0.21)  # a Command without BRAKE releases it
    assert fw.outputs.coast and not fw.outputs.brake


def test_watchdog_fault_detail_is_the_mcu_time_since_the_last_command():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN, drive_duty=2000), 0.5)
    fault = of(fw.check_watchdog(0.6037), Fault)[0]  # checked 3.7 ms late (a preempted loop)
    assert fault.code == FaultCode.WATCHDOG and abs(fault.detail - 103_700) <= 1
    assert fw.outputs.coast  # no BRAKE in force: coast


def test_brake_works_disarmed_and_estop_overrides_it():
    fw = fresh()
    fw.on_message(Hello(protocol_version=PROTOCOL_VERSION), 0.01)
    fw.on_message(Command(seq=1, flags=int(CommandFlags.BRAKE), drive_duty=3000), 0.02)  # the host's stop
    assert not fw.armed and fw.outputs.brake and not fw.outputs.coast and fw.status & Status.BRAKE
    fw.on_message(Command(seq=2, flags=int(CommandFlags.BRAKE | CommandFlags.ESTOP)), 0.03)
    assert fw.outputs.coast and not fw.outputs.brake and not fw.status & Status.BRAKE


RESET = int(CommandFlags.RESET)


def test_estop_latches_until_a_reset_then_an_enable_edge():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN | int(CommandFlags.ESTOP), drive_duty=9000), 0.03)
    assert fw.estop and not fw.armed and fw.outputs.coast
    fw.on_message(Command(seq=4, flags=EN, drive_duty=9000), 0.04)
    assert fw.estop and not fw.armed, "ENABLE alone does not clear an e-stop"
    fw.on_message(Command(seq=5, flags=0), 0.05)
    fw.on_message(Command(seq=6, flags=EN), 0.06)
    assert fw.estop and not fw.armed, "PROTOCOL.md 6: a Command without ESTOP does not clear it"
    fw.on_message(Command(seq=7, flags=RESET | int(CommandFlags.ESTOP)), 0.17)
    assert fw.estop, "RESET with ESTOP set is refused"
    fw.on_message(Command(seq=8, flags=0), 0.18)
    fw.on_message(Command(seq=9, flags=RESET), 0.19)
    assert not fw.estop and not fw.armed and fw.outputs.coast, "RESET clears, never arms"
    fw.on_message(Command(seq=10, flags=EN, drive_duty=4000), 0.20)
    assert fw.armed and fw.outputs.drive_duty == pytest.approx(0.4)


def test_reset_is_never_an_arming_edge():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=int(CommandFlags.ESTOP)), 0.03)
    fw.on_message(Command(seq=4, flags=RESET | EN, drive_duty=4000), 0.14)
    assert not fw.estop and not fw.armed and fw.outputs.coast
    fw.on_message(Command(seq=5, flags=EN, drive_duty=4000), 0.15)
    assert not fw.armed, "RESET | ENABLE counts as ENABLE held: no edge"
    fw.on_message(Command(seq=6, flags=0), 0.16)
    fw.on_message(Command(seq=7, flags=EN, drive_duty=4000), 0.17)
    assert fw.armed


def test_hello_does_not_clear_the_estop():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=int(CommandFlags.ESTOP)), 0.03)
    fw.on_message(Hello(), 0.04)
    fw.on_message(Command(seq=0, flags=0), 0.05)
    fw.on_message(Command(seq=1, flags=EN), 0.06)
    assert fw.estop and not fw.armed and fw.faults == 0


def test_estop_input_pressed_at_boot_is_latched():
    fw = FirmwareModel(FirmwareParams())
    out = fw.boot(0.0, estop_input=True)
    assert fw.estop and of(out, Fault)[0].code == FaultCode.ESTOP_INPUT
    fw.set_estop_input(False, 0.01)
    assert fw.estop, "releasing it is not a reset"


def test_enable_clear_disarms_and_coasts():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=0, drive_duty=8000), 0.03)
    assert not fw.armed and fw.outputs.coast


def test_config_busy_while_armed_clamped_and_rejected():
    fw = armed_fw()
    ack = of(fw.on_message(Config(seq=9, feedback_period_us=1000), 0.03), ConfigAck)[0]
    assert ack.result == ConfigResult.BUSY and ack.feedback_period_us == 10000
    fw.on_message(Command(seq=3, flags=0), 0.04)
    ack = of(fw.on_message(Config(watchdog_ms=1, feedback_period_us=1000), 0.05), ConfigAck)[0]
    assert ack.result == ConfigResult.CLAMPED and ack.watchdog_ms == 5 and ack.feedback_period_us == 1000
    assert fw.feedback_period_s == pytest.approx(1e-3)
    ack = of(fw.on_message(Config(drive_cpr=0), 0.06), ConfigAck)[0]
    assert ack.result == ConfigResult.REJECTED and ack.feedback_period_us == 1000
    assert fw.faults & Faults.CONFIG_REJECTED


def test_clamp_config_ok_when_inside_limits():
    applied, result = clamp_config(Config(watchdog_ms=50, feedback_period_us=2000, pwm_hz=20000))
    assert result == ConfigResult.OK and applied.watchdog_ms == 50


def test_feedback_schedule_is_absolute_no_drift():
    fw = fresh()
    period = fw.feedback_period_s
    t = 0.0
    for _ in range(1000):
        t = fw.next_feedback_t + 0.0004  # every wake-up 0.4 ms late
        fw.feedback(t, Sensors())
    assert fw.next_feedback_t == pytest.approx(1001 * period, abs=1e-9)
    assert fw.counters.feedback_overruns == 0
    fw.feedback(fw.next_feedback_t + 3.5 * period, Sensors())  # a long stall: skipped periods counted
    assert fw.counters.feedback_overruns == 3


def test_ping_pong_and_mcu_clock():
    fw = fresh()
    pong = of(fw.on_message(Ping(host_time_us=0xDEADBEEF), 1.5), Pong)[0]
    assert pong.host_time_us == 0xDEADBEEF and pong.mcu_time_us == 1_500_000
    assert fw.mcu_time_us(4295.0) == int(4295.0e6) & 0xFFFFFFFF  # wraps like micros()


def test_telemetry_relay_follows_config():
    fw = fresh()
    assert fw.relays(TelemetryState(sample=1))
    fw.on_message(Config(telemetry_relay=0), 0.01)
    assert not fw.relays(TelemetryState(sample=2))
    assert not fw.relays(Command())


def test_rx_errors_latch_rx_frame_and_hello_clears():
    fw = fresh()
    out = fw.on_rx_errors(3, 0.1)
    assert of(out, Fault)[0].code == FaultCode.RX_FRAME and fw.faults & Faults.RX_FRAME
    assert fw.on_rx_errors(1, 0.2) == []
    fw.on_message(Hello(), 0.3)
    assert fw.faults == 0


def test_undervoltage_turns_outputs_off():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN, drive_duty=5000), 0.03)
    fw.battery(9.0, 0.04)
    assert fw.outputs.coast and fw.faults & Faults.UNDERVOLTAGE
    fw.battery(11.5, 0.05)
    fw.on_message(Command(seq=4, flags=0), 0.06)
    fw.on_message(Command(seq=5, flags=EN), 0.07)
    assert fw.armed


def test_undervoltage_coasts_even_under_brake_and_the_brake_returns_after():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN | int(CommandFlags.BRAKE)), 0.03)
    assert fw.outputs.brake
    out = fw.battery(9.0, 0.04)
    assert fw.outputs.coast and not fw.outputs.brake and not fw.armed and not fw.status & Status.BRAKE
    assert of(out, Fault)[0].code == FaultCode.UNDERVOLTAGE
    assert fw.battery(8.5, 0.05) == [], "one Fault on the crossing"
    fw.battery(12.0, 0.06)
    assert fw.outputs.brake and not fw.armed


def test_battery_sense_not_wired_is_never_an_undervoltage():
    fw = armed_fw()
    fw.battery(0.0, 0.03)
    assert fw.armed and not fw.undervoltage and not fw.low_battery


@pytest.mark.parametrize("units, hz", [(0, 20000), (1, 20000), (9999, 1000), (-5000, 40000), (10000, 16000)])
def test_pwm_quantise_is_within_one_timer_step(units, hz):
    top = 16_000_000 // hz
    assert abs(pwm_quantise(units, hz) - units / 10000) <= 0.5 / top + 1e-12


def test_only_a_newer_command_seq_counts():
    fw = armed_fw()  # last seq 2
    fw.on_message(Command(seq=10, flags=EN, drive_duty=2000), 0.03)
    out = fw.on_message(Command(seq=9, flags=EN, drive_duty=9000), 0.04)  # late duplicate / reordered
    assert of(out, Fault)[0].code == FaultCode.BAD_COMMAND and fw.faults & Faults.BAD_COMMAND
    assert fw.last_cmd_seq == 10 and fw.drive_units == 2000 and fw.last_cmd_t == 0.03
    fw.on_message(Command(seq=(10 + 30000) & 0xFFFF, flags=EN), 0.05)  # forward jump: accepted
    assert fw.last_cmd_seq == 30010
    fw.on_message(Hello(), 0.06)  # a new session numbers afresh
    fw.on_message(Command(seq=0, flags=0), 0.07)
    assert fw.last_cmd_seq == 0


def test_wrapping_command_seq_is_newer():
    fw = armed_fw()
    for i, seq in enumerate((30000, 60000, 0xFFFF)):
        fw.on_message(Command(seq=seq, flags=EN), 0.03 + 0.001 * i)
    assert fw.last_cmd_seq == 0xFFFF
    fw.on_message(Command(seq=0, flags=EN, drive_duty=100), 0.04)
    assert fw.last_cmd_seq == 0 and fw.drive_units == 100


def test_skipped_feedback_period_latches_loop_overrun():
    fw = fresh()
    out = fw.feedback(fw.next_feedback_t + 2.5 * fw.feedback_period_s, Sensors())
    fault = of(out, Fault)[0]
    assert fault.code == FaultCode.LOOP_OVERRUN and fault.detail == 2
    assert of(out, Feedback)[0].faults & Faults.LOOP_OVERRUN


def test_hardware_estop_input_latches_until_a_reset_with_the_input_released():
    fw = armed_fw()
    out = fw.set_estop_input(True, 0.03)
    assert fw.estop and not fw.armed and of(out, Fault)[0].code == FaultCode.ESTOP_INPUT
    fw.on_message(Command(seq=3, flags=RESET), 0.04)
    assert fw.estop, "a RESET cannot clear a pressed e-stop input"
    fw.set_estop_input(False, 0.05)
    fw.on_message(Command(seq=4, flags=0), 0.06)
    fw.on_message(Command(seq=5, flags=EN), 0.07)
    assert fw.estop and not fw.armed, "releasing the input is not a reset"
    fw.on_message(Command(seq=6, flags=0), 0.15)
    fw.on_message(Command(seq=7, flags=RESET), 0.16)
    fw.on_message(Command(seq=8, flags=EN), 0.17)
    assert not fw.estop and fw.armed


def test_released_estop_never_drives_for_5_s_of_arming_attempts_without_a_reset():
    """On a simulated clock: 5 s of a host trying to arm at 100 Hz (ENABLE edges, the watchdog fed,
    feedback streaming) after the loop was opened and closed again: never armed, never driving."""
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN, drive_duty=6000), 0.03)
    fw.set_estop_input(True, 0.035)
    fw.set_estop_input(False, 0.04)
    seq, t = 4, 0.04
    while t < 5.04:
        t += 0.005
        fw.on_message(Command(seq=seq, flags=EN if seq % 2 else 0, drive_duty=6000), t)
        seq += 1
        fw.check_watchdog(t)
        if fw.feedback_due(t):
            assert fw.feedback(t, Sensors())[-1].status & Status.ESTOP
        assert not fw.armed and fw.outputs.coast and fw.outputs.drive_duty == 0.0, t
    assert fw.counters.arms == 1 and fw.counters.commands > 900
    fw.on_message(Command(seq=seq, flags=0), t + 0.005)
    fw.on_message(Command(seq=seq + 1, flags=RESET), t + 0.01)
    fw.on_message(Command(seq=seq + 2, flags=EN, drive_duty=6000), t + 0.02)
    assert fw.armed and fw.outputs.drive_duty == pytest.approx(0.6)


def test_brake_status_follows_the_applied_brake():
    fw = armed_fw()
    fw.on_message(Command(seq=3, flags=EN | int(CommandFlags.BRAKE), drive_duty=5000), 0.03)
    assert fw.outputs.brake and fw.status & Status.BRAKE
    fw.on_message(Command(seq=4, flags=EN | int(CommandFlags.ESTOP)), 0.04)
    assert not fw.outputs.brake and not fw.status & Status.BRAKE and fw.outputs.coast


# -- e-stop reset (PROTOCOL.md 6): edges, the settle time, the button, the EEPROM latch ------------

SETTLE_S = RESET_CLOSED_MS * 1e-3
DEBOUNCE_S = RESET_BUTTON_DEBOUNCE_MS * 1e-3


def resets(msgs: list) -> list[tuple[int, int, int]]:
    """(level, code, arg) of the reset Logs."""
    codes = (LogCode.RESET, LogCode.RESET_REFUSED)
    return [(m.level, m.code, m.arg) for m in of(msgs, Log) if m.code in codes]


HONOURED = [(LogLevel.INFO, LogCode.RESET, ResetSource.HOST)]


def refused(why: ResetRefusal) -> list:
    return [(LogLevel.WARNING, LogCode.RESET_REFUSED, why)]


def latched_after_closing(t_close: float) -> FirmwareModel:
    """Latched by the input, opened at 0.2 s and closed at ``t_close`` (polled every ms up to it)."""
    fw = fresh()
    fw.poll_inputs(0.2)
    fw.set_estop_input(True, 0.2)
    fw.set_estop_input(False, t_close)
    fw.poll_inputs(t_close)
    return fw


@pytest.mark.parametrize("after_ms", [0, 5, 10, 20, 50, 99, 100, 101, 250])
def test_reset_edge_needs_the_input_closed_for_the_settle_time(after_ms):
    fw = latched_after_closing(0.3)
    t = 0.3 + after_ms * 1e-3
    fw.poll_inputs(t)
    assert bool(fw.status & Status.RESET_READY) == (after_ms >= RESET_CLOSED_MS)
    fw.on_message(Command(seq=1, flags=0), t)
    out = fw.on_message(Command(seq=2, flags=RESET), t)
    if after_ms < RESET_CLOSED_MS:
        assert fw.estop and resets(out) == refused(ResetRefusal.NOT_SETTLED)
    else:
        assert not fw.estop and resets(out) == HONOURED and not fw.status & Status.RESET_READY


def test_reset_only_on_a_rising_edge_held_reset_does_nothing():
    fw = latched_after_closing(0.3)
    out = fw.on_message(Command(seq=1, flags=RESET), 0.35)  # an edge (the first Command): too early
    assert resets(out) == refused(ResetRefusal.NOT_SETTLED)
    for i, t in enumerate((0.5, 0.6, 1.0)):  # held across the settle time: nothing, not even a log
        fw.poll_inputs(t)
        assert not resets(fw.on_message(Command(seq=2 + i, flags=RESET), t)) and fw.estop
    fw.on_message(Command(seq=10, flags=0), 1.1)
    assert resets(fw.on_message(Command(seq=11, flags=RESET), 1.2)) == HONOURED and not fw.estop
    out = fw.on_message(Command(seq=12, flags=0), 1.3) + fw.on_message(Command(seq=13, flags=RESET), 1.4)
    assert not resets(out), "a RESET edge while not latched does nothing"


def test_reset_refused_with_estop_or_the_input_open():
    fw = fresh()
    fw.on_message(Command(seq=1, flags=int(CommandFlags.ESTOP)), 0.2)
    out = fw.on_message(Command(seq=2, flags=RESET | int(CommandFlags.ESTOP)), 0.3)
    assert fw.estop and resets(out) == refused(ResetRefusal.WITH_ESTOP)
    fw.set_estop_input(True, 0.4)
    fw.on_message(Command(seq=3, flags=0), 0.5)
    assert resets(fw.on_message(Command(seq=4, flags=RESET), 0.5)) == refused(ResetRefusal.INPUT_OPEN)
    assert fw.status & Status.ESTOP_INPUT and not fw.status & Status.RESET_READY


def test_a_reset_within_the_settle_time_of_boot_is_refused():
    fw = fresh()
    fw.on_message(Command(seq=1, flags=int(CommandFlags.ESTOP)), 0.01)
    fw.on_message(Command(seq=2, flags=0), 0.05)
    assert resets(fw.on_message(Command(seq=3, flags=RESET), 0.09)) == refused(ResetRefusal.NOT_SETTLED)


def test_reset_button_debounced_one_request_per_press():
    fw = latched_after_closing(0.3)
    fw.set_reset_button(True, 0.5)  # a 19 ms press: nothing
    assert not fw.poll_inputs(0.5 + DEBOUNCE_S - 0.001)
    fw.set_reset_button(False, 0.519)
    assert not fw.poll_inputs(0.6) and fw.estop
    fw.set_reset_button(True, 0.7)
    assert fw.input_deadline() == pytest.approx(0.7 + DEBOUNCE_S)
    out = fw.poll_inputs(0.7 + DEBOUNCE_S)
    assert not fw.estop and resets(out) == [(LogLevel.INFO, LogCode.RESET, ResetSource.BUTTON)]
    assert not fw.armed
    fw.on_message(Command(seq=1, flags=int(CommandFlags.ESTOP)), 0.8)  # latched again, button held
    assert not fw.poll_inputs(1.5) and fw.estop, "a held button is one press"
    fw.set_reset_button(False, 1.6)
    fw.poll_inputs(1.7)
    fw.set_estop_input(True, 1.8)
    fw.set_reset_button(True, 1.9)
    assert resets(fw.poll_inputs(2.0)) == refused(ResetRefusal.INPUT_OPEN)
    fw.set_reset_button(False, 2.1)
    fw.set_estop_input(False, 2.2)
    fw.poll_inputs(2.2)
    fw.set_reset_button(True, 2.23)
    assert resets(fw.poll_inputs(2.26)) == refused(ResetRefusal.NOT_SETTLED)


def test_estop_latch_survives_a_restart_in_the_eeprom_byte():
    fw = fresh()
    assert not fw.eeprom_latch and not fw.estop  # freshly flashed: erased, clear
    fw.on_message(Command(seq=1, flags=int(CommandFlags.ESTOP)), 0.2)
    assert fw.eeprom_latch
    again = FirmwareModel(FirmwareParams(), eeprom_latch=fw.eeprom_latch)
    again.boot(5.0)
    assert again.estop and again.status & Status.ESTOP
    again.poll_inputs(5.2)
    again.on_message(Command(seq=1, flags=RESET), 5.2)
    assert not again.estop and not again.eeprom_latch


def test_feedback_carries_the_rx_counters():
    fw = fresh()
    fw.on_rx_errors(3, 0.01)
    fw.on_rx_errors(2, 0.02)
    out = fw.on_rx_overruns(0xFFFF, 0.03) + fw.on_rx_overruns(3, 0.04)
    assert [f.code for f in of(out, Fault)] == [FaultCode.RX_OVERRUN]  # latched: one Fault
    fb = of(fw.feedback(0.05, Sensors()), Feedback)[0]
    assert fb.rx_errors == 5 and fb.rx_overruns == 2  # u16, wrapped
