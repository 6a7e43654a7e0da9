"""Where each cycle's record goes: the sinks behind one small interface.

The loop hands every :class:`~jetson.runtime.control_loop.cycle.CycleRecord` to each sink in
order (:meth:`CycleSink.append`, stamped with the cycle's deadline in host ns) and closes them
at the end of the run (:meth:`CycleSink.close`, a problem to report or ''). The sinks: the cycle
log (``cycles.csv``, :class:`~jetson.runtime.logs.cyclelog.CycleLog`), the MCAP log
(:class:`~jetson.runtime.logs.mcap_log.McapLog`), the telemetry frames relayed to the ESP32
(:class:`TelemetrySink`, decimated) and the navigation input's odometry and status
(:class:`NavSink`). A new output is one more sink, not a change to the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from jetson.runtime.control_loop.cycle import COLUMNS, CycleRecord, telemetry_frames, wire_safe
from jetson.runtime.logs.cyclelog import CycleLog
from jetson.runtime.mcu_link.link import McuLink
from jetson.runtime.nav.nav_input import NavSource
from jetson.runtime.nav.nav_status import NavStatus


class CycleSink(Protocol):
    """One output of the cycle records."""

    def append(self, rec: CycleRecord, stamp_ns: int) -> None:
        """This cycle's record, stamped with its deadline (host monotonic ns); must not block."""

    def close(self) -> str:
        """End of run: the rest out; a problem to report ('' if none)."""


class CsvSink:
    """``cycles.csv`` (:class:`~jetson.runtime.logs.cyclelog.CycleLog`: rows, no stamp)."""

    def __init__(self, log: CycleLog) -> None:
        self.log = log

    def append(self, rec: CycleRecord, stamp_ns: int) -> None:
        self.log.append(rec)

    def close(self) -> str:
        return self.log.close()


class TelemetrySink:
    """TelemetryState + TelemetryControl every ``every``-th record (0: never), while ``live()``
    (the cycle has an estimate), relayed by the Mega to the ESP32.

    A value a record does not have (no reference while disarmed) is sent as its last value (0
    before any): the telemetry path carries finite numbers only; ``status`` says whether the
    robot is armed. ``reason()`` is the supervisor's stop reason (protocol.StopReason).
    """

    def __init__(self, link: McuLink, every: int, live: Callable[[], bool],
                 reason: Callable[[], int]) -> None:
        self.link, self.every, self.live, self.reason = link, every, live, reason
        self.sample = 0  # records seen (the frames' sample number)
        self.last = [0.0] * len(COLUMNS)  # the last finite value of each field

    def append(self, rec: CycleRecord, stamp_ns: int) -> None:
        every = self.every
        if every and self.sample % every == 0 and self.live():
            for frame in telemetry_frames(wire_safe(rec, self.last), self.link.encoder.next_seq, self.sample,
                                          self.reason()):
                self.link.send(frame)
        self.sample += 1

    def rehearse(self, rec: CycleRecord) -> None:
        """The frames' computation with nothing kept and nothing sent (the loop's warm-up)."""
        telemetry_frames(wire_safe(rec, list(self.last)), 0, 0, 0)

    def close(self) -> str:
        return ""


class NavSink:
    """Odometry and status to the navigation input (its own rate, never blocking); ``status()``
    is built only when the input sends. The input itself is closed by its owner."""

    def __init__(self, nav: Callable[[], NavSource | None], status: Callable[[], NavStatus]) -> None:
        self.nav, self.status = nav, status  # the input now (None: none)

    def append(self, rec: CycleRecord, stamp_ns: int) -> None:
        nav = self.nav()
        if nav is not None:
            nav.offer(rec, self.status)

    def close(self) -> str:
        return ""

