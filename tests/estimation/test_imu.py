"""The IMU's Feedback fields on the host (jetson/estimation/imu.py): scales, mounting, the standing bias."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jetson.estimation.imu import G, ImuConfig, ImuReader
from protocol.messages import IMU_ACCEL_LSB_PER_G, IMU_GYRO_LSB_PER_DPS, Feedback


def feedback(seq: int, gyro_dps: float, ax_g: float = 0.0, ay_g: float = 0.0, drive: int = 0, steer: int = 0,
             samples: int = 5) -> Feedback:
    return Feedback(seq=seq, mcu_time_us=seq * 10000, drive_count=drive, steer_count=steer, last_cmd_seq=0,
                    battery_mv=12000, steer_sensor=0xFFFF, status=0, faults=0, rx_errors=0, rx_overruns=0,
                    gyro_z=round(gyro_dps * IMU_GYRO_LSB_PER_DPS), accel_x=round(ax_g * IMU_ACCEL_LSB_PER_G),
                    accel_y=round(ay_g * IMU_ACCEL_LSB_PER_G), imu_samples=samples)


def test_scales_and_mounting():
    imu = ImuReader(ImuConfig(mount_yaw_deg=90.0, gyro_scale=1.02))
    s = imu.update(0.01, feedback(1, 30.0, ax_g=0.5, ay_g=0.0, drive=10))
    assert s is not None
    assert s.yaw_rate == pytest.approx(math.radians(30.0) * 1.02, rel=1e-3)
    # the part's x points left: its x reading is the robot's +y
    assert (s.accel_x, s.accel_y) == pytest.approx((0.0, 0.5 * G), abs=1e-3)


def test_the_bias_is_learnt_while_the_robot_stands_and_taken_off():
    rng = np.random.default_rng(4)
    imu = ImuReader(ImuConfig())
    bias_dps = 0.8
    samples = []
    for k in range(1, 301):  # 3 s standing at 100 Hz, noise 0.05 deg/s per Feedback
        samples.append(imu.update(k * 0.01, feedback(k, bias_dps + 0.05 * rng.standard_normal())))
    assert not samples[40].bias_known  # within the first standstill_s (0.5 s): not yet
    assert samples[-1].bias_known
    assert math.degrees(imu.bias) == pytest.approx(bias_dps, abs=0.01)
    moving = imu.update(3.01, feedback(301, bias_dps + 20.0, drive=50))  # turning: 20 deg/s true
    assert math.degrees(moving.yaw_rate) == pytest.approx(20.0, abs=0.02)
    before = imu.bias
    for k in range(302, 400):  # driving: the bias stays as it was learnt
        imu.update(k * 0.01, feedback(k, bias_dps + 20.0, drive=50 * (k - 300)))
    assert imu.bias == before


def test_no_imu_and_present_false_fall_back():
    assert ImuReader(ImuConfig()).update(0.01, feedback(1, 10.0, samples=0)) is None
    assert ImuReader(ImuConfig(present=False)).update(0.01, feedback(1, 10.0)) is None
