"""Fixed-rate timing with absolute deadlines on the monotonic clock.

Deadline ``k`` is ``t0 + k * period`` (integer nanoseconds): a late cycle never shifts the grid,
so the loop does not drift (the only moves of the grid are deliberate, :meth:`FixedRateClock.slew`,
to lock the loop's phase to the MCU's feedback). Waiting sleeps until ``spin`` before the
deadline and then spins on the clock, which is what makes 1 kHz with a p99 period error of a
few tens of microseconds possible on a general-purpose kernel. A cycle that wakes more than one
period late skips the deadlines it missed (counted), instead of running a burst of catch-up cycles.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

now_ns = time.monotonic_ns


@dataclass
class Tick:
    """One wake-up: its index on the grid, its deadline and how late it woke (ns)."""

    index: int
    deadline_ns: int
    wake_ns: int
    skipped: int  # deadlines jumped over before this one (missed entirely)

    @property
    def period_error_ns(self) -> int:
        return self.wake_ns - self.deadline_ns


class FixedRateClock:
    """Absolute-deadline ticker: ``wait()`` returns at (or just after) the next deadline."""

    def __init__(self, period_ns: int, spin_ns: int = 200_000, start_ns: int | None = None):
        if period_ns <= 0:
            raise ValueError("period_ns must be positive")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, int(spin_ns))
        self.t0_ns = now_ns() if start_ns is None else int(start_ns)
        self.index = 0
        self.missed = 0
        self.warm_ns = 0  # how long the last ``warm`` took: it starts that long (x2) before the spin

    def deadline(self, index: int) -> int:
        return self.t0_ns + index * self.period_ns

    def slew(self, shift_ns: int) -> None:
        """Move the whole grid by ``shift_ns`` (phase alignment; callers keep shifts small)."""
        self.t0_ns += int(shift_ns)

    def wait(self, warm: Callable[[], None] | None = None) -> Tick:
        """Sleep (then spin) until the current deadline; return the tick and advance the grid.

        ``warm`` (optional) runs once between the sleep and the spin: a dry run of the cycle's code,
        so that the cycle after the deadline does not start with cold caches (after a 10 ms sleep
        the same Python code runs several times slower; see jetson/runtime/README.md). It starts
        twice its last duration before the spin (at most a tenth of a period), so that it does not
        delay the wake.
        """
        deadline = self.deadline(self.index)
        t = now_ns()
        skipped = 0
        if t - deadline >= self.period_ns:  # woke past the next deadline too: skip what was missed
            skipped = (t - deadline) // self.period_ns
            self.index += skipped
            self.missed += skipped
            deadline = self.deadline(self.index)
        else:
            lead = min(2 * self.warm_ns, self.period_ns // 10) if warm is not None else 0
            remaining = deadline - t - self.spin_ns - lead
            if remaining > 0:
                time.sleep(remaining * 1e-9)
            if warm is not None:
                w0 = now_ns()
                warm()
                self.warm_ns = now_ns() - w0
            while now_ns() < deadline:
                pass
        tick = Tick(self.index, deadline, now_ns(), skipped)
        self.index += 1
        return tick
