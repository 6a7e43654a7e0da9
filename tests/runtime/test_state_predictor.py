"""The runtime's state predictor ([controller] predictor): the pose the tracking law reads is the
simulator's prediction for the same inputs; "off" is the pose extrapolated by the feedback's age as
before; the key is checked at load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jetson.config import ConfigError
from jetson.control.predictor import StatePredictor
from jetson.reference import track
from jetson.runtime.configuration.robot_config import load_robot_config, robot_config
from jetson.runtime.control_loop.assembly import velocity_lag
from jetson.runtime.control_loop.estimator import State, predict
from jetson.runtime.control_loop.reference_clock import clamped
from jetson.runtime.control_loop.runner import Runtime
from sim.engine import Prediction
from sim.sensors import velocity_window

pytestmark = pytest.mark.unit

PERIOD = 0.01
NOW_NS = 5_000_000_000
# torques of the commands in flight, the latest first (N, N m): accelerating and steering left
TORQUES = [(2.0, 0.30), (1.5, 0.25), (1.0, -0.10), (0.5, 0.05), (0.0, 0.02), (-0.5, 0.0)]


def runtime(predictor: str, **overrides) -> Runtime:
    """A runtime on a port it never opens here (nothing of it runs but the reference)."""
    cfg = load_robot_config(overrides={"loop": {"telemetry_hz": 0.0, "control_socket": ""},
                                       "reference": {"source": "trajectory", "trajectory": "circle"},
                                       "controller": {"predictor": predictor}, **overrides})
    rt = Runtime(cfg, "loop://", None, log=lambda m: None)
    rt.ref_clock.t = 3.0
    return rt


def measured(rt: Runtime, dx: float = 0.01, dy: float = -0.008, dth: float = 0.02) -> State:
    """An estimate near the trajectory at the reference time, a little off it."""
    r = rt.trajectory.sample(rt.ref_clock.t)
    return State(12.0, r.x + dx, r.y + dy, r.theta + dth, 0.9 * r.v, r.delta + 0.01, 0.3, 12.0, 0, 0, 0, 50)


def push_commands(rt: Runtime) -> None:
    """The commands of the last cycles, one period apart, the latest one period before ``NOW_NS``."""
    for j, (T1, T2) in reversed(list(enumerate(TORQUES))):
        rt.predictor.push(T1, T2, NOW_NS * 1e-9 - (j + 1) * PERIOD)


@pytest.mark.parametrize("age_ms, lag_ms", [(0.0, 30.0), (2.0, 30.0), (1.0, 40.0), (4.0, 13.0)])
def test_the_pose_the_tracking_law_reads_is_the_simulators_prediction(age_ms, lag_ms):
    """The same measurement and commands in flight: the runtime's reference is the tracking law on the
    state the simulator's predictor (sim/engine.py's Prediction) gives over the feedback's age plus
    the measured command lag, against the trajectory at that moment."""
    rt = runtime("auto")
    push_commands(rt)
    rt.arming.health.lag_ms = lag_ms
    s = measured(rt)
    horizon_steps = round(age_ms + lag_ms)  # the simulator's delay, in whole steps of 1 ms
    lag = 0.5 * velocity_window(PERIOD)
    assert velocity_lag(rt.cfg, PERIOD) == pytest.approx(lag)  # the velocities' lag: the simulator's
    sim = Prediction(rt.cfg.robot, PERIOD, np.array(horizon_steps), 1e-3, lag, True)
    for T1, T2 in reversed(TORQUES):
        sim.predictor.push(T1, T2)
    x, y, th, de, _, _ = sim.predictor.predict([s.x, s.y, s.theta, s.delta, s.v, s.omega], sim.horizon,
                                               sim.lag)
    assert math.hypot(x - s.x, y - s.y) > 0.005 and abs(de - s.delta) > 1e-3  # a prediction that moves
    ahead = rt.trajectory.sample(rt.ref_clock.t + lag_ms * 1e-3)
    want = clamped(track(ahead, x, y, th, de, rt.cfg.tracking), rt.cfg.runtime.reference)
    got = rt.reference(s, NOW_NS, age_ms * 1e-3)
    assert (got.v, got.omega) == pytest.approx((want.v, want.omega), rel=1e-9, abs=1e-12)
    assert got.v_dot == want.v_dot and got.omega_dot == want.omega_dot  # the feedforward of that moment


def test_off_is_the_pose_extrapolated_by_the_feedback_age_as_before():
    rt = runtime("off")
    push_commands(rt)
    rt.arming.health.lag_ms = 30.0
    s, age = measured(rt), 0.004
    p = predict(s, age, rt.cfg.robot.L)
    nominal = rt.trajectory.sample(rt.ref_clock.t)
    today = track(nominal, p.x, p.y, p.theta, p.delta, rt.cfg.tracking)
    assert rt.reference(s, NOW_NS, age) == clamped(today, rt.cfg.runtime.reference)
    # [estimator] predict = false: the measured pose, with the predictor on too
    raw = runtime("auto", estimator={"predict": False})
    push_commands(raw)
    raw.arming.health.lag_ms = 30.0
    as_measured = track(nominal, s.x, s.y, s.theta, s.delta, raw.cfg.tracking)
    assert raw.reference(s, NOW_NS, age) == clamped(as_measured, raw.cfg.runtime.reference)


def test_with_no_delay_the_predictor_gives_the_pose_as_off_does():
    """A fresh feedback (age 0) and a Mega that applies every Command before its next sample (lag 0): the
    pose is the measured one, predictor or not (only the velocities are brought up to date)."""
    on, off = runtime("auto"), runtime("off")
    push_commands(on)
    push_commands(off)
    s = measured(on)
    assert on.reference(s, NOW_NS, 0.0) == off.reference(s, NOW_NS, 0.0)


def test_a_held_command_keeps_its_share_and_a_restart_forgets_the_commands_before():
    """Commands pushed with their send times: one held two periods (a cycle without a new feedback)
    predicts as that command pushed twice one period apart; ``restart`` (the first after a stop) is as
    after reset()."""
    state = [0.0, 0.0, 0.1, 0.05, 0.4, 0.2]
    timed, spaced = StatePredictor(period=PERIOD, lag=0.005), StatePredictor(period=PERIOD, lag=0.005)
    timed.push(1.0, 0.2, at=0.0)
    timed.push(3.0, -0.2, at=0.02)  # the cycle at 0.01 s held the command of 0.0 s
    for T in ((1.0, 0.2), (1.0, 0.2), (3.0, -0.2)):
        spaced.push(*T)
    want = spaced.predict(state, 0.035)  # (the held command is one RK4 step of 20 ms here, two of 10 there)
    assert timed.predict(state, 0.035, now=0.03) == pytest.approx(want, abs=1e-6)
    two = StatePredictor(period=PERIOD, lag=0.005)  # the same two commands taken as a period apart
    two.push(1.0, 0.2)
    two.push(3.0, -0.2)
    assert max(abs(a - b) for a, b in zip(two.predict(state, 0.035), want, strict=True)) > 1e-4
    timed.push(-1.0, 0.1, at=0.03, restart=True)
    fresh = StatePredictor(period=PERIOD, lag=0.005)
    fresh.push(-1.0, 0.1, at=0.03)
    assert timed.predict(state, 0.035, now=0.04) == fresh.predict(state, 0.035, now=0.04)


def test_the_predictor_key_is_checked_at_load():
    assert robot_config({}).predictor == "auto"
    assert robot_config({"controller": {"predictor": "off"}}).predictor == "off"
    assert robot_config({"controller": {"name": "smc", "predictor": "off"}}).predictor == "off"
    for bad in ("sometimes", "", 1, True):
        with pytest.raises(ConfigError, match="controller.predictor"):
            robot_config({"controller": {"predictor": bad}})
