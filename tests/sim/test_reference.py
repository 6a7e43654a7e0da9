"""References: analytic derivatives consistent (finite differences), Eq. 58-60 values, waypoints,
and the pose-tracking law."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.reference import (
    TRAJECTORIES,
    TrackingGains,
    make_trajectory,
    pose_error,
    track,
    track_velocities,
    waypoint_path,
)

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("name", TRAJECTORIES)
@settings(max_examples=40, deadline=None)
@given(t=st.floats(0.01, 60.0))
def test_derivatives_are_consistent(name, t):
    tr = make_trajectory(name)
    h = 1e-5
    a, m, b = tr.sample(t - h), tr.sample(t), tr.sample(t + h)

    def d(f):
        return (getattr(b, f) - getattr(a, f)) / (2 * h)

    assert d("x") == pytest.approx(m.v * math.cos(m.theta), abs=1e-6)
    assert d("y") == pytest.approx(m.v * math.sin(m.theta), abs=1e-6)
    assert d("theta") == pytest.approx(m.theta_dot, abs=1e-6)
    assert m.theta_dot == pytest.approx(m.v * math.tan(m.delta) / tr.L, abs=1e-9)  # Eq. 3 / Eq. 60
    assert d("v") == pytest.approx(m.v_dot, abs=1e-6)
    assert d("delta") == pytest.approx(m.omega, abs=1e-6)  # Eq. 59: ω_r = δ̇_r
    assert d("omega") == pytest.approx(m.omega_dot, abs=1e-5)


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_sample_many_equals_sample(name):
    tr = make_trajectory(name)
    ts = np.linspace(0.0, 30.0, 17)
    many = tr.sample_many(ts)
    for i, t in enumerate(ts):
        one = tr.sample(t)
        for f in ("x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot"):
            assert getattr(many, f)[i] == pytest.approx(getattr(one, f), abs=1e-12)


def test_circle_matches_eq58_60():
    tr = make_trajectory("circle")
    for t in (0.0, 3.0, 11.0):
        r = tr.sample(t)
        assert r.x == pytest.approx(1.5 * math.sin(0.4 * t))
        assert r.y == pytest.approx(-1.5 * math.cos(0.4 * t) + 1.5)
        assert r.v == pytest.approx(0.6)
        assert r.theta_dot == pytest.approx(0.4)
        assert r.delta == pytest.approx(math.atan(0.2 * 0.4 / 0.6))  # ≈ 0.1326 rad (errata)
        assert r.omega == pytest.approx(0.0, abs=1e-12)


def test_waypoint_path_follows_straight_stretches():
    p = waypoint_path([(0, 0), (6, 0), (6, 6)], speed=0.5, blend=0.5)
    r = p.sample(2.0)  # far from the corner at t = 12 s
    assert (r.x, r.y, r.theta, r.v) == pytest.approx((1.0, 0.0, 0.0, 0.5), abs=1e-9)
    r = p.sample(22.0)
    assert (r.x, r.y) == pytest.approx((6.0, 5.0), abs=1e-9)
    assert r.theta == pytest.approx(math.pi / 2)
    corner = p.sample(12.0)
    dist = 2 * math.sin(math.pi / 4) * 0.5 * 0.5 / math.sqrt(2 * math.pi)
    assert math.hypot(corner.x - 6.0, corner.y) == pytest.approx(dist)
    assert corner.v == pytest.approx(0.5 * math.cos(math.pi / 4))
    assert abs(corner.delta) < math.radians(45)
    with pytest.raises(ValueError):
        waypoint_path([(0, 0), (1, 0), (0, 0)])
    with pytest.raises(ValueError):
        waypoint_path([(0, 0)])


def test_pose_error_in_robot_frame():
    r = make_trajectory("circle").sample(0.0)  # at the origin, heading 0
    ex, ey, eth = pose_error(r, -0.1, 0.05, math.pi / 2)
    # robot heading +y: reference 0.1 m along +x is to its right (e_y < 0), 0.05 behind (e_x < 0)
    assert (ex, ey, eth) == pytest.approx((-0.05, -0.1, -math.pi / 2))


def test_tracking_law_is_identity_on_the_reference_and_corrects_errors():
    tr = make_trajectory("circle")
    r = tr.sample(2.0)
    assert track_velocities(r, r.x, r.y, r.theta, r.delta) == pytest.approx((r.v, r.omega), abs=1e-12)
    behind = track(r, r.x - 0.1 * math.cos(r.theta), r.y - 0.1 * math.sin(r.theta), r.theta, r.delta)
    assert behind.v > r.v  # speeds up to catch up
    left = track(r, r.x - 0.05 * math.sin(r.theta), r.y + 0.05 * math.cos(r.theta), r.theta, r.delta)
    assert left.omega < r.omega  # steers right (towards the path)
    assert track(r, float("nan"), 0.0, 0.0, 0.0) is r
    g = TrackingGains(delta_max_deg=10.0)
    far = track_velocities(r, r.x - 5.0 * math.sin(r.theta), r.y + 5.0 * math.cos(r.theta), r.theta, 0.0, g)
    assert far[1] == pytest.approx(r.omega + g.k_delta * math.radians(-10.0))


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-1e6, 1e6),
    y=st.floats(-1e6, 1e6),
    th=st.floats(-1e3, 1e3),
    de=st.floats(-1.0, 1.0),
    t=st.floats(0.0, 100.0),
)
def test_tracking_law_finite_for_any_finite_pose(x, y, th, de, t):
    r = make_trajectory("lemniscate").sample(t)
    v, w = track_velocities(r, x, y, th, de)
    assert math.isfinite(v) and math.isfinite(w)


@pytest.mark.parametrize("name", ["circle", "lemniscate", "line-turn"])
def test_speed_sets_the_top_speed_and_keeps_the_shape(name):
    """``speed`` (``[reference] speed``, ``--speed``): the path's top speed; the circle and the
    lemniscate keep their points, sooner (a waypoint path's corner blends grow with its speed)."""
    base, fast = make_trajectory(name), make_trajectory(name, speed=1.2)
    t = np.linspace(0.0, 60.0, 6001)
    top = float(np.max(np.abs(fast.sample_many(t).v)))
    assert top == pytest.approx(1.2, rel=2e-3)
    slow_top = float(np.max(np.abs(base.sample_many(t).v)))
    ratio = top / slow_top
    if name == "line-turn":
        return
    for k in (0.5, 3.0, 7.0):  # the fast path at t is the base path at ratio * t
        a, b = fast.sample(k), base.sample(ratio * k)
        assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-9)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_speed_must_be_a_positive_number(bad):
    with pytest.raises(ValueError, match="speed"):
        make_trajectory("circle", speed=bad)


