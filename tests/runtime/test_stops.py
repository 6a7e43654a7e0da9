"""Stops that hold against races, restarts and remote sources (PROTOCOL.md 6,
jetson.runtime.control_loop.arming), on the simulated clock of test_arming against the firmware's model: a
reset is its own act, arm requests expire, a stop wins, remote sources only stop, protective stops resume only
within the resume window, and the Mega's command lag and link faults trip."""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import pytest
from test_arming import Mcu, cycles, enabled, make_runtime

from jetson.runtime.configuration.settings import SupervisorConfig
from jetson.runtime.control_loop.arming import Request, Source
from jetson.runtime.control_loop.supervisor import Mode, Supervisor
from jetson.runtime.nav.nav_input import NavInput
from protocol import CommandFlags
from tests.support.waiting import wait_readable

pytestmark = pytest.mark.timeout(60)


def armed_runtime(**overrides):
    rt, mcu = make_runtime(arm=True, **overrides)
    cycles(rt, 30)
    assert mcu.armed and rt.supervisor.armed
    return rt, mcu


def never_enabled_after(mcu, n: int) -> bool:
    return not any(enabled(mcu.commands[n:])) and not mcu.armed


# -- reset is its own act; closing the loop never restarts --------------------------------------------

@pytest.mark.parametrize("key", ["arm", "reset"])
@pytest.mark.parametrize("delay_ms", [0, 5, 10, 20, 50])
def test_closing_the_loop_just_after_an_arm_or_reset_request_never_restarts(key, delay_ms):
    """An arm never resets; a reset's RESET edge reaches the Mega before the input has been closed
    100 ms: refused, and the RESET held across the closing does nothing. Latched and disarmed."""
    rt, mcu = armed_runtime()
    mcu.estop_input(True)
    cycles(rt, 10)
    n = len(mcu.commands)
    rt.operator(key)
    cycles(rt, delay_ms // 10)
    mcu.estop_input(False)
    cycles(rt, 300)
    assert never_enabled_after(mcu, n) and mcu.estop and rt.supervisor.mode is Mode.ESTOP
    resets = [c for c in mcu.commands[n:] if c.flags & CommandFlags.RESET]
    assert (not resets) if key == "arm" else [e.mode for e in rt.supervisor.resets] == ["refused"]


def test_a_stream_of_arm_and_reset_requests_while_the_loop_closes_never_restarts():
    rt, mcu = armed_runtime()
    mcu.estop_input(True)
    cycles(rt, 10)
    n = len(mcu.commands)
    for k in range(100):
        rt.operator("arm")
        if k == 3:
            mcu.estop_input(False)
        cycles(rt, 1)
    assert never_enabled_after(mcu, n) and mcu.estop
    for _ in range(30):  # even resets mixed in: a reset ends disarmed, and the arm of a batch loses to it
        rt.submit([Request("arm", Source.TERMINAL), Request("reset", Source.TERMINAL)])
        cycles(rt, 1)
    assert never_enabled_after(mcu, n)


def test_arm_at_start_with_an_estop_latched_at_the_mega_never_resets_it():
    rt, mcu = make_runtime(arm=False)
    mcu.estop_input(True)  # an operator's e-stop, then the runtime died and restarts with --arm
    mcu.estop_input(False)
    lines: list[str] = []
    rt, _ = make_runtime(arm=True, mcu=mcu)  # the same Mega, a new runtime
    rt.log = rt.supervisor.log = rt.arming.log = lines.append
    cycles(rt, 1000)  # 10 s
    assert never_enabled_after(mcu, 0) and mcu.estop and rt.start_refused == "estop_latched"
    assert any("e-stop latched at the Mega: press r to reset" in m for m in lines)
    assert not rt.ends(0.0, 10.0, math.inf) and rt.ends(25.0, 10.0, math.inf)  # --duration: exit 4
    from jetson.runtime.run_command import EXIT_NEVER_ARMED, outcome
    assert outcome({"armed_cycles": 0}, rt, 25.0)[0] == EXIT_NEVER_ARMED
    rt.operator("reset")
    cycles(rt, 20)
    assert not mcu.estop and not mcu.armed
    rt.operator("arm")
    cycles(rt, 20)
    assert mcu.armed


@pytest.mark.parametrize("phase_ms", [0, 3, 7])
def test_the_megas_reset_button_clears_the_latch_and_the_robot_stays_disarmed(phase_ms):
    """One press is enough, whenever in the period it lands: the Log(RESET, BUTTON) comes in the same
    read as the Feedback sampled before it, still latched, whose ESTOP bit must not latch again."""
    rt, mcu = armed_runtime()
    mcu.estop_input(True)
    cycles(rt, 5)
    mcu.estop_input(False)
    cycles(rt, 20)  # 200 ms: settled
    n = len(mcu.commands)
    rt.clock.advance(phase_ms * 1_000_000)  # the press this far into a period
    mcu.reset_button(True)
    cycles(rt, 5)
    mcu.reset_button(False)
    cycles(rt, 100)
    assert not mcu.estop and never_enabled_after(mcu, n)
    assert (rt.supervisor.mode, rt.supervisor.reason) == (Mode.IDLE, "reset")
    assert rt.supervisor.resets[-1].reason == "the Mega's reset button"


# -- remote sources: stop always, arm or reset only where allowed, never over a local stop ---------------

@pytest.fixture
def udp_runtime():
    """(runtime on the UDP input allowed to arm and reset, its MCU, send(obj, stamp=True), socket)."""
    rt, mcu = make_runtime(arm=False, reference={"source": "udp", "udp_port": 0, "remote_arm": True,
                                                 "remote_reset": True})
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(obj, stamp: bool = True) -> bytes:
        data = json.dumps({**obj, **({"t": time.time()} if stamp else {})}).encode()
        tx.sendto(data, rt.udp.address)
        wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")  # before the next cycle
        return data

    cycles(rt, 5)  # the link's handshake
    yield rt, mcu, send, tx
    tx.close()
    rt.udp.close()


def test_a_terminal_estop_is_not_cleared_by_udp_arm_or_reset_even_when_allowed(udp_runtime):
    rt, mcu, send, _ = udp_runtime
    send({"arm": True})
    cycles(rt, 20)
    assert mcu.armed
    rt.operator("estop")
    cycles(rt, 5)
    n = len(mcu.commands)
    for obj in ({"reset": True}, {"arm": True}, {"reset": True}):
        send(obj)
        cycles(rt, 20)
    assert never_enabled_after(mcu, n) and mcu.estop
    assert all(c.flags & CommandFlags.ESTOP for c in mcu.commands[n:])  # the host's e-stop still stands
    assert rt.arming.refused == {"reset from udp": 2, "arm from udp": 1}
    rt.operator("reset")  # the terminal may
    cycles(rt, 20)
    assert not mcu.estop and rt.supervisor.reason == "reset"


def test_a_terminal_estop_is_not_cleared_by_ros_requests_even_when_allowed():
    rt, mcu = make_runtime(arm=True, reference={"remote_arm": True, "remote_reset": True})
    ros = NavInput(timeout_s=0.5, steer_limit=0.7)
    ros.name = "ros"  # the ROS node's input: the same requests, a remote source
    rt.nav = ros
    cycles(rt, 30)
    assert mcu.armed
    rt.operator("estop")
    cycles(rt, 3)
    n = len(mcu.commands)
    for k in range(12):  # /clmr/arm and /clmr/reset racing the e-stop, 0-100 ms after it
        ros.request("reset" if k % 2 else "arm")
        cycles(rt, 1)
    cycles(rt, 50)
    assert never_enabled_after(mcu, n) and mcu.estop
    assert set(rt.arming.refused) == {"arm from ros", "reset from ros"}


def test_an_mcu_estop_is_not_reset_by_a_remote_source(udp_runtime):
    rt, mcu, send, _ = udp_runtime
    send({"arm": True})
    cycles(rt, 20)
    mcu.estop_input(True)
    cycles(rt, 3)
    mcu.estop_input(False)
    cycles(rt, 30)
    send({"reset": True})
    cycles(rt, 20)
    assert mcu.estop and rt.arming.owner is Source.MCU and rt.arming.refused == {"reset from udp": 1}


def test_a_remote_estop_may_be_reset_remotely_only_where_allowed(udp_runtime):
    rt, mcu, send, _ = udp_runtime
    send({"arm": True})
    cycles(rt, 20)
    send({"estop": True})
    cycles(rt, 5)
    send({"reset": True})
    cycles(rt, 20)
    assert not mcu.estop and not mcu.armed and rt.supervisor.reason == "reset"


def test_a_replayed_arm_datagram_does_nothing(udp_runtime):
    rt, mcu, send, tx = udp_runtime
    data = send({"arm": True})
    cycles(rt, 20)
    assert mcu.armed
    send({"disarm": True}, stamp=False)
    cycles(rt, 5)
    assert not mcu.armed
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the same bytes from another local process
    try:
        for _ in range(3):
            other.sendto(data, rt.udp.address)
            wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")
            cycles(rt, 20)
    finally:
        other.close()
    assert not mcu.armed and rt.udp.counters()["rejections"].get("replayed") == 3
    send({"arm": True}, stamp=False)  # unstamped
    cycles(rt, 20)
    assert not mcu.armed and rt.udp.counters()["rejections"].get("unstamped") == 1
    tx.sendto(json.dumps({"arm": True, "t": time.time() - 5}).encode(), rt.udp.address)  # stale
    wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")
    cycles(rt, 20)
    assert not mcu.armed and rt.udp.counters()["rejections"].get("stale_stamp") == 1


def test_in_one_datagram_a_stop_wins_and_only_true_or_1_counts(udp_runtime):
    rt, mcu, send, _ = udp_runtime
    send({"arm": True})
    cycles(rt, 20)
    assert mcu.armed
    send({"estop": True, "arm": True})
    cycles(rt, 5)
    assert mcu.estop and not mcu.armed
    rt.operator("reset")
    cycles(rt, 20)
    send({"arm": True})
    cycles(rt, 20)
    assert mcu.armed
    send({"estop": 1}, stamp=False)
    cycles(rt, 5)
    assert mcu.estop
    before = rt.udp.counters()["rejections"].get("bad_request", 0)
    for bad in ({"estop": "yes"}, {"arm": False}, {"disarm": 2}, {"estop": 1.0}):
        send(bad, stamp=False)
        cycles(rt, 2)
    assert rt.udp.counters()["rejections"].get("bad_request", 0) - before == 4


def test_remote_sources_only_stop_by_default():
    rt, mcu = make_runtime(arm=True)
    ros = NavInput(timeout_s=0.5, steer_limit=0.7)
    ros.name = "ros"
    rt.nav = ros
    cycles(rt, 30)
    ros.request("disarm")
    cycles(rt, 3)
    assert not mcu.armed
    ros.request("arm")
    cycles(rt, 20)
    assert not mcu.armed and "remote_arm is false" in rt.arming.last_refusal


# -- arm requests expire; protective stops resume only within the window -------------------------------

def test_an_arm_request_during_an_8_s_outage_never_moves_the_robot_after_it():
    rt, mcu = armed_runtime()
    mcu.silent = True
    cycles(rt, 300)
    for _ in range(10):  # the arm key pressed again and again during the outage
        rt.operator("arm")
        cycles(rt, 50)
    mcu.silent = False
    n = len(mcu.commands)
    cycles(rt, 300)
    assert never_enabled_after(mcu, n)
    assert rt.supervisor.reason == "outage" and not rt.supervisor.granted


def _lose_the_link(rt, mcu) -> None:
    mcu.silent = True
    cycles(rt, 60)  # 0.6 s: past the link's dead time
    assert not rt.link.up
    mcu.silent = False


def _estop_then_reset(rt, mcu) -> None:
    rt.operator("estop")
    cycles(rt, 20)
    rt.operator("reset")  # its own act: it never arms, and neither does the start's request after it


@pytest.mark.parametrize("stop, reason", [
    (_lose_the_link, "awaiting_arm"),
    (_estop_then_reset, "reset"),
    (lambda rt, mcu: rt.operator("disarm"), "operator"),
], ids=["link_loss", "estop_then_reset", "disarm"])
def test_a_stop_while_the_starts_arm_waits_at_rest_drops_it(stop, reason):
    """``--arm`` waits, standing, for the gyro's bias (an IMU fitted); a link loss, an e-stop and its
    reset, or a disarm meanwhile forgets that request like any pending arm: nothing drives until a
    new arm request, which then arms. Without the stop the same start arms by itself."""
    lines: list[str] = []
    rt, mcu = make_runtime(arm=True, mcu=Mcu(imu=True))
    rt.log = lines.append
    cycles(rt, 50)  # the link up, the request held (the bias needs the robot at rest for seconds)
    assert rt.link.up and not rt.supervisor.armed and not any(enabled(mcu.commands))
    stop(rt, mcu)
    modes = cycles(rt, 800)  # 8 s: the start alone would have armed within the first 4
    assert Mode.ARMED not in modes and never_enabled_after(mcu, 0)
    assert rt.supervisor.reason == reason
    assert sum("--arm's request" in m and "dropped" in m for m in lines) == 1
    rt.operator("arm")
    cycles(rt, 20)
    assert mcu.armed and rt.supervisor.armed
    plain, plain_mcu = make_runtime(arm=True, mcu=Mcu(imu=True))
    assert Mode.ARMED in cycles(plain, 900) and plain_mcu.armed


@pytest.mark.parametrize("stop", ["disarm", "estop"])
def test_a_stop_before_the_first_connection_drops_the_starts_arm(stop):
    """``--arm`` is made at the first connection; a disarm or an e-stop (then reset) while the link
    is not yet up forgets it like any pending arm: nothing drives until a new arm request. Without
    the stop the same start arms once the link comes up."""
    lines: list[str] = []
    rt, mcu = make_runtime(arm=True)
    rt.log = lines.append
    mcu.silent = True  # the Mega not answering yet
    cycles(rt, 30)
    assert not rt.link.up
    rt.operator(stop)
    cycles(rt, 10)
    if stop == "estop":
        rt.operator("reset")
    mcu.silent = False
    modes = cycles(rt, 300)
    assert rt.link.up and Mode.ARMED not in modes and never_enabled_after(mcu, 0)
    assert sum("--arm's request" in m and "dropped" in m for m in lines) == 1
    rt.operator("arm")
    cycles(rt, 20)
    assert mcu.armed and rt.supervisor.armed
    plain, plain_mcu = make_runtime(arm=True)
    plain_mcu.silent = True
    cycles(plain, 40)
    plain_mcu.silent = False
    assert Mode.ARMED in cycles(plain, 300) and plain_mcu.armed


def test_an_arm_request_expires_after_its_timeout():
    sup = Supervisor(SupervisorConfig(arm_request_timeout_s=1.0), 50_000, 0.87)
    sup.request_arm(0.0)
    for k in range(12):  # the link connected but no feedback yet (a slow handshake)
        sup.assess(0.1 * k, True, math.inf, None)
    assert not sup.arm_pending and not sup.granted


def test_a_short_outage_resumes_by_itself_and_a_long_one_needs_a_new_arm():
    rt, mcu = armed_runtime()
    mcu.silent = True
    cycles(rt, 30)  # 0.3 s < resume_window_s 0.5 s
    mcu.silent = False
    cycles(rt, 40)  # the link's reconnect (backoff, handshake), then the resume
    assert mcu.armed and rt.supervisor.armed
    mcu.silent = True
    cycles(rt, 80)  # 0.8 s
    mcu.silent = False
    n = len(mcu.commands)
    cycles(rt, 100)
    assert never_enabled_after(mcu, n) and rt.supervisor.reason == "outage"
    rt.operator("arm")
    cycles(rt, 20)
    assert mcu.armed


def test_a_host_frozen_past_the_resume_window_needs_a_new_arm():
    rt, mcu = armed_runtime()
    cycles(rt, 1, skipped=99)  # SIGSTOP for 1 s: the next cycle's deadline is 100 periods on
    n = len(mcu.commands)
    cycles(rt, 100)
    assert never_enabled_after(mcu, n) and rt.supervisor.reason == "outage"


def test_an_mcu_restart_withdraws_the_grant():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=1), 50_000, 0.87)
    sup.request_arm()
    from test_units import state
    sup.assess(0.0, True, 1000, state(samples=1))
    sup.assess(0.01, True, 1000, state(samples=2))
    assert sup.armed
    sup.mcu_restarted(0.02, "the MCU clock went back (restarted)")
    assert sup.mode is Mode.IDLE and sup.reason == "outage" and not sup.granted


