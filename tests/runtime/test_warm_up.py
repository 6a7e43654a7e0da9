"""The run summary's count of the warm-ups left out (jetson/runtime/control_loop/clock.py: a
warm-up that takes more than ``WARM_MAX_SHARE`` of the period), from ``Runtime.run`` on the
in-process board at 1 kHz; the share is set to leave out every warm-up, or none."""

from __future__ import annotations

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML
from jetson.runtime.control_loop import clock
from jetson.runtime.control_loop.runner import Runtime
from sim.device.device_config import load_device_config
from sim.device.sim_url import SimBoard

pytestmark = pytest.mark.timeout(60)  # real time: Runtime.run paces on the monotonic clock


def run_at_1khz(seconds: float) -> dict:
    cfg = load_robot_config(overrides={"loop": {"rate_hz": 1000.0, "control_socket": ""}})
    board = SimBoard(load_device_config(DEFAULT_ROBOT_TOML))
    return Runtime(cfg, board.url, None, log=lambda m: None, arm=True).run(seconds)


@pytest.mark.parametrize("share, left_out", [(0.0, "all"), (1e9, "none")])
def test_the_summary_counts_the_warm_ups_left_out(monkeypatch, share, left_out):
    monkeypatch.setattr(clock, "WARM_MAX_SHARE", share)
    s = run_at_1khz(0.3)
    assert s["cycles"] >= 100 and s["final_mode"] == "armed"
    if left_out == "all":  # every wait after the first (a retry is due only a second later)
        assert s["warm_ups_left_out"] >= s["cycles"] - 2
    else:
        assert s["warm_ups_left_out"] == 0
