"""The UDP input both ways: odometry and status back to the sender (or a configured address) at the
configured rate, AckermannDrive field names, rejections counted per reason in the summary."""

from __future__ import annotations

import errno
import json
import math
import socket
import time

import pytest
from test_arming import cycles, make_runtime

from jetson.config import ConfigError
from jetson.runtime.logs.run_summary import format_summary
from jetson.runtime.nav.nav_stamps import wall_ns
from jetson.runtime.nav.udp_reference import UDP_ARM_HINT, reply_address
from tests.support.waiting import wait_readable

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def client():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.0)
    yield s
    s.close()


UDP = {"source": "udp", "udp_port": 0, "remote_arm": True}  # the UDP input, allowed to arm


def send(sock, rt, obj) -> None:
    if isinstance(obj, dict) and obj.get("arm"):
        obj = {**obj, "t": time.time()}  # an arm is stamped (the input rejects replays)
    sock.sendto(obj if isinstance(obj, bytes) else json.dumps(obj).encode(), rt.udp.address)
    wait_readable(rt.udp.sock, 1.0, "the datagram at the runtime's UDP input")  # before the next cycle


def replies(sock) -> list[dict]:
    out = []
    while True:
        try:
            out.append(json.loads(sock.recv(4096)))
        except BlockingIOError:
            return out


def test_the_sender_gets_odometry_and_status_at_the_reply_rate(client):
    rt, mcu = make_runtime(arm=False, reference={**UDP, "udp_reply_hz": 20.0})
    try:
        cycles(rt, 20)
        assert replies(client) == []  # nobody to answer yet
        send(client, rt, {"arm": True})
        cycles(rt, 100)  # 1 s of cycles at 100 Hz
        got = replies(client)
        assert 18 <= len(got) <= 21  # 20 Hz of run time
        last = got[-1]
        assert last["status"]["mode"] == "armed" and last["status"]["link_up"] is True
        assert last["status"]["accepted"] == 1 and last["status"]["rejected"] == 0
        assert {"x", "y", "theta", "v", "yaw_rate", "delta", "omega", "t", "travel"} <= set(last["odom"])
        assert {"period_error_us", "compute_us", "missed", "reason", "reference"} <= set(last["status"])
        assert got[0]["status"]["mode"] in ("idle", "starting")
        assert last["status"]["reference"] == "udp_timeout"  # armed, no motion command: a stop
    finally:
        rt.udp.close()


def test_replies_go_to_the_configured_address_without_a_datagram_first(client):
    to = f"127.0.0.1:{client.getsockname()[1]}"
    rt, _ = make_runtime(reference={**UDP, "udp_reply_hz": 50.0, "udp_reply_to": to})
    try:
        cycles(rt, 50)
        got = replies(client)
        assert len(got) >= 20 and got[-1]["status"]["mode"] == "idle"
        assert "odometry and status to 127.0.0.1" in rt.udp.describe()
        assert rt.nav is rt.udp and rt.nav.arm_hint() == UDP_ARM_HINT
    finally:
        rt.udp.close()


def test_no_replies_at_rate_zero(client):
    rt, _ = make_runtime(reference={**UDP, "udp_reply_hz": 0.0})
    try:
        send(client, rt, {"v": 0.0, "delta": 0.0})
        cycles(rt, 50)
        assert replies(client) == [] and rt.udp.counters()["replies"] == 0
    finally:
        rt.udp.close()


@pytest.mark.parametrize("text", ["127.0.0.1", ":80", "host:0", "host:port", "h:70000", "::1:47801"])
def test_a_malformed_or_not_ipv4_reply_address_is_a_config_error(text):
    """The socket is IPv4: an IPv6 address could never be sent to."""
    with pytest.raises(ConfigError, match="udp_reply_to"):
        reply_address(text)
    assert reply_address("") is None and reply_address("localhost:47801") == ("127.0.0.1", 47801)


def test_the_reply_address_is_resolved_once_never_in_the_loop(client, monkeypatch):
    to = f"localhost:{client.getsockname()[1]}"
    rt, _ = make_runtime(reference={**UDP, "udp_reply_hz": 50.0, "udp_reply_to": to})
    try:
        def no_lookups(*args, **kw):
            raise AssertionError(f"a name lookup in the loop: {args}")

        monkeypatch.setattr(socket, "getaddrinfo", no_lookups)
        cycles(rt, 20)
        assert rt.udp.reply_to == ("127.0.0.1", client.getsockname()[1]) and len(replies(client)) >= 8
    finally:
        rt.udp.close()


