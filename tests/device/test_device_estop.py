"""The latched e-stop over the SIL device's pty (PROTOCOL.md 6): the input cuts the outputs at once,
releasing it never restarts the motors, only RESET (with the input released) then an ENABLE edge
does. The full 5 s "no drive without a reset" runs on a simulated clock in test_device_firmware.py;
here a short real-time stretch checks the same over the wire. And an undervoltage coasts the
bridges even while BRAKE is in force."""

from __future__ import annotations

import time

import pytest
from device_host import Host

from protocol import Command, CommandFlags, Fault, FaultCode, Faults, Feedback, Status
from sim.device import DeviceConfig, FirmwareParams, start_device
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(60)]

EN, RESET = int(CommandFlags.ENABLE), int(CommandFlags.RESET)


def drive(host: Host, seconds: float, duty: int = 5000, flags: int = EN) -> None:
    """Commands at about 200 Hz for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        host.send(Command(drive_duty=duty, flags=flags))
        host.pump(0.005)


def arming_attempts(host: Host, device, seconds: float) -> list[Feedback]:
    """A host trying to arm for ``seconds`` (a Command without ENABLE, then ENABLE, over and over):
    the Feedback it got; the outputs are checked never to drive meanwhile."""
    end, fbs = time.monotonic() + seconds, []
    while time.monotonic() < end:
        for flags in (0, EN):
            host.send(Command(drive_duty=5000, flags=flags))
            fbs += [m for m in host.pump(0.005) if isinstance(m, Feedback)]
        out = device.snapshot()["outputs"]
        assert out["coast"] and out["drive_duty"] == 0.0, out
    return fbs


def test_estop_input_cuts_the_outputs_and_latches_until_reset_then_enable(proc_device):
    device, host = proc_device, Host(proc_device.port)
    try:
        host.handshake(watchdog_ms=1000, feedback_period_us=2000)
        host.arm()
        drive(host, 0.2)
        snap = device.snapshot()
        assert snap["armed"] and snap["outputs"]["drive_duty"] == pytest.approx(0.5)

        t_call = time.monotonic()
        device.estop_input(True)
        call_ms = (time.monotonic() - t_call) * 1e3
        snap = device.snapshot()
        assert snap["estop"] and not snap["armed"] and snap["outputs"]["coast"]
        fault = host.until(lambda m: isinstance(m, Fault) and m.code == FaultCode.ESTOP_INPUT)
        fb = host.until(lambda m: isinstance(m, Feedback) and m.mcu_time_us >= fault.mcu_time_us)
        assert fb.status & Status.ESTOP and not fb.status & Status.ARMED
        print(f"SIL e-stop: outputs off in the loop iteration that saw the input (0 us device time); "
              f"estop_input() call {call_ms:.2f} ms wall")

        host.send(Command(flags=RESET))  # ignored while the input is pressed
        drive(host, 0.05, flags=0)
        assert device.snapshot()["estop"]

        device.estop_input(False)
        v_released = device.snapshot()["plant"]["v"]
        fbs = arming_attempts(host, device, 1.0)  # released: still latched, never drives
        assert fbs and all(f.status & Status.ESTOP and not f.status & Status.ARMED for f in fbs)
        snap = device.snapshot()
        assert snap["estop"] and snap["plant"]["v"] < v_released  # coasting down, never pushed

        host.send(Command(flags=RESET))  # RESET: cleared, not armed
        fb = host.until(lambda m: isinstance(m, Feedback) and not m.status & Status.ESTOP)
        assert not fb.status & Status.ARMED and device.snapshot()["outputs"]["coast"]
        host.arm()  # zero-duty Command, then the ENABLE edge
        drive(host, 0.3)
        snap = device.snapshot()
        assert snap["armed"] and snap["outputs"]["drive_duty"] == pytest.approx(0.5)
        assert snap["plant"]["v"] > 0.1
    finally:
        host.close()


def test_estop_pressed_through_a_reboot_stays_latched():
    """An MCU that restarts (a USB power cycle) with the e-stop loop open boots latched."""
    dev = start_device(DeviceConfig(), process=False)
    try:
        dev.estop_input(True)
        dev.vanish(0.05, reboot=True)
        snap = wait_for(lambda: (lambda s: s if s["resets"] else None)(dev.snapshot()), 5.0, "the reboot")
        assert snap["resets"] == 1 and snap["estop"] and snap["estop_input"] and snap["outputs"]["coast"]
        dev.estop_input(False)
        assert dev.snapshot()["estop"], "released is not reset"
    finally:
        dev.stop()


def test_undervoltage_coasts_even_under_brake():
    """A pack that sags below the cut-off while the host holds the robot braked: the bridges open
    (coast) at the next battery sample, without another Command; the brake holds again after."""
    cfg = DeviceConfig().with_device(firmware=FirmwareParams(undervoltage_v=11.0))  # the pack: ~12.2 V
    dev = start_device(cfg, process=False)
    host = Host(dev.port)
    try:
        host.handshake(watchdog_ms=1000, feedback_period_us=2000)
        host.send(Command(flags=int(CommandFlags.BRAKE)))  # the host's stop: ENABLE clear, BRAKE
        host.until(lambda m: isinstance(m, Feedback) and m.status & Status.BRAKE)
        assert dev.snapshot()["outputs"]["brake"]

        def charge(soc: float) -> None:
            dev.call(lambda now: setattr(dev.plant, "soc", soc))

        charge(0.0)  # open-circuit 10.5 V: under the cut-off
        fb = host.until(lambda m: isinstance(m, Feedback) and m.faults & Faults.UNDERVOLTAGE)
        assert not fb.status & (Status.BRAKE | Status.ARMED)
        out = dev.snapshot()["outputs"]
        assert out["coast"] and not out["brake"]
        charge(0.8)
        host.until(lambda m: isinstance(m, Feedback) and m.status & Status.BRAKE)
        assert dev.snapshot()["outputs"]["brake"]
    finally:
        host.close()
        dev.stop()
