"""The Mega's receive path of the SIL device (sim/device/mcu_rx.py), on a simulated clock: the
1 Mbaud wire, the 255-byte ring and its overruns, the loop's budget, the chip's buffer and a flood."""

from __future__ import annotations

import pytest

from sim.device.fw_headers import HOST_BAUD, MCU_RX_RING_BYTES
from sim.device.mcu_rx import CHAIN_BYTES, ReceivePath

pytestmark = pytest.mark.unit

BUDGET = 37.0  # B/ms
WIRE = HOST_BAUD / 10 / 1000  # B/ms


def run(path: ReceivePath, until: float, step: float = 0.0005) -> tuple[bytes, int, list]:
    """Advance in loop-sized steps; (bytes taken, bytes lost, spans)."""
    taken, lost, spans = bytearray(), 0, []
    t = 0.0
    while t < until - 1e-12:
        t = min(until, t + step)
        got, n = path.advance(t)
        spans += got
        taken += b"".join(d for _, _, d in got)
        lost += n
    return bytes(taken), lost, spans


def test_a_burst_within_the_ring_loses_nothing_and_is_taken_at_the_budget():
    p = ReceivePath(BUDGET)
    p.advance(0.0)
    data = bytes(range(1, 151))
    p.push_host(data, 0.0, 0.0)
    taken, lost, spans = run(p, 0.02)
    assert taken == data and lost == 0
    last = spans[-1][1]  # when the loop took the last byte: the budget, not the wire, sets it
    assert len(data) / BUDGET * 1e-3 - 1e-3 <= last <= len(data) / BUDGET * 1e-3 + 2e-3, last


def test_a_long_burst_overruns_the_ring_as_the_mega_does():
    """1000 bytes at once: the wire brings them in 10 ms, the loop takes 37 B/ms meanwhile, the ring
    keeps 255; the rest is lost."""
    p = ReceivePath(BUDGET)
    p.advance(0.0)
    p.push_host(bytes(1000), 0.0, 0.0)
    taken, lost, _ = run(p, 0.1)
    expected = 1000 - MCU_RX_RING_BYTES - BUDGET * 1000 / WIRE
    assert lost == pytest.approx(expected, abs=20), (lost, expected)
    assert len(taken) + lost == 1000 and p.counters.overruns == lost


def test_bytes_spread_over_time_below_the_budget_lose_nothing():
    p = ReceivePath(BUDGET)
    p.advance(0.0)
    for i in range(100):  # 10 B/ms for 1 s, in 10 ms chunks that arrived evenly
        p.push_host(bytes(100), i * 0.01, (i + 1) * 0.01)
    taken, lost, _ = run(p, 1.05)
    assert lost == 0 and len(taken) == 10_000


def test_no_budget_takes_what_the_wire_brings():
    p = ReceivePath(0.0)
    p.advance(0.0)
    p.push_host(bytes(5000), 0.0, 0.0)
    taken, lost, _ = run(p, 0.06)
    assert lost == 0 and len(taken) == 5000


def test_a_flood_fills_the_chip_ahead_of_the_host_and_its_share_gates_the_pty():
    p = ReceivePath(BUDGET, seed=3)
    p.advance(0.0)
    p.flood(200_000, 0.1, 0.0)
    run(p, 0.05)
    assert 0 < p.chain_garbage <= CHAIN_BYTES
    assert not p.chain_full, "garbage alone never stops the host's reads"
    p.push_host(b"\x01\x02\x03\x00", 0.05, 0.05)
    taken, lost, _ = run(p, 0.2)
    c = p.counters
    assert c.garbage_offered == pytest.approx(200 * 100, abs=10)  # 200 B/ms for 0.1 s
    assert c.garbage_in < c.garbage_offered and c.overruns > 0 and lost > 0
    assert p.garbage_bytes_per_s == 0.0, "the flood ended after its seconds"
    p.push_host(bytes(CHAIN_BYTES), 0.3, 0.3)
    assert p.chain_full, "the host's share of the chip is full: its bytes wait in the pty"


def test_clear_forgets_what_the_mcu_had():
    p = ReceivePath(BUDGET)
    p.advance(0.0)
    p.push_host(bytes(500), 0.0, 0.0)
    run(p, 0.003)
    p.clear()
    assert p.chain_bytes == 0 and not p.ring and p.next_due(1.0) is None
