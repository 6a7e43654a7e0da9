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
# a warm-up that takes more than this share of the period is left out (at 500 Hz and 1 kHz a cold one,
# about 400 us, takes the idle time the cycle needs: jetson/runtime/README.md, *Cold caches*)
WARM_MAX_SHARE = 1 / 6
# the spin's watch (the port read as bytes arrive) stops this long before the deadline, so that the read
# of a frame that arrives at its end does not delay the wake (a cold decode of a Feedback: about 50 us)
WATCH_STOP_NS = 100_000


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
        self.warm_skipped = 0  # waits whose warm-up was left out: it took over WARM_MAX_SHARE of a period
        self._warm_retry = 0  # the index from which a warm-up that did not fit is tried again
        self._warm_timed = False  # a warm-up has run (and warm_ns is its duration)

    def deadline(self, index: int) -> int:
        return self.t0_ns + index * self.period_ns

    def _warm_fits(self) -> bool:
        """The last warm-up took at most :data:`WARM_MAX_SHARE` of a period."""
        return self.warm_ns <= self.period_ns * WARM_MAX_SHARE

    def _warm_left_out(self) -> bool:
        """The next wait leaves the warm-up out: the last did not fit, and its retry is not due."""
        return not self._warm_fits() and self.index < self._warm_retry

    def warm_lead_ns(self) -> int:
        """How long before the spin the next wait's warm-up starts (0: it is left out): twice the last
        one's duration, at most a tenth of a period; before the first, whose duration is not known,
        that tenth (a first warm-up of 0.8 ms at 100 Hz, given no lead, woke its cycle 0.6 ms late)."""
        if self._warm_left_out():
            return 0
        return min(2 * self.warm_ns, self.period_ns // 10) if self._warm_timed else self.period_ns // 10

    def idle_until(self, guard_ns: int = 0) -> int:
        """Host ns until which a caller may idle before the next :meth:`wait` (read the port, drain the
        logs): ``guard_ns`` ahead of the wait's warm-up start (its lead before the spin), so that an
        idle that wakes late (a select or a sleep on a virtual machine: up to about 0.5 ms) does not
        push the warm-up into the deadline."""
        return self.deadline(self.index) - self.spin_ns - self.warm_lead_ns() - int(guard_ns)

    def slew(self, shift_ns: int) -> None:
        """Move the whole grid by ``shift_ns`` (phase alignment; callers keep shifts small)."""
        self.t0_ns += int(shift_ns)

    def wait(self, warm: Callable[[], None] | None = None, watch: Callable[[], None] | None = None) -> Tick:
        """Sleep (then spin) until the current deadline; return the tick and advance the grid.

        ``warm`` (optional; None when there is nothing to rehearse, so that its lead and timing
        stay the last real warm-up's) runs once between the sleep and the spin: a dry run of the cycle's code,
        so that the cycle after the deadline does not start with cold caches (after a 10 ms sleep
        the same Python code runs several times slower; see jetson/runtime/README.md). It starts
        twice its last duration before the spin (at most a tenth of a period), so that it does not
        delay the wake. A warm-up that took longer than :data:`WARM_MAX_SHARE` of a period (at
        500 Hz and 1 kHz: its sleep is short, and the dry run took the idle time the cycle needs) is
        left out, counted in :attr:`warm_skipped`, and timed again once a second.

        ``watch`` (optional) is called over and over in the spin until :data:`WATCH_STOP_NS` before the
        deadline (then the spin is bare): a check that must not wait, such as the port's read of what
        arrived (``Link.read_arrived``: a Feedback that comes in the spin is stamped and decoded then,
        not in the cycle).
        """
        deadline = self.deadline(self.index)
        t = now_ns()
        skipped = 0
        if warm is not None and self._warm_left_out():
            warm = None
            self.warm_skipped += 1
        if t - deadline >= self.period_ns:  # woke past the next deadline too: skip what was missed
            skipped = (t - deadline) // self.period_ns
            self.index += skipped
            self.missed += skipped
            deadline = self.deadline(self.index)
        else:
            lead = self.warm_lead_ns() if warm is not None else 0
            remaining = deadline - t - self.spin_ns - lead
            if remaining > 0:
                time.sleep(remaining * 1e-9)
            if warm is not None:
                w0 = now_ns()
                warm()
                self.warm_ns = now_ns() - w0
                self._warm_timed = True
                if not self._warm_fits():
                    self._warm_retry = self.index + max(1, 1_000_000_000 // self.period_ns)
            if watch is not None:
                stop = deadline - WATCH_STOP_NS
                while now_ns() < stop:
                    watch()
            while now_ns() < deadline:
                pass
        tick = Tick(self.index, deadline, now_ns(), skipped)
        self.index += 1
        return tick