def test_reference_speed_reaches_the_runtime_trajectory():
    import argparse

    from jetson.runtime.configuration.robot_config import load_robot_config
    from jetson.runtime.run_command import add_run_arguments, overrides_from_args

    p = argparse.ArgumentParser()
    add_run_arguments(p, default_duration=None)
    args = p.parse_args(["--trajectory", "circle", "--speed", "1.2"])
    cfg = load_robot_config(None, None, overrides_from_args(args))
    assert cfg.runtime.reference.speed == 1.2
    with pytest.raises(SystemExit):
        p.parse_args(["--speed", "-1"])


@pytest.mark.parametrize("name", ["circle", "lemniscate", "line-turn"])
def test_from_rest_starts_at_rest_within_max_accel_and_keeps_the_path(name):
    """``[reference] max_accel``: the path from rest on a warped clock (jetson/reference/launch.py)."""
    from jetson.reference.launch import FromRest, from_rest

    base = make_trajectory(name)
    ramped = from_rest(base, 1.0)
    assert isinstance(ramped, FromRest)
    T = ramped.ramp_s
    assert T == pytest.approx(35.0 / 16.0 * abs(base.sample(0.0).v))
    start = ramped.sample(0.0)
    assert start.v == 0.0 and start.omega == 0.0 and start.v_dot == 0.0
    assert (start.x, start.y, start.theta, start.delta) == pytest.approx(
        (base.sample(0.0).x, base.sample(0.0).y, base.sample(0.0).theta, base.sample(0.0).delta))
    t = np.linspace(0.0, T + 3.0, 40001)
    r = ramped.sample_many(t)
    h = t[1] - t[0]
    # the chain rule's derivatives are the numerical ones: v_dot of v, omega of delta, omega_dot of omega
    for f, df in ((r.v, r.v_dot), (r.delta, r.omega), (r.omega, r.omega_dot)):
        num = np.gradient(f, h)
        assert np.max(np.abs(num[2:-2] - df[2:-2])) < 1e-3 * (1.0 + np.max(np.abs(df)))
    if name == "circle":  # the path's own speed is constant: the launch is the only acceleration
        assert np.max(np.abs(r.v_dot)) == pytest.approx(1.0, rel=1e-3)
    for k in (T, T + 1.0, T + 2.5):  # after the ramp: the path T/2 later
        a, b = ramped.sample(k), base.sample(k - T / 2)
        assert (a.x, a.y, a.v, a.omega) == pytest.approx((b.x, b.y, b.v, b.omega), abs=1e-9)
    one = ramped.sample(0.3 * T)
    many = ramped.sample_many(np.array([0.3 * T]))
    assert one.v == pytest.approx(float(many.v[0])) and one.x == pytest.approx(float(many.x[0]))
    assert from_rest(base, 0.0) is base
    with pytest.raises(ValueError, match="positive"):
        FromRest(base, 0.0)


