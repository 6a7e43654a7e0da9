"""The ``invert`` keys act at the lowest layer (duty sign at the wire, counts as read), and the
steering zero is homed from the potentiometer at every connection (it survives a Mega reset)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from jetson.motor import EncodersConfig, MotorsConfig, drive_encoder, steer_encoder
from jetson.runtime.control_loop.actuation import Actuation, wire_duties
from jetson.runtime.control_loop.estimator import HOME_SAMPLES, Estimator
from protocol import Feedback

pytestmark = pytest.mark.unit

MOTORS = MotorsConfig()
ENCODERS = EncodersConfig()


def inverted_motors(drive: bool, steer: bool) -> MotorsConfig:
    return replace(
        MOTORS, drive=replace(MOTORS.drive, invert=drive), steer=replace(MOTORS.steer, invert=steer)
    )


def inverted_encoders(drive: bool, steer: bool) -> EncodersConfig:
    return replace(
        ENCODERS, drive=replace(ENCODERS.drive, invert=drive), steer=replace(ENCODERS.steer, invert=steer)
    )


@pytest.mark.parametrize("drive,steer", [(False, False), (True, False), (False, True), (True, True)])
def test_a_reversed_motor_gets_the_opposite_duty_on_the_wire_only(drive, steer):
    state = (2.0, 0.01, 0.3, 0.0, 0.0, 12.0)  # torques, v, omega, delta, battery
    plain = Actuation(MOTORS, math.radians(45), 12.0).duties(*state)
    flipped = Actuation(inverted_motors(drive, steer), math.radians(45), 12.0).duties(*state)
    assert (flipped.drive, flipped.steer) == (plain.drive, plain.steer)  # the model's duty is unchanged
    sd, ss = (-1 if drive else 1), (-1 if steer else 1)
    assert plain.wire[0] > 0 and plain.wire[1] > 0
    assert flipped.wire == (sd * plain.wire[0], ss * plain.wire[1])
    assert wire_duties(0.2, -0.1, inverted_motors(drive, steer)) == (sd * 2000, ss * -1000)


def feed(est: Estimator, n: int, drive_step: int, steer0: int, steer_step: int, adc: int = 0xFFFF) -> None:
    for i in range(n):
        est.update(
            Feedback(
                mcu_time_us=10_000 * (i + 1),
                drive_count=drive_step * i,
                steer_count=steer0 + steer_step * i,
                battery_mv=12000,
                steer_sensor=adc,
            )
        )


def test_an_inverted_encoder_counts_forward_when_its_raw_counts_run_backward():
    enc = inverted_encoders(True, True)
    est = Estimator(drive_encoder(MOTORS, enc), steer_encoder(MOTORS, enc), 0.2)
    feed(est, 10, -20, 0, -5)
    d = drive_encoder(MOTORS, ENCODERS)
    s = steer_encoder(MOTORS, ENCODERS)
    assert est.state.v == pytest.approx(20 / d.counts_per_unit / 0.01)
    assert est.state.omega == pytest.approx(5 / s.counts_per_unit / 0.01)
    assert est.state.delta == pytest.approx(45 / s.counts_per_unit)


@pytest.mark.parametrize("invert", [False, True])
def test_the_steering_zero_comes_from_the_pot_after_every_reset(invert):
    """The Mega reset with the wheels 0.2 rad to the left: its count is 0 there; the pot says 0.2."""
    enc = inverted_encoders(False, invert)
    pot = enc.steer_sensor
    est = Estimator(drive_encoder(MOTORS, enc), steer_encoder(MOTORS, enc), 0.2, steer_sensor=pot)
    adc = round(pot.center_adc + 0.2 * pot.counts_per_rad)
    for _ in range(2):  # a first connection, then a reconnection after another reset
        est.reset()
        feed(est, HOME_SAMPLES + 2, 0, 0, 0, adc)
        assert est.homed_by == "sensor"
        assert est.state.delta == pytest.approx(0.2, abs=0.6 / pot.counts_per_rad)
        assert est.state.omega == pytest.approx(0.0, abs=1e-9)  # homing is no motion


def test_without_a_pot_the_zero_is_the_angle_at_the_reset_and_the_note_says_so():
    enc = replace(ENCODERS, steer_sensor=replace(ENCODERS.steer_sensor, present=False))
    est = Estimator(
        drive_encoder(MOTORS, enc), steer_encoder(MOTORS, enc), 0.2, steer_sensor=enc.steer_sensor
    )
    feed(est, 5, 0, 0, 0)
    assert est.homed_by == "power_up" and est.state.delta == 0.0
    assert "centred" in est.homing_note()