def test_the_reply_carries_the_estimators_state_and_the_runtimes_status(client):
    rt, _ = make_runtime(arm=False, reference={**UDP, "udp_reply_hz": 100.0})
    try:
        cycles(rt, 5)  # the link's handshake
        send(client, rt, {"arm": True})
        cycles(rt, 65)
        send(client, rt, {"v": 0.3, "delta": 0.2})
        cycles(rt, 30)  # one reply per cycle: the last one is the last cycle's (within udp_timeout_s)
        last = replies(client)[-1]
        s, o, st = rt.estimator.state, last["odom"], last["status"]
        for key, value in (("x", s.x), ("y", s.y), ("theta", s.theta), ("v", s.v), ("delta", s.delta),
                           ("omega", s.omega)):
            assert o[key] == pytest.approx(value, abs=1e-5), key
        assert o["yaw_rate"] == pytest.approx(s.v * math.tan(s.delta) / rt.cfg.robot.L, abs=1e-4)
        stamp = wall_ns(int(rt.mcu_clock.host_ns(s.t))) * 1e-9  # the measurement's Unix time, as /odom's
        assert o["stamp"] == pytest.approx(stamp, abs=2e-3) and o["t"] == pytest.approx(1.0)  # 100 cycles
        assert (st["mode"], st["cycles"], st["missed"]) == ("armed", rt.stats.cycles, rt.stats.missed)
        assert (st["accepted"], st["rejected"], st["reference"]) == (2, 0, "")
        assert st["compute_max_us"] >= st["compute_us"] and st["period_error_max_us"] >= 0
    finally:
        rt.udp.close()


def test_ackermann_names_drive_and_rejections_are_counted_per_reason_in_the_summary(client):
    rt, mcu = make_runtime(arm=False, reference=UDP)
    try:
        send(client, rt, {"arm": True})
        cycles(rt, 20)
        send(client, rt, {"speed": 0.5, "steering_angle": 0.2})
        cycles(rt, 2)
        s = rt.estimator.state
        r = rt.reference(s, rt.clock())
        assert rt.nav.reference(rt.clock(), s.delta)[0] == pytest.approx(0.5)  # the speed asked
        assert 0.0 <= r.v < 0.5 and r.omega > 0  # from rest within [reference] max_accel; steering to +0.2
        for bad in (b"\xff", b"{", b"[1]", b'{"speed": 0.5}', b'{"v": NaN, "delta": 0}', b'{"v": 1}'):
            send(client, rt, bad)
        cycles(rt, 10)  # a poll's time budget may leave some for the next cycles
        c = rt.udp.counters()
        assert c["rejections"] == {"not_json": 2, "not_object": 1, "incomplete": 2, "nonfinite": 1}
        assert c["accepted"] == 2 and c["rejected"] == 6
        summary = rt.summary_at(0.5)
        assert summary["udp"]["rejections"]["not_json"] == 2
        assert "udp input: 2 accepted, 6 rejected (incomplete x2, nonfinite x1, not_json x2, not_object x1)" \
            in format_summary(summary)
    finally:
        rt.udp.close()


class Unreachable:
    """A socket whose sends fail (no route), else the real one."""

    def __init__(self, sock: socket.socket):
        self.inner = sock

    def sendto(self, data: bytes, to) -> int:
        raise OSError(errno.ENETUNREACH, "Network is unreachable")

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


def test_a_reply_that_cannot_be_sent_is_an_output_failure_not_a_rejection():
    rt, _ = make_runtime(reference={"source": "udp", "udp_port": 0, "udp_reply_hz": 100.0,
                                    "udp_reply_to": "127.0.0.1:9"})
    lines: list[str] = []
    try:
        rt.udp.sock = Unreachable(rt.udp.sock)
        rt.udp.output_failures.log = lines.append
        cycles(rt, 50)
        c = rt.udp.counters()
        n = c["replies_failed"]
        assert n >= 40 and c["replies"] == 0 and c["output_failures"] == {"reply": n}
        assert c["rejected"] == 0 and c["rejections"] == {}
        assert len(lines) == 1 and "output failed (reply)" in lines[0] and "unreachable" in lines[0]
    finally:
        rt.udp.sock.inner.close()
