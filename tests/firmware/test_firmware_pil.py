"""Processor in the loop: the real firmware ELF on a simulated ATmega2560 (simavr) at 16 MHz.

The host side is pyserial on the pty of the firmware's UART0, speaking the protocol with the
Python codec; the harness's control channel injects encoder edges and measures the PWM pins.
"""

from __future__ import annotations

import concurrent.futures
import random
import subprocess
import time
from pathlib import Path

import pytest
import serial
from firmware_link import Link

import protocol as P
from sim.device.pil_board import ARDUINO_DIR, BUILD_DIR, F_CPU_HZ, HOST_BAUD, FirmwareHarness, pin_map
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.pil, pytest.mark.timeout(60)]

ENABLE = P.CommandFlags.ENABLE
RESET = P.CommandFlags.RESET
WDTCSR = 0x60  # data-space address on the ATmega2560
PINS = pin_map()


def slow_watchdog(ms: int = 2000) -> P.Config:
    return P.Config(watchdog_ms=ms)


def test_handshake_boot_hello_and_answer(mcu):
    h, link = mcu
    boot = link.wait_for(lambda m: isinstance(m, P.Hello))
    assert boot.protocol_version == P.PROTOCOL_VERSION
    log = link.wait_for(lambda m: isinstance(m, P.Log))
    assert log.code == P.LogCode.BOOT and log.arg & 0x01  # MCUSR: power-on reset
    hello = link.handshake()
    assert hello.protocol_version == P.PROTOCOL_VERSION
    assert (hello.fw_major, hello.fw_minor) == (0, 1)
    assert hello.capabilities & P.Capabilities.PING
    fb = link.feedback()
    assert fb.status & P.Status.HOST_SEEN
    assert 11500 <= fb.battery_mv <= 12100  # the harness's 12 V through the divider and the 10-bit ADC
    link.send(P.Ping(host_time_us=123456))
    pong = link.wait_for(lambda m: isinstance(m, P.Pong))
    assert pong.host_time_us == 123456
    assert abs(pong.mcu_time_us - h.time_us()) < 200_000


def test_feedback_period_and_timestamps(mcu):
    _, link = mcu
    link.handshake(P.Config(feedback_period_us=5000))
    first = link.feedback()

    def is_feedback(m) -> bool:
        return isinstance(m, P.Feedback)

    fbs = [link.wait_for(is_feedback) for _ in range(40)]  # consecutive ones
    periods = [(b.mcu_time_us - a.mcu_time_us) for a, b in zip([first, *fbs], fbs, strict=False)]
    assert all(abs(p - 5000) <= 100 for p in periods), periods  # jitter: the loop's latency
    assert abs((fbs[-1].mcu_time_us - first.mcu_time_us) / 40 - 5000) <= 5  # on the period's grid
    seqs = [m.seq for m in link.received[link.received.index(first):]]  # every frame since, in order
    assert all(((b - a) & 0xFFFF) == 1 for a, b in zip(seqs, seqs[1:], strict=False)), seqs  # none lost
    assert link.decoder.stats.crc_errors == link.decoder.stats.framing_errors == 0


@pytest.mark.parametrize("pwm_hz", [20000, 16000])
def test_command_duty_becomes_pwm_duty_within_1_percent(mcu, pwm_hz):
    h, link = mcu
    link.handshake(P.Config(watchdog_ms=2000, pwm_hz=pwm_hz))
    link.arm()
    for drive, steer in [(2500, -2500), (5000, 7500), (-9000, 1000), (10000, -10000), (300, 0), (0, 6000)]:
        seq = link.command(drive, steer, ENABLE)
        link.acked(seq)
        r = h.measure(2000)
        for ch, duty in ((0, drive), (1, steer)):
            assert abs(r.signed_duty(ch) - duty / 10000) <= 0.01, (ch, duty, r)
            if duty:
                assert r.dir_high[ch] == (duty > 0)
            if 0 < abs(duty) < 10000:
                assert abs(r.hz[ch] - pwm_hz) < 0.001 * pwm_hz  # whole periods: no +-1 edge error
            elif abs(duty) == 10000:
                assert r.duty[ch] == 1.0 and r.hz[ch] == 0.0  # held high, no edges
            else:
                assert r.duty[ch] == 0.0 and not r.level[ch]  # truly off, no 1-tick spikes
    link.command(0, 0, 0)  # disable: both bridges off
    link.feedback()
    link.feedback()
    r = h.measure(1000)
    assert r.duty == (0.0, 0.0) and r.enable == (False, False)


