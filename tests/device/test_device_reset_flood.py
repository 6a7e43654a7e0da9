"""The SIL device over its pty (PROTOCOL.md 6): the reset button, the e-stop latch across MCU
restarts, and the Mega's receive path under a garbage flood (sim/device/mcu_rx.py): the flood's
bytes delay the host's Commands (the command -> echo lag grows) and show in Feedback's rx counters."""

from __future__ import annotations

import statistics
import time

import pytest
from device_host import Host

from protocol import (
    Capabilities,
    Command,
    CommandFlags,
    Feedback,
    Hello,
    Log,
    LogCode,
    ResetRefusal,
    ResetSource,
    Status,
)
from sim.device import DeviceConfig, start_device
from sim.device.device_config import FaultParams
from sim.device.fw_headers import RESET_CLOSED_MS
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(60)]

ESTOP, RESET = int(CommandFlags.ESTOP), int(CommandFlags.RESET)
SETTLE_S = RESET_CLOSED_MS * 1e-3


def reset_log(host: Host) -> Log:
    return host.until(lambda m: isinstance(m, Log) and m.code in (LogCode.RESET, LogCode.RESET_REFUSED),
                      what="a reset Log")


def status(host: Host, after: int | None = None) -> Status:
    """The status of the next Feedback; with ``after`` (a Command's seq), of the first Feedback that
    echoes that Command or a later one: a Feedback sampled before the Mega took the Command may
    still be on its way when the Command is sent (a loaded machine's pty is slow)."""
    host.pump(0.0)
    if after is None:
        return Status(host.until(lambda m: isinstance(m, Feedback), what="a Feedback").status)
    return Status(host.until(lambda m: isinstance(m, Feedback) and (m.last_cmd_seq - after) & 0xFFFF < 0x8000,
                             what=f"a Feedback echoing Command {after}").status)


def press(device, hold_s: float = 0.03) -> None:
    """A press of the reset button, held ``hold_s``; returns once it is released and debounced."""
    device.press_reset_button(hold_s)
    time.sleep(hold_s + 0.03)  # the press is held that long, then debounced


def booted(dev, resets: int) -> None:
    """Returns once the open's reset (the ``resets``-th) has booted: the bootloader loses what precedes."""
    wait_for(lambda: (lambda s: s["resets"] >= resets and not s["booting"])(dev.snapshot()), 3.0,
             f"reset {resets} to boot")


def test_reset_button_clears_a_settled_latch_only(device, host):
    host.handshake()
    hello = next(m for m in host.received if isinstance(m, Hello))
    assert hello.capabilities & Capabilities.RESET_BUTTON
    host.send(Command(flags=ESTOP))
    time.sleep(SETTLE_S + 0.02)  # the latch settles for its measured time first
    device.estop_input(True)
    press(device)
    log = reset_log(host)
    assert log.code == LogCode.RESET_REFUSED and log.arg == ResetRefusal.INPUT_OPEN
    device.estop_input(False)
    press(device)  # the loop closed 60 ms before the press is counted: not settled
    log = reset_log(host)
    assert log.code == LogCode.RESET_REFUSED and log.arg == ResetRefusal.NOT_SETTLED
    assert status(host) & Status.ESTOP
    wait_for(lambda: status(host) & Status.RESET_READY, SETTLE_S + 2.0, "the reset to be ready")
    press(device, 0.01)  # shorter than the debounce time: nothing
    assert status(host) & Status.ESTOP
    press(device)
    log = reset_log(host)
    assert log.code == LogCode.RESET and log.arg == ResetSource.BUTTON
    s = status(host)
    assert not s & (Status.ESTOP | Status.ARMED | Status.RESET_READY), s


def test_estop_latch_survives_reboot_and_vanish_with_reboot(device, host):
    host.handshake()
    assert status(host, after=host.send(Command(flags=ESTOP))) & Status.ESTOP
    device.reboot()
    host.until(lambda m: isinstance(m, Log) and m.code == LogCode.BOOT, what="the boot Log")
    host.handshake()
    assert status(host) & Status.ESTOP
    assert device.snapshot()["eeprom_latch"]
    device.vanish(0.1, reboot=True)
    host.close()
    wait_for(lambda: device.snapshot()["port"]["present"], 3.0, "the port to come back")
    again = Host(device.port)
    try:
        again.handshake()
        assert status(again) & Status.ESTOP, "the latch is kept across the USB power cycle"
        wait_for(lambda: status(again) & Status.RESET_READY, SETTLE_S + 2.0, "the reset to be ready")
        again.send(Command(flags=0))
        again.send(Command(flags=RESET))
        assert reset_log(again).code == LogCode.RESET
        device.reboot()
        again.until(lambda m: isinstance(m, Log) and m.code == LogCode.BOOT, what="the boot Log")
        assert not status(again) & Status.ESTOP
    finally:
        again.close()


