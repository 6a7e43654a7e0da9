"""Link fault model: drop and corruption rates, latency order, wire time, outages."""

from __future__ import annotations

import pytest

from sim.device.device_config import parse_assignments
from sim.device.serial_line import LinkDirection

pytestmark = pytest.mark.unit


def test_drop_and_corrupt_rates_are_as_configured():
    link = LinkDirection(7, drop_rate=0.05, corrupt_rate=0.02)
    data = bytes(range(256)) * 400
    link.push(0.0, data)
    out = link.pop_due(0.0)
    n = len(data)
    c = link.counters
    assert c.dropped / n == pytest.approx(0.05, rel=0.08)
    assert c.corrupted / (n - c.dropped) == pytest.approx(0.02, rel=0.15)
    assert len(out) == n - c.dropped


def test_a_corrupted_byte_has_exactly_one_bit_flipped():
    link = LinkDirection(3, corrupt_rate=1.0)
    data = bytes(range(256))
    link.push(0.0, data)
    out = link.pop_due(0.0)
    assert all(bin(a ^ b).count("1") == 1 for a, b in zip(data, out, strict=True))


def test_latency_and_jitter_keep_order():
    link = LinkDirection(1, latency_s=0.002, jitter_s=0.003)
    for i in range(100):
        link.push(i * 1e-4, bytes([i]))
    assert link.pop_due(0.0019) == b""
    out = link.pop_due(1.0)
    assert out == bytes(range(100))


def test_wire_time_limits_throughput():
    link = LinkDirection(1, baud=100_000, bits_per_byte=10)  # 10 kB/s
    link.push(0.0, b"x" * 30)
    link.push(0.0, b"y" * 30)
    assert link.next_due() == pytest.approx(30 * 1e-4)
    assert link.pop_due(0.0059) == b"x" * 30
    assert link.pop_due(0.0061) == b"y" * 30


def test_silent_link_loses_everything():
    link = LinkDirection(1)
    link.silent = True
    link.push(0.0, b"abc")
    assert link.pop_due(1.0) == b"" and link.counters.lost_silent == 3


def test_parse_assignments():
    assert parse_assignments("drop_rate=0.01, direction=rx,vanish_reboot=true,latency_ms=2") == {
        "drop_rate": 0.01, "direction": "rx", "vanish_reboot": True, "latency_ms": 2}


def test_a_chunk_that_does_not_fit_the_sender_ring_is_refused_whole():
    link = LinkDirection(1, baud=100_000, bits_per_byte=10, buffer_bytes=127)  # 0.1 ms a byte
    link.push(0.0, b"a" * 60)
    link.push(0.0, b"b" * 60)
    link.push(0.0, b"c" * 60)  # 180 > 127 waiting: refused
    assert link.counters.overflow == 1
    link.push(0.007, b"d" * 60)  # 7 ms later 70 bytes have left: 50 + 60 fit
    assert link.counters.overflow == 1
    assert link.pop_due(1.0) == b"a" * 60 + b"b" * 60 + b"d" * 60


def test_usb_frames_hand_bytes_over_at_frame_boundaries():
    link = LinkDirection(1, frame_s=0.001)
    link.push(0.0103, b"a")
    link.push(0.0107, b"b")
    assert link.next_due() == pytest.approx(0.011)
    assert link.pop_due(0.0109) == b""
    assert link.pop_due(0.011) == b"ab"
