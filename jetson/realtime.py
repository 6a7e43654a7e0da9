"""Real-time scheduling, best effort: SCHED_FIFO and CPU pinning for a thread or a whole process.

Shared by everything that runs a fixed-rate loop: the runtime's loop
(:mod:`jetson.runtime.control_loop.runner`), the SIL device and the processor-in-the-loop board (``sim/``) and
the benches. A missing capability (no CAP_SYS_NICE, no such CPU) is reported as a list of problems, never
raised.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Iterator
from contextlib import contextmanager


def try_realtime(priority: int = 50, cpu: int = -1, pid: int = 0) -> list[str]:
    """Best effort: SCHED_FIFO at ``priority`` and pinning to ``cpu`` for process ``pid`` (0: this one).

    Returns what could not be done (no CAP_SYS_NICE, no such CPU) instead of raising.
    """
    problems = []
    for tid in _threads(pid):
        if priority > 0:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except (AttributeError, OSError) as exc:
                problems.append(f"SCHED_FIFO {priority}: {exc}")
        if cpu >= 0:
            try:
                os.sched_setaffinity(tid, {cpu})
            except (AttributeError, OSError) as exc:
                problems.append(f"CPU affinity {cpu}: {exc}")
    return sorted(set(problems))


@contextmanager
def realtime(priority: int, cpu: int = -1) -> Iterator[list[str]]:
    """:func:`try_realtime` for this thread for the duration of a ``with`` block, then restore."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        affinity = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        yield ["scheduling is not available on this system"] if priority > 0 or cpu >= 0 else []
        return
    try:
        yield try_realtime(priority, cpu)
    finally:
        try:
            os.sched_setscheduler(0, policy, param)
            os.sched_setaffinity(0, affinity)
        except OSError:
            pass


def _threads(pid: int) -> list[int]:
    """Thread ids of process ``pid`` (all of them: a device serves from a thread), or [0] for this thread."""
    if pid == 0:
        return [0]
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return [pid]


def bare_grid_lateness(period_s: float, seconds: float) -> Iterator[float]:
    """The lateness (s) of each wake-up of a bare ``select`` sleep to the slots of an absolute
    ``period_s`` grid, for ``seconds``: the machine's own timer lateness, without the device's work
    (the baseline the device's figures and the tests' wall-clock bounds are read against). A whole
    period missed goes on at the next slot on the grid, as the firmware does."""
    slot = time.monotonic() + period_s
    end = slot + seconds
    while slot < end:
        delay = slot - time.monotonic()
        if delay > 0:
            select.select([], [], [], delay)
        now = time.monotonic()
        yield now - slot
        slot += period_s
        while slot <= now:
            slot += period_s