def test_estop_latch_survives_the_reset_on_open():
    cfg = DeviceConfig()
    cfg = cfg.with_device(firmware=type(cfg.device.firmware)(reset_on_open=True, boot_s=0.05))
    dev = start_device(cfg, process=False)
    try:
        h = Host(dev.port)
        booted(dev, 1)
        h.handshake()
        assert status(h, after=h.send(Command(flags=ESTOP))) & Status.ESTOP
        h.close()
        h = Host(dev.port)  # the open resets the MCU (DTR)
        booted(dev, 2)
        h.handshake()
        assert dev.snapshot()["resets"] == 2 and status(h) & Status.ESTOP
        h.close()
    finally:
        dev.stop()


def echo_lags(host: Host, seconds: float) -> tuple[list[float], list[Feedback], int]:
    """Commands at 100 Hz for ``seconds``: the time from each write to the first Feedback echoing it
    (or a later one), the Feedback received, and how many Commands were written (fewer than 100 per
    second when the test's own process is starved of CPU)."""
    sent: dict[int, float] = {}
    lags, fbs, written = [], [], 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sent[host.send(Command(flags=0))] = time.monotonic()
        written += 1
        t_next = time.monotonic() + 0.01
        while time.monotonic() < t_next:
            for m in host.pump(0.0005):
                if isinstance(m, Feedback):
                    fbs.append(m)
                    now = time.monotonic()
                    for seq in [s for s in sent if ((m.last_cmd_seq - s) & 0xFFFF) < 0x8000]:
                        lags.append(now - sent.pop(seq))
    return lags, fbs, written


def test_a_flood_delays_the_commands_and_shows_in_the_rx_counters(proc_device):
    """Garbage at 200 kB/s (twice the 1 Mbaud wire) ahead of the host's bytes: the chip's buffer and
    the Mega's ring hold it ahead of each Command, the ring overruns (the firmware's loop takes about
    37 B/ms of the 100 B/ms the wire brings), and the echo of a Command comes later."""
    device, host = proc_device, Host(proc_device.port)
    try:
        host.handshake(feedback_period_us=1000)
        base, _, _ = echo_lags(host, 0.5)
        before = status_fb = host.until(lambda m: isinstance(m, Feedback))
        overruns = device.snapshot()["rx_path"]["overruns"]
        device.flood(200_000)
        # measured once the garbage fills the Mega's ring (its first overruns), not while it starts
        wait_for(lambda: device.snapshot()["rx_path"]["overruns"] > overruns, 2.0,
                 "the flood to overrun the ring")
        flooded, fbs, written = echo_lags(host, 1.0)
        device.flood(0)
        status_fb = fbs[-1]
        snap = device.snapshot()["rx_path"]
        med_base, med_flood = statistics.median(base), statistics.median(flooded)
        print(f"SIL command -> echo lag: {med_base * 1e3:.2f} ms median without a flood, "
              f"{med_flood * 1e3:.2f} ms under 200 kB/s of garbage ({len(flooded)} of {written} Commands "
              f"echoed); "
              f"rx_errors +{status_fb.rx_errors - before.rx_errors}, "
              f"rx_overruns +{status_fb.rx_overruns - before.rx_overruns}; path {snap}")
        assert med_flood >= med_base + 0.002, (med_base, med_flood)
        assert len(flooded) >= 0.2 * written, "the host's Commands still get through"
        assert status_fb.rx_overruns - before.rx_overruns > 1000 and status_fb.rx_errors > before.rx_errors
        assert snap["garbage_in"] > 0 and snap["overruns"] > 0
    finally:
        host.close()


def test_garbage_key_floods_from_the_start():
    cfg = DeviceConfig().with_device(faults=FaultParams(garbage_bytes_per_s=50_000))
    dev = start_device(cfg, process=False)
    try:
        wait_for(lambda: dev.snapshot()["rx_path"]["garbage_in"] > 5000, 3.0, "the garbage to reach the MCU")
        snap = dev.snapshot()
        assert snap["rx_path"]["garbage_in"] > 5000 and snap["decoder"]["framing_errors"] > 0
        dev.set_faults(garbage_bytes_per_s=0)
        assert dev.snapshot()["rx_path"]["garbage_bytes_per_s"] == 0
    finally:
        dev.stop()
