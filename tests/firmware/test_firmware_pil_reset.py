"""Processor in the loop, the e-stop's reset and the host UART under a flood (PROTOCOL.md 6): the real
firmware ELF on simavr. A RESET edge is refused until the loop has been closed kResetClosedMs; the
reset button (debounced); the latch across an MCU reset (EEPROM); garbage offered into UART0 at
20-200 kB/s: the e-stop input still cuts the bridges within 20 ms, the command watchdog still stops
them within its time, and Feedback's rx counters show the flood."""

from __future__ import annotations

import time

import pytest
import serial
from firmware_link import Link

import protocol as P
from sim.device.device_config import RX_BUDGET_BYTES_PER_MS, DeviceConfig
from sim.device.fw_headers import RESET_BUTTON_DEBOUNCE_MS, RESET_CLOSED_MS
from sim.device.pil_board import F_CPU_HZ, HOST_BAUD, FirmwareHarness, FirmwarePlantProcess

pytestmark = [pytest.mark.pil, pytest.mark.timeout(60)]

ENABLE, RESET, ESTOP = P.CommandFlags.ENABLE, P.CommandFlags.RESET, P.CommandFlags.ESTOP


def us_of(cycle: int) -> float:
    return cycle * 1e6 / F_CPU_HZ


def reset_log(link: Link, timeout_s: float = 2.0) -> P.Log:
    codes = (P.LogCode.RESET, P.LogCode.RESET_REFUSED)
    return link.wait_for(lambda m: isinstance(m, P.Log) and m.code in codes, timeout_s, "a reset Log")


def reset_edge(h: FirmwareHarness, link: Link) -> tuple[P.Log, float]:
    """A Command without RESET, then one with it; the Log it got and when (MCU us) the firmware took
    the RESET Command's last byte."""
    link.command(0, 0, 0)
    link.command(0, 0, RESET)
    log = reset_log(link)
    return log, us_of(int(h.ctl("rx")[0]))


def en_fall_us(h: FirmwareHarness) -> tuple[float, float]:
    f0, _, f1, _ = (int(w) for w in h.ctl("en"))
    return us_of(f0), us_of(f1)


def test_reset_edge_refused_until_the_loop_was_closed_100_ms(mcu):
    h, link = mcu
    link.handshake(P.Config(watchdog_ms=2000))
    figures = []
    for aim_ms in (0, 5, 10, 20, 50, 130):
        h.estop_input(True)
        h.run_us(2000)
        closed = us_of(h.estop_input(False))
        time.sleep(aim_ms * 1e-3)  # the point: the RESET aimed this long after the loop closed
        log, took = reset_edge(h, link)
        after_ms = (took - closed) * 1e-3
        figures.append(f"{after_ms:.1f} ms: {P.LogCode(log.code).name}")
        if after_ms < RESET_CLOSED_MS - 1:
            assert log.code == P.LogCode.RESET_REFUSED and log.arg == P.ResetRefusal.NOT_SETTLED, figures
            assert link.feedback().status & P.Status.ESTOP
        elif after_ms > RESET_CLOSED_MS + 1:
            assert log.code == P.LogCode.RESET and log.arg == P.ResetSource.HOST, figures
            fb = link.feedback()
            assert not fb.status & (P.Status.ESTOP | P.Status.ARMED), P.Status(fb.status)
    print("PIL RESET edge after the loop closed: " + ", ".join(figures))
    assert figures[-1].endswith(": RESET"), figures


