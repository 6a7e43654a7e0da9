"""The drive-force limit and the wheelspin detector (jetson/estimation/traction.py) on scripted wheels."""

from __future__ import annotations

import math

import pytest

from jetson.dynamics import RobotParams
from jetson.estimation.traction import G, TractionConfig, TractionMonitor, static_force_limit

DT = 0.01  # 100 Hz feedback


def monitor(**kw) -> TractionMonitor:
    cfg = TractionConfig(**kw)
    robot = RobotParams()
    return TractionMonitor(cfg, static_force_limit(cfg, robot.mass, robot.L, robot.b))


def drive(mon: TractionMonitor, accel, seconds: float, force: float = 14.0, t0: float = 0.0, v0: float = 0.0,
          imu=None):
    """Feed ``seconds`` of a wheel speed whose acceleration is ``accel(t)``; the states and the end."""
    states, t, v = [], t0, v0
    for _ in range(int(round(seconds / DT))):
        t += DT
        v += accel(t) * DT
        states.append(mon.update(t, v, force, None if imu is None else imu(t)))
    return states, t, v


def test_the_static_limit_is_mu_times_the_rear_load():
    robot = RobotParams()  # m 3.22 kg, centre of mass halfway along the 0.2 m wheelbase
    assert static_force_limit(TractionConfig(), robot.mass, robot.L, robot.b) == pytest.approx(
        0.9 * 3.22 * G * 0.5)
    assert monitor().limit == pytest.approx(14.21, abs=0.01)


def test_a_car_accelerating_on_its_tyres_is_not_wheelspin():
    mon = monitor()
    states, _, _ = drive(mon, lambda t: 4.4, 1.0)  # the limit's own acceleration (14.2 N / 3.22 kg)
    assert not any(s.slipping or s.onset or s.trip for s in states)
    assert states[-1].wheel_accel == pytest.approx(4.4, rel=1e-6)
    assert states[-1].force_limit == pytest.approx(mon.static_limit)


def test_a_spinning_wheel_is_seen_and_cuts_the_force():
    mon = monitor()
    states, _, _ = drive(mon, lambda t: 30.0, 0.05, force=14.0)  # 0.25 kg of wheel and rotor: 30 m/s^2
    onsets = [s for s in states if s.onset]
    assert len(onsets) == 1 and mon.wheelspins == 1
    assert onsets[0].force_limit == pytest.approx(0.6 * 14.0)
    assert states[-1].slipping and not states[-1].trip


def test_the_limit_recovers_once_the_wheels_grip():
    mon = monitor()
    _, t, v = drive(mon, lambda t: 30.0, 0.05)
    cut = mon.limit
    states, _, _ = drive(mon, lambda t: 0.0, 2.0, t0=t, v0=v)
    assert not states[-1].slipping
    grown = states[-1].force_limit - cut
    assert grown == pytest.approx(2.0 * (2.0 - 0.1), abs=0.1)  # 2 N/s after the 0.1 s hold
    drive(mon, lambda t: 0.0, 10.0, t0=t + 2.0, v0=v)
    assert mon.limit == pytest.approx(mon.static_limit)
    mon.reset()  # a new arm: the history and the limit start afresh, the run's counts stay
    assert mon.wheelspins == 1 and mon.lowest_limit == pytest.approx(cut)


def test_wheelspin_that_lasts_trips():
    mon = monitor()
    # a wheel that keeps spinning up and falling back (the limit cycle on a slippery floor)
    states, _, _ = drive(mon, lambda t: 30.0 if int(t / 0.05) % 2 == 0 else -30.0, 3.0)
    first = next(i for i, s in enumerate(states) if s.trip)
    assert first * DT == pytest.approx(1.0, abs=0.06)  # trip_after_s of wheelspin
    assert states[first].slip_s >= 1.0


def test_short_wheelspins_far_apart_never_trip():
    mon = monitor()
    t = v = 0.0
    for _ in range(10):  # one 50 ms spin every 2 s: 0.15 s of wheelspin per 5 s window at most
        states, t, v = drive(mon, lambda t: 30.0, 0.05, t0=t, v0=v)
        assert not any(s.trip for s in states)
        brake = -v / 1.95
        states, t, v = drive(mon, lambda t, a=brake: a, 1.95, t0=t, v0=v)
        assert not any(s.trip for s in states)
    assert mon.wheelspins == 10


def test_with_an_imu_a_wheel_faster_than_the_car_is_wheelspin():
    spin = monitor(use_imu=True)
    states, _, _ = drive(spin, lambda t: 6.0, 0.2, imu=lambda t: 1.0)  # below mu_max g, above the IMU's
    assert any(s.onset for s in states)
    unused = monitor()  # use_imu off (the default): the IMU's reading is not compared
    states, _, _ = drive(unused, lambda t: 6.0, 0.2, imu=lambda t: 1.0)
    assert not any(s.slipping for s in states)
    grip = monitor(use_imu=True)
    states, _, _ = drive(grip, lambda t: 6.0, 0.2, imu=lambda t: 5.5)
    assert not any(s.slipping for s in states)


def test_bad_input_and_stops():
    mon = monitor()
    assert not mon.update(0.01, math.nan, 14.0).slipping
    assert not mon.update(0.02, 0.0, math.inf, math.nan).slipping
    assert mon.update(0.02, 5.0, 14.0).onset is False  # the same MCU time again: nothing new
    states, _, _ = drive(mon, lambda t: 30.0, 0.2, t0=0.02)
    assert mon.limit >= TractionConfig().min_force_n
    parked = monitor()
    for k in range(20):  # disarmed: a wheel turned by hand is nobody's wheelspin
        assert not parked.update((k + 1) * DT, 0.5 * k, 0.0, driving=False).slipping


def test_disabled_is_unlimited_and_silent():
    mon = monitor(enabled=False)
    states, _, _ = drive(mon, lambda t: 30.0, 2.0)
    assert all(s.force_limit == math.inf and not s.slipping and not s.trip for s in states)


def test_out_of_range_config_is_refused():
    from jetson.config import ConfigError, from_mapping

    with pytest.raises(ConfigError, match="mu"):
        from_mapping(TractionConfig, {"mu": -1.0})


def test_a_yaw_rate_the_steering_does_not_explain_is_a_slide():
    from jetson.estimation.traction import SlideWatch

    w = SlideWatch(TractionConfig(), wheelbase=0.3)
    v, delta = 0.6, 0.3
    kin = v * math.tan(delta) / 0.3
    onsets = [w.update(k * DT, kin * 1.05, v, delta) for k in range(100)]  # understeer-sized: no slide
    assert not any(onsets) and w.slides == 0
    onsets = [w.update(1.0 + k * DT, 0.2 * kin, v, delta) for k in range(50)]  # the front washes out
    assert onsets.index(True) in (20, 21) and sum(onsets) == 1  # after slide_s (0.2 s), counted once
    assert not w.update(1.6, None, v, delta)  # no reading: nothing, and the slide is over
    assert w.slides == 1
