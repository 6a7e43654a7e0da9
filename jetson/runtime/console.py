"""The operator's keys on the terminal that runs ``clmr run`` (when stdin is a tty in the foreground).

The terminal is put in cbreak mode (one key at a time, no echo; Ctrl-C still interrupts) for the
run and restored after it. :meth:`Console.poll` never blocks: the loop calls it once per cycle.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
from typing import IO

from jetson.runtime.control_loop.arming import KINDS

KEYS = {"a": "arm", "d": "disarm", " ": "estop", "e": "estop", "r": "reset"}
HELP = ("keys: [a] arm  [d] disarm  [space] or [e] e-stop  [r] reset a latched e-stop (it never arms: "
        "[a] after it)  [Ctrl-C] stop and exit")


def _foreground(fd: int) -> bool:
    """A background job must not read its terminal (SIGTTIN would stop it); a tty that is not the
    controlling terminal has no job control and may be read."""
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:
        return True


class Console:
    """Non-blocking key reader; a no-op when the stream is not a terminal."""

    def __init__(self, stream: IO | None = None):
        self.stream = sys.stdin if stream is None else stream
        self._fd = -1
        self._saved: list | None = None
        try:
            fd = self.stream.fileno()
            if self.stream.isatty() and _foreground(fd):
                self._fd = fd
        except (AttributeError, ValueError, OSError):
            self._fd = -1

    @property
    def active(self) -> bool:
        return self._fd >= 0

    def __enter__(self) -> Console:
        if self.active:
            try:
                self._saved = termios.tcgetattr(self._fd)
                tty.setcbreak(self._fd)
            except termios.error:
                self._fd = -1
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def poll(self) -> str:
        """The request of the last key pressed since the previous poll ('' if none)."""
        if not self.active:
            return ""
        try:
            ready, _, _ = select.select([self._fd], [], [], 0)
            data = os.read(self._fd, 64).decode(errors="ignore").lower() if ready else ""
        except OSError:
            return ""
        requests = [KEYS[c] for c in data if c in KEYS]
        return min(requests, key=KINDS.index) if requests else ""  # of several keys, a stop wins
