"""``clmr bench`` against the real firmware on a simulated ATmega2560 (marker ``pil``): the
firmware's own watchdog, e-stop latch and feedback over its UART's pty, the SIL device's plant
turning its measured PWM into encoder edges; the whole checklist passes."""

from __future__ import annotations

import contextlib
import os

import pytest
from test_bench import clmr_bench, lines, statuses

from jetson.bringup.bench_checks import NAMES, WATCHDOG_LIMIT_MS
from jetson.runtime.configuration.robot_config import robot_config
from sim.device.pil_board import build, start_firmware_plant
from sim.sil import SIL_RT_PRIORITY, device_config_for

pytestmark = [pytest.mark.pil, pytest.mark.timeout(180)]


def test_the_whole_checklist_passes_against_the_firmware_on_simavr(tmp_path):
    build()
    plant = start_firmware_plant(device_config_for(robot_config({}), realtime_priority=SIL_RT_PRIORITY))
    # the simulated MCU runs only while its bridge asks it to: a bridge preempted by other work on a
    # shared machine stalls it, and its catch-up crowds the host's Commands (a spurious watchdog trip)
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, plant.pids[0], -10)
    try:
        code, report, err = clmr_bench(plant.port, tmp_path / "run")
    finally:
        plant.stop()
    assert statuses(report) == dict.fromkeys(NAMES, "PASS"), lines(report) + err[-2000:]
    assert code == 0
    by = {c["name"]: c["values"] for c in report["checks"]}
    assert by["watchdog"]["mcu_ms"] == pytest.approx(50, abs=2)  # the firmware's own count of its watchdog
    assert by["watchdog"]["stop_ms"] <= WATCHDOG_LIMIT_MS
