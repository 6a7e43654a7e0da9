"""A navigation input's speed rises within [reference] max_accel (jetson.reference.launch.RisingSpeedLimit,
wired in runner.py's navigation reference): a UDP step from rest to 1 m/s reaches the controller as a
ramp of 1 m/s^2, with no wheelspin, and a stop reaches it at once. The whole runtime cycle against the
firmware's model on the in-process board (test_arming's), over a real UDP socket."""

from __future__ import annotations

import json
import socket

import pytest
from test_arming import PERIOD_NS, make_runtime, steps

from jetson.runtime.control_loop.supervisor import Mode
from tests.support.waiting import wait_readable

pytestmark = pytest.mark.timeout(60)


def drive(max_accel: float | None, seconds: float, v: float = 1.0, then_stop: bool = False
          ) -> tuple[list, object]:
    """v_r of every armed cycle while the UDP input asks ``v`` (re-sent at 10 Hz, within its timeout);
    ``then_stop``: a ``v = 0`` datagram last. (v_r list, runtime)."""
    ref = {"source": "udp", "udp_port": 0} | ({} if max_accel is None else {"max_accel": max_accel})
    rt, _ = make_runtime(arm=True, reference=ref)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v_r: list[float] = []

    def send(speed: float) -> None:
        tx.sendto(json.dumps({"v": speed, "delta": 0.0}).encode(), rt.udp.address)
        wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")

    def cycle() -> None:
        step, = steps(rt, 1)
        if step.mode is Mode.ARMED:
            v_r.append(step.record.v_r)

    try:
        while rt.supervisor.mode is not Mode.ARMED:
            cycle()
        v_r.clear()
        for k in range(round(seconds * 1e9 / PERIOD_NS)):
            if k % 10 == 0:
                send(v)
            cycle()
        if then_stop:
            send(0.0)
            cycle()
    finally:
        rt.udp.close()
        tx.close()
    return v_r, rt


def test_a_udp_step_to_1_m_s_ramps_at_max_accel_without_wheelspin_and_a_stop_is_at_once():
    v_r, rt = drive(None, 1.5, then_stop=True)  # the default: 1 m/s^2
    rising, dt = v_r[:-1], PERIOD_NS * 1e-9
    assert all(v <= 1.0 * (k + 1) * dt + 1e-9 for k, v in enumerate(rising))  # never ahead of 1 m/s^2
    steps = [b - a for a, b in zip(rising, rising[1:], strict=False)]
    assert min(steps) >= 0.0 and max(steps) <= 2 * dt + 1e-9  # (a cycle without a new feedback holds)
    reached = next(k for k, v in enumerate(rising) if v >= 1.0 - 1e-9)
    assert 0.9 <= reached * PERIOD_NS * 1e-9 <= 1.2  # 1 m/s after about 1 s
    assert v_r[-1] == 0.0  # the stop: the next cycle's reference is rest
    assert "wheelspin" not in [e.reason for e in rt.supervisor.events]


def test_with_max_accel_0_the_speed_arrives_as_it_is_sent():
    v_r, _ = drive(0.0, 0.2)
    assert v_r[0] == pytest.approx(1.0)
