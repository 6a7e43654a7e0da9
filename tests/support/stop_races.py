"""The e-stop races of a fault-injection review, against any board with a port (the SIL device, the
firmware on simavr): ``run_race(board, cfg, out)`` runs the runtime against ``board.port`` and
closes the e-stop loop 0-50 ms after one arm or reset request, and during a stream of them; none
may restart the robot; then the deliberate way back (loop closed 100 ms, reset, arm) must drive.
``board`` needs ``port``, ``snapshot()`` (its ``outputs``) and ``estop_input(pressed)``."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from jetson.runtime.control_loop.runner import Runtime
from protocol import Status
from tests.support.keys import Keys
from tests.support.lateness import bare_lateness_s, slack_s
from tests.support.waiting import wait_for

DELAYS_MS = (0, 5, 10, 20, 50)


def moving(snap: dict) -> bool:
    """The drive bridge neither coasting nor braking, at a duty above 5 % (any board's snapshot: the
    SIL device's or the firmware rig's, which has no ``armed``)."""
    out = snap["outputs"]
    return not out["coast"] and not out["brake"] and abs(out["drive_duty"]) > 0.05


def mega_reports(rt: Runtime, bit: Status) -> bool:
    """The runtime's latest estimate carries ``bit`` of the Mega's status (the Mega reported it)."""
    s = rt.estimator.state
    return s is not None and bool(s.status & bit)


def loop_seen_open(rt: Runtime) -> None:
    """Until the runtime has a Feedback that shows the e-stop loop open."""
    wait_for(lambda: mega_reports(rt, Status.ESTOP_INPUT), 2.0, "a Feedback with the e-stop loop open")


def watch(board, seconds: float) -> list[float]:
    """When, within ``seconds``, the board's drive bridge was driving (none: it stayed stopped)."""
    start, seen = time.monotonic(), []
    while time.monotonic() - start < seconds:
        if moving(board.snapshot()):
            seen.append(round(time.monotonic() - start, 3))
        time.sleep(0.005)  # the watch's sample period
    return seen


def race(board, rt: Runtime, op: Keys) -> None:
    """The races on a driving robot: each must leave it stopped and latched."""
    wait_for(lambda: moving(board.snapshot()), 15, "the runtime to drive the robot")
    board.estop_input(True)
    wait_for(lambda: rt.supervisor.mode.value == "estop", 1.0, "the runtime to see the e-stop")
    loop_seen_open(rt)
    for key in ("arm", "reset"):
        for delay_ms in DELAYS_MS:
            op.press(key)
            time.sleep(delay_ms * 1e-3)  # the point: the loop closed this long after the request
            board.estop_input(False)
            driven = watch(board, 0.3)
            assert not driven, f"{key}, loop closed {delay_ms} ms later: driving at {driven[:3]} s"
            assert rt.supervisor.mode.value == "estop", (key, delay_ms, rt.supervisor.events[-4:])
            board.estop_input(True)
            loop_seen_open(rt)
    for key in ("arm", "reset"):  # a client that retries arm all the time; a flood of resets
        stream_end = time.monotonic() + 0.6
        closed = False
        while time.monotonic() < stream_end:
            op.press(key)
            if not closed and time.monotonic() > stream_end - 0.5:
                board.estop_input(False)
                closed = True
            time.sleep(0.01)  # paces the stream of requests
        assert not watch(board, 0.3), f"a stream of {key} requests restarted the robot"
        board.estop_input(True)
        loop_seen_open(rt)


def drive_again(board, rt: Runtime, op: Keys) -> None:
    """The deliberate way back: the loop closed, a reset (disarmed after it), then an arm."""
    board.estop_input(False)
    wait_for(lambda: mega_reports(rt, Status.RESET_READY), 2.0,
             "a Feedback with the loop closed for the reset settle time (RESET_READY)")
    op.press("reset")
    wait_for(lambda: rt.supervisor.reason == "reset", 2.0,
             lambda: f"the reset to complete ({rt.supervisor.resets[-3:]})")
    assert not watch(board, 0.5), "a reset must never arm"
    op.press("arm")
    wait_for(lambda: moving(board.snapshot()), 5.0, "the arm request after the reset to drive")


