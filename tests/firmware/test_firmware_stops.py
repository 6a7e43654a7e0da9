"""The stop contract of the runtime against the real firmware on simavr (marker ``pil``): the e-stop
races of tests/support/stop_races.py (closing the loop 0-50 ms after an arm or reset request, or
during a stream of them, never restarts), and a garbage flood on the Mega's UART: the runtime stops
the robot (``command_lag`` within 100 ms of its Commands' lag passing the limit, or ``link_faults``),
and the e-stop input still cuts the bridges at once."""

from __future__ import annotations

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
from sim.device.pil_board import start_firmware_plant
from sim.sil import SIL_RT_PRIORITY, device_config_for, sil_overrides
from tests.support.stop_races import DELAYS_MS, flood_trip, run_race

pytestmark = [pytest.mark.pil, pytest.mark.timeout(150)]


@pytest.fixture
def board(firmware_build):
    """(the firmware on simavr behind its plant, as clmr sil --firmware runs it; the loop's config)."""
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(SIL_RT_PRIORITY), {}))
    plant = start_firmware_plant(device_config_for(cfg, realtime_priority=SIL_RT_PRIORITY))
    yield plant, cfg
    plant.stop()


def test_closing_the_loop_just_after_arm_or_reset_requests_never_restarts_the_firmware(board, tmp_path):
    plant, cfg = board
    rt = run_race(plant, cfg, tmp_path)
    refused = [e for e in rt.supervisor.resets if e.mode == "refused"]
    assert len(refused) >= len(DELAYS_MS) and rt.supervisor.resets[-1].mode == "done"


@pytest.mark.parametrize("kbps", [50, 200])
def test_a_garbage_flood_stops_the_robot_and_the_estop_input_still_cuts_at_once(board, tmp_path, kbps):
    plant, cfg = board
    flood_trip(plant, cfg, tmp_path, "simavr", kbps * 1000)
