"""The traction trip through the whole runtime cycle (jetson/estimation/traction.py wired in
runner.py), against the SIL device's firmware model and plant on an in-process port
(``clmr-sim://``), on a simulated clock.

The model plant's tyres never slip, so the test makes the detector read the launch's own wheel
acceleration as wheelspin: ``[traction] mu_max = 0.1`` (a wheel faster than 0.98 m/s^2 has left the
grip) against a reference that starts at 3 m/s^2. What is checked is the runtime's side: each onset
is a ``wheelspin`` event and cuts the drive-force limit, wheelspin outlasting ``trip_after_s`` is the
latched ``traction`` trip, the Commands then carry no ENABLE and zero duty, and the summary names the
trip and the run's lowest limit. With the detector's defaults the same start drives on untripped.
"""

from __future__ import annotations

import dataclasses

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML
from jetson.runtime.control_loop.clock import Tick
from jetson.runtime.control_loop.runner import Runtime
from jetson.runtime.control_loop.supervisor import Mode
from protocol import CommandFlags
from sim.device.device_config import load_device_config
from sim.device.sim_url import SimBoard, SimClock

pytestmark = [pytest.mark.unit, pytest.mark.timeout(60)]

PERIOD_NS = 10_000_000  # 100 Hz
FAST_START = {"max_accel": 3.0}  # the launch's acceleration, m/s^2
# 0.98 m/s^2 of wheel acceleration is wheelspin; 0.2 s of it in 5 s trips (each onset is held 0.1 s)
TOUCHY = {"mu_max": 0.1, "slip_accel_factor": 1.0, "trip_after_s": 0.2}


def start(traction: dict) -> tuple[Runtime, SimBoard]:
    cfg = load_robot_config(overrides={"loop": {"telemetry_hz": 0.0, "control_socket": ""},
                                       "reference": FAST_START, "traction": traction})
    clock = SimClock()
    dev = load_device_config(DEFAULT_ROBOT_TOML)
    dev = dev.with_device(imu=dataclasses.replace(dev.device.imu, fitted=False))  # arms at once
    board = SimBoard(dev, clock=clock)
    return Runtime(cfg, board.url, None, log=lambda m: None, arm=True, clock=clock), board


def run(rt: Runtime, seconds: float) -> list:
    clock, steps = rt.clock, []
    for _ in range(round(seconds * 1e9 / PERIOD_NS)):
        clock.advance(PERIOD_NS)
        steps.append(rt.step(Tick(0, clock(), clock(), 0), clock() * 1e-9))
    return steps


def test_wheelspin_that_lasts_is_a_latched_traction_trip_that_stops_the_motors():
    rt, board = start(TOUCHY)
    steps = run(rt, 4.0)
    modes = [s.mode for s in steps]
    assert Mode.ARMED in modes and modes[-1] is Mode.TRIPPED
    tripped_at = modes.index(Mode.TRIPPED)
    assert Mode.ARMED not in modes[tripped_at:]  # latched: no arm request, no drive
    reasons = [e.reason for e in rt.supervisor.events]
    assert "wheelspin" in reasons and reasons.index("wheelspin") < reasons.index("traction")
    assert rt.supervisor.reason == "traction" and rt.supervisor.latched
    after = board.commands[-20:]
    assert all(not c.flags & CommandFlags.ENABLE and c.drive_duty == 0 and c.steer_duty == 0 for c in after)
    s = rt.summary_at(steps[-1].t)
    assert s["supervisor_trips"] == {"traction": 1}
    tr = s["traction"]
    assert tr["wheelspins"] >= 1
    assert tr["lowest_force_limit_n"] < tr["static_force_limit_n"]  # each onset cut the limit
    # an operator's arm request drives again (here until the touchy detector trips it once more)
    sent = len(board.commands)
    rt.clock.advance(PERIOD_NS)
    rt.step(Tick(0, rt.clock(), rt.clock(), 0), rt.clock() * 1e-9, request="arm")
    assert Mode.ARMED in [st.mode for st in run(rt, 0.3)]
    assert any(c.flags & CommandFlags.ENABLE and c.drive_duty != 0 for c in board.commands[sent:])


def test_the_same_fast_start_with_the_detectors_defaults_drives_untripped():
    rt, board = start({})
    steps = run(rt, 4.0)
    assert steps[-1].mode is Mode.ARMED
    assert "traction" not in rt.summary_at(steps[-1].t)["supervisor_trips"]
    assert rt.summary_at(steps[-1].t)["traction"]["wheelspins"] == 0
    assert board.commands[-1].flags & CommandFlags.ENABLE and board.commands[-1].drive_duty != 0
