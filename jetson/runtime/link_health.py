"""Command-lag and link-fault supervision: whether the Mega takes our Commands in time.

Every Feedback echoes ``last_cmd_seq``, the last Command the Mega applied, and counts the frames its
decoder rejected (``rx_errors``) and the bytes its UART lost (``rx_overruns``) since boot. A host
whose Commands queue behind garbage (a flood on the wire, a USB chain backed up) still sees fresh
Feedback, so the feedback age alone cannot tell that the motors follow Commands hundreds of
milliseconds old. :class:`LinkHealth` trips:

* ``command_lag`` when the oldest Command not yet echoed is older than the limit for
  ``command_lag_cycles`` cycles in a row (the limit: ``[supervisor] max_command_lag_ms``, or 3
  control periods and at least 30 ms);
* ``link_faults`` when the Mega's rx counters rose in ``link_fault_windows`` windows of
  ``link_fault_window_ms`` in a row (a burst of noise does not trip; a link that keeps losing
  frames does).
"""

from __future__ import annotations

from jetson.runtime.settings import SupervisorConfig

MIN_AUTO_LAG_MS = 30.0
AUTO_LAG_PERIODS = 3


def command_lag_limit_ms(cfg: SupervisorConfig, period_s: float) -> float:
    """``max_command_lag_ms``, or (0 = auto) 3 control periods and at least 30 ms."""
    if cfg.max_command_lag_ms > 0:
        return cfg.max_command_lag_ms
    return max(MIN_AUTO_LAG_MS, AUTO_LAG_PERIODS * period_s * 1e3)


class LinkHealth:
    """The lag of our Commands at the Mega and the rise of its receive-error counters."""

    def __init__(self, cfg: SupervisorConfig, period_s: float) -> None:
        self.limit_ms = command_lag_limit_ms(cfg, period_s)
        self._limit_ns = int(self.limit_ms * 1e6)
        self._lag_cycles = cfg.command_lag_cycles
        self._window_ns = int(cfg.link_fault_window_ms * 1e6)
        self._windows = cfg.link_fault_windows
        self.lag_ms = 0.0  # this cycle's: age of the oldest Command not yet echoed
        self.worst_lag_ms = 0.0
        self.rx_errors = 0  # rises of the Mega's counters seen (frames rejected, overruns)
        self.rx_overruns = 0
        self.tripped_after_ms = float("nan")  # of the last command_lag trip: from the lag passing the limit
        self.longest_over_ms = 0.0  # the longest the lag stayed over the limit (a trip ends a streak)
        self.reconnect()

    def reconnect(self) -> None:
        """A new connection: counters and windows start afresh (the Mega may have restarted)."""
        self._over = 0
        self._over_since: int | None = None  # when the lag passed the limit (this streak)
        self._last: tuple[int, int] | None = None
        self._rose = False
        self._rising = 0
        self._window_start: int | None = None

    def feedback(self, rx_errors: int, rx_overruns: int) -> None:
        """The counters of one Feedback (u16, wrapping)."""
        now = (rx_errors, rx_overruns)
        if self._last is not None and now != self._last:
            self._rose = True
            self.rx_errors += (now[0] - self._last[0]) & 0xFFFF
            self.rx_overruns += (now[1] - self._last[1]) & 0xFFFF
        self._last = now

    def check(self, now_ns: int, pending_since_ns: int | None, driving: bool = True) -> str:
        """Once per cycle while the link is up: '' or the trip (``command_lag``, ``link_faults``).
        ``driving``: the robot starts or drives (a stopped one trips nothing; its streaks restart)."""
        lag = now_ns - pending_since_ns if pending_since_ns is not None else 0
        self.lag_ms = max(0, lag) * 1e-6
        self.worst_lag_ms = max(self.worst_lag_ms, self.lag_ms)
        if not driving:
            self._over, self._over_since, self._rising = 0, None, 0
        elif lag > self._limit_ns:
            self._over += 1
            if self._over_since is None:  # it passed the limit between the last check and this one
                self._over_since = pending_since_ns + self._limit_ns
            self.longest_over_ms = max(self.longest_over_ms, (now_ns - self._over_since) * 1e-6)
        else:
            self._over, self._over_since = 0, None
        if self._window_start is None:
            self._window_start = now_ns
        elif now_ns - self._window_start >= self._window_ns:
            self._rising = self._rising + 1 if self._rose else 0
            self._rose = False
            self._window_start = now_ns
        if self._over >= self._lag_cycles:
            self.tripped_after_ms = (now_ns - (self._over_since or now_ns)) * 1e-6
            return "command_lag"
        if self._rising >= self._windows:
            return "link_faults"
        return ""

    def as_dict(self) -> dict[str, float]:
        return {"command_lag_limit_ms": round(self.limit_ms, 3),
                "worst_command_lag_ms": round(self.worst_lag_ms, 3), "mcu_rx_errors": self.rx_errors,
                "mcu_rx_overruns": self.rx_overruns}
