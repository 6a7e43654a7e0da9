"""``clmr sil --ros``'s ground truth: the device's clock on the host's, from snapshot round trips."""

from __future__ import annotations

import random

import pytest

from sim.sil import DeviceClock

pytestmark = pytest.mark.unit


def test_the_offset_is_bounded_by_every_round_trip_and_tightens():
    rng = random.Random(1)
    offset = 123_456_789_000  # host ns at device time 0
    clock = DeviceClock()
    for k in range(200):
        t = 0.05 * k  # device time read during the round trip
        before = offset + int(t * 1e9) - rng.randint(0, 5_000_000)  # sent up to 5 ms earlier
        after = offset + int(t * 1e9) + rng.randint(0, 5_000_000)  # answered up to 5 ms later
        clock.update(before, after, t)
        assert clock.lo <= offset <= clock.hi
    assert clock.hi - clock.lo < 200_000  # the quickest trips bound it to well under a millisecond
    assert clock.host_ns(10.0) == pytest.approx(offset + 10e9, abs=100_000)
