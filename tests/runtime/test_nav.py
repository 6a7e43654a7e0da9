"""The navigation interface without ROS: the command mapping and its conventions, the thread-safe input
with its timeout and requests, the rejection log, odometry (frames, covariances) and the status."""

from __future__ import annotations

import math
import sys
import threading
import time

import pytest

from jetson.runtime.nav import nav_input
from jetson.runtime.nav.nav_input import NavInput, RejectionLog
from jetson.runtime.nav.nav_mapping import (
    STEER_TAU_S,
    Rejected,
    VelocityCommand,
    command_from_fields,
    steer_from_yaw_rate,
    steer_reference,
    twist_command,
)
from jetson.runtime.nav.nav_odometry import LATERAL_V_VARIANCE, UNMEASURED, OdometryTrack, yaw_quaternion
from jetson.runtime.nav.nav_status import ERROR, OK, WARN, NavStatus, diagnostic, status_fields

L = 0.2
LIMIT = math.radians(45)
pytestmark = pytest.mark.timeout(30)


def test_both_teb_conventions_give_the_same_steering_for_the_same_circle():
    """angular.z as yaw rate (Eq. 3: r = v tan(delta) / L) or as the steering angle itself."""
    v, delta = 0.5, 0.3
    yaw_rate = v * math.tan(delta) / L
    by_rate = twist_command(v, yaw_rate, L, angle_mode=False)
    by_angle = twist_command(v, delta, L, angle_mode=True)
    assert by_rate.delta == pytest.approx(delta) and by_angle.delta == delta
    assert by_rate.v == by_angle.v == v
    assert steer_from_yaw_rate(-v, -yaw_rate, L) == pytest.approx(delta)  # reversing: same angle
    assert twist_command(0.0, 1.0, L, angle_mode=False).delta == 0.0  # no speed: Eq. 3 has no angle


def test_the_json_twist_and_ackermann_forms_map_like_the_ros_message():
    twist = command_from_fields({"linear": {"x": 0.5}, "angular": {"z": 0.4}}, L)
    assert twist == twist_command(0.5, 0.4, L, angle_mode=False)
    assert command_from_fields({"speed": 0.5, "steering_angle": 0.1}, L) == VelocityCommand(0.5, 0.1, None)
    slewed = command_from_fields({"speed": 0.5, "steering_angle": 0.1, "steering_angle_velocity": -0.5}, L)
    assert slewed.delta == 0.1 and slewed.slew == 0.5
    unlimited = {"speed": 0.5, "steering_angle": 0.1, "steering_angle_velocity": 0}
    assert command_from_fields(unlimited, L).slew is None  # AckermannDrive: 0 = as fast as possible
    rate_only = {"speed": 0.3, "steering_angle_velocity": 0.2}
    assert command_from_fields(rate_only, L) == VelocityCommand(0.3, None, 0.2)


@pytest.mark.parametrize("obj, reason", [
    ([1, 2], "not_object"),
    ({"speed": 0.5}, "incomplete"),
    ({"v": 0.5}, "incomplete"),
    ({"delta": 0.1}, "incomplete"),
    ({"speed": math.nan, "steering_angle": 0.1}, "nonfinite"),
    ({"speed": 0.5, "steering_angle": "left"}, "nonfinite"),
    ({"linear": {"x": 0.5}, "angular": {"z": math.inf}}, "nonfinite"),
    ({"linear": {}, "angular": {"z": 0.1}}, "nonfinite"),
    ({"v": True, "delta": 0.1}, "nonfinite"),
])
def test_bad_commands_are_rejected_with_a_reason(obj, reason):
    with pytest.raises(Rejected) as exc:
        command_from_fields(obj, L)
    assert exc.value.reason == reason and str(exc.value)


def test_a_steering_target_is_clamped_tracked_at_tau_and_slew_limited():
    v, omega = steer_reference(VelocityCommand(0.5, 0.2, None), 0.1, LIMIT)
    assert (v, omega) == (0.5, pytest.approx(0.1 / STEER_TAU_S))
    _, omega = steer_reference(VelocityCommand(0.5, 3.0, None), 0.0, LIMIT)
    assert omega == pytest.approx(LIMIT / STEER_TAU_S)  # the target clamped to the limit
    _, omega = steer_reference(VelocityCommand(0.5, -0.5, None, slew=0.3), 0.0, LIMIT)
    assert omega == -0.3
    assert steer_reference(VelocityCommand(0.5, None, 0.7), 0.0, LIMIT) == (0.5, 0.7)
    assert steer_reference(VelocityCommand(0.5, 0.2, None, stop=True), 0.0, LIMIT) == (0.0, 0.0)


def test_the_input_times_out_to_a_stop_and_counts_it_once():
    nav = NavInput(timeout_s=0.5, steer_limit=LIMIT)
    assert nav.reference(0, 0.0) == (0.0, 0.0, "nav_timeout")  # nothing yet
    nav.submit(VelocityCommand(0.4, None, 0.1), now_ns=1_000_000_000)
    assert nav.reference(1_400_000_000, 0.0) == (0.4, 0.1, "")
    for now in (1_600_000_000, 1_700_000_000):
        assert nav.reference(now, 0.0) == (0.0, 0.0, "nav_timeout")
    assert nav.timeouts == 1
    nav.submit(VelocityCommand(0.0, None, None, stop=True), now_ns=2_000_000_000)
    assert nav.reference(2_000_000_000, 0.0) == (0.0, 0.0, "nav_stop")