def test_from_rest_first_steers_to_the_start_angle_within_max_steer_rate():
    """A path that starts on a curve: the steering reaches the start's angle before the robot moves."""
    from jetson.reference.launch import from_rest

    base = make_trajectory("circle")
    d0 = base.sample(0.0).delta
    ramped = from_rest(base, 1.0, max_steer_rate=2.0)
    S, T = ramped.steer_s, ramped.ramp_s
    assert d0 != 0.0 and S == pytest.approx(35.0 / 16.0 * abs(d0) / 2.0)
    start = ramped.sample(0.0)
    assert start.delta == 0.0 and start.omega == 0.0 and start.v == 0.0 and isinstance(start.delta, float)
    t = np.linspace(0.0, S + T + 1.0, 40001)
    r = ramped.sample_many(t)
    steering = t < S
    assert np.all(r.v[steering] == 0.0) and np.allclose(r.x[steering], base.sample(0.0).x)
    assert np.max(np.abs(r.omega[steering])) == pytest.approx(2.0, rel=1e-3)  # within max_steer_rate
    h = t[1] - t[0]
    for f, df in ((r.delta, r.omega), (r.omega, r.omega_dot), (r.v, r.v_dot)):  # continuous derivatives
        num = np.gradient(f, h)
        assert np.max(np.abs(num[2:-2] - df[2:-2])) < 2e-3 * (1.0 + np.max(np.abs(df)))
    a, b = ramped.sample(S + T + 0.5), base.sample(T / 2 + 0.5)  # then the launch, shifted by S
    assert (a.x, a.y, a.delta) == pytest.approx((b.x, b.y, b.delta), abs=1e-9)
    one = ramped.sample(0.5 * S)
    assert one.delta == pytest.approx(float(ramped.sample_many(np.array([0.5 * S])).delta[0]))


def test_along_start_turns_a_path_about_its_start_to_the_robots_heading():
    """The lemniscate starts 45 deg off the x axis: the runtime follows it turned to start along x."""
    from jetson.reference.launch import AlongStart, along_start

    base = make_trajectory("lemniscate")
    assert base.sample(0.0).theta == pytest.approx(math.pi / 4)
    turned = along_start(base)
    assert isinstance(turned, AlongStart) and turned.sample(0.0).theta == pytest.approx(0.0, abs=1e-12)
    t = np.linspace(0.0, 20.0, 2001)
    a, b = turned.sample_many(t), base.sample_many(t)
    # the same shape: distances from the start, speeds, steering; headings all turned by -45 deg
    assert np.allclose(np.hypot(a.x - a.x[0], a.y - a.y[0]), np.hypot(b.x - b.x[0], b.y - b.y[0]))
    assert np.allclose(a.theta, b.theta - math.pi / 4) and np.array_equal(a.v, b.v)
    assert np.array_equal(a.delta, b.delta) and np.array_equal(a.omega, b.omega)
    one = turned.sample(3.0)
    assert (one.x, one.y) == pytest.approx((float(a.x[300]), float(a.y[300])))
    circle = make_trajectory("circle")
    assert along_start(circle) is circle  # already along x