@pytest.mark.parametrize("period_us", [50.0, 20.0])
def test_injected_quadrature_edges_counted_exactly_both_directions(mcu, period_us):
    h, link = mcu
    link.handshake()
    start = link.feedback()
    assert (start.drive_count, start.steer_count) == (0, 0)
    total = [0, 0]
    for n_drive, n_steer in [(1000, -777), (-2500, 1234), (1, -1)]:
        h.edges(0, n_drive, period_us)
        h.edges(1, n_steer, period_us * 1.37)
        h.wait_edges()
        total[0] += n_drive
        total[1] += n_steer
        link.feedback()
        fb = link.feedback()
        assert (fb.drive_count, fb.steer_count) == tuple(total)
        assert not fb.faults & (P.Faults.DRIVE_ENCODER | P.Faults.STEER_ENCODER)


def test_command_watchdog_zeroes_both_outputs_at_the_timeout(mcu):
    h, link = mcu
    watchdog_ms = 200  # far above the host's scheduling hiccups: the stream stays fresh until it stops
    link.handshake(P.Config(watchdog_ms=watchdog_ms))
    link.arm(4000, -6000)
    for _ in range(15):  # a live command stream, then silence
        link.command(4000, -6000, ENABLE)
        time.sleep(0.01)  # paces the stream
    r = h.measure(1000)
    assert r.duty[0] > 0.39 and r.duty[1] > 0.59
    fault = link.wait_for(lambda m: isinstance(m, P.Fault), timeout_s=2.0)
    assert fault.code == P.FaultCode.WATCHDOG
    last_rx = h.last_rx_delimiter_cycle()  # end of the last Command into UART0
    r = h.measure(2000)
    assert r.duty == (0.0, 0.0) and r.level == (False, False) and r.enable == (False, False)
    for ch in (0, 1):
        off_ms = (r.last_fall[ch] - last_rx) * 1000 / F_CPU_HZ
        assert abs(off_ms - watchdog_ms) <= 1.0, (ch, off_ms)
    fb = link.feedback()
    assert fb.status & P.Status.WATCHDOG_TRIPPED and not fb.status & P.Status.ARMED
    assert fb.faults & P.Faults.WATCHDOG


def _corrupted(frame: bytes, rng: random.Random) -> bytes:
    b = bytearray(frame[:-1])
    i = rng.randrange(len(b))
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b).replace(b"\x00", b"\x01") + b"\x00"


def test_garbage_truncated_and_corrupted_bytes_never_change_an_output(mcu):
    h, link = mcu
    link.handshake(slow_watchdog(3000))
    link.arm(3000, -4000)
    before = h.measure(2000)
    rng = random.Random(5)
    other = P.encode(P.Command(seq=60000, drive_duty=-9000, steer_duty=9000, flags=ENABLE))
    for i in range(60):
        kind = i % 3
        if kind == 0:
            junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 48)))
        elif kind == 1:
            junk = other[: rng.randrange(1, len(other) - 1)] + b"\x00"  # truncated
        else:
            junk = _corrupted(other, rng)
        link.write(junk)
        time.sleep(0.002)  # paces the garbage
    link.write(b"\x00")
    after = h.measure(2000)
    for ch in (0, 1):
        assert abs(after.signed_duty(ch) - before.signed_duty(ch)) < 0.002, (before, after)
    fb = link.feedback()
    assert fb.status & P.Status.ARMED
    assert fb.faults & P.Faults.RX_FRAME
    seq = link.command(1000, 1000, ENABLE)  # a valid frame after all that still lands
    link.acked(seq)
    r = h.measure(2000)
    assert abs(r.signed_duty(0) - 0.1) <= 0.01 and abs(r.signed_duty(1) - 0.1) <= 0.01


