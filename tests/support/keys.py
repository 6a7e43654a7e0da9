"""The terminal's keys, pressed from a test's thread and read by the runtime's loop
(``Runtime.run(operator=keys)``): the loop takes one per cycle, as it reads a terminal."""

from __future__ import annotations

import queue


class Keys:
    def __init__(self) -> None:
        self._keys: queue.SimpleQueue[str] = queue.SimpleQueue()

    def press(self, key: str) -> None:
        """``arm``, ``disarm``, ``estop`` or ``reset``."""
        self._keys.put(key)

    def __call__(self) -> str:
        try:
            return self._keys.get_nowait()
        except queue.Empty:
            return ""