# -- the Mega's command lag and link faults ----------------------------------------------------------

def test_command_lag_trips_within_100_ms_of_passing_its_limit_and_drops_the_backlog():
    rt, mcu = armed_runtime()
    limit_ms = rt.arming.health.limit_ms
    assert limit_ms == 30.0  # auto at 100 Hz: 3 periods, at least 30 ms
    mcu.latency_s = 0.2  # Commands now reach the Mega 200 ms late
    modes = cycles(rt, 30)
    tripped = modes.index(Mode.TRIPPED)
    assert rt.supervisor.reason == "command_lag"
    # the oldest pending Command passes 30 ms at the 4th cycle; the trip follows 3 cycles over it
    assert (tripped + 1) * 10 - limit_ms <= 100
    assert mcu.discards >= 1 and not mcu.armed


def test_link_faults_trip_when_the_megas_rx_counters_keep_rising_not_on_one_burst():
    rt, mcu = armed_runtime()
    mcu.frame_errors(40)  # one burst of noise
    cycles(rt, 100)
    assert rt.supervisor.armed
    modes = []
    for _ in range(60):  # frames lost every cycle
        mcu.frame_errors(1)
        modes += cycles(rt, 1)
    assert Mode.TRIPPED in modes and rt.supervisor.reason == "link_faults"
    assert modes.index(Mode.TRIPPED) <= 45  # 3 windows of 100 ms (and the one under way)


