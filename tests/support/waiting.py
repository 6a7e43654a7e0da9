"""Poll a condition until it holds, or wait for a socket to have data; one failure behaviour for
every test that waits."""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def wait_for(predicate: Callable[[], T], timeout_s: float, what: str | Callable[[], str],
             period_s: float = 0.01) -> T:
    """The first truthy value of ``predicate()``, polled every ``period_s`` for ``timeout_s`` seconds
    (checked once more at the deadline); raises AssertionError naming ``what`` (a text, or a function
    that says it at the time of the failure) and the timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        late = time.monotonic() >= deadline
        value = predicate()
        if value:
            return value
        if late:
            said = what if isinstance(what, str) else what()
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {said}")
        time.sleep(period_s)


def wait_readable(sock: Any, timeout_s: float, what: str) -> None:
    """Until ``sock`` has data to read (a datagram sent to it delivered: loopback may hand it over
    after ``sendto`` returns), at most ``timeout_s`` seconds; raises AssertionError naming ``what``."""
    if not select.select([sock], [], [], timeout_s)[0]:
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
