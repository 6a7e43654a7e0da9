"""The SIL device's IMU: the part's error model, the Feedback it fills, its config, and both plants' truth."""

from __future__ import annotations

import dataclasses
import math
import statistics

import pytest
from device_host import Host

import protocol as P
from jetson.config import ConfigError
from sim.device import start_device
from sim.device.actuated_robot import Plant
from sim.device.device_config import (
    DeviceConfig,
    FirmwareParams,
    ImuParams,
    InitialState,
    PlantParams,
    device_config,
)
from sim.device.firmware_model import FirmwareModel, Outputs, Sensors
from sim.device.imu_model import GRAVITY, ImuModel, ImuReading, ImuTruth, mean_rounded

EXACT = ImuParams(gyro_bias_dps=0.0, gyro_bias_walk_dps_rt_s=0.0, gyro_noise_dps_rt_hz=0.0,
                  accel_bias_x_mg=0.0, accel_bias_y_mg=0.0, accel_noise_ug_rt_hz=0.0)
IDEAL = PlantParams(drive_coulomb_n=0.0, drive_viscous=0.0, steer_coulomb_nm=0.0, steer_viscous=0.0)
GYRO_LSB = P.IMU_GYRO_LSB_PER_DPS
ACCEL_LSB = P.IMU_ACCEL_LSB_PER_G


def reading(p: ImuParams, truth: ImuTruth, n: int = 5, seed: int = 1) -> ImuReading:
    m = ImuModel(p, seed)
    for _ in range(n):
        m.sample(truth)
    return m.take()


def test_the_integer_mean_rounds_to_nearest_halves_away_from_zero():
    assert [mean_rounded(t, 2) for t in (3, -3, 5, -5, 4)] == [2, -2, 3, -3, 2]
    assert mean_rounded(-2317, 5) == -463 and mean_rounded(-3728, 5) == -746  # imu.cpp's host test


def test_scale_bias_and_mounting_yaw_on_the_parts_axes():
    truth = ImuTruth(yaw_rate=0.5, accel_x=1.0, accel_y=2.0)
    r = reading(EXACT, truth)
    assert r.samples == 5 and not r.saturated
    assert r.gyro_z == round(math.degrees(0.5) * GYRO_LSB)
    assert (r.accel_x, r.accel_y) == (round(1.0 / GRAVITY * ACCEL_LSB), round(2.0 / GRAVITY * ACCEL_LSB))
    p = dataclasses.replace(EXACT, gyro_bias_dps=1.5, gyro_scale_error=0.02, mounting_yaw_deg=90.0,
                            accel_bias_x_mg=30.0, accel_scale_error=-0.01)
    r = reading(p, truth)
    assert r.gyro_z == round((1.02 * math.degrees(0.5) + 1.5) * GYRO_LSB)
    # the part turned 90 deg counter-clockwise: its x is the robot's y, its y the robot's -x
    assert r.accel_x == round((0.99 * 2.0 / GRAVITY + 0.030) * ACCEL_LSB)
    assert r.accel_y == round(-0.99 * 1.0 / GRAVITY * ACCEL_LSB)
    assert reading(EXACT, truth, n=0) == ImuReading()  # no sample: zeros, none counted


def test_noise_over_many_feedbacks_is_the_datasheets_density_and_the_mean_is_right():
    p = ImuParams(gyro_bias_walk_dps_rt_s=0.0)  # the defaults: 0.5 deg/s bias, 0.005 deg/s/sqrt(Hz)
    truth = ImuTruth(yaw_rate=0.3)
    m = ImuModel(p, 7)
    errors = []
    for _ in range(2000):
        for _ in range(5):
            m.sample(truth)
        errors.append(m.take().gyro_z - (math.degrees(0.3) + p.gyro_bias_dps) * GYRO_LSB)
    sigma = p.gyro_noise_dps_rt_hz * math.sqrt(0.5 * math.pi * p.dlpf_hz) * GYRO_LSB / math.sqrt(5)
    expected_sd = math.sqrt(sigma ** 2 + 1 / 12)  # and the mean's rounding to a whole LSB
    assert abs(statistics.fmean(errors)) < 4 * expected_sd / math.sqrt(len(errors))
    assert 0.9 * expected_sd < statistics.stdev(errors) < 1.1 * expected_sd


def test_the_bias_walks_at_its_rate():
    p = dataclasses.replace(EXACT, gyro_bias_walk_dps_rt_s=0.01)
    finals = []
    for seed in range(40):
        m = ImuModel(p, seed)
        for _ in range(5000):  # 10 s at 500 Hz
            m.sample(ImuTruth())
        finals.append(m.gyro_bias_dps)
    assert 0.6 * 0.01 * math.sqrt(10.0) < statistics.pstdev(finals) < 1.4 * 0.01 * math.sqrt(10.0)


