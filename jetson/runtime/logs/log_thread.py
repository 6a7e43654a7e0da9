"""The MCAP log's encoding and writing on a thread of its own, in the windows the loop opens.

:class:`LogThread` wraps the runtime's ``run.mcap`` sink (:class:`~jetson.runtime.logs.mcap_log.McapLog`,
a :class:`~jetson.runtime.logs.cyclelog.BufferedSink` whose drains it runs): the loop's thread only
queues a record (:meth:`LogThread.append`, a few microseconds: the record is immutable, queued as
it is) and opens a window (:meth:`LogThread.drain`, which returns at once); the JSON encoding, the
``mcap`` Writer, the LZ4 chunks and the writes to the file happen on the writer thread. The loop's
thread never waits for the disk: a slow write only grows the backlog (bounded by the sink, its
drops counted and said).

Why windows: the writer shares the interpreter lock with the loop, and a thread that holds it when
the loop wakes up delays the loop until it lets go (up to the switch interval, 5 ms). So the writer
works from the end of a cycle's work (the loop's drain call) to the loop's next wake-up
(``until_ns``), starting a record only if its measured mean cost fits before it (an overrun takes
from the loop's spin, not from its deadline); the loop's sleep, spin and cycle run with the writer
parked on an event. Inside a window the loop idles in ``select`` on the port; the writer's LZ4
compression and ``os.write`` let go of the lock meanwhile. The writer keeps the loop's CPUs and
takes the SCHED_FIFO step below the loop's priority (both are inherited at its start): the loop
preempts it, and while the loop waits for the lock the writer holds, nothing else on that CPU runs
first (a SCHED_OTHER writer, preempted by the other processes of a loaded machine while holding
the lock, made the loop miss a third of its 1 kHz deadlines).

:meth:`LogThread.close` lets the writer finish everything accepted, then the sink's index and
summary, and waits for it, SIGINT and SIGTERM held off meanwhile (a second Ctrl-C or a service
stop during the close is delivered once the file is whole). A run killed outright leaves the
sink's flushed prefix, as without the thread (``clmr log repair``).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from jetson.runtime.logs.cyclelog import SpoolFile
from jetson.runtime.logs.mcap_log import McapLog, signals_held

ITEM_COST_NS = 100_000  # the writer's first estimate of a record (then the measured mean)
FLUSH_COST_NS = 50_000  # the writer's first estimate of a flush (mostly LZ4 and os.write: no GIL)
COST_MARGIN = 1.0  # an overrun only takes from the loop's spin margin (its wake waits for the GIL)
OPEN = 2**62  # a window without an end (close, or a caller without a clock)


def below_the_loop() -> None:
    """This thread one SCHED_FIFO step below the loop that started it, on the loop's CPUs (both
    inherited): the loop preempts it, and when the loop waits for the interpreter lock this thread
    holds, it runs (no other process on that CPU in between: no priority inversion on a loaded
    machine). A loop without SCHED_FIFO: nothing changes. Best effort, never raises."""
    try:
        policy = os.sched_getscheduler(0)
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            priority = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, policy, os.sched_param(max(1, priority - 1)))
    except (AttributeError, OSError):
        pass


def _unprioritised(tid: int | None) -> None:
    """Thread ``tid`` back to SCHED_OTHER (the loop is over: its last drain competes with nothing)."""
    try:
        if tid is not None and os.sched_getscheduler(tid) != os.SCHED_OTHER:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


class LogThread:
    """``sink``'s drains on a writer thread, in the windows :meth:`drain` opens (see the module).

    The sink is used by the writer thread alone once this starts, but for its ``append`` (the
    loop's: a queue) and its read-only counters."""

    def __init__(self, sink: McapLog, name: str = "") -> None:
        self.sink = sink
        self.name = sink.name
        sink.set_costs(ITEM_COST_NS, FLUSH_COST_NS, COST_MARGIN)
        self._until = 0  # host monotonic ns: the end of the open window (0: none yet)
        self._wake = threading.Event()
        self._closing = False
        self.problem = ""  # the sink's problem at its close ('' if none)
        self._thread = threading.Thread(target=self._run, name=name or f"clmr-log-{sink.name}", daemon=True)
        self._thread.start()

    # -- the loop's thread ----------------------------------------------------------------------------

    def append(self, rec: Any, stamp_ns: int) -> None:
        """Queue one cycle's record (the sink's ``append``: no encoding, no I/O)."""
        self.sink.append(rec, stamp_ns)

    def drain(self, until_ns: int, now: Any = None) -> int:
        """Open a window for the writer until host ns ``until_ns`` (the loop's next wake-up);
        returns at once (0: nothing is written on this thread)."""
        self._until = until_ns
        if self.sink.backlog:
            self._wake.set()
        return 0

    def close(self) -> str:
        """Everything accepted written, then the sink closed, by the writer; waits for it, with
        Ctrl-C and SIGTERM held off. Returns the sink's problem ('' if none)."""
        self._closing = True
        self._until = OPEN
        _unprioritised(self._thread.native_id)
        self._wake.set()
        with signals_held():
            self._thread.join()
        return self.problem

    @property
    def backlog(self) -> int:
        """Records accepted and not yet handed to the file's writer."""
        return self.sink.backlog

    @property
    def dropped(self) -> int:
        return self.sink.dropped

    @property
    def spool(self) -> SpoolFile | None:
        """The sink's file (the run folder fsyncs it)."""
        return self.sink.spool

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    # -- the writer thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        below_the_loop()
        try:
            while not self._closing:
                self._wake.wait()
                self._wake.clear()
                self._window()
        except Exception as exc:  # noqa: BLE001  a fault of the writer stops this log, never the loop
            self.sink.fail(exc)
        finally:
            try:
                self.problem = self.sink.close()  # the rest of what was accepted, the index, the summary
            except Exception as exc:  # noqa: BLE001  reported at the run's end, never raised there
                self.problem = f"{self.name}: the writer failed at its close: {exc!r}"

    def _window(self) -> None:
        """Drain while the window is open and there is work (a drain that fits nothing ends it)."""
        sink = self.sink
        while sink.backlog and not self._closing and not sink.broken:
            until = self._until
            if time.monotonic_ns() >= until:
                return
            if sink.drain(until) == 0:
                if time.monotonic_ns() < until - sink.item_cost_ns:  # time was left: the estimate too high
                    sink.relax_estimate()
                return
