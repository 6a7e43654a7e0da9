"""A navigation input's streamed speed rising within [reference] max_accel
(jetson.reference.launch.RisingSpeedLimit): up at most max_accel, down at once, reversals through rest."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.reference.launch import RisingSpeedLimit

pytestmark = pytest.mark.unit

DT = 0.01


def follow(limit: RisingSpeedLimit, targets: list[float], t0: float = 0.0) -> list[tuple[float, float]]:
    return [limit.step(v, t0 + DT * k) for k, v in enumerate(targets)]


def test_a_step_from_rest_rises_at_max_accel_with_its_slope_as_v_dot():
    out = follow(RisingSpeedLimit(1.0), [1.0] * 150)
    v = [a for a, _ in out]
    assert v[0] == 0.0 and v[50] == pytest.approx(0.5) and v[-1] == 1.0
    assert all(b - a <= DT * 1.0 + 1e-12 for a, b in zip(v, v[1:], strict=False))
    assert out[50][1] == pytest.approx(1.0) and out[-1][1] == 0.0  # the feed-forward, 0 once there


def test_it_falls_at_once_and_a_reversal_passes_through_rest():
    lim = RisingSpeedLimit(1.0)
    follow(lim, [1.0] * 120)
    assert lim.step(0.2, 1.21) == (0.2, 0.0)  # slower: at once
    assert lim.step(0.0, 1.22) == (0.0, 0.0)  # a stop: at once
    follow(lim, [0.5] * 30, t0=1.23)
    v, v_dot = lim.step(-0.5, 1.53)
    assert v == pytest.approx(-0.01) and v_dot == pytest.approx(-1.0)  # from rest, backwards


def test_an_arm_starts_from_the_robots_speed_and_zero_limit_is_the_speed_as_it_comes():
    lim = RisingSpeedLimit(1.0)
    lim.reset(0.4)
    assert lim.step(1.0, 5.0) == (0.4, 0.0)  # the first step after an arm holds the measured speed
    assert lim.step(1.0, 5.01)[0] == pytest.approx(0.41)
    free = RisingSpeedLimit(0.0)
    assert follow(free, [1.2, -0.7]) == [(1.2, 0.0), (-0.7, 0.0)]


def test_non_finite_targets_pass_through_and_leave_the_ramp_where_it_was():
    lim = RisingSpeedLimit(1.0)
    follow(lim, [1.0] * 20)
    v, _ = lim.step(math.nan, 0.2)
    assert math.isnan(v)  # the controller rejects it (a nonfinite trip), as before
    assert lim.step(1.0, 0.21)[0] == pytest.approx(0.20)  # on from 0.19, one step more
    lim.reset(math.inf)
    assert lim.v == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=60), st.floats(0.1, 5.0))
def test_never_faster_than_asked_and_never_rising_faster_than_max_accel(targets, accel):
    out = follow(RisingSpeedLimit(accel), targets)
    prev = 0.0
    for v_target, (v, _) in zip(targets, out, strict=True):
        assert abs(v) <= abs(v_target) + 1e-12 and (v == 0.0 or (v > 0.0) == (v_target > 0.0))
        assert abs(v) - abs(prev) <= accel * DT + 1e-9
        prev = v