ESTOP_PIN = (chr(PINS["PORT_BRIDGE"]), PINS["BIT_ESTOP"])


def estop_loop(h: FirmwareHarness, open_: bool) -> int:
    """Open (True) or close the NC e-stop loop; returns the cycle it happened at."""
    port, bit = ESTOP_PIN
    return int(h.ctl(f"pin {port} {bit} {int(open_)}")[0])


def en_edges(h: FirmwareHarness) -> tuple[tuple[int, int], tuple[int, int]]:
    """((last fall, last rise) of the drive EN pin, same of the steering EN pin), in cycles."""
    f0, r0, f1, r1 = (int(w) for w in h.ctl("en"))
    return (f0, r0), (f1, r1)


def off_latency_us(h: FirmwareHarness, since_cycle: int) -> list[float]:
    """Per bridge: us from ``since_cycle`` to its EN pin's last fall."""
    return [(fall - since_cycle) * 1e6 / F_CPU_HZ for fall, _ in en_edges(h)]


def reset_and_arm(link: Link, drive: int, steer: int) -> None:
    """PROTOCOL.md 6: once the loop has been closed for the settle time (RESET_READY), a RESET edge
    (ESTOP clear, not armed), then a zero-duty Command and the ENABLE edge."""
    link.wait_for(lambda m: isinstance(m, P.Feedback) and m.status & P.Status.RESET_READY, 2.0,
                  "a Feedback with RESET_READY")
    link.command(0, 0, 0)
    fb = link.acked(link.command(0, 0, RESET))
    assert not fb.status & (P.Status.ESTOP | P.Status.ARMED), P.Status(fb.status)
    link.arm(drive, steer)


def test_estop_input_cuts_both_bridges_within_2_ms_and_latches_until_reset(mcu):
    h, link = mcu
    link.handshake(slow_watchdog())
    link.arm(5000, 5000)
    assert h.measure(1000).duty[0] > 0.49
    opened = estop_loop(h, True)
    fault = link.wait_for(lambda m: isinstance(m, P.Fault))
    assert fault.code == P.FaultCode.ESTOP_INPUT
    r = h.measure(1000)
    assert r.duty == (0.0, 0.0) and r.enable == (False, False) and r.level == (False, False)
    latency = off_latency_us(h, opened)
    print(f"PIL e-stop input -> both EN pins low: {latency[0]:.1f} / {latency[1]:.1f} us (MCU time)")
    assert all(0 < us <= 2000 for us in latency), latency
    fb = link.acked(link.command(5000, 5000, RESET))  # RESET with the loop open: ignored
    assert fb.status & P.Status.ESTOP
    estop_loop(h, False)
    for _ in range(10):  # closed again: arming attempts do nothing without a RESET
        link.command(0, 0, 0)
        fb = link.acked(link.command(5000, 5000, ENABLE))
        assert fb.status & P.Status.ESTOP and not fb.status & P.Status.ARMED
    assert h.measure(1000).duty == (0.0, 0.0)
    reset_and_arm(link, 5000, -2500)
    r = h.measure(2000)
    assert abs(r.signed_duty(0) - 0.5) <= 0.01 and abs(r.signed_duty(1) + 0.25) <= 0.01


def test_estop_loop_closed_again_never_drives_for_5_s_without_a_reset(fast_mcu):
    """5 s of simulated time (free-running simavr) of a host trying to arm after the loop was opened
    and closed again: no PWM, no EN edge, every Feedback ESTOP and not ARMED; then RESET + arm drives."""
    h, link = fast_mcu
    link.handshake(slow_watchdog())
    link.arm(6000, 0)
    estop_loop(h, True)
    link.wait_for(lambda m: isinstance(m, P.Fault) and m.code == P.FaultCode.ESTOP_INPUT)
    closed = estop_loop(h, False)
    t0 = time.monotonic()
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        window = pool.submit(h.measure, 5_000_000)
        fbs: list[P.Feedback] = []
        while not window.done():
            for flags in (0, ENABLE):
                link.command(6000, 6000, flags)
                time.sleep(0.002)  # paces the stream
            fbs += [m for m in link.pump() if isinstance(m, P.Feedback)]
        r = window.result()
    wall = time.monotonic() - t0
    print(f"5 s of simulated time in {wall:.2f} s wall ({5 / wall:.2f}x real time), {len(fbs)} Feedback")
    assert r.duty == (0.0, 0.0) and r.hz == (0.0, 0.0) and r.enable == (False, False)
    assert all(rise < closed for _, rise in en_edges(h)), "an EN pin rose after the loop closed"
    assert len(fbs) >= 100 and all(f.status & P.Status.ESTOP and not f.status & P.Status.ARMED for f in fbs)
    reset_and_arm(link, 6000, 0)
    assert abs(h.measure(2000).signed_duty(0) - 0.6) <= 0.01


