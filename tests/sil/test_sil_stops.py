"""The e-stop races of a fault-injection review, end to end over the pty (marker ``sil``; the same
test on the firmware on simavr is in tests/firmware/test_firmware_stops.py): closing the e-stop loop
0-50 ms after one arm or reset request, or during a stream of them (a client retrying arm; a flood
of resets, which may clear the latch but never arm), never restarts the robot; only a reset after
the loop has been closed 100 ms, then an arm request, drives again."""

from __future__ import annotations

import threading
import time

import pytest
from sil_snapshots import moving

from jetson.runtime.runner import Runtime
from tests.support.keys import Keys
from tests.support.waiting import wait_for

pytestmark = pytest.mark.sil
DELAYS_MS = (0, 5, 10, 20, 50)


def watch(board, seconds: float) -> list[float]:
    """When, within ``seconds``, the board's drive bridge was driving (none: it stayed stopped)."""
    start, seen = time.monotonic(), []
    while time.monotonic() - start < seconds:
        if moving(board.snapshot()):
            seen.append(round(time.monotonic() - start, 3))
        time.sleep(0.005)
    return seen


def race(board, rt: Runtime, op: Keys) -> None:
    """The races on a driving robot: each must leave it stopped and latched."""
    wait_for(lambda: moving(board.snapshot()), 15, "the runtime to drive the robot")
    board.estop_input(True)
    wait_for(lambda: rt.supervisor.mode.value == "estop", 1.0, "the runtime to see the e-stop")
    time.sleep(0.15)
    for key in ("arm", "reset"):
        for delay_ms in DELAYS_MS:
            op.press(key)
            time.sleep(delay_ms * 1e-3)
            board.estop_input(False)
            driven = watch(board, 0.3)
            assert not driven, f"{key}, loop closed {delay_ms} ms later: driving at {driven[:3]} s"
            assert rt.supervisor.mode.value == "estop", (key, delay_ms, rt.supervisor.events[-4:])
            board.estop_input(True)
            time.sleep(0.15)
    for key in ("arm", "reset"):  # a client that retries arm all the time; a flood of resets
        stream_end = time.monotonic() + 0.6
        closed = False
        while time.monotonic() < stream_end:
            op.press(key)
            if not closed and time.monotonic() > stream_end - 0.5:
                board.estop_input(False)
                closed = True
            time.sleep(0.01)
        assert not watch(board, 0.3), f"a stream of {key} requests restarted the robot"
        board.estop_input(True)
        time.sleep(0.15)


def drive_again(board, rt: Runtime, op: Keys) -> None:
    """The deliberate way back: the loop closed, a reset (disarmed after it), then an arm."""
    board.estop_input(False)
    time.sleep(0.2)  # closed for more than 100 ms
    op.press("reset")
    wait_for(lambda: rt.supervisor.reason == "reset", 2.0,
             lambda: f"the reset to complete ({rt.supervisor.resets[-3:]})")
    assert not watch(board, 0.5), "a reset must never arm"
    op.press("arm")
    wait_for(lambda: moving(board.snapshot()), 5.0, "the arm request after the reset to drive")


def run_race(board, cfg, tmp_path) -> Runtime:
    op = Keys()
    rt = Runtime(cfg, board.port, tmp_path, log=lambda m: None, arm=True)
    done = threading.Event()
    runner = threading.Thread(target=lambda: rt.run(0, should_stop=done.is_set, operator=op))
    runner.start()
    try:
        race(board, rt, op)
        drive_again(board, rt, op)
    finally:
        done.set()
        runner.join(10)
    return rt


@pytest.mark.timeout(90)
def test_closing_the_loop_just_after_arm_or_reset_requests_never_restarts(device_for, sil_config, tmp_path):
    cfg = sil_config()
    rt = run_race(device_for(cfg), cfg, tmp_path)
    refused = [e for e in rt.supervisor.resets if e.mode == "refused"]
    assert len(refused) >= len(DELAYS_MS) and rt.supervisor.resets[-1].mode == "done"
