"""``clmr calibrate`` against the SIL device whose true motors, encoders, pot, stops and wiring are
hidden from the tool (tests/bringup/conftest.py holds the truth). Targets: CPR and signs exact,
steering limits within 0.5 deg, centre within 0.2 deg, motor resistance and torque constant within
5 %, and the steering zero found again after a Mega reset (homing from the pot)."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import pytest

from jetson.bringup.calibrate_command import main
from jetson.bringup.calibrate_steering import calibrate_steering
from jetson.bringup.session import Session
from tests.bringup.conftest import (
    BOOT_DELTA_DEG,
    ENCODERS_OVERLAY,
    TRUE_ENCODERS,
    TRUE_STOP_DEG,
    calibrate_args,
    hidden_robot,
    stand_in,
    tool_config,
)

pytestmark = [pytest.mark.sil, pytest.mark.timeout(150)]


def args(procedure: str, port: str, config, out) -> argparse.Namespace:
    return calibrate_args(procedure, "--port", port, "--config", str(config), "--out", str(out))


def test_encoders_find_the_wiring_the_signs_and_the_counts_per_revolution(tmp_path, capsys):
    with stand_in(hidden_robot()) as (dev, op):
        path, _ = tool_config(tmp_path)
        assert main(args("encoders", dev.port, path, tmp_path), op.operator()) == 0
    printed = capsys.readouterr().out
    overlay = (tmp_path / "calibrate-encoders.toml").read_text()
    assert op.asked == ["drive_motion", "drive_turns", "steer_motion", "steer_span_deg"]
    assert "motor is wired reversed" in printed and "counts the wrong way" in printed
    assert "to 256 (the nearest standard count" in printed and "to 160 (the nearest standard count" in printed
    for line in (
        "[motors.drive]\ninvert = true",
        "[motors.steer]\ninvert = false",
        "[encoders.drive]\ninvert = false\ncpr = 256",
        "[encoders.steer]\ninvert = true\ncpr = 160",
    ):
        assert line in overlay, (line, overlay)


@pytest.mark.parametrize(
    "wiring,fault,shows",
    [("dead", "not_counting", "count stayed"), ("one_channel", "one_channel", "toggled")],
)
def test_a_broken_encoder_is_named_and_fails_the_procedure(tmp_path, capsys, wiring, fault, shows):
    with stand_in(hidden_robot(drive_encoder=wiring, drive_motor="ok")) as (dev, op):
        path, _ = tool_config(tmp_path)
        assert main(args("encoders", dev.port, path, tmp_path), op.operator()) == 3
    printed = capsys.readouterr().out
    assert "drive: positive duty turned the wheels forward; " in printed and shows in printed
    assert "drive_turns" not in op.asked  # nothing to count turns with


def test_steering_finds_the_stops_the_centre_and_the_pot_and_the_zero_survives_a_reset(tmp_path, quiet):
    with stand_in(hidden_robot()) as (dev, op):
        _, cfg = tool_config(tmp_path, ENCODERS_OVERLAY)
        report = calibrate_steering(dev.port, cfg, op.operator(), log=quiet)
        g = report.findings
        assert g["left_deg"] == pytest.approx(TRUE_STOP_DEG, abs=0.5)
        assert g["right_deg"] == pytest.approx(-TRUE_STOP_DEG, abs=0.5)
        assert g["centre_offset_deg"] == pytest.approx(
            -BOOT_DELTA_DEG, abs=0.2
        )  # the count's zero was at 7 deg
        pot = TRUE_ENCODERS.steer_sensor
        assert (g["pot_center_adc"] - pot.center_adc) / abs(pot.counts_per_rad) == pytest.approx(
            0.0, abs=math.radians(0.2)
        )
        assert g["pot_counts_per_rad"] == pytest.approx(pot.counts_per_rad, rel=0.01)
        assert abs(dev.snapshot()["plant"]["delta"]) < math.radians(3.0)  # left near the centre
        assert report.overlay["robot"]["delta_max_deg"] == pytest.approx(TRUE_STOP_DEG - 1.0, abs=0.5)
        # the Mega resets (a power cycle: its count restarts at 0 where the wheels are, off-centre):
        # the runtime's estimator, with the overlay, homes from the pot at the new connection
        _, calibrated = tool_config(tmp_path, ENCODERS_OVERLAY, report.overlay)
        with Session(dev.port, calibrated, max_duty=0.2, log=quiet) as s:
            s.arm()
            s.set_duty(0.0, 0.2)
            s.collect(0.15)
            s.stop()
        dev.vanish(0.2, reboot=True)
        with Session(dev.port, calibrated, max_duty=0.2, log=quiet) as s:
            s.collect(0.3)
            true_delta = dev.snapshot()["plant"]["delta"]
            assert s.estimator.homed_by == "sensor"
            assert s.latest.state.delta == pytest.approx(true_delta, abs=math.radians(0.5))
            assert abs(true_delta) > math.radians(3.0)  # off-centre: a count's zero would be wrong


def test_steering_centres_the_wheels_with_a_dead_band_above_its_first_correction_duty(tmp_path, quiet):
    """Issue 26's case: the corrections' duty (0.06) inside the steering's dead band (0.07) left the wheels
    8 deg off without a word; the duty now rises until they move, and the tool says where they are."""
    truth = hidden_robot()
    steer = replace(truth.motors.steer, dead_band=0.07)
    truth = replace(truth, motors=replace(truth.motors, steer=steer))
    with stand_in(truth) as (dev, op):
        _, cfg = tool_config(tmp_path, ENCODERS_OVERLAY)
        report = calibrate_steering(dev.port, cfg, op.operator(), log=quiet)
        true_deg = math.degrees(dev.snapshot()["plant"]["delta"])
    assert abs(true_deg) < 1.2, report.lines
    assert report.findings["left_at_deg"] == pytest.approx(true_deg, abs=0.3)
    said = [x for x in report.lines if x.startswith("steering: the wheels are left ")]
    assert len(said) == 1 and "not centred" not in said[0], report.lines