@contextmanager
def running(cfg, port: str, out) -> Iterator[tuple[Runtime, Keys]]:
    """``clmr run --arm``'s runtime on ``port`` in a thread of its own, until Ctrl-C (the block's end);
    the terminal's keys pressed through ``Keys``."""
    rt, keys = Runtime(cfg, port, out, log=lambda m: None, arm=True), Keys()
    done = threading.Event()
    runner = threading.Thread(target=lambda: rt.run(0, should_stop=done.is_set, operator=keys))
    runner.start()
    try:
        yield rt, keys
    finally:
        done.set()
        runner.join(15)


def run_race(board, cfg, tmp_path) -> Runtime:
    with running(cfg, board.port, tmp_path) as (rt, keys):
        race(board, rt, keys)
        drive_again(board, rt, keys)
    return rt




def steady_driving(board, rt: Runtime, keys: Keys, timeout_s: float = 20.0) -> None:
    """Until the robot has driven 0.5 s without a stop (a loaded machine may trip the start; the
    operator then arms again)."""

    def steady() -> bool:
        events = rt.supervisor.events
        if rt.supervisor.armed and moving(board.snapshot()) and events and rt.t - events[-1].t >= 0.5:
            return True
        if rt.supervisor.latched:
            keys.press("arm")
        return False

    wait_for(steady, timeout_s, lambda: f"the robot to drive steadily (events {rt.supervisor.events[-4:]})",
             period_s=0.05)


def flood_trip(board, cfg, out, name: str, bytes_per_s: float = 200_000) -> Runtime:
    """A garbage flood on the Mega's UART while the runtime drives. The flood delays the host's
    Commands (they queue behind it) or loses them (the Mega's ring overruns): the runtime must stop
    the robot, by ``command_lag`` within 100 ms (plus this run's bare timer lateness) of the
    Commands' lag passing its limit, or by ``link_faults`` as the Mega's receive errors keep rising;
    and the e-stop input must still open the bridges at once. ``board`` also needs ``flood(bytes_per_s)``."""
    with running(cfg, board.port, out) as (rt, keys):
        steady_driving(board, rt, keys)
        board.flood(bytes_per_s)  # more than the wire and the Mega's loop can take
        wait_for(lambda: rt.supervisor.reason in ("command_lag", "link_faults"), 5,
                 lambda: f"command_lag or link_faults to trip (events {rt.supervisor.events[-3:]}, lag "
                         f"{rt.arming.health.lag_ms:.0f} ms)")
        wait_for(lambda: not moving(board.snapshot()), 1.0, "the trip to stop the motors")
        late = bare_lateness_s()  # this run's bare timer lateness, under the flood
        health = rt.arming.health
        print(f"\n{name}, flood {bytes_per_s / 1000:g} kB/s: {rt.supervisor.reason}; the lag stayed over its "
              f"{health.limit_ms:g} ms limit for {health.longest_over_ms:.0f} ms at most (worst lag "
              f"{health.worst_lag_ms:.0f} ms; rx_errors +{health.rx_errors}, rx_overruns "
              f"+{health.rx_overruns})")
        bound_ms = slack_s(0.100, lateness_s=late) * 1e3  # 100 ms and the machine's wake-up lateness
        assert health.longest_over_ms <= bound_ms, f"bare timer lateness {late * 1e3:.1f} ms"
        opened = time.monotonic()
        board.estop_input(True)
        wait_for(lambda: board.snapshot()["outputs"]["coast"], 1.0, "the e-stop input to open the bridges")
        ms = (time.monotonic() - opened) * 1e3
        print(f"{name}: e-stop input -> bridges open under the flood: {ms:.0f} ms (wall clock, through "
              "the board's handle)")
        board.flood(0)
    return rt
