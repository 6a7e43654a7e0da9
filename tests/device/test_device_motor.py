"""Actuator models of jetson.motor: forward/inverse consistency, limits, encoders, config errors."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.config import ConfigError
from jetson.motor import (
    DEFAULT_CPR,
    STEER_SENSOR_NONE,
    EncodersConfig,
    MotorsConfig,
    SteerSensorParams,
    count_delta,
    drive_actuator,
    drive_encoder,
    duty_for_effective,
    effective_duty,
    load_encoders,
    load_motors,
    steer_actuator,
    steer_encoder,
    steer_sensor_adc,
    steer_sensor_angle,
    wrap_int32,
)
from sim.device.device_config import BatteryParams

pytestmark = pytest.mark.unit

MOTORS = MotorsConfig()
DRIVE = drive_actuator(MOTORS)
STEER = steer_actuator(MOTORS)


@settings(max_examples=300, deadline=None)
@given(frac=st.floats(-0.95, 0.95), rate=st.floats(-1.0, 1.0), v_bat=st.floats(9.0, 12.6),
       channel=st.sampled_from(["drive", "steer"]))
def test_inverse_then_forward_gives_the_force_inside_the_reachable_range(frac, rate, v_bat, channel):
    act = DRIVE if channel == "drive" else STEER
    lo, hi = act.force_range(rate, v_bat)
    lim = act.force_per_amp * act.motor.current_limit_a
    lo, hi = max(lo, -lim), min(hi, lim)
    target = (lo + hi) / 2 + frac * (hi - lo) / 2
    duty = act.duty_for(target, rate, v_bat)
    assert abs(duty) <= act.motor.max_duty
    volts = act.motor.resistance_ohm * target / act.force_per_amp + act.back_emf(rate)
    if abs(volts / v_bat) >= act.motor.dead_band_ramp:  # exact outside the ramp through the dead band
        assert act.force(duty, rate, v_bat) == pytest.approx(target, abs=1e-9, rel=1e-9)
    else:  # inside it: the same sign, never more voltage than asked
        applied = effective_duty(duty, act.motor)
        assert applied * volts >= 0.0 and abs(applied) <= abs(volts / v_bat) + 1e-12


@given(force=st.floats(-1e4, 1e4), rate=st.floats(-2.0, 2.0))
def test_saturation_never_exceeds_current_limit_or_duty(force, rate):
    duty = DRIVE.duty_for(force, rate, 12.0)
    assert abs(duty) <= DRIVE.motor.max_duty
    assert abs(DRIVE.current(duty, rate, 12.0)) <= DRIVE.motor.current_limit_a + 1e-12


def test_dead_band_gives_no_voltage_and_is_compensated_by_the_inverse():
    db = DRIVE.motor.dead_band
    assert effective_duty(0.99 * db, DRIVE.motor) == 0.0
    assert effective_duty(-0.99 * db, DRIVE.motor) == 0.0
    assert DRIVE.force(0.99 * db, 0.0, 12.0) == 0.0
    force = 2.0 * DRIVE.motor.dead_band_ramp * 12.0 / DRIVE.motor.resistance_ohm * DRIVE.force_per_amp
    small = DRIVE.duty_for(force, 0.0, 12.0)  # twice the compensation ramp: exact
    assert small > db  # the inverse jumps the dead band
    assert DRIVE.force(small, 0.0, 12.0) == pytest.approx(force)


@pytest.mark.parametrize("channel", ["drive", "steer"])
def test_tiny_alternating_torques_do_not_flip_the_duty_across_the_dead_band(channel):
    act = DRIVE if channel == "drive" else STEER
    db = act.motor.dead_band
    tiny = 1e-4 * act.force_per_amp * act.motor.current_limit_a  # 1e-4 of the channel's largest force
    duties = [act.duty_for(tiny * (-1) ** k, 0.0, 12.0) for k in range(10)]
    assert all(d * (-1) ** k > 0.0 for k, d in enumerate(duties))  # the sign still follows the torque
    assert max(abs(d) for d in duties) < 0.1 * db  # not +-dead_band
    # continuous and monotonic through zero and at the ramp's end (no step anywhere)
    us = [k * 1e-4 for k in range(-500, 501)]
    ds = [duty_for_effective(u, act.motor) for u in us]
    steps = [b - a for a, b in zip(ds[:-1], ds[1:], strict=True)]
    assert min(steps) >= 0.0
    assert max(steps) < 1e-4 * (db + 1.0) / act.motor.dead_band_ramp + 1e-12


def test_a_zero_ramp_is_the_plain_dead_band_step():
    from dataclasses import replace

    step = replace(STEER.motor, dead_band_ramp=0.0)
    assert duty_for_effective(1e-6, step) == pytest.approx(step.dead_band, abs=1e-5)
    assert duty_for_effective(-1e-6, step) == pytest.approx(-step.dead_band, abs=1e-5)


def test_back_emf_brakes_a_moving_motor_at_zero_duty_but_not_when_coasting():
    assert DRIVE.force(0.0, 1.0, 12.0) < 0.0
    assert DRIVE.force(0.0, -1.0, 12.0) > 0.0
    assert DRIVE.force(0.5, 1.0, 12.0, coast=True) == 0.0
    # no-load speed: full duty balances the back-EMF exactly
    v_free = 12.0 / (DRIVE.motor.torque_constant * DRIVE.ratio)
    assert DRIVE.force(1.0, v_free, 12.0) == pytest.approx(0.0, abs=1e-9)


def test_force_scales_with_battery_voltage_and_current_limit_bites():
    assert DRIVE.force(0.3, 0.0, 12.0) > DRIVE.force(0.3, 0.0, 10.0) > 0.0
    stall = DRIVE.force(1.0, 0.0, 12.0)
    assert stall == pytest.approx(DRIVE.force_per_amp * DRIVE.motor.current_limit_a)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_never_move_a_motor(bad):
    assert DRIVE.duty_for(bad, 0.0, 12.0) == 0.0
    assert DRIVE.duty_for(1.0, bad, 12.0) == 0.0
    assert DRIVE.duty_for(1.0, 0.0, bad) == 0.0
    assert DRIVE.duty_for(1.0, 0.0, 0.0) == 0.0
    assert DRIVE.force(bad, 0.0, 12.0) == 0.0
    assert DRIVE.current(0.5, bad, 12.0) == 0.0


def test_paper_robot_defaults_have_headroom_for_the_circle():
    # Section 4: v(0) = 1 m/s must be reachable and braked; v_r = 0.6 m/s with margin.
    lo, hi = DRIVE.force_range(1.0, 11.1)
    assert hi > 5.0 and lo < -20.0
    lo, hi = STEER.force_range(1.0, 11.1)
    assert hi > 0.1 and lo < -0.1


@given(pos=st.floats(-100.0, 100.0))
def test_encoder_round_trip_within_one_count(pos):
    enc = drive_encoder(MOTORS, load_encoders(None))
    c = enc.counts(pos)
    half = 0.5 / enc.counts_per_unit
    assert -half - 1e-12 <= pos - enc.position(c) <= half + 1e-12  # the count's centre is nearest


def test_encoder_count_reads_its_centre():
    """Over positions spread evenly, a count's position is unbiased (a floor reads half a count low:
    the steering's absolute angle 0.02 deg low, 1.9 deg of heading per circle)."""
    enc = steer_encoder(MOTORS, load_encoders(None))
    pos = [i * 0.001237 - 0.4 for i in range(700)]
    mean_err = sum(enc.position(enc.counts(p)) - p for p in pos) / len(pos)
    assert abs(mean_err) < 0.02 / enc.counts_per_unit


