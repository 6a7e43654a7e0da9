"""``clmr device`` shows what a person at the robot would see: the wheel's turns and way, the steering's
angle and end stops, a line per motion; ``--on-blocks`` keeps the chassis put while the wheels turn."""

from __future__ import annotations

import io
import math
import re
import subprocess
import sys

import pytest

from jetson.motor import drive_encoder
from sim.device import DeviceConfig
from sim.device.actuated_robot import Plant, PlantState
from sim.device.device_config import steer_stop_rad
from sim.device.device_view import WheelView, put_on_blocks, show
from sim.device.firmware_model import Outputs
from sim.device.imu_model import ImuTruth
from sim.device.process import REPO_ROOT

CFG = DeviceConfig()


def state(travel=0.0, v=0.0, delta=0.0, omega=0.0, at_stop=False) -> PlantState:
    return PlantState(0.0, 0.0, 0.0, 0.0, delta, v, omega, travel, 12.0, 0.0, 0.0, 0.0, 0.0, at_stop)


def feed(view: WheelView, rows, dt=0.1, t0=0.0):
    lines = []
    for i, row in enumerate(rows):
        lines += view.update(t0 + i * dt, state(**row))
    return lines


@pytest.mark.unit
def test_a_motion_is_told_when_it_ends_with_its_turns_and_way():
    view = WheelView(CFG)
    per_turn = 2 * math.pi * CFG.motors.wheel_radius_m
    rows = [dict(travel=0.0)] * 3 + [dict(travel=per_turn * 2.72 * k / 10, v=0.3) for k in range(1, 11)]
    rows += [dict(travel=per_turn * 2.72)] * 5
    lines = feed(view, rows)
    assert lines == ["drive wheel: 2.72 turns forward (now +2.72 turns in all)"]
    assert view.status().startswith("wheel    +2.72 turns, still")
    back = [dict(travel=per_turn * (2.72 - k / 10), v=-0.3) for k in range(1, 6)] + [
        dict(travel=per_turn * 2.22)
    ] * 5
    assert feed(view, back, t0=10.0) == ["drive wheel: 0.50 turns backward (now +2.22 turns in all)"]


@pytest.mark.unit
def test_the_steering_stop_to_stop_and_its_end_stops():
    view = WheelView(CFG)
    stop = steer_stop_rad(CFG)
    sweep = [dict(delta=stop * (1 - 2 * k / 10), omega=-2.0) for k in range(11)]
    rows = [dict(delta=stop, at_stop=True)] * 3 + sweep + [dict(delta=-stop)] * 5
    deg = math.degrees(stop)
    assert feed(view, rows) == [
        f"steering: at the left end stop, {deg:+.1f} deg",
        f"steering: at the right end stop, {-deg:+.1f} deg",
        f"steering: from {deg:+.1f} deg to {-deg:+.1f} deg ({2 * deg:.1f} deg right), "
        "now at the right end stop",
    ]
    assert "RIGHT STOP" in view.status()
    view.update(99.0, state(delta=math.radians(3.0)), "armed")
    assert view.where() == "3.0 deg left of the centre" and view.status().endswith("| armed")
    assert "STOP" not in view.status()


@pytest.mark.unit
def test_a_few_degrees_of_creep_are_not_a_motion():
    view = WheelView(CFG)
    per_turn = 2 * math.pi * CFG.motors.wheel_radius_m
    assert (
        feed(
            view,
            [dict(travel=0.0), dict(travel=0.01 * per_turn, v=0.01)] + [dict(travel=0.01 * per_turn)] * 5,
        )
        == []
    )


@pytest.mark.unit
def test_on_blocks_the_chassis_stays_put_while_the_wheels_turn():
    plant = Plant(CFG)
    put_on_blocks(plant)
    plant.advance(1.0, Outputs(0.3, 0.2, coast=False))
    assert (plant.x, plant.y, plant.theta) == (0.0, 0.0, 0.0)
    assert plant.travel > 0.1 and plant.v > 0.1 and plant.delta > 0.1  # wheels turned, steered
    assert plant.imu_truth(0.01, 0.3, 0.5) == ImuTruth()  # the IMU: a robot at rest
    floor = Plant(CFG)
    floor.advance(1.0, Outputs(0.3, 0.2, coast=False))
    assert floor.x > 0.1 and plant.travel == pytest.approx(floor.travel, rel=0.02)  # the same load


@pytest.mark.sil
@pytest.mark.timeout(60)
def test_clmr_device_on_blocks_prints_the_turns_the_encoder_counted():
    from jetson.bringup.session import Session

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jetson.cli",
            "device",
            "--on-blocks",
            "--duration",
            "5",
            "--name",
            "ttyCLMRview",
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO_ROOT,
    )
    try:
        assert proc.stdout is not None
        port = proc.stdout.readline().split()[3]
        with Session(port, None, max_duty=0.3, log=lambda m: None) as s:
            s.arm()
            first = s.wait(lambda x: True, 1.0, "a feedback").feedback.drive_count
            s.set_duty(0.25, 0.0)
            s.collect(1.0)
            s.stop()
            s.collect(0.6)
            counted = s.samples[-1].feedback.drive_count - first
        proc.wait(timeout=30)
        out = proc.stdout.read()  # after the first line's read: not communicate(), which skips its buffer
    finally:
        proc.kill()
    enc = drive_encoder(CFG.motors, CFG.encoders)
    turns = counted / enc.counts_per_unit / (2 * math.pi * CFG.motors.wheel_radius_m)
    told = re.findall(r"drive wheel: ([0-9.]+) turns forward", out)
    assert told and float(told[0]) == pytest.approx(turns, abs=0.02), out
    assert "on blocks" in out and "| armed" in out


class FakeDevice:
    """What show() reads of a device: its config, plant, firmware and call(), a read every 50 ms; the
    plant's drive turns at 0.3 m/s for ``moving`` reads after the first."""

    def __init__(self, moving: int) -> None:
        self.cfg, self.reads, self.moving = CFG, 0, moving
        self.fw = type("Fw", (), {"outputs": None, "estop": False, "armed": True})()
        self.plant = self

    def advance(self, t, outputs) -> None:
        pass

    def snapshot(self) -> PlantState:
        v = 0.3 if 2 <= self.reads <= self.moving + 1 else 0.0  # still at the first read
        return state(travel=0.3 * 0.05 * (min(self.reads, self.moving + 1) - 1), v=v)

    def call(self, fn):
        self.reads += 1
        return fn(self.reads * 0.05)


@pytest.mark.unit
@pytest.mark.parametrize("tty", [True, False])
def test_show_redraws_one_line_on_a_terminal_and_prints_lines_elsewhere(tty):
    dev, out = FakeDevice(moving=20), io.StringIO()
    show(dev, out, tty=tty, until=lambda: dev.reads >= 60, period_s=0)
    text = out.getvalue()
    turns = 0.3 * 0.05 * 20 / (2 * math.pi * CFG.motors.wheel_radius_m)
    assert f"drive wheel: {turns:.2f} turns forward" in text
    if tty:  # status redrawn in place: no newline but the motion's and the last one
        assert text.count("\n") == 2 and "\r\033[Kwheel" in text and text.endswith("\n")
    else:  # a line when the status changed (at most every 0.25 s), none while it stands
        rows = text.splitlines()
        assert "\r" not in text and 4 <= len(rows) <= 8, rows
        assert rows[-2].startswith(f"wheel    +{turns:.2f} turns, still") and rows[-2].endswith("| armed")
        assert rows[-1].startswith("drive wheel: ")  # told once it stood for STAND_S
