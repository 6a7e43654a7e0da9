"""The per-cycle log: one CSV row per control cycle, formatted in the loop's idle time.

CSV with a header row: ``pandas.read_csv(path)`` loads it, and PlotJuggler opens it directly
(File -> Load Data, CSV, time column ``t``). The loop appends each row as a tuple (cheap); the
rows are formatted and written by :meth:`CycleLog.drain`, which the loop calls after a cycle's
work with the time left before the next deadline: no logging thread competes with the loop for
the interpreter, and a slow disk shows up as a growing backlog, never as a late cycle.

:class:`BufferedSink` is that pattern for any run log (the CSV here, the MCAP log of
:mod:`jetson.runtime.logs.mcap_log`): queue in the loop, format in :meth:`~BufferedSink.drain`, finish
in :meth:`~BufferedSink.close`.

What reaches the disk, and when: a sink's bytes wait in memory (:class:`SpoolFile`) and go to the
file with one ``write`` at each flush, every :data:`FLUSH_EVERY_S` in the idle time (at the
latest :data:`FLUSH_LATE_S` when the idle time allows), so that a killed run loses at most that
much; a failed write (a full disk, an I/O error) truncates the file back to the end of the last
complete flush (whole rows, whole MCAP records), stops that log with one line naming the file, and
the end of the run counts the cycles not logged. ``fsync`` is not done here (it can take long on
an SD card): :mod:`jetson.runtime.logs.run_folder` does it off the loop's thread.
"""

from __future__ import annotations

import errno
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROW_COST_NS = 20_000  # a generous estimate of formatting one row (about 40 numbers)
FLUSH_EVERY_S = 0.25  # a sink's bytes are written to its file this often (in the idle time)
FLUSH_LATE_S = 0.5  # the bound the README promises while the idle time allows a flush
FLUSH_COST_NS = 100_000  # a generous estimate of one flush's write() (tens of kB to the page cache)


