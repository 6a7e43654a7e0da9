"""Stand-ins for a robot on blocks whose truth the tools do not know, and an operator who sees it.

``hidden_robot(...)`` is a :class:`sim.device.DeviceConfig` whose motors, encoders, potentiometer,
end stops and wiring differ from robot.toml's defaults; the tool under test gets only a robot.toml
(:func:`tool_config`: the packaged defaults plus the overlays a previous procedure printed), never
the device's table. :class:`TruthOperator` plays the person at the robot: it looks at the plant
(the device's ``snapshot()``) when told to watch and answers as a careful person would (turns to
1/50 of a turn, angles to 0.5 deg, a taped distance to the millimetre).
"""

from __future__ import annotations

import argparse
import contextlib
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from jetson.bringup.calibrate_command import configure, render_overlay
from jetson.bringup.calibrate_common import Operator
from jetson.motor import EncodersConfig, MotorsConfig, drive_actuator, steer_actuator
from jetson.runtime.configuration.robot_config import RobotConfig, load_robot_config, merge_tables
from sim.device import DeviceConfig, InitialState, start_device
from sim.device.device_config import HardwareParams

MOTORS, ENCODERS = MotorsConfig(), EncodersConfig()
# the robot as built: every value off the defaults (the tool starts from those)
TRUE_MOTORS = replace(
    MOTORS,
    drive=replace(MOTORS.drive, resistance_ohm=2.9, torque_constant=0.0205, dead_band=0.07),
    steer=replace(MOTORS.steer, resistance_ohm=3.4, torque_constant=0.0135, dead_band=0.035),
)
TRUE_ENCODERS = replace(
    ENCODERS,
    drive=replace(ENCODERS.drive, cpr=256),
    steer=replace(ENCODERS.steer, cpr=160),
    steer_sensor=replace(ENCODERS.steer_sensor, center_adc=531.0, counts_per_rad=-190.0),
)
TRUE_STOP_DEG = 38.0
BOOT_DELTA_DEG = 7.0  # where the wheels point at power-up: the steering count's zero
WIRING = HardwareParams(
    drive_motor="reversed", steer_encoder="ab_swapped", steer_stop_deg=TRUE_STOP_DEG, steer_zero="boot"
)


def true_motors(truth: DeviceConfig) -> MotorsConfig:
    """``truth``'s motors with its plant's friction (``[device.plant]``) as their ``[motors]`` friction
    keys: the model ``clmr calibrate motors`` should find."""
    p = truth.device.plant
    return replace(truth.motors,
                   drive=replace(truth.motors.drive, friction_coulomb=p.drive_coulomb_n,
                                 friction_viscous=p.drive_viscous),
                   steer=replace(truth.motors.steer, friction_coulomb=p.steer_coulomb_nm,
                                 friction_viscous=p.steer_viscous))


def hidden_robot(**hardware: Any) -> DeviceConfig:
    """The stand-in's truth; ``hardware`` changes ``[device.hardware]`` keys of :data:`WIRING`."""
    return DeviceConfig(motors=TRUE_MOTORS, encoders=TRUE_ENCODERS).with_device(
        hardware=replace(WIRING, **hardware), initial=InitialState(delta=math.radians(BOOT_DELTA_DEG))
    )


# what `clmr calibrate encoders` finds on hidden_robot(): the overlay the later procedures start from
ENCODERS_OVERLAY = {
    "motors": {"drive": {"invert": True}},
    "encoders": {"drive": {"cpr": 256}, "steer": {"invert": True, "cpr": 160}},
}
STEERING_OVERLAY = {"robot": {"delta_max_deg": TRUE_STOP_DEG - 1.0}}


def tool_config(tmp_path: Path, *overlays: dict) -> tuple[Path, RobotConfig]:
    """robot.toml as the owner has it (defaults + overlays), written where the tool reads it."""
    doc: dict = {}
    for o in overlays:
        doc = merge_tables(doc, o)
    path = tmp_path / "robot.toml"
    path.write_text(render_overlay(doc))
    return path, load_robot_config(path)


class TruthOperator:
    """Answers from the plant's true state, seen between :meth:`watch` and the question."""

    def __init__(self, device, truth: DeviceConfig) -> None:
        self.device = device
        self.truth = truth
        self.before: dict | None = None
        self.asked: list[str] = []

    def watch(self, text: str) -> None:
        self.before = self.device.snapshot()["plant"]

    def respond(self, key: str, question: str) -> str:
        self.asked.append(key)
        now, was = self.device.snapshot()["plant"], self.before
        assert was is not None, f"asked {key!r} without being told to watch"
        if key == "drive_motion":
            d = now["travel"] - was["travel"]
            return "not" if abs(d) < 1e-4 else ("forward" if d > 0 else "backward")
        if key == "steer_motion":
            d = now["delta"] - was["delta"]
            return "not" if abs(d) < 1e-4 else ("left" if d > 0 else "right")
        if key == "drive_turns":
            turns = abs(now["travel"] - was["travel"]) / (2 * math.pi * self.truth.motors.wheel_radius_m)
            return f"{round(turns * 50) / 50:g}"
        if key == "steer_span_deg":
            return f"{round(4 * TRUE_STOP_DEG) / 2:g}"
        if key == "true_distance_m":  # the rear axle's centre from the mark, straight (a tape)
            return f"{round(math.hypot(now['x'] - was['x'], now['y'] - was['y']), 3):.3f}"
        raise AssertionError(f"unexpected question {key}: {question}")

    def operator(self) -> Operator:
        op = Operator(self.respond, say=lambda m: None)
        op.watch = self.watch  # type: ignore[method-assign]
        return op


def calibrate_args(*argv: str) -> argparse.Namespace:
    """``clmr calibrate`` arguments as its own parser reads them."""
    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(list(argv))


@contextlib.contextmanager
def stand_in(truth: DeviceConfig):
    """A SIL device with that truth, and its operator: ``with stand_in(cfg) as (dev, op): ...``."""
    dev = start_device(truth)
    try:
        yield dev, TruthOperator(dev, truth)
    finally:
        dev.stop()


@pytest.fixture
def quiet():
    return lambda m: None


def true_tau(truth, channel: str) -> float:
    act = drive_actuator(truth.motors) if channel == "drive" else steer_actuator(truth.motors)
    j = truth.robot.mass if channel == "drive" else truth.robot.inertia_w
    b = truth.device.plant.drive_viscous if channel == "drive" else truth.device.plant.steer_viscous
    return j / (
        act.motor.efficiency * act.ratio**2 * act.motor.torque_constant**2 / act.motor.resistance_ohm + b
    )


def assert_motors_identified(report, truth: DeviceConfig, residual_share: float) -> None:
    """Issue 13's motor targets against the hidden truth: R and k within 5 %, the dead band within
    0.01, the time constant within 15 %, the fit's residual under ``residual_share`` of the signal."""
    for channel in ("drive", "steer"):
        fit, true = report.findings[channel], getattr(truth.motors, channel)
        assert fit["resistance_ohm"] == pytest.approx(true.resistance_ohm, rel=0.05), (channel, fit)
        assert fit["torque_constant"] == pytest.approx(true.torque_constant, rel=0.05), (channel, fit)
        assert fit["dead_band"] == pytest.approx(true.dead_band, abs=0.01), (channel, fit)
        assert fit["tau_s"] == pytest.approx(true_tau(truth, channel), rel=0.15), (channel, fit)
        assert fit["residual_rms"] < residual_share * fit["signal_rms"], (channel, fit)
