"""The SIL plant: the simulation core's dynamics driven by jetson.motor, end stops, sensing."""

from __future__ import annotations

import dataclasses
import math

import pytest

from jetson.dynamics import ModelConstants, kinetic_energy
from jetson.motor import drive_actuator, effective_duty
from sim.device.actuated_robot import Plant
from sim.device.device_config import DeviceConfig, DisturbanceParams, InitialState, PlantParams
from sim.device.firmware_model import Outputs

pytestmark = pytest.mark.unit

IDEAL = PlantParams(drive_coulomb_n=0.0, drive_viscous=0.0, steer_coulomb_nm=0.0, steer_viscous=0.0,
                    steer_sensor_noise=0.0)


def cfg(**device) -> DeviceConfig:
    return DeviceConfig().with_device(**device)


def test_constant_duty_reaches_the_motor_model_speed():
    c = cfg(plant=IDEAL)
    p = Plant(c)
    duty = 0.5
    p.advance(3.0, Outputs(duty, 0.0, coast=False))
    act = drive_actuator(c.motors)
    # no friction: the speed where the current is zero, u V_bat = k n v
    v_free = effective_duty(duty, act.motor) * p.battery_v / (act.motor.torque_constant * act.ratio)
    assert p.v == pytest.approx(v_free, rel=2e-3)
    assert p.x == pytest.approx(p.travel) and p.y == pytest.approx(0.0, abs=1e-12)


def test_friction_slows_a_coasting_robot_to_rest():
    p = Plant(cfg(initial=InitialState(v=0.6)))
    p.advance(8.0, Outputs(coast=True))
    assert abs(p.v) < 0.01
    ideal = Plant(cfg(initial=InitialState(v=0.6), plant=IDEAL))
    ideal.advance(2.0, Outputs(coast=True))
    assert ideal.v == pytest.approx(0.6, rel=1e-9)


def test_coasting_ideal_plant_conserves_kinetic_energy():
    c = cfg(plant=IDEAL, initial=InitialState(v=0.8, omega=0.3, delta=0.1))
    p = Plant(c)
    k = ModelConstants.of(c.robot)
    e0 = kinetic_energy(k, p.delta, p.v, p.omega)
    p.advance(1.0, Outputs(coast=True))  # delta goes 0.1 -> 0.4 rad, inside the stops
    assert not p.at_stop
    assert kinetic_energy(k, p.delta, p.v, p.omega) == pytest.approx(e0, rel=1e-6)


def test_zero_duty_with_bridge_on_brakes_harder_than_coasting():
    braking = Plant(cfg(initial=InitialState(v=0.6)))
    braking.advance(0.3, Outputs(0.0, 0.0, coast=False))
    coasting = Plant(cfg(initial=InitialState(v=0.6)))
    coasting.advance(0.3, Outputs(coast=True))
    assert braking.v < 0.5 * coasting.v


def test_steering_end_stop_clamps_delta():
    c = cfg()
    p = Plant(c)
    p.advance(2.0, Outputs(0.0, 1.0, coast=False))
    assert p.delta == pytest.approx(c.robot.delta_max)
    assert p.at_stop and p.omega == 0.0
    assert p.sensors().steer_at_stop


def test_encoder_counts_follow_travel_and_steering():
    c = cfg(plant=IDEAL)
    p = Plant(c)
    p.advance(1.0, Outputs(0.6, 0.3, coast=False))
    s = p.sensors()
    # the count whose centre is nearest (jetson.motor.Encoder.counts: a floor would read half a count low)
    assert s.drive_count == math.floor(p.travel * p.drive_enc.counts_per_unit + 0.5)
    assert s.steer_count == math.floor(p.delta * p.steer_enc.counts_per_unit + 0.5)
    sensor = c.encoders.steer_sensor
    assert s.steer_sensor == round(sensor.center_adc + sensor.counts_per_rad * p.delta)


def test_reboot_restarts_the_counters_where_the_robot_stands():
    p = Plant(cfg())
    p.advance(0.5, Outputs(0.5, 0.3, coast=False))
    before = p.sensors()
    assert before.drive_count > 1000
    p.reboot()
    after = p.sensors()
    assert abs(after.drive_count) <= 1 and abs(after.steer_count) <= 1


def test_battery_sags_under_load_and_discharges():
    p = Plant(cfg())
    v_rest = p.battery_v
    soc0 = p.soc
    p.advance(0.02, Outputs(1.0, 0.0, coast=False))  # accelerating: at the current limit
    assert p.battery_v < v_rest - 0.1
    assert p.soc < soc0
    assert abs(p.sensors().battery_mv - p.battery_v * 1000) < 100


def test_disturbance_is_seeded_and_changes_the_motion():
    on = DisturbanceParams(enabled=True, channels="drive")
    runs = []
    for seed in (1, 1, 2):
        p = Plant(cfg(disturbance=on, plant=dataclasses.replace(IDEAL, seed=seed)))
        p.advance(1.0, Outputs(0.4, 0.0, coast=False))
        runs.append(p.x)
    clean = Plant(cfg(plant=IDEAL))
    clean.advance(1.0, Outputs(0.4, 0.0, coast=False))
    assert runs[0] == runs[1] != runs[2]
    assert runs[0] != pytest.approx(clean.x, abs=1e-4)


def test_last_step_lands_exactly_on_the_event_time():
    p = Plant(cfg())
    p.advance(0.01234, Outputs())
    assert p.t == pytest.approx(0.01234, abs=1e-12)