def test_reset_button_debounced_and_announced(mcu):
    h, link = mcu
    hello = link.handshake(P.Config(watchdog_ms=2000))
    assert hello.capabilities & P.Capabilities.RESET_BUTTON
    link.acked(link.command(0, 0, ESTOP))
    h.run_us(RESET_CLOSED_MS * 1000 + 10_000)
    assert link.feedback().status & P.Status.RESET_READY
    h.press_reset_button((RESET_BUTTON_DEBOUNCE_MS - 8) * 1e-3)  # shorter than the debounce time
    h.run_us(60_000)
    assert link.feedback().status & P.Status.ESTOP
    pressed = us_of(h.press_reset_button(0.05))
    log = reset_log(link)
    assert log.code == P.LogCode.RESET and log.arg == P.ResetSource.BUTTON
    fb = link.feedback()
    assert not fb.status & (P.Status.ESTOP | P.Status.ARMED | P.Status.RESET_READY), P.Status(fb.status)
    print(f"PIL reset button: cleared {(fb.mcu_time_us - pressed) / 1000:.1f} ms after the press "
          f"(debounce {RESET_BUTTON_DEBOUNCE_MS} ms, plus up to one feedback period)")


def test_estop_latch_survives_an_mcu_reset(mcu):
    h, link = mcu
    link.handshake()
    link.acked(link.command(0, 0, ESTOP))
    for _ in range(2):  # a DTR pulse or a power cycle: the firmware boots latched
        h.reset_mcu()
        boot = link.wait_for(lambda m: isinstance(m, P.Log) and m.code == P.LogCode.BOOT, 3.0, "the boot Log")
        assert boot.level == P.LogLevel.INFO
        link.encoder = P.Encoder()
        link.handshake()
        assert link.feedback().status & P.Status.ESTOP
    link.command(0, 0, RESET)  # within the settle time of the boot: refused
    assert reset_log(link).arg == P.ResetRefusal.NOT_SETTLED
    h.run_us(RESET_CLOSED_MS * 1000)
    log, _ = reset_edge(h, link)
    assert log.code == P.LogCode.RESET
    h.reset_mcu()
    link.wait_for(lambda m: isinstance(m, P.Log) and m.code == P.LogCode.BOOT, 3.0, "the boot Log")
    link.encoder = P.Encoder()
    link.handshake()
    assert not link.feedback().status & P.Status.ESTOP, "a reset latch is not restored"
    assert h.resets() == 3


