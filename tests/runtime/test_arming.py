"""Arming, e-stop reset and stops of the whole runtime cycle, on a simulated clock against the
firmware's model (PROTOCOL.md section 6: latched e-stop, RESET edges after the input settled,
ENABLE rising edge)."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML
from jetson.runtime.control_loop.clock import Tick
from jetson.runtime.control_loop.runner import Runtime, Step
from jetson.runtime.control_loop.supervisor import Mode
from protocol import Command, CommandFlags, RunMode, StopReason
from sim.device.device_config import load_device_config
from sim.device.sim_url import SimBoard, SimClock
from tests.support.waiting import wait_readable

PERIOD_NS = 10_000_000  # 100 Hz
pytestmark = pytest.mark.timeout(60)


class Mcu:
    """The Mega behind the runtime's link: the SIL device's firmware model and plant on an in-process
    port (``clmr-sim://``, sim/device/sim_url.py), on the test's clock; ``latching=False``: an MCU
    that forgets its e-stop once the loop closes (v1); ``imu``: an IMU fitted (off here by default:
    a start's arm then waits for the gyro's bias, which these tests are not about)."""

    def __init__(self, latching: bool = True, imu: bool = False) -> None:
        self.clock = SimClock()
        cfg = load_device_config(DEFAULT_ROBOT_TOML)
        cfg = cfg.with_device(imu=dataclasses.replace(cfg.device.imu, fitted=imu))
        self.board = SimBoard(cfg, clock=self.clock)
        self.latching = latching

    def __getattr__(self, name):  # the board's view and knobs: armed, estop, commands, latency_s, ...
        return getattr(self.board, name)

    def __setattr__(self, name, value):
        if name in ("silent", "latency_s"):
            setattr(self.board, name, value)
        else:
            super().__setattr__(name, value)

    def estop_input(self, is_open: bool) -> None:
        self.board.estop_input(is_open)
        if not is_open and not self.latching:
            self.board.fw.estop = self.board.fw.eeprom_latch = False


def make_runtime(arm: bool = False, latching: bool = True, mcu: Mcu | None = None,
                 **overrides) -> tuple[Runtime, Mcu]:
    cfg = load_robot_config(overrides={"loop": {"telemetry_hz": 25.0, "control_socket": ""}, **overrides})
    mcu = mcu or Mcu(latching)
    rt = Runtime(cfg, mcu.board.url, None, log=lambda m: None, arm=arm, clock=mcu.clock)
    return rt, mcu


def steps(rt: Runtime, n: int, skipped: int = 0, request: str = "") -> list[Step]:
    """``n`` cycles on the simulated clock (the first after ``skipped`` periods more, with the
    operator's ``request``); their steps (mode and record)."""
    clock = rt.clock
    out = []
    for _ in range(n):
        clock.advance(PERIOD_NS * (1 + skipped))
        out.append(rt.step(Tick(0, clock(), clock(), skipped), clock() * 1e-9, request))  # t: since 0
        skipped, request = 0, ""
    return out


def cycles(rt: Runtime, n: int, skipped: int = 0) -> list[Mode]:
    """``n`` cycles on the simulated clock (the first after ``skipped`` periods more); the modes."""
    return [s.mode for s in steps(rt, n, skipped)]


def enabled(cmds: list[Command]) -> list[bool]:
    return [bool(c.flags & CommandFlags.ENABLE) for c in cmds]


def test_a_start_with_an_imu_arms_once_the_gyros_bias_is_known_standing():
    """``--arm`` with an IMU: the request waits while the robot stands until the pose filter knows the
    gyro's bias to ``[pose_filter] start_bias_dps``, then arms; without one, at the first feedback."""
    rt, mcu = make_runtime(arm=True, mcu=Mcu(imu=True))
    modes = cycles(rt, 400)
    first = next(i for i, m in enumerate(modes) if m is Mode.ARMED)
    standstill = round(rt.cfg.runtime.imu.standstill_s * 100)  # 100 Hz
    assert standstill < first < 2 * standstill + 50 and mcu.armed
    assert rt.pose.filter.bias_sigma() <= math.radians(rt.cfg.runtime.pose_filter.start_bias_dps)
    assert rt.pose.filter.x[3] == pytest.approx(math.radians(0.5), abs=math.radians(0.02))  # [device.imu]
    plain, _ = make_runtime(arm=True)
    assert next(i for i, m in enumerate(cycles(plain, 50)) if m is Mode.ARMED) < 20


def test_without_an_arm_request_nothing_is_ever_enabled():
    rt, mcu = make_runtime(arm=False)
    modes = cycles(rt, 300)
    assert not any(enabled(mcu.commands)) and not mcu.armed
    assert modes[-1] is Mode.IDLE and rt.supervisor.reason == "awaiting_arm"
    rt.request_arm()
    cycles(rt, rt.cfg.runtime.supervisor.arm_zero_cycles + 3)
    assert mcu.armed and enabled(mcu.commands)[-1]


def test_no_reference_refuses_an_arm_request():
    rt, mcu = make_runtime(arm=True, reference={"source": "none"})
    cycles(rt, 200)
    rt.request_arm()
    cycles(rt, 50)
    assert not any(enabled(mcu.commands)) and rt.supervisor.mode is Mode.IDLE
    assert rt.supervisor.reason == "no_reference"
    assert mcu.telemetry[-1].reason == StopReason.NO_REFERENCE and mcu.telemetry[-1].mode == RunMode.IDLE


@pytest.mark.parametrize("latching", [True, False], ids=["latching-mcu", "forgetful-mcu"])
def test_estop_opened_and_closed_never_drives_again_until_a_reset_then_an_arm(latching):
    """Whether or not the MCU keeps its latch, the runtime does not drive again on its own: an arm
    request is refused while latched, a reset never arms, and only an arm after the reset drives."""
    rt, mcu = make_runtime(arm=True, latching=latching)
    cycles(rt, 50)
    assert mcu.armed and rt.supervisor.armed
    mcu.estop_input(True)
    cycles(rt, 20)
    assert rt.supervisor.mode is Mode.ESTOP and not mcu.armed
    mcu.estop_input(False)
    n = len(mcu.commands)
    cycles(rt, 500)  # 5 s of the simulated clock with the loop closed again
    assert not any(enabled(mcu.commands[n:])) and not mcu.armed and mcu.estop is latching
    assert rt.supervisor.mode is Mode.ESTOP
    assert (mcu.telemetry[-1].mode, mcu.telemetry[-1].reason) == (RunMode.ESTOP, StopReason.ESTOP)
    rt.request_arm()  # refused: latched
    cycles(rt, 100)
    assert rt.supervisor.mode is Mode.ESTOP and not any(enabled(mcu.commands[n:]))
    assert not any(c.flags & CommandFlags.RESET for c in mcu.commands[n:])  # an arm never resets
    n = len(mcu.commands)
    rt.request_reset()
    cycles(rt, 200)
    flags = [c.flags for c in mcu.commands[n:]]
    assert flags[0] & CommandFlags.RESET and not any(f & CommandFlags.ENABLE for f in flags)
    assert not mcu.estop and not mcu.armed
    assert (rt.supervisor.mode, rt.supervisor.reason) == (Mode.IDLE, "reset")
    assert mcu.telemetry[-1].reason == StopReason.RESET
    assert [e.mode for e in rt.supervisor.resets] == ["done"]
    n = len(mcu.commands)
    rt.request_arm()
    cycles(rt, rt.cfg.runtime.supervisor.arm_zero_cycles + 5)
    first_enable = enabled(mcu.commands[n:]).index(True)
    assert first_enable >= rt.cfg.runtime.supervisor.arm_zero_cycles  # zero commands, then ENABLE
    assert mcu.armed and rt.supervisor.armed
    assert mcu.telemetry[-1].mode == RunMode.ARMED and mcu.telemetry[-1].reason == StopReason.NONE


def test_a_reset_while_the_estop_input_is_open_is_refused_with_the_mcus_reason():
    logs = []
    rt, mcu = make_runtime(arm=True)
    rt.log = rt.supervisor.log = rt.arming.log = logs.append
    cycles(rt, 30)
    mcu.estop_input(True)
    cycles(rt, 5)
    rt.request_reset()
    cycles(rt, 100)
    assert not mcu.armed and mcu.estop and rt.supervisor.mode is Mode.ESTOP and not rt.supervisor.resetting
    assert not any(enabled(mcu.commands[-100:]))
    assert any("refused by the MCU" in m and "input is open" in m for m in logs), logs
    assert not mcu.commands[-1].flags & CommandFlags.RESET  # the reset stopped after the refusal
    assert [e.mode for e in rt.supervisor.resets] == ["refused"]


def test_host_estop_latches_the_mcu_and_only_reset_then_arm_drives_again():
    rt, mcu = make_runtime(arm=True)
    cycles(rt, 30)
    rt.operator("estop")
    cycles(rt, 3)
    assert mcu.estop and not mcu.armed and mcu.commands[-1].flags & CommandFlags.ESTOP
    cycles(rt, 100)
    rt.operator("arm")
    cycles(rt, 30)
    assert not mcu.armed and mcu.estop and mcu.commands[-1].flags & CommandFlags.ESTOP
    rt.operator("reset")
    cycles(rt, 30)
    assert not mcu.estop and not mcu.armed and rt.supervisor.reason == "reset"
    rt.operator("arm")
    cycles(rt, 15)
    assert mcu.armed and not mcu.estop


def test_operator_disarm_holds_until_the_next_arm():
    rt, mcu = make_runtime(arm=True)
    cycles(rt, 30)
    rt.operator("disarm")
    cycles(rt, 200)
    assert not mcu.armed and rt.supervisor.mode is Mode.IDLE and rt.supervisor.reason == "operator"
    assert mcu.telemetry[-1].reason == StopReason.OPERATOR
    rt.operator("arm")
    cycles(rt, 15)
    assert mcu.armed


def test_a_latched_trip_ends_a_run_with_a_duration_and_waits_for_a_rearm_otherwise():
    rt, mcu = make_runtime(arm=True)
    cycles(rt, 30)
    rt.supervisor.trip("speed_limit", 0.3)
    cycles(rt, 100)
    assert not mcu.armed and rt.supervisor.latched
    assert mcu.telemetry[-1].mode == RunMode.TRIPPED and mcu.telemetry[-1].reason == StopReason.SPEED_LIMIT
    assert not rt.ends(0.0, 1.3, math.inf)  # until Ctrl-C: waits for the operator
    assert rt.ends(5.0, 1.3, math.inf) and rt.ended_by == "speed_limit"
    rt.request_arm()  # the operator re-arms: the limit is clear now
    cycles(rt, 15)
    assert mcu.armed


def test_telemetry_carries_the_supervisor_mode_and_reason_every_sample():
    rt, mcu = make_runtime(arm=False)
    cycles(rt, 40)
    rt.request_arm()
    cycles(rt, 40)
    modes = {(t.mode, t.reason) for t in mcu.telemetry}
    assert (RunMode.IDLE, StopReason.AWAITING_ARM) in modes and (RunMode.ARMED, StopReason.NONE) in modes


def test_udp_reference_is_clamped_by_the_reference_section_not_the_supervisor():
    """Issue 11: reference.max_steer_rate (not supervisor.max_steer_rate) bounds a UDP steering rate."""
    from jetson.runtime.nav.udp_reference import VelocityCommand

    ref = {"source": "udp", "udp_port": 0, "max_speed": 0.8, "max_steer_rate": 2.0,
           "max_accel": 0.0}  # the clamp alone (no speed ramp from rest)
    rt, _ = make_runtime(arm=False, reference=ref, supervisor={"max_steer_rate": 20.0})
    try:
        cycles(rt, 3)
        s = rt.estimator.state
        for cmd, want in ((VelocityCommand(3.0, None, 9.0), (0.8, 2.0)),
                          (VelocityCommand(-3.0, None, -9.0), (-0.8, -2.0)),
                          (VelocityCommand(0.5, None, 1.0), (0.5, 1.0))):
            rt.udp.latest, rt.udp.latest_ns = cmd, 10**18
            r = rt.reference(s, 10**18)
            assert (r.v, r.omega) == pytest.approx(want)
    finally:
        rt.udp.close()


def test_a_run_that_tracked_under_90_percent_of_its_duration_fails_and_says_why():
    from jetson.runtime.run_command import EXIT_OK, EXIT_SHORT, outcome

    rt, _ = make_runtime(arm=True)
    cycles(rt, 30)
    short = {"armed_cycles": 170, "reference_time_s": 1.7, "supervisor_trips": {"stale_feedback": 12}}
    code, why = outcome(short, rt, 10.0)
    assert code == EXIT_SHORT and "tracked 1.7 s of 10 s" in why and "stale_feedback x12" in why
    assert outcome(dict(short, reference_time_s=9.2), rt, 10.0) == (EXIT_OK, "")


def test_the_terminal_keys_become_operator_requests():
    import os
    import termios

    from jetson.runtime.console import Console

    master, slave = os.openpty()
    stream = os.fdopen(slave, "rb", buffering=0)
    try:
        before = termios.tcgetattr(slave)
        with Console(stream) as console:
            assert console.active and termios.tcgetattr(slave)[3] != before[3]  # cbreak: no echo, no lines
            assert console.poll() == ""
            for keys, request in ((b"a", "arm"), (b"d", "disarm"), (b" ", "estop"), (b"E", "estop"),
                                  (b"x", ""), (b"ad", "disarm"), (b"a e", "estop")):
                os.write(master, keys)
                assert console.poll() == request, keys
        assert termios.tcgetattr(slave) == before  # restored
        with open(os.devnull) as null:
            assert not Console(null).active  # not a terminal: no keys, nothing read
    finally:
        stream.close()
        os.close(master)


def test_the_navigation_input_arms_disarms_estops_and_resets_only_where_allowed():
    import json
    import socket
    import time

    def udp_runtime(**ref):
        rt, mcu = make_runtime(arm=False, reference={"source": "udp", "udp_port": 0, **ref})
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send(obj) -> None:
            if obj.get("arm") or obj.get("reset"):
                obj = {**obj, "t": time.time()}
            tx.sendto(json.dumps(obj).encode(), rt.udp.address)
            wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")

        return rt, mcu, send, tx

    rt, mcu, send, tx = udp_runtime()  # the defaults: a navigation input may only stop
    try:
        cycles(rt, 30)
        send({"arm": True})
        cycles(rt, 15)
        assert not mcu.armed and rt.arming.refused == {"arm from udp": 1}
    finally:
        tx.close()
        rt.udp.close()
    rt, mcu, send, tx = udp_runtime(remote_arm=True, remote_reset=True)
    try:
        cycles(rt, 30)
        assert rt.supervisor.mode is Mode.IDLE and not any(enabled(mcu.commands))
        send({"arm": True})
        cycles(rt, 15)
        assert mcu.armed
        send({"estop": True})
        cycles(rt, 3)
        assert mcu.estop and not mcu.armed and mcu.commands[-1].flags & CommandFlags.ESTOP
        send({"arm": True})
        cycles(rt, 15)
        assert mcu.estop and not mcu.armed  # an arm never resets
        send({"reset": True})
        cycles(rt, 15)
        assert not mcu.estop and not mcu.armed and rt.supervisor.reason == "reset"
        send({"arm": True})
        cycles(rt, 15)
        assert mcu.armed
        send({"disarm": True})
        cycles(rt, 3)
        assert not mcu.armed and rt.supervisor.reason == "operator"
    finally:
        tx.close()
        rt.udp.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_reference_is_rejected_by_the_controller_and_nothing_moves(bad):
    """The runtime's one controller call (``update``) sanitises: a non-finite ẇ_r reaching it
    gives a rejected result, the supervisor trips, the command carries zero duty and no ENABLE."""
    rt, mcu = make_runtime(arm=True)
    cycles(rt, rt.cfg.runtime.supervisor.arm_zero_cycles + 20)
    assert mcu.armed and rt.supervisor.mode is Mode.ARMED
    sample = rt.trajectory.sample
    seen = []
    real_update = rt.controller.update

    def update(*args, **kw):
        seen.append(r := real_update(*args, **kw))
        return r

    rt.controller.update = update
    rt.trajectory = SimpleNamespace(sample=lambda t: dataclasses.replace(sample(t), v_dot=bad))
    cycles(rt, 5)
    assert seen and seen[0].rejected and seen[0].torque_drive == 0.0 and seen[0].torque_steer == 0.0
    assert rt.supervisor.mode is not Mode.ARMED and rt.supervisor.reason == "nonfinite"
    last = mcu.commands[-1]
    assert not last.flags & CommandFlags.ENABLE and last.drive_duty == 0 and last.steer_duty == 0
