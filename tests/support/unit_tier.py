"""What a ``unit`` test may not do: start a process, open a pty, connect or bind a socket, or sleep.

The ``unit`` tier (``python -m pytest -m unit``) is the loop while editing: purely in-process and
fast. tests/conftest.py runs every unit-marked test (its function-scoped fixtures included) inside
:func:`forbidden`, so a marked test that grows one of those fails at once, naming what it did,
instead of quietly slowing the tier. Only the test's own thread is watched: threads a real-time
test left behind keep their sleeps and sockets.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from typing import Any

# (owner, attribute, what calling it means); time.sleep(0), a bare yield of the GIL, stays allowed
FORBIDDEN: tuple[tuple[Any, str, str], ...] = (
    (subprocess.Popen, "__init__", "starts a process"),
    (os, "openpty", "opens a pty"),
    (socket.socket, "connect", "connects a socket"),
    (socket.socket, "bind", "binds a socket"),
    (time, "sleep", "sleeps on the wall clock"),
)


class UnitTierError(AssertionError):
    """A unit-marked test did what the tier excludes."""


def _guarded(original: Any, name: str, what: str, thread: int) -> Any:
    def guard(*args: Any, **kwargs: Any) -> Any:
        idle = name == "sleep" and args[:1] == (0,)
        if threading.get_ident() == thread and not idle:
            raise UnitTierError(f"a unit test {what} ({name}): it belongs outside the `unit` tier")
        return original(*args, **kwargs)
    return guard


@contextlib.contextmanager
def forbidden() -> Iterator[None]:
    """Within the block, the calling thread's process starts, ptys, socket connects/binds and
    non-zero sleeps raise :class:`UnitTierError`."""
    thread = threading.get_ident()
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in FORBIDDEN]
    try:
        for owner, name, what in FORBIDDEN:
            setattr(owner, name, _guarded(getattr(owner, name), name, what, thread))
        yield
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)
