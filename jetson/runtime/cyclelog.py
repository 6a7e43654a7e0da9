"""The per-cycle log: one CSV row per control cycle, formatted in the loop's idle time.

CSV with a header row: ``pandas.read_csv(path)`` loads it, and PlotJuggler opens it directly
(File -> Load Data, CSV, time column ``t``). The loop appends each row as a tuple (cheap); the
rows are formatted and written by :meth:`CycleLog.drain`, which the loop calls after a cycle's
work with the time left before the next deadline: no logging thread competes with the loop for
the interpreter, and a slow disk shows up as a growing backlog, never as a late cycle.

:class:`BufferedSink` is that pattern for any run log (the CSV here, the MCAP log of
:mod:`jetson.runtime.mcap_log`): queue in the loop, format in :meth:`~BufferedSink.drain`, finish
in :meth:`~BufferedSink.close`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROW_COST_NS = 20_000  # a generous estimate of formatting one row (about 40 numbers)


def _fmt(x: object) -> str:
    if isinstance(x, float):
        return f"{x:.9g}"
    if isinstance(x, bool):
        return str(int(x))
    return str(x)


class BufferedSink:
    """A run log fed by the loop: :meth:`_queue` is cheap, the work happens in :meth:`drain`.

    Subclasses give ``item_cost_ns`` (a generous estimate of one item's formatting), ``_format``
    (one queued item -> what ``_write`` takes; runs inside the time check) and ``_write`` (a batch
    of formatted items), and ``_finish`` (end of the log). A write error (a full disk) is kept in
    ``error`` and never raised into the loop.

    The time check uses the larger of ``item_cost_ns`` and twice the measured cost per item (a
    moving average over the drains): on a loaded or slower machine the estimate follows, so that
    a drain does not run into the next deadline.
    """

    item_cost_ns = ROW_COST_NS
    COST_SMOOTHING = 0.2  # weight of the latest drain in the moving average of the cost per item
    COST_MARGIN = 2.0

    def __init__(self) -> None:
        self.rows = 0
        self.error = ""
        self._pending: deque[Any] = deque()
        self._mean_cost_ns = self.item_cost_ns / self.COST_MARGIN

    @property
    def backlog(self) -> int:
        return len(self._pending)

    @property
    def cost_estimate_ns(self) -> float:
        """What the time check expects one item to take."""
        return max(self.item_cost_ns, self.COST_MARGIN * self._mean_cost_ns)

    def _queue(self, item: Any) -> None:
        self._pending.append(item)
        self.rows += 1

    def drain(self, until_ns: int, now=time.monotonic_ns) -> int:
        """Format and write queued items while there is time before ``until_ns``; returns items written."""
        done: list[Any] = []
        pending, cost = self._pending, self.cost_estimate_ns
        start = t = now()
        while pending and t + cost < until_ns:
            done.append(self._format(pending.popleft()))
            t = now()
        if done:
            try:
                self._write(done)
            except (OSError, ValueError) as exc:  # a full disk must not stop the robot's loop
                self.error = str(exc)
            a = self.COST_SMOOTHING
            self._mean_cost_ns += a * ((now() - start) / len(done) - self._mean_cost_ns)
        return len(done)

    def close(self) -> None:
        """Write what is queued, then end the log."""
        while self._pending:
            self.drain(time.monotonic_ns() + 10**12)
        self._finish()

    def _format(self, item: Any) -> Any:
        raise NotImplementedError

    def _write(self, batch: list[Any]) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError


class CycleLog(BufferedSink):
    def __init__(self, path: str | Path, columns: Sequence[str]):
        super().__init__()
        self.path = Path(path)
        self.columns = tuple(columns)
        self._fh = self.path.open("w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(self.columns) + "\n")

    def append(self, row: tuple) -> None:
        """Queue one row (same order as ``columns``)."""
        self._queue(row)

    def _format(self, row: tuple) -> str:
        return ",".join(map(_fmt, row))

    def _write(self, lines: list[str]) -> None:
        self._fh.write("\n".join(lines) + "\n")

    def _finish(self) -> None:
        self._fh.close()
