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
    if left_out == "all":  # every wait with a control to rehearse after the first (a retry is due only
        assert s["warm_ups_left_out"] >= s["armed_cycles"] - 2  # a second later)
    else:
        assert s["warm_ups_left_out"] == 0


def test_the_loops_idle_ends_before_the_warm_up_and_the_spin():
    """Each cycle's idle (the port read until the wait) ends a guard before the wait's warm-up starts,
    its lead before the spin: an idle that ended at the spin less the guard started the warm-ups (0.8 ms
    cold at 100 Hz) inside the spin, and woke 0.3-0.7 ms late (period error p99 309 us, 29 us after).
    A wait with nothing to rehearse (disarmed) runs no warm-up, so that the lead stays a dry run's."""
    cfg = load_robot_config(overrides={"loop": {"rate_hz": 100.0, "control_socket": ""}})
    board = SimBoard(load_device_config(DEFAULT_ROBOT_TOML))
    rt = Runtime(cfg, board.url, None, log=lambda m: None, arm=True)
    late: list[tuple[int, int]] = []  # (cycle, how far past the warm-up's planned start the idle ran, ns)
    idles = 0
    await_bytes = rt.link.await_bytes

    def idle(until_ns: int) -> None:
        nonlocal idles
        c = rt._loop_clock
        assert c is not None
        warm_start = c.deadline(c.index) - c.spin_ns - c.warm_lead_ns()
        idles += 1
        if until_ns > warm_start - c.spin_ns:  # the guard: at least a spin's length
            late.append((c.index, until_ns - warm_start))
        await_bytes(until_ns)

    warm = rt._warm
    idle_warm_ups = 0  # warm-ups with nothing to rehearse (disarmed): they would time a no-op as the lead

    def warm_up() -> None:
        nonlocal idle_warm_ups
        idle_warm_ups += rt._rehearsal() is None
        warm()

    rt.link.await_bytes = idle  # type: ignore[method-assign]
    rt._warm = warm_up  # type: ignore[method-assign]
    s = rt.run(0.5)
    assert s["cycles"] >= 40 and s["final_mode"] == "armed" and idles >= s["cycles"]
    assert rt._loop_clock is not None and rt._loop_clock.warm_ns > 20_000  # a dry run's time, not a no-op's
    assert late == [] and idle_warm_ups == 0
