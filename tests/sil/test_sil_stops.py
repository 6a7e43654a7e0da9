"""The e-stop races of a fault-injection review, end to end over the pty (marker ``sil``; the races
are tests/support/stop_races.py's, run on the firmware on simavr too, in
tests/firmware/test_firmware_stops.py): closing the e-stop loop 0-50 ms after one arm or reset
request, or during a stream of them (a client retrying arm; a flood of resets, which may clear
the latch but never arm), never restarts the robot; only a reset after the loop has been closed
100 ms, then an arm request, drives again."""

from __future__ import annotations

import pytest

from tests.support.stop_races import DELAYS_MS, flood_trip, run_race

pytestmark = pytest.mark.sil


@pytest.mark.timeout(90)
def test_closing_the_loop_just_after_arm_or_reset_requests_never_restarts(device_for, sil_config, tmp_path):
    cfg = sil_config()
    rt = run_race(device_for(cfg), cfg, tmp_path)
    refused = [e for e in rt.supervisor.resets if e.mode == "refused"]
    assert len(refused) >= len(DELAYS_MS) and rt.supervisor.resets[-1].mode == "done"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kbps", [20, 50, 200])
def test_a_garbage_flood_stops_the_robot(device_for, sil_config, tmp_path, kbps):
    """The SIL device models the Mega's receive budget, so a flood shows in SIL as on simavr."""
    cfg = sil_config()
    flood_trip(device_for(cfg), cfg, tmp_path, "SIL", kbps * 1000)