def test_requests_are_taken_once_in_order_and_an_arm_keeps_the_motion():
    nav = NavInput(timeout_s=0.5, steer_limit=LIMIT)
    nav.submit(VelocityCommand(0.4, 0.1, None), now_ns=10)
    for name in ("arm", "disarm", "estop"):
        nav.request(name)
    assert nav.take_requests() == ["arm", "disarm", "estop"] and nav.take_requests() == []
    nav.request("arm")
    assert nav.latest == VelocityCommand(0.0, None, None, stop=True, request="estop")  # the e-stop's stop
    nav.submit(VelocityCommand(0.4, 0.1, None), now_ns=20)
    nav.request("arm")
    assert nav.latest == VelocityCommand(0.4, 0.1, None)


class SwitchingDict(dict):
    """A dict whose ``get`` lets another thread run between a count's read and its write (with plain
    dict methods CPython never switches there, and a missing lock would go unseen)."""

    def get(self, key, default=None):
        value = dict.get(self, key, default)
        time.sleep(0)  # releases the GIL
        return value


def test_the_input_is_safe_from_several_threads(monkeypatch):
    """rospy calls back on threads of its own while the loop polls: no count or request is lost (the
    threads switch inside the counting and every 10 us, so that an unguarded update would lose some)."""
    monkeypatch.setattr(nav_input, "batch_requests", list)  # every request taken, duplicates too
    nav = NavInput(timeout_s=0.5, steer_limit=LIMIT, log=lambda m: None)
    nav.rejections.counts = SwitchingDict()
    n, writers = 1000, 4

    def feed(i: int) -> None:
        for k in range(n):
            nav.submit(VelocityCommand(float(i), None, float(k)))
            nav.reject(Rejected("bad", "bad"))
            if k % 100 == 0:
                nav.request("disarm")

    threads = [threading.Thread(target=feed, args=(i,)) for i in range(writers)]
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        for t in threads:
            t.start()
        taken = []
        while any(t.is_alive() for t in threads):
            taken += nav.take_requests()
            nav.reference(0, 0.0)
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(before)
    taken += nav.take_requests()
    c = nav.counters()
    assert c["accepted"] == writers * (n + n // 100) and len(taken) == writers * n // 100
    assert c["rejected"] == writers * n and c["rejections"] == {"bad": writers * n}


def test_each_rejection_reason_is_logged_at_a_bounded_rate_and_counted():
    lines: list[str] = []
    log = RejectionLog(lines.append, "udp", every_s=5.0)
    for k in range(100):
        log.add("not_json", f"bad {k}", now_ns=k * 10_000_000)  # 100 in 1 s
    log.add("nonfinite", "'v' is not a finite number", now_ns=500_000_000)
    assert len(lines) == 2 and "rejected (not_json): bad 0" in lines[0] and "(nonfinite)" in lines[1]
    log.add("not_json", "bad again", now_ns=6_000_000_000)
    assert lines[-1].endswith("bad again (+99 more since the last line)")
    assert log.counts == {"not_json": 101, "nonfinite": 1} and log.total == 102


def test_odometry_follows_rep_103_with_covariances_growing_with_the_travel():
    track = OdometryTrack(L)
    assert track.sample(1, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0) is None  # link down: no pose
    a = track.sample(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    b = track.sample(2, 3.0, 4.0, math.pi / 2, 0.5, 0.2, 0.1)
    assert b.quaternion == pytest.approx((0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))
    assert yaw_quaternion(-math.pi) == pytest.approx((0.0, 0.0, -1.0, 0.0), abs=1e-12)
    assert b.yaw_rate == pytest.approx(0.5 * math.tan(0.2) / L)  # Eq. 3, about base_link's z
    assert b.travel == pytest.approx(5.0)
    for cov in (a.pose_covariance, b.pose_covariance, b.twist_covariance):
        assert len(cov) == 36 and all(cov[i] == 0.0 for i in range(36) if i % 7)  # diagonal
    assert b.pose_covariance[0] > a.pose_covariance[0] > 0 and b.pose_covariance[35] > a.pose_covariance[35]
    assert b.pose_covariance[14] == UNMEASURED and b.twist_covariance[14] == UNMEASURED  # z, vertical speed
    assert b.twist_covariance[7] == LATERAL_V_VARIANCE <= 1e-4  # vy = 0 by the rolling constraint: fused


def status(**kw) -> NavStatus:
    base = dict(stamp_ns=1, mode="armed", reason="none", latched=False, link_up=True, reference="",
                period_error_us=3.0, compute_us=200.0, feedback_age_us=500.0, missed=0, cycles=100,
                accepted=10, rejected=0)
    return NavStatus(**{**base, **kw})


@pytest.mark.parametrize("kw, level, words", [
    ({}, OK, "following"),
    ({"reference": "ros_timeout"}, WARN, "ros_timeout"),
    ({"mode": "idle", "reason": "awaiting_arm"}, WARN, "awaiting_arm"),
    ({"mode": "tripped", "reason": "speed_limit", "latched": True}, ERROR, "speed_limit"),
    ({"link_up": False, "mode": "disconnected", "reason": "link_down"}, ERROR, "link down"),
])
def test_the_diagnostic_says_mode_and_reason_at_the_right_level(kw, level, words):
    got_level, message, values = diagnostic(status(**kw))
    assert got_level == level and words in message
    assert dict(values)["mode"] == status(**kw).mode and "period_error_us" in dict(values)


def test_the_status_object_is_json_ready():
    fields = status_fields(status(feedback_age_us=math.nan))
    assert fields["feedback_age_us"] is None and fields["mode"] == "armed" and fields["missed"] == 0
