"""The on-blocks session against the SIL device over its pty (marker ``sil``): the duty cap, arming
through the supervisor (RESET after a latched e-stop, never ENABLE while latched), a stop that
forgets the set point, and zero commands on the way out of an exception."""

from __future__ import annotations

import cmath
import math
import time

import pytest

from jetson.bringup.session import DutyRefused, Session, SessionError
from protocol import CommandFlags, Status
from sim.device import DeviceConfig, start_device
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(60)]
ENABLE, RESET = int(CommandFlags.ENABLE), int(CommandFlags.RESET)


@pytest.fixture(scope="module")
def device():
    dev = start_device(DeviceConfig(), process=True)
    yield dev
    dev.stop()


def test_duties_above_the_cap_are_refused_never_sent(device):
    with pytest.raises(ValueError):
        Session(device.port, max_duty=1.5)
    with Session(device.port, max_duty=0.2, log=lambda m: None) as s:
        s.arm()
        for bad in (0.21, -0.3, math.nan, math.inf):
            with pytest.raises(DutyRefused):
                s.set_duty(bad, 0.0)
        s.set_duty(0.2, -0.2)
        moving = s.wait(lambda x: x.state.v > 0.05, 2.0, "the drive to turn")
        assert moving.state.v > 0.05
        assert max(abs(c.drive) for c in s.sent) == 2000 and max(abs(c.steer) for c in s.sent) == 2000


def test_an_exception_inside_the_session_stops_the_motors_at_once(device):
    with pytest.raises(RuntimeError, match="operator's bug"), \
            Session(device.port, max_duty=0.3, log=lambda m: None) as s:
        s.arm()
        s.set_duty(0.3, 0.0)
        wait_for(lambda: device.snapshot()["outputs"]["drive_duty"] > 0.25, 2.0, "the device to drive")
        raise RuntimeError("operator's bug")
    snap = device.snapshot()  # well inside the 100 ms watchdog: the session's own zero commands did it
    assert not snap["armed"] and snap["outputs"]["drive_duty"] == 0.0 and not snap["watchdog_tripped"]


def test_a_latched_estop_is_reset_on_its_own_and_enable_never_goes_out_while_latched(device):
    with Session(device.port, max_duty=0.3, log=lambda m: None) as s:
        s.arm()
        s.estop()
        latched = s.wait(lambda x: x.status & Status.ESTOP, 1.0, "the latched e-stop")
        first = len(s.sent)
        with pytest.raises(SessionError, match="e-stop is latched"):
            s.arm()  # an arm never resets
        s.reset()
        cleared = s.wait(lambda x: not x.status & Status.ESTOP, 0.0, "ESTOP clear",
                         since=s.samples.index(latched))
        during = [c for c in s.sent[first:] if c.host_ns < cleared.host_ns]
        assert any(c.flags & RESET for c in during), "the e-stop was not reset with RESET"
        assert not any(c.flags & ENABLE for c in s.sent[first:]), "ENABLE sent while latched or by the reset"
        assert not s.armed
        s.arm()
        assert s.armed


def test_a_watchdog_stop_forgets_the_duty_and_arming_fails_with_a_reason(device):
    with Session(device.port, max_duty=0.3, log=lambda m: None) as s:
        s.arm()
        s.set_duty(0.25, 0.0)
        with s.silent():
            s.wait(lambda x: x.status & Status.WATCHDOG_TRIPPED, 1.0, "the MCU's watchdog")
        s.arm()
        s.collect(0.2)
        assert s.sent[-1].flags & ENABLE and s.sent[-1].drive == 0, "motion resumed without a new set point"
        device.estop_input(True)
        try:
            s.wait(lambda x: x.status & Status.ESTOP, 1.0, "the e-stop input's latch")
            with pytest.raises(SessionError, match="e-stop is latched"):
                s.arm(timeout_s=0.5)
            with pytest.raises(SessionError, match="input is open"):
                s.reset()  # RESET is refused while the input is open
        finally:
            device.estop_input(False)
        time.sleep(0.15)  # closed 100 ms: a reset is taken now
        s.reset()


def _command_phases(s: Session, start: int) -> list[float]:
    """Each new Command's time before the first Feedback sampled after the Mega took it, in Feedback
    periods (send to sample, through the MCU clock sync: the phase it reached the Mega at, plus the
    transit), from sample ``start`` on."""
    sent = {c.seq: c.host_ns for c in s.sent}
    period_ns = s.rates.period_us * 1000
    samples = s.samples[start:]
    return [(b.sampled_ns - sent[b.feedback.last_cmd_seq]) / period_ns
            for a, b in zip(samples, samples[1:], strict=False)
            if b.feedback.last_cmd_seq != a.feedback.last_cmd_seq and b.feedback.last_cmd_seq in sent]


@pytest.mark.parametrize("sweep", [False, True])
def test_sweep_phase_moves_the_commands_across_the_feedback_interval(device, sweep):
    """The Commands' phase in the Mega's sampling interval: one for a whole session (the loop and the
    Mega run at one rate), or with ``sweep_phase`` (clmr calibrate motors) spread over the interval,
    as the motor identification takes it (a fixed phase put its resistance 1-8 % off). The phases'
    concentration is the length of their mean on the circle of one period (1: all at one phase, 0:
    uniform; a phase at an interval's edge lands either side of it: the circle has no edge)."""
    with Session(device.port, max_duty=0.2, log=lambda m: None, sweep_phase=sweep) as s:
        start = s.mark()
        s.collect(1.0)
        phases = _command_phases(s, start)
    assert len(phases) > 80  # 1 s at 100 Hz
    concentration = abs(sum(cmath.exp(2j * math.pi * p) for p in phases)) / len(phases)
    if sweep:
        assert concentration < 0.3, concentration  # two whole sweeps: about 0
    else:
        assert concentration > 0.9, concentration
