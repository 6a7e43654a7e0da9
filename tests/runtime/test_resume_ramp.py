"""A trajectory resumed after a pause starts from rest again (ReferenceClock.resume_from on the launch's
time warp, jetson.reference.launch.Resume): the whole runtime cycle on the in-process board, disarmed
longer than [reference] pause_after_s mid-circle, then armed again."""

from __future__ import annotations

import pytest
from test_arming import make_runtime, steps

from jetson.reference import Circle
from jetson.reference.launch import RHO_PEAK_SLOPE, Resume, ramp_time
from jetson.runtime.control_loop.reference_clock import ReferenceClock
from jetson.runtime.control_loop.runner import Runtime
from jetson.runtime.control_loop.supervisor import Mode

pytestmark = [pytest.mark.unit, pytest.mark.timeout(60)]


def test_the_clock_after_a_resume_rises_from_rest_on_the_launch_warp_then_runs_at_its_rate():
    rc = ReferenceClock(pause_after_s=0.3)
    rc.arm()
    rc.resume_from(7.0, 1.3)
    path = Circle()
    first = rc.sample(path)
    assert first.v == 0.0 and first.t == 7.0 and first.x == pytest.approx(path.sample(7.0).x)
    ts, vs = [], []
    for _ in range(200):
        rc.advance(0.01, True)
        ts.append(rc.t)
        vs.append(rc.sample(path).v)
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))  # on, never back
    assert rc.resume is None and rc.t == pytest.approx(7.0 + 2.0 - 1.3 / 2)  # T/2 behind, then at rate 1
    peak = max((b - a) / 0.01 for a, b in zip(vs, vs[1:], strict=False))
    assert peak <= RHO_PEAK_SLOPE * path.sample(7.0).v / 1.3 * 1.001  # the warp's bound on dv/dt
    assert vs[-1] == pytest.approx(path.sample(rc.t).v)
    ahead = ReferenceClock(0.3)
    ahead.resume_from(7.0, 1.3)
    assert ahead.sample(path, 0.5).t == pytest.approx(Resume(7.0, 1.3).at(0.5)[0])  # the look-ahead
    assert ramp_time(0.6, 1.0) == pytest.approx(RHO_PEAK_SLOPE * 0.6) and ramp_time(0.6, 0.0) == 0.0


def run_with_a_pause(max_accel: float) -> tuple[list, Runtime]:
    """4 s on the circle, disarmed 1 s, armed again for 3 s (test_arming's board): the records after
    the new arm."""
    rt, _ = make_runtime(arm=True, reference={"max_accel": max_accel})
    steps(rt, 400)
    assert rt.supervisor.armed
    steps(rt, 100, request="disarm")
    assert rt.ref_clock.paused
    return [s.record for s in steps(rt, 300, request="arm") if s.mode is Mode.ARMED], rt


def test_a_resumed_circle_starts_from_rest_and_tracks_on():
    after, rt = run_with_a_pause(1.0)
    v_r = [r.v_r for r in after]
    assert v_r[0] < 0.05  # from rest (the robot stands), not at the path's 0.6 m/s
    assert max(b - a for a, b in zip(v_r, v_r[1:], strict=False)) <= 1.0 * 0.02 + 1e-9  # within 1 m/s^2
    assert v_r[-1] == pytest.approx(0.6, abs=0.01)  # back at the path's speed
    assert "wheelspin" not in [e.reason for e in rt.supervisor.events]
    last = after[-100:]  # the last second: tracking again
    assert max(abs(r.x - r.x_r) for r in last) < 0.01 and max(abs(r.y - r.y_r) for r in last) < 0.01


def test_without_max_accel_a_resume_is_at_the_paths_speed():
    after, _ = run_with_a_pause(0.0)
    assert after[0].v_r == pytest.approx(0.6, abs=0.01)