def test_beyond_full_scale_saturates_and_the_firmware_model_reports_it_without_disarming():
    r = reading(EXACT, ImuTruth(yaw_rate=math.radians(600.0), accel_y=-5.0 * GRAVITY))
    assert (r.gyro_z, r.accel_y, r.saturated) == (0x7FFF, -0x8000, True)
    fw = FirmwareModel(FirmwareParams(), imu_fitted=True)
    fw.boot(0.0)
    fw.on_message(P.Hello(), 0.0)
    fw.on_message(P.Command(seq=1, flags=0), 0.0)
    fw.on_message(P.Command(seq=2, flags=int(P.CommandFlags.ENABLE)), 0.0)
    assert fw.armed
    out = fw.feedback(0.01, Sensors(imu=r))
    fault = next(m for m in out if isinstance(m, P.Fault))
    fb = next(m for m in out if isinstance(m, P.Feedback))
    assert (fault.code, fault.detail) == (P.FaultCode.IMU, P.ImuFault.SATURATED)
    assert fb.faults & P.Faults.IMU and fb.status & P.Status.ARMED and fw.armed
    assert (fb.gyro_z, fb.imu_samples) == (0x7FFF, 5)
    assert fw.hello().capabilities & P.Capabilities.IMU
    assert not FirmwareModel(FirmwareParams()).hello().capabilities & P.Capabilities.IMU


def test_the_imu_section_is_validated_at_load():
    with pytest.raises(ConfigError, match="device.imu.gyro_noise_dps_rt_hz"):
        device_config({"device": {"imu": {"gyro_noise_dps_rt_hz": -0.1}}})
    with pytest.raises(ConfigError, match="device.imu"):
        device_config({"device": {"imu": {"gyro_bias": 1.0}}})  # not a key
    assert device_config({"device": {"imu": {"mounting_yaw_deg": 45}}}).device.imu.mounting_yaw_deg == 45


def test_the_model_plants_imu_sees_its_kinematic_yaw_rate_and_centripetal_force():
    cfg = DeviceConfig().with_device(plant=IDEAL, imu=EXACT, initial=InitialState(v=0.5, delta=0.2))
    p = Plant(cfg)
    r = 0.5 * math.tan(0.2) / cfg.robot.L
    for k in range(1, 6):
        p.advance(0.01 * k, Outputs(coast=True))
        s = p.sensors().imu
        assert s is not None and s.samples == 5
        assert abs(s.gyro_z - math.degrees(r) * GYRO_LSB) <= 1
        assert abs(s.accel_y - 0.5 * r / GRAVITY * ACCEL_LSB) <= 1 and abs(s.accel_x) <= 1


def test_the_sil_devices_feedback_carries_the_modelled_gyro():
    """A coasting ideal plant on a circle (a known, constant yaw rate): the Feedbacks' gyro_z averages to
    the yaw rate plus the configured bias within the noise; five samples each; Capabilities.IMU."""
    imu = ImuParams(gyro_bias_dps=-1.25, gyro_bias_walk_dps_rt_s=0.0)
    cfg = DeviceConfig().with_device(plant=IDEAL, imu=imu, initial=InitialState(v=0.4, delta=0.15))
    r = 0.4 * math.tan(0.15) / cfg.robot.L
    dev = start_device(cfg, process=False)
    host = Host(dev.port)
    try:
        host.ser.write(b"\x00")
        host.send(P.Hello())
        hello = host.until(lambda m: isinstance(m, P.Hello), what="the Hello reply")
        assert hello.capabilities & P.Capabilities.IMU
        fbs = [host.until(lambda m: isinstance(m, P.Feedback), what="a Feedback") for _ in range(30)]
    finally:
        host.close()
        dev.stop()
    late = fbs[5:]
    assert all(f.imu_samples == 5 for f in late), [f.imu_samples for f in late]
    expected = (math.degrees(r) - 1.25) * GYRO_LSB
    sigma = imu.gyro_noise_dps_rt_hz * math.sqrt(0.5 * math.pi * imu.dlpf_hz) * GYRO_LSB / math.sqrt(5)
    assert abs(statistics.fmean(f.gyro_z for f in late) - expected) < 4 * sigma / math.sqrt(len(late)) + 0.5
    assert all(abs(f.gyro_z - expected) < 5 * sigma + 1 for f in late)


def test_the_mujoco_plants_gyro_and_accelerometer_against_its_true_motion():
    """MuJoCo's own sensors at the IMU's site (the generated MJCF): the gyro's means against the yaw rate
    of the chassis's true heading over each period, the accelerometer's y against v times it."""
    pytest.importorskip("mujoco")
    from sim.physics.mujoco_plant import MujocoPlant

    imu = dataclasses.replace(EXACT, position_x_m=0.1)
    cfg = DeviceConfig().with_device(plant=IDEAL, imu=imu, initial=InitialState(v=0.5, delta=0.2))
    p = MujocoPlant(cfg)
    assert '<gyro name="imu_gyro" site="imu"/>' in p.mjcf and '<site name="imu" pos="0.1 0 0"' in p.mjcf
    p.advance(0.2, Outputs(coast=True))  # settled on its tyres
    p.sensors()
    for k in range(1, 11):
        theta0, v0 = p.theta, p.v
        p.advance(0.2 + 0.01 * k, Outputs(coast=True))
        s = p.sensors().imu
        assert s is not None and s.samples == 5
        true_rate = (p.theta - theta0) / 0.01
        assert abs(s.gyro_z / GYRO_LSB - math.degrees(true_rate)) < 0.01 * abs(math.degrees(true_rate)) + 0.1
        centripetal = 0.5 * (v0 + p.v) * true_rate / GRAVITY
        assert abs(s.accel_y / ACCEL_LSB - centripetal) < 0.1 * abs(centripetal) + 0.005