def test_encoder_resolution_matches_cpr_and_gearing():
    enc = load_encoders({"drive": {"cpr": 1000}})
    d = drive_encoder(MOTORS, enc)
    per_wheel_rev = 1000 * MOTORS.drive.gear_ratio
    assert d.counts(2 * math.pi * MOTORS.wheel_radius_m) == per_wheel_rev
    s = steer_encoder(MOTORS, enc)
    assert s.counts(math.pi / 2) == pytest.approx(enc.steer.cpr * MOTORS.steer.gear_ratio / 4, abs=1)
    assert s.counts(-1e-9) == 0 and s.counts(-0.51 / s.counts_per_unit) == -1  # edges at half counts


# The Mega's one interrupt per edge counts ~67 k edges/s on each of both encoders at once
# (arduino/README.md, bench/firmware.py); the defaults keep at least 2x below that at top speed.
MEGA_EDGES_PER_S_BOTH = 67_000
FULL_PACK_V = BatteryParams().full_v


@pytest.mark.parametrize("channel", ["drive", "steer"])
def test_default_encoders_are_counted_by_the_mega_with_margin_at_top_speed(channel):
    enc = EncodersConfig()
    act, counter = ((DRIVE, drive_encoder(MOTORS, enc)) if channel == "drive"
                    else (STEER, steer_encoder(MOTORS, enc)))
    assert counter.cpr == DEFAULT_CPR
    top = act.top_rate(FULL_PACK_V)
    assert act.force(act.motor.max_duty, top, FULL_PACK_V) == pytest.approx(0.0, abs=1e-9)  # no-load speed
    assert top * counter.counts_per_unit * 2.0 <= MEGA_EDGES_PER_S_BOTH