@pytest.mark.parametrize("kbps", [20, 50, 100, 200])
def test_estop_and_watchdog_hold_under_a_garbage_flood(mcu, kbps):
    h, link = mcu
    link.handshake(P.Config(watchdog_ms=2000))
    link.arm(5000, 5000)
    before = link.feedback()
    h.flood(kbps * 1000)
    h.run_us(10_000)
    fb_a = link.feedback(3.0)  # the ring's losses so far, and the interrupt's intake right after
    isr_a, t_a = int(h.ctl("rx")[2]), h.time_us()
    for _ in range(20):  # a host driving through the flood (its Commands delayed or garbled)
        link.command(5000, 5000, ENABLE)
        time.sleep(0.005)  # paces the stream
    enabled = [h.measure(500).enable]
    fb_b = link.feedback(3.0)
    isr_b, t_b = int(h.ctl("rx")[2]), h.time_us()
    opened = us_of(h.estop_input(True))
    h.run_us(25_000)
    fall = en_fall_us(h)
    estop_ms = [(f - opened) / 1000 for f in fall]
    fb = link.feedback(3.0)
    # the watchdog: disarmed and re-armed through the flood would take the host's Commands; instead,
    # a new session with a 100 ms watchdog armed before the flood, then silence under it
    h.flood(0)
    h.estop_input(False)
    h.run_us(RESET_CLOSED_MS * 1000 + 5000)
    link.handshake(P.Config(watchdog_ms=100))
    assert reset_edge(h, link)[0].code == P.LogCode.RESET
    link.arm(5000, 5000)
    h.flood(kbps * 1000)
    trip = link.wait_for(lambda m: isinstance(m, P.Fault) and m.code == P.FaultCode.WATCHDOG, 5.0,
                         "the watchdog's Fault")
    h.run_us(2000)
    watchdog_fall = en_fall_us(h)
    after = link.feedback(3.0)
    h.flood(0)
    offered, taken, _, _ = h.flood_state()
    # the loop's intake between two Feedback: what the UART's interrupt took less what found the ring full
    lost = (fb_b.rx_overruns - fb_a.rx_overruns) & 0xFFFF
    intake = ((isr_b - isr_a) - lost) / ((t_b - t_a) / 1000)
    print(f"PIL flood {kbps} kB/s: the loop took {intake:.1f} B/ms (SIL budget {RX_BUDGET_BYTES_PER_MS})")
    print(f"PIL flood {kbps} kB/s offered ({taken * 100 // max(1, offered)} % into the bridge): e-stop -> "
          f"EN low {estop_ms[0]:.2f} / {estop_ms[1]:.2f} ms; watchdog 100 ms: tripped "
          f"{trip.detail / 1000:.1f} ms after the last accepted Command; "
          f"rx_errors +{fb.rx_errors - before.rx_errors}, "
          f"rx_overruns +{fb.rx_overruns - before.rx_overruns}")
    assert enabled[0] == (True, True)
    assert all(0 < ms <= 20 for ms in estop_ms), estop_ms
    assert fb.status & P.Status.ESTOP and not fb.status & P.Status.ARMED
    assert 100_000 <= trip.detail <= 105_000, trip
    assert all(-500 < f - trip.mcu_time_us <= 2000 for f in watchdog_fall), (watchdog_fall, trip)
    assert not after.status & P.Status.ARMED and after.status & P.Status.WATCHDOG_TRIPPED
    assert fb.rx_errors != before.rx_errors, "the flood's frames were not counted"
    if kbps >= 100:  # beyond the loop's receive budget (about 37 B/ms): the ring overruns
        assert fb.rx_overruns != before.rx_overruns and fb.faults & P.Faults.RX_OVERRUN
        # the SIL device's default budget is this figure (sim/device/device_config.py)
        assert 0.7 * RX_BUDGET_BYTES_PER_MS <= intake <= 1.3 * RX_BUDGET_BYTES_PER_MS, intake


def test_the_firmware_plant_handle_drives_the_board(firmware_build):
    """The handle `clmr sil --firmware` gives (its own process): the e-stop input, the reset button,
    a flood and an MCU reset, as the SIL device's handle does them."""
    fp = FirmwarePlantProcess(DeviceConfig(), build_first=False)
    port = serial.Serial(fp.port, HOST_BAUD, timeout=0)
    try:
        link = Link(port)
        link.handshake(P.Config(watchdog_ms=2000))
        fp.estop_input(True)
        fault = link.wait_for(lambda m: isinstance(m, P.Fault), 3.0, "the e-stop's Fault")
        assert fault.code == P.FaultCode.ESTOP_INPUT
        fp.estop_input(False)  # the button counts once the loop has been closed RESET_CLOSED_MS
        link.wait_for(lambda m: isinstance(m, P.Feedback) and m.status & P.Status.RESET_READY, 3.0,
                      "a Feedback with the loop closed for the reset settle time (RESET_READY)")
        fp.press_reset_button(0.05)
        log = reset_log(link, 3.0)
        assert log.code == P.LogCode.RESET and log.arg == P.ResetSource.BUTTON
        link.acked(link.command(0, 0, ESTOP))
        before = link.feedback()
        fp.flood(50_000, 0.2)
        link.wait_for(lambda m: isinstance(m, P.Feedback) and m.rx_errors != before.rx_errors, 3.0,
                      "a Feedback that counts the flood's frames")
        fp.reboot()
        link.wait_for(lambda m: isinstance(m, P.Log) and m.code == P.LogCode.BOOT, 3.0, "the boot Log")
        link.encoder = P.Encoder()
        link.handshake()
        assert link.feedback().status & P.Status.ESTOP, "latched across the reset"
    finally:
        port.close()
        fp.stop()
