"""The per-cycle log: one CSV row per control cycle, written off the loop by a background thread.

CSV with a header row: ``pandas.read_csv(path)`` loads it, and PlotJuggler opens it directly
(File -> Load Data, CSV, time column ``t``). Numbers are written with enough digits to round-trip
the float32 values on the wire; the loop only appends tuples to a list, the thread formats and
writes them in batches, so file I/O never delays a deadline.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

BATCH_ROWS = 250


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
        self._batch: list[tuple] = []
        self._queue: queue.Queue = queue.Queue()
        self._fh: TextIO = self.path.open("w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(self.columns) + "\n")
        self._thread = threading.Thread(target=self._writer, name="cycle-log", daemon=True)
        self._thread.start()
        self.error = ""

    def append(self, row: tuple) -> None:
        """Queue one row (same order as ``columns``)."""
        self._batch.append(row)
        self.rows += 1
        if len(self._batch) >= BATCH_ROWS:
            self._queue.put(self._batch)
            self._batch = []

    def _writer(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            try:
                self._fh.write("".join(",".join(map(_fmt, r)) + "\n" for r in batch))
            except (OSError, ValueError) as exc:  # a full disk must not stop the robot's loop
                self.error = str(exc)

    def close(self) -> None:
        if self._batch:
            self._queue.put(self._batch)
            self._batch = []
        self._queue.put(None)
        self._thread.join(timeout=10)
        self._fh.close()
