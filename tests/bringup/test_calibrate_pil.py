"""``clmr calibrate`` against the real firmware on a simulated ATmega2560 (marker ``pil``): its
quadrature decoding counts the edges the hidden plant makes (tests/bringup/conftest.py), its
watchdog guards the procedures; the same targets as against the SIL device."""

from __future__ import annotations

import contextlib
import math
import os

import pytest

from jetson.bringup.calibrate_encoders import calibrate_encoders
from jetson.bringup.calibrate_motors import calibrate_motors
from jetson.bringup.calibrate_steering import calibrate_steering
from sim.device import SchedulingParams
from sim.device.pil_board import build, start_firmware_plant
from sim.sil import SIL_RT_PRIORITY
from tests.bringup.conftest import (
    BOOT_DELTA_DEG,
    ENCODERS_OVERLAY,
    STEERING_OVERLAY,
    TRUE_ENCODERS,
    TRUE_STOP_DEG,
    TruthOperator,
    assert_motors_identified,
    hidden_robot,
    tool_config,
)

pytestmark = [pytest.mark.pil, pytest.mark.timeout(180)]


@contextlib.contextmanager
def firmware_plant(truth):
    build()  # the simulated MCU scheduled as clmr sil --firmware does (a late MCU reads as stale feedback)
    plant = start_firmware_plant(
        truth.with_device(scheduling=SchedulingParams(realtime_priority=SIL_RT_PRIORITY))
    )
    with contextlib.suppress(OSError):  # the bridge paces the simulated MCU: keep it ahead of other work
        os.setpriority(os.PRIO_PROCESS, plant.pids[0], -10)
    try:
        yield plant
    finally:
        plant.stop()


def test_encoders_against_the_firmware(tmp_path, quiet):
    truth = hidden_robot()
    with firmware_plant(truth) as plant:
        _, cfg = tool_config(tmp_path)
        report = calibrate_encoders(plant.port, cfg, TruthOperator(plant, truth).operator(), log=quiet)
    f = report.findings
    assert (f["drive_motor_invert"], f["drive_encoder_invert"]) == (True, False), report.lines
    assert (f["steer_motor_invert"], f["steer_encoder_invert"], f["steer_fault"]) == (
        False,
        True,
        "wrong_way",
    )
    assert (f["drive_cpr"], f["steer_cpr"]) == (256, 160), report.lines


def test_steering_against_the_firmware(tmp_path, quiet):
    truth = hidden_robot()
    with firmware_plant(truth) as plant:
        _, cfg = tool_config(tmp_path, ENCODERS_OVERLAY)
        report = calibrate_steering(plant.port, cfg, TruthOperator(plant, truth).operator(), log=quiet)
    g = report.findings
    assert g["left_deg"] == pytest.approx(TRUE_STOP_DEG, abs=0.5), report.lines
    assert g["right_deg"] == pytest.approx(-TRUE_STOP_DEG, abs=0.5), report.lines
    assert g["centre_offset_deg"] == pytest.approx(-BOOT_DELTA_DEG, abs=0.2), report.lines
    pot = TRUE_ENCODERS.steer_sensor
    centre_err = (g["pot_center_adc"] - pot.center_adc) / abs(pot.counts_per_rad)
    assert centre_err == pytest.approx(0.0, abs=math.radians(0.2)), report.lines
    assert g["pot_counts_per_rad"] == pytest.approx(pot.counts_per_rad, rel=0.01), report.lines


def test_motors_against_the_firmware(tmp_path, quiet):
    """The duty the firmware's PWM applied drives the plant, its quadrature decoding counts the plant's
    edges, its Feedback's MCU time stamps the samples: the SIL test's targets, the residual looser
    (the bridge's edges follow the plant to 0.5-1 count rms; measured 10-21 % of the speed changes)."""
    truth = hidden_robot()
    with firmware_plant(truth.with_device(initial=type(truth.device.initial)())) as plant:
        _, cfg = tool_config(tmp_path, ENCODERS_OVERLAY, STEERING_OVERLAY)
        report = calibrate_motors(plant.port, cfg, log=quiet)
        assert "error" not in plant.snapshot(), plant.snapshot()
    assert_motors_identified(report, truth, residual_share=0.4)