class SpoolFile:
    """A file written in batches: :meth:`write` keeps bytes in memory, :meth:`flush` writes them
    with ``os.write``. ``durable`` is the size of the file after the last complete flush; a failed
    write truncates the file back to it (no torn row or record is left), and every later write or
    flush raises the same error (the log has stopped). File-like enough for the ``mcap`` Writer
    (``write``, ``tell``, ``flush``)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0),
                           0o644)
        self._parts: list[bytes] = []
        self.offset = 0  # bytes written to this object (what tell() says)
        self.durable = 0  # bytes in the file after the last complete flush
        self.failed: OSError | None = None
        self.closed = False

    def fileno(self) -> int:
        return self._fd

    def tell(self) -> int:
        return self.offset

    def write(self, data: bytes) -> int:
        if self.failed is not None:
            raise self.failed
        if self.closed:
            raise ValueError(f"{self.path.name}: write to a closed file")
        b = bytes(data)
        self._parts.append(b)
        self.offset += len(b)
        return len(b)

    @property
    def pending(self) -> int:
        """Bytes not yet written to the file."""
        return self.offset - self.durable

    def flush(self) -> None:
        if self.failed is not None:
            raise self.failed
        if not self._parts:
            return
        data = b"".join(self._parts)
        self._parts.clear()
        view, done = memoryview(data), 0
        try:
            while done < len(data):
                n = os.write(self._fd, view[done:])
                if n <= 0:  # no progress: a full device that does not say so
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += n
        except OSError as exc:
            self.failed = OSError(exc.errno, exc.strerror or str(exc), str(self.path))
            try:  # no torn tail: the file ends where the last complete flush ended
                os.ftruncate(self._fd, self.durable)
            except OSError:
                pass
            raise self.failed from None
        self.durable += len(data)

    def close(self, sync: bool = True) -> None:
        """Write the rest (raises as :meth:`flush`), ``fsync`` when ``sync``, close; the descriptor
        is closed whatever happens."""
        if self.closed:
            return
        try:
            self.flush()
            if sync:
                os.fsync(self._fd)
        finally:
            self.closed = True
            os.close(self._fd)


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
    ``error`` and never raised into the loop: the sink stops there (``broken``), says so once
    through ``report`` (one line naming the file), and :meth:`close` returns the count of cycles
    not logged.

    Subclasses that write to a :class:`SpoolFile` give it as ``_spool``: the drain then flushes it
    every :data:`FLUSH_EVERY_S` (before its items, if the flush fits before ``until_ns``).

    The time check uses the larger of ``item_cost_ns`` and twice the measured cost per item (a
    moving average over the drains): on a loaded or slower machine the estimate follows, so that
    a drain does not run into the next deadline.
    """

    item_cost_ns = ROW_COST_NS
    COST_SMOOTHING = 0.2  # weight of the latest drain in the moving average of the cost per item
    COST_MARGIN = 2.0
    flush_cost_ns = FLUSH_COST_NS
    flush_every_ns = int(FLUSH_EVERY_S * 1e9)
    name = "log"

    def __init__(self, report: Callable[[str], None] | None = None) -> None:
        self.rows = 0  # cycles queued
        self.logged = 0  # cycles in the file after the last complete flush
        self.error = ""
        self.broken = False  # a write failed: nothing more is written
        self.report = report
        self._spool: SpoolFile | None = None
        self._written = 0  # cycles handed to the spool
        self._next_flush_ns: int | None = None
        self._pending: deque[Any] = deque()
        self._mean_cost_ns = self.item_cost_ns / self.COST_MARGIN
        self._mean_flush_ns = self.flush_cost_ns / self.COST_MARGIN

    @property
    def backlog(self) -> int:
        return len(self._pending)

    @property
    def spool(self) -> SpoolFile | None:
        """The file this log writes through (None: none), whose descriptor the run folder fsyncs."""
        return self._spool

    @property
    def cost_estimate_ns(self) -> float:
        """What the time check expects one item to take."""
        return max(self.item_cost_ns, self.COST_MARGIN * self._mean_cost_ns)

    def _queue(self, item: Any) -> None:
        self._pending.append(item)
        self.rows += 1

    @property
    def not_logged(self) -> int:
        """Cycles queued that are not in the file (after a failure, or not yet flushed)."""
        return self.rows - self.logged

    def fail(self, exc: BaseException) -> None:
        """The log stops here: the error kept, one line through ``report`` (never raised)."""
        if self.broken:
            return
        self.broken = True
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        self.error = self.error or why
        self._pending.clear()
        if self.report is not None:
            self.report(f"runtime: {self.name}: {why}: this log stops here after {self.logged} cycles "
                        "(control goes on)")

    def drain(self, until_ns: int, now=time.monotonic_ns) -> int:
        """Format and write queued items while there is time before ``until_ns``; returns items written.

        A flush that is due goes first, if it fits before ``until_ns`` (else at a later drain)."""
        if self.broken:
            self._pending.clear()
            return 0
        t = now()
        if self._spool is not None:
            if self._next_flush_ns is None:
                self._next_flush_ns = t + self.flush_every_ns
            elif t >= self._next_flush_ns and t + self.flush_cost_estimate_ns < until_ns:
                self._flush_timed(now)
                t = now()
        done: list[Any] = []
        pending, cost = self._pending, self.cost_estimate_ns
        start = t
        while pending and t + cost < until_ns:
            done.append(self._format(pending.popleft()))
            t = now()
        if done:
            try:
                self._write(done)
                self._written += len(done)
            except (OSError, ValueError) as exc:  # a full disk must not stop the robot's loop
                self.fail(exc)
            a = self.COST_SMOOTHING
            self._mean_cost_ns += a * ((now() - start) / len(done) - self._mean_cost_ns)
        return len(done)

    @property
    def flush_cost_estimate_ns(self) -> float:
        return max(self.flush_cost_ns, self.COST_MARGIN * self._mean_flush_ns)

    def _flush_timed(self, now=time.monotonic_ns) -> None:
        start = now()
        self._next_flush_ns = start + self.flush_every_ns
        self.flush()
        self._mean_flush_ns += self.COST_SMOOTHING * ((now() - start) - self._mean_flush_ns)

    def flush(self) -> None:
        """What is formatted, to the file now (a failure stops the log, never raises)."""
        if self.broken:
            return
        try:
            self._flush()
            self.logged = self._written
        except (OSError, ValueError) as exc:
            self.fail(exc)

    def _flush(self) -> None:
        if self._spool is not None:
            self._spool.flush()

    def close(self) -> str:
        """Write what is queued, then end the log; returns a problem to report ('' if none)."""
        while self._pending and not self.broken:
            self.drain(time.monotonic_ns() + 10**12)
        self.flush()
        self._finish()
        return self.problem()

    def problem(self) -> str:
        """One line for the end of the run: the error and the cycles it cost ('' if none)."""
        if not self.error:
            return ""
        lost = f": {self.not_logged} cycles not logged" if self.not_logged else ""
        return f"{self.name}: {self.error}{lost}"

    def _format(self, item: Any) -> Any:
        raise NotImplementedError

    def _write(self, batch: list[Any]) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        raise NotImplementedError


class CycleLog(BufferedSink):
    def __init__(self, path: str | Path, columns: Sequence[str], report: Callable[[str], None] | None = None):
        super().__init__(report)
        self.path = Path(path)
        self.name = self.path.name
        self.columns = tuple(columns)
        self._fh = self._spool = SpoolFile(self.path)
        self._fh.write((",".join(self.columns) + "\n").encode())
        self.flush()  # the header at once: a run folder always has it

    def append(self, row: tuple) -> None:
        """Queue one row (same order as ``columns``)."""
        self._queue(row)

    def _format(self, row: tuple) -> str:
        return ",".join(map(_fmt, row))

    def _write(self, lines: list[str]) -> None:
        self._fh.write(("\n".join(lines) + "\n").encode())

    def _finish(self) -> None:
        try:
            self._fh.close()
        except (OSError, ValueError) as exc:
            self.fail(exc)
