"""The steering zero homed from the potentiometer: its figure, and the odometry it corrects.

A circle driven at a constant steering angle, sampled as the Mega samples it (counts at the sample's
instant rounded to the count's centre, a noisy potentiometer read at the same instant): the zero
averaged over HOME_SAMPLES readings while the robot drives gives the same pose as that zero known
from the first sample (the odometry integrated meanwhile is corrected), and is better than 0.01 deg.
"""

from __future__ import annotations

import math
import random

import pytest

from jetson.motor import EncodersConfig, MotorsConfig, SteerSensorParams, drive_encoder, steer_encoder
from jetson.motor import steer_sensor_adc as pot_adc
from jetson.runtime.control_loop.estimator import HOME_SAMPLES, Estimator
from protocol import Feedback

pytestmark = pytest.mark.unit

DRIVE = drive_encoder(MotorsConfig(), EncodersConfig())
STEER = steer_encoder(MotorsConfig(), EncodersConfig())
POT = SteerSensorParams()
L = 0.2
POT_NOISE = 0.5  # ADC counts (sim/device [device.plant] steer_sensor_noise)


def circle_stream(seed: int, n: int, delta: float = math.atan(L / 1.5), v: float = 0.6, dt: float = 0.01):
    """Feedbacks of a robot at rest for 5 samples, then on a circle at ``delta``; the true pose at the
    last sample."""
    rng = random.Random(seed)
    x = y = th = s = 0.0
    out = []
    for k in range(n):
        truth = (x, y, th)
        d = 0.0 if k < 5 else delta
        adc = pot_adc(d + rng.gauss(0.0, POT_NOISE) / POT.counts_per_rad, POT)
        out.append(Feedback(seq=k, mcu_time_us=k * 10_000, drive_count=DRIVE.counts(s),
                            steer_count=STEER.counts(d), steer_sensor=adc, battery_mv=12000))
        if k >= 5:  # the steering set from this sample on: an exact arc to the next
            dth = v * dt * math.tan(delta) / L
            x += (math.sin(th + dth) - math.sin(th)) * L / math.tan(delta)
            y -= (math.cos(th + dth) - math.cos(th)) * L / math.tan(delta)
            th += dth
            s += v * dt
    return out, truth


def estimator() -> Estimator:
    return Estimator(DRIVE, STEER, L, steer_sensor=POT)


def test_homing_averages_enough_readings_for_a_hundredth_of_a_degree():
    """One reading: 0.5 count of noise and the ADC's step (1/12 count^2), 217.3 counts/rad: 0.15 deg."""
    per_reading = math.sqrt(POT_NOISE**2 + 1 / 12) / POT.counts_per_rad
    assert math.degrees(per_reading / math.sqrt(HOME_SAMPLES)) < 0.005


def test_a_zero_refined_while_driving_corrects_the_odometry_integrated_before():
    fbs, _ = circle_stream(seed=3, n=HOME_SAMPLES + 50)
    homed = estimator()
    for fb in fbs:
        a = homed.update(fb)
    assert not homed.homing and homed.homed_by == "sensor"
    known = estimator()  # the final zero from the first sample on
    known.take_zero(homed.steer_zero)
    for fb in fbs:
        b = known.update(fb)
    assert math.hypot(a.x - b.x, a.y - b.y) < 2e-5 and abs(a.theta - b.theta) < 2e-6
    assert a.delta == b.delta


def test_the_homed_pose_against_the_truth_over_seeds():
    """The zero's error over seeds is within 0.01 deg; the heading after 15 m within 0.5 deg (the
    count's quantisation at the circle's angle is in the zero too: the pot sees it)."""
    errs = []
    for seed in range(4):
        fbs, (x, y, th) = circle_stream(seed, n=HOME_SAMPLES + 1)
        est = estimator()
        for fb in fbs:
            s = est.update(fb)
        errs.append(math.degrees(s.theta - th))
        assert abs(math.degrees(s.delta - math.atan(L / 1.5))) < 0.01
    assert max(map(abs, errs)) < 0.4, errs