def test_undervoltage_coasts_even_under_brake(mcu):
    h, link = mcu
    link.handshake(slow_watchdog())
    link.arm(0, 0)
    link.acked(link.command(0, 0, ENABLE | P.CommandFlags.BRAKE))
    assert h.measure(1000).enable == (True, True)  # braking: low-side short
    sagged = h.cycle()
    h.adc(PINS["ADC_BATTERY"], 9000 * 10 // PINS["BATTERY_DIVIDER_X10"])  # the battery falls to 9 V
    fault = link.wait_for(lambda m: isinstance(m, P.Fault) and m.code == P.FaultCode.UNDERVOLTAGE)
    assert fault.detail < 9900
    r = h.measure(1000)
    assert r.enable == (False, False) and r.duty == (0.0, 0.0)  # coasting, without another Command
    latency = off_latency_us(h, sagged)
    print(f"PIL undervoltage (12 V -> 9 V step) -> both EN pins low: {max(latency):.0f} us (the 1/8 filter)")
    assert all(0 < us <= 5000 for us in latency), latency
    fb = link.feedback()
    assert not fb.status & (P.Status.BRAKE | P.Status.ARMED) and fb.faults & P.Faults.UNDERVOLTAGE


def test_telemetry_relayed_verbatim_to_serial1(mcu):
    h, link = mcu
    link.handshake()
    h.uart1()
    # values exact in binary32, so that the decoded floats compare equal
    state = P.TelemetryState(seq=41, sample=7, t_ms=70, x=1.25, y=-0.5, theta=0.125, v=0.625, v_r=0.625,
                             duty_drive=37, duty_steer=-12)
    control = P.TelemetryControl(seq=42, sample=7, e_v=0.015625, k1_v=2.5, compute_us=300, battery_mv=12000)
    frames = P.encode(state) + P.encode(control)
    link.write(frames)
    link.feedback()
    link.feedback()
    out = h.uart1()
    assert out == frames
    assert P.Decoder().feed(out) == [state, control]


def test_hardware_watchdog_runs_at_250_ms(mcu):
    h, link = mcu
    link.feedback()
    wdtcsr = h.peek(WDTCSR)
    assert wdtcsr & 0x08, f"WDE clear: {wdtcsr:#04x}"
    assert wdtcsr & 0x27 == 0x04  # WDP = 0100: 250 ms
    assert h.resets() == 0


def test_brake_holds_the_bridges_enabled_at_zero_duty(mcu):
    h, link = mcu
    link.handshake(slow_watchdog())
    link.arm(5000, -5000)
    seq = link.command(5000, -5000, ENABLE | P.CommandFlags.BRAKE)
    fb = link.acked(seq)
    r = h.measure(1000)
    assert r.duty == (0.0, 0.0) and r.enable == (True, True)  # low-side brake, not coast
    assert link.feedback().status & P.Status.BRAKE or fb.status & P.Status.BRAKE


def test_watchdog_trip_keeps_the_brake_in_force(mcu):
    """PROTOCOL.md 6: a trip while the Command in force asks BRAKE leaves the bridges braking."""
    h, link = mcu
    link.handshake(P.Config(watchdog_ms=100))
    link.arm(5000, -5000)
    link.command(0, 0, ENABLE | P.CommandFlags.BRAKE)  # then silence
    fault = link.wait_for(lambda m: isinstance(m, P.Fault) and m.code == P.FaultCode.WATCHDOG, timeout_s=2.0)
    assert fault.detail >= 100_000
    r = h.measure(1000)
    assert r.duty == (0.0, 0.0) and r.enable == (True, True)  # low-side brake, not coast
    fb = link.feedback()
    assert fb.status & P.Status.BRAKE and fb.status & P.Status.WATCHDOG_TRIPPED
    assert not fb.status & P.Status.ARMED


def test_host_gone_and_back_motors_off_then_rearm(mcu):
    """The host's port vanishes mid-run (process killed, cable out): the MCU stops the motors by its
    watchdog and takes a new session on the same pty."""
    h, link = mcu
    link.handshake(P.Config(watchdog_ms=100))
    link.arm(6000, 0)
    assert h.measure(1000).duty[0] > 0.59
    link.port.close()
    closed_us = h.time_us()

    def off() -> bool:
        r = h.measure(1000)
        return r.duty == (0.0, 0.0) and r.enable == (False, False)

    wait_for(off, 5.0, "the MCU's watchdog to turn both bridges off")
    assert h.time_us() - closed_us <= 300_000  # MCU time: the 100 ms watchdog and the polls' ms
    port = serial.Serial(h.port_path, HOST_BAUD, timeout=0)
    try:
        again = Link(port, first_seq=40000)  # a new host numbers its frames afresh
        hello = again.handshake(P.Config(watchdog_ms=2000))
        assert hello.protocol_version == P.PROTOCOL_VERSION
        again.arm(2500, 0)
        assert abs(h.measure(2000).signed_duty(0) - 0.25) <= 0.01
    finally:
        port.close()


HANG_BUILD = BUILD_DIR / "hang"


@pytest.fixture(scope="module")
def hang_elf(firmware_build) -> Path:
    """The firmware built with CLMR_TEST_HANG (a host Log with code 0xFFFF hangs its loop)."""
    r = subprocess.run(["make", "-C", str(ARDUINO_DIR), "BUILD=build/hang", "EXTRA_DEFS=-DCLMR_TEST_HANG",
                        "build/hang/clmr_firmware.elf"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return HANG_BUILD / "clmr_firmware.elf"


def test_hardware_watchdog_resets_a_hung_loop(hang_elf):
    """A loop that stops kicking the AVR watchdog is reset within its 250 ms: the MCU boots again
    (Hello, Log(BOOT) with MCUSR's WDRF), disarmed with both bridges off, and takes a new session."""
    with FirmwareHarness(hang_elf, speed=1.0, build_first=False) as h:
        port = serial.Serial(h.port_path, HOST_BAUD, timeout=0)
        try:
            h.go()
            link = Link(port)
            link.handshake(slow_watchdog())
            link.arm(5000, 0)
            assert h.measure(1000).duty[0] > 0.49
            link.received.clear()
            t0 = h.time_us()
            link.send(P.Log(level=int(P.LogLevel.INFO), code=0xFFFF, arg=0))  # the loop hangs here
            boot = link.wait_for(lambda m: isinstance(m, P.Log) and m.code == P.LogCode.BOOT, timeout_s=3.0)
            assert boot.arg & 0x08, f"MCUSR {boot.arg:#04x}: not a watchdog reset"  # WDRF
            assert any(isinstance(m, P.Hello) for m in link.received)
            assert h.resets() == 1
            elapsed_us = h.time_us() - t0
            print(f"hang -> boot Log seen after {elapsed_us / 1000:.1f} ms, MCUSR {boot.arg:#04x}")
            assert 200_000 <= elapsed_us <= 1_000_000
            r = h.measure(1000)
            assert r.duty == (0.0, 0.0) and r.enable == (False, False)
            fb = link.feedback()
            assert not fb.status & (P.Status.ARMED | P.Status.HOST_SEEN)
            link.handshake(slow_watchdog())  # a new session on the same port
            link.arm(2500, 0)
            assert abs(h.measure(2000).signed_duty(0) - 0.25) <= 0.01
        finally:
            port.close()
