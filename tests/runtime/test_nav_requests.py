"""The operator's requests on their way to the MCU: an e-stop is always sent before a later arm can
clear it, a batch of requests is de-duplicated, and a flood of requests is logged at a bounded rate
(against the runtime's fake MCU of test_arming)."""

from __future__ import annotations

import json
import socket
import time

import pytest
from test_arming import cycles, make_runtime

from jetson.runtime.nav_input import NavInput, batch_requests
from jetson.runtime.supervisor import Mode
from protocol import CommandFlags

pytestmark = pytest.mark.timeout(30)


def test_an_estop_followed_by_an_arm_before_the_next_cycle_reaches_the_mcu_and_holds():
    rt, mcu = make_runtime(arm=True)
    cycles(rt, 30)
    assert mcu.armed
    n = len(mcu.commands)
    rt.operator("estop")
    rt.operator("arm")  # before any Command carried the e-stop: ignored
    cycles(rt, 100)
    assert any(c.flags & CommandFlags.ESTOP for c in mcu.commands[n:n + 1])  # the very next Command
    assert mcu.estop and not mcu.armed and rt.supervisor.mode is Mode.ESTOP
    rt.operator("arm")  # now it was sent: this arm resets the latch
    cycles(rt, rt.cfg.runtime.supervisor.arm_zero_cycles + 10)
    assert mcu.armed and not mcu.estop


def test_within_one_batch_an_estop_drops_every_later_arm_and_duplicates_are_one_request():
    assert batch_requests(["arm", "arm", "arm"]) == ["arm"]
    assert batch_requests(["estop", "arm", "disarm", "arm", "estop"]) == ["estop", "disarm", "estop"]
    assert batch_requests(["arm", "disarm", "arm"]) == ["arm", "disarm", "arm"]
    nav = NavInput(timeout_s=0.5, steer_limit=0.7)
    for name in ("disarm", "disarm", "estop", "arm", "arm"):
        nav.request(name)
    assert nav.take_requests() == ["disarm", "estop"]


@pytest.fixture
def udp_runtime():
    """(runtime on the UDP input, its fake MCU, send(*objects): datagrams delivered before the next cycle)."""
    rt, mcu = make_runtime(arm=False, reference={"source": "udp", "udp_port": 0})
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(*objs) -> None:
        for obj in objs:
            tx.sendto(json.dumps(obj).encode(), rt.udp.address)
        time.sleep(0.005)

    yield rt, mcu, send
    tx.close()
    rt.udp.close()


def test_an_estop_and_an_arm_in_one_datagram_burst_reach_the_mcu_estop_first(udp_runtime):
    """Read in one poll (one batch: the arm is dropped) or in two (the e-stop was sent in between):
    either way a Command with ESTOP goes out before any ENABLE."""
    rt, mcu, send = udp_runtime
    send({"arm": True})
    cycles(rt, 20)
    assert mcu.armed
    n = len(mcu.commands)
    send({"estop": True}, {"arm": True})
    cycles(rt, 50)
    flags = [c.flags for c in mcu.commands[n:]]
    estops = [i for i, f in enumerate(flags) if f & CommandFlags.ESTOP]
    enables = [i for i, f in enumerate(flags) if f & CommandFlags.ENABLE]
    assert estops and (not enables or estops[0] < enables[0]), flags


def test_a_flood_of_arm_requests_is_logged_at_a_bounded_rate(udp_runtime):
    rt, mcu, send = udp_runtime
    lines: list[str] = []
    rt.log = lines.append
    for _ in range(10):
        send(*[{"arm": True}] * 20)
        cycles(rt, 1)
    assert mcu.commands and rt.supervisor.granted
    assert sum("operator: arm" in m for m in lines) == 1, lines


def test_a_navigation_input_that_fails_to_close_never_costs_the_summary():
    lines: list[str] = []
    rt, mcu = make_runtime(arm=False, reference={"source": "udp", "udp_port": 0})
    rt.log = lines.append
    real_close = rt.nav.close

    def close() -> None:
        real_close()
        raise RuntimeError("rospy is shutting down")

    rt.nav.close = close
    summary = rt.run(duration_s=0, should_stop=lambda: True)  # one cycle
    assert summary["udp"]["accepted"] == 0 and rt.summary is summary
    assert [m for m in lines if "closing the udp input" in m] == [
        "runtime: closing the udp input: RuntimeError: rospy is shutting down"]