def test_int32_wrap_and_delta():
    assert wrap_int32(2**31) == -(2**31)
    assert wrap_int32(-(2**31) - 1) == 2**31 - 1
    assert count_delta(-(2**31) + 5, 2**31 - 5) == 10
    assert count_delta(3, 10) == -7


def test_steer_sensor_round_trip_and_absent():
    p = SteerSensorParams()
    for delta in (-0.7, -0.1, 0.0, 0.13, 0.78):
        back = steer_sensor_angle(steer_sensor_adc(delta, p), p)
        assert back == pytest.approx(delta, abs=0.5 / p.counts_per_rad)
    assert steer_sensor_adc(100.0, p) == 1023
    none = SteerSensorParams(present=False)
    assert steer_sensor_adc(0.1, none) == STEER_SENSOR_NONE
    assert steer_sensor_angle(STEER_SENSOR_NONE, p) is None


def test_config_partial_override_keeps_channel_defaults():
    m = load_motors({"steer": {"gear_ratio": 40}, "drive": {"dead_band": 0.1}})
    assert m.steer.gear_ratio == 40 and m.steer.resistance_ohm == MotorsConfig().steer.resistance_ohm
    assert m.drive.dead_band == 0.1 and m.drive.gear_ratio == MotorsConfig().drive.gear_ratio


@pytest.mark.parametrize("table, key", [
    ({"drive": {"dead_band": 0.7}}, "motors.drive.dead_band"),
    ({"steer": {"efficiency": 0}}, "motors.steer.efficiency"),
    ({"wheel_radius_m": -1}, "motors.wheel_radius_m"),
    ({"steer": {"bogus": 1}}, "motors.steer.bogus"),
    ({"drive": 3}, "motors.drive"),
])
def test_config_errors_name_the_key(table, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_motors(table)


@given(duty=st.floats(-1.2, 1.2), rate=st.floats(-3.0, 3.0), v_bat=st.floats(0.0, 14.0), coast=st.booleans(),
       channel=st.sampled_from(["drive", "steer"]))
def test_linear_form_is_the_same_forward_model(duty, rate, v_bat, coast, channel):
    act = DRIVE if channel == "drive" else STEER
    a, b, lim = act.linear(duty, v_bat, coast)
    assert min(max(a - b * rate, -lim), lim) == pytest.approx(act.force(duty, rate, v_bat, coast), abs=1e-9)
