"""The operator's requests on their way to the MCU: an e-stop is always sent before a later arm can
clear it, a batch of requests is de-duplicated, and a flood of requests is logged at a bounded rate
(against the runtime's fake MCU of test_arming)."""

from __future__ import annotations

import json
import socket
import time

import pytest
from test_arming import cycles, make_runtime

from jetson.runtime.control_loop.supervisor import Mode
from jetson.runtime.nav.nav_input import NavInput, batch_requests
from protocol import CommandFlags
from tests.support.waiting import wait_readable

pytestmark = pytest.mark.timeout(30)


def test_an_estop_followed_by_a_reset_before_the_next_cycle_reaches_the_mcu_and_holds():
    rt, mcu = make_runtime(arm=True)
    cycles(rt, 30)
    assert mcu.armed
    n = len(mcu.commands)
    rt.operator("estop")
    rt.operator("reset")  # before any Command carried the e-stop: refused
    cycles(rt, 100)
    assert any(c.flags & CommandFlags.ESTOP for c in mcu.commands[n:n + 1])  # the very next Command
    assert mcu.estop and not mcu.armed and rt.supervisor.mode is Mode.ESTOP
    assert rt.arming.refused == {"reset from terminal": 1}
    rt.operator("reset")  # now it was sent: this reset clears the latch
    cycles(rt, 20)
    assert not mcu.estop and not mcu.armed and rt.supervisor.reason == "reset"
    rt.operator("arm")
    cycles(rt, rt.cfg.runtime.supervisor.arm_zero_cycles + 10)
    assert mcu.armed and not mcu.estop


def test_within_one_batch_duplicates_are_one_request_and_a_stop_wins():
    from jetson.runtime.control_loop.arming import Request, Source, winner

    assert batch_requests(["arm", "arm", "arm"]) == ["arm"]
    assert batch_requests(["estop", "arm", "disarm", "arm", "estop"]) == ["estop", "arm", "disarm", "arm",
                                                                          "estop"]
    nav = NavInput(timeout_s=0.5, steer_limit=0.7)
    for name in ("disarm", "disarm", "estop", "arm", "arm"):
        nav.request(name)
    assert nav.take_requests() == ["disarm", "estop", "arm"]
    for batch, want in ((["arm", "estop"], "estop"), (["arm", "reset"], "reset"),
                        (["arm", "disarm"], "disarm"), (["reset", "disarm", "estop", "arm"], "estop"),
                        (["arm"], "arm"), ([], None)):
        got = winner([Request(k, Source.UDP) for k in batch])
        assert (got.kind if got else None) == want, batch


@pytest.fixture
def udp_runtime():
    """(runtime on the UDP input, its fake MCU, send(*objects): datagrams delivered before the next cycle)."""
    rt, mcu = make_runtime(arm=False, reference={"source": "udp", "udp_port": 0, "remote_arm": True})
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(*objs) -> None:
        for obj in objs:
            stamp = {"t": time.time()} if obj.get("arm") else {}
            tx.sendto(json.dumps({**obj, **stamp}).encode(), rt.udp.address)
        wait_readable(rt.udp.sock, 1.0, "the datagrams at the runtime's UDP input")

    cycles(rt, 5)  # the link's handshake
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
    assert sum("udp: arm" in m for m in lines) == 1, lines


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
