"""The per-cycle log: one CSV row per control cycle, formatted in the loop's idle time.

CSV with a header row: ``pandas.read_csv(path)`` loads it, and PlotJuggler opens it directly
(File -> Load Data, CSV, time column ``t``). The loop appends each row as a tuple (cheap); the
rows are formatted and written by :meth:`CycleLog.drain`, which the loop calls after a cycle's
work with the time left before the next deadline: no logging thread competes with the loop for
the interpreter, and a slow disk shows up as a growing backlog, never as a late cycle.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

ROW_COST_NS = 20_000  # a generous estimate of formatting one row (about 40 numbers)


def _fmt(x: object) -> str:
    if isinstance(x, float):
        return f"{x:.9g}"
    if isinstance(x, bool):
        return str(int(x))
    return str(x)


class CycleLog:
    def __init__(self, path: str | Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = tuple(columns)
        self.rows = 0
        self.error = ""
        self._pending: deque[tuple] = deque()
        self._fh = self.path.open("w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(self.columns) + "\n")

    @property
    def backlog(self) -> int:
        return len(self._pending)

    def append(self, row: tuple) -> None:
        """Queue one row (same order as ``columns``)."""
        self._pending.append(row)
        self.rows += 1

    def drain(self, until_ns: int, now=time.monotonic_ns) -> int:
        """Format and write queued rows while there is time before ``until_ns``; returns rows written."""
        lines = []
        pending = self._pending
        while pending and now() + ROW_COST_NS < until_ns:
            lines.append(",".join(map(_fmt, pending.popleft())))
        if lines:
            self._write("\n".join(lines) + "\n")
        return len(lines)

    def _write(self, text: str) -> None:
        try:
            self._fh.write(text)
        except (OSError, ValueError) as exc:  # a full disk must not stop the robot's loop
            self.error = str(exc)

    def close(self) -> None:
        while self._pending:
            self.drain(time.monotonic_ns() + 10**12)
        self._fh.close()
