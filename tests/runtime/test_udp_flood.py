"""The UDP input under a flood: a datagram too long is rejected unread, one poll reads for a bounded
time (the rest waits for the next cycle), and a reply that cannot be sent is an output failure with
its own counter and bounded log, never a command rejection."""

from __future__ import annotations

import socket
import time

import pytest

from jetson.runtime.configuration.settings import ReferenceConfig
from jetson.runtime.nav import udp_reference
from jetson.runtime.nav.udp_reference import MAX_DATAGRAM_BYTES, POLL_BUDGET_NS, UdpReference

pytestmark = pytest.mark.timeout(30)
L, LIMIT = 0.2, 0.7


@pytest.fixture
def udp():
    lines: list[str] = []
    nav = UdpReference(ReferenceConfig(source="udp", udp_port=0, udp_reply_hz=100.0), L, LIMIT, lines.append)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    nav.lines, nav.tx = lines, tx
    yield nav
    tx.close()
    nav.close()


def flood(nav, data: bytes, n: int) -> None:
    for _ in range(n):
        nav.tx.sendto(data, nav.address)
    time.sleep(0.02)  # lets loopback deliver them all (the input's socket is its own)


def test_a_datagram_too_long_is_rejected_without_being_decoded(udp, monkeypatch):
    decoded = []
    real = udp_reference.parse_command
    monkeypatch.setattr(udp_reference, "parse_command", lambda data, L: decoded.append(data) or real(data, L))
    flood(udp, b"[" * 2047, 48)  # each would cost ~0.4 ms in json.loads
    while udp.counters()["rejected"] < 48:
        udp.poll()
    flood(udp, b'{"v": 0.1, "delta": 0.0}' + b" " * (MAX_DATAGRAM_BYTES - 24), 1)  # exactly the limit
    udp.poll()
    c = udp.counters()
    assert c["rejections"] == {"too_long": 48} and c["accepted"] == 1 and len(decoded) == 1
    assert sum("too_long" in m for m in udp.lines) == 1  # logged at a bounded rate


def test_one_poll_reads_for_its_time_budget_and_leaves_the_rest_for_the_next_cycle(udp):
    now = [0]

    def clock() -> int:  # each reading: a quarter of the budget later
        now[0] += POLL_BUDGET_NS // 4
        return now[0]

    udp.clock = clock
    flood(udp, b'{"v": 0.1, "delta": 0.0}', 20)
    per_poll = []
    while udp.accepted < 20:
        before = udp.accepted
        udp.poll()
        per_poll.append(udp.accepted - before)
    assert per_poll[0] == 4 and len(per_poll) == 5 and sum(per_poll) == 20  # none lost