# -- the control socket of clmr reset ---------------------------------------------------------------

def test_clmr_reset_over_the_control_socket_resets_and_is_logged_with_its_source(tmp_path):
    from jetson.runtime.mcu_link.control_socket import ask

    path = tmp_path / "ctl.sock"
    rt, mcu = make_runtime(arm=True, loop={"telemetry_hz": 25.0, "control_socket": str(path)})
    assert rt.control is not None and oct(path.stat().st_mode & 0o777) == "0o660"
    cycles(rt, 30)
    rt.operator("estop")
    cycles(rt, 20)
    replies: list[dict] = []
    asker = threading.Thread(target=lambda: replies.append(ask(path, "reset", timeout_s=5.0)))
    asker.start()
    deadline = time.monotonic() + 5.0
    while asker.is_alive() and time.monotonic() < deadline:
        cycles(rt, 1)
        time.sleep(0.001)  # a cycle a millisecond: the asker's thread runs in between
    asker.join()
    assert replies and replies[0]["accepted"], replies
    cycles(rt, 20)
    assert not mcu.estop and not mcu.armed
    last = rt.supervisor.resets[-1]
    assert last.mode == "done" and last.reason.startswith("control (uid ")
    status = []
    asker = threading.Thread(target=lambda: status.append(ask(path, "status")))
    asker.start()
    while asker.is_alive():
        cycles(rt, 1)
        time.sleep(0.001)  # a cycle a millisecond: the asker's thread runs in between
    assert status[0]["mode"] == "idle" and status[0]["reason"] == "reset" and not status[0]["accepted"]
    rt.control.close()
    assert not path.exists()
