"""Command-lag and link-fault supervision: whether the Mega takes our Commands in time.

Every Feedback echoes ``last_cmd_seq``, the last Command the Mega applied, and counts the frames its
decoder rejected (``rx_errors``) and the bytes its UART lost (``rx_overruns``) since boot. A host
whose Commands queue behind garbage (a flood on the wire, a USB chain backed up) still sees fresh
Feedback, so the feedback age alone cannot tell that the motors follow Commands hundreds of
milliseconds old. :class:`LinkHealth` trips:

* ``command_lag`` when the oldest Command not yet echoed is older than the limit for
  ``command_lag_cycles`` cycles in a row (the limit: ``[supervisor] max_command_lag_ms``, or 3
  control periods and at least 30 ms);
* ``link_faults`` when ``link_fault_windows`` windows of ``link_fault_window_ms`` in a row are
  faulty: the Mega lost bytes in its UART (``rx_overruns`` rose: its loop cannot keep up) or
  rejected at least ``link_fault_errors_per_s`` frames (a burst of noise, or a link with a few
  corrupted bytes, does not trip; a flood of garbage does).
"""

from __future__ import annotations

from jetson.runtime.configuration.settings import SupervisorConfig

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
        self._errors_per_window = cfg.link_fault_errors_per_s * cfg.link_fault_window_ms * 1e-3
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
        self._window_errors = 0  # frames rejected in the window under way
        self._lost = False  # bytes lost (overruns) in the window under way
        self._rising = 0
        self._window_start: int | None = None

    def feedback(self, rx_errors: int, rx_overruns: int) -> None:
        """The counters of one Feedback (u16, wrapping)."""
        now = (rx_errors, rx_overruns)
        if self._last is not None and now != self._last:
            errors, overruns = (now[0] - self._last[0]) & 0xFFFF, (now[1] - self._last[1]) & 0xFFFF
            self.rx_errors += errors
            self.rx_overruns += overruns
            self._window_errors += errors
            self._lost = self._lost or overruns > 0
        self._last = now

    def check(self, now_ns: int, sample: tuple[int, int | None] | None, driving: bool = True) -> str:
        """Once per cycle while the link is up: '' or the trip (``command_lag``, ``link_faults``).

        ``sample``: ``(sampled_ns, pending_since_ns)`` of this cycle's newest Feedback: when it was
        sampled (host clock) and the send time of the oldest Command not applied by then (None: all
        were); None when no Feedback came (nothing new about the lag). ``driving``: the robot
        starts or drives (a stopped one trips nothing; its streaks restart)."""
        if sample is not None:
            sampled, pending = sample
            lag = max(0, sampled - pending) if pending is not None else 0
            self.lag_ms = lag * 1e-6
            self.worst_lag_ms = max(self.worst_lag_ms, self.lag_ms)
            if not driving:
                self._over, self._over_since = 0, None
            elif lag > self._limit_ns:
                self._over += 1
                if self._over_since is None:  # it passed the limit between the last sample and this one
                    assert pending is not None  # a lag (> 0) has a pending Command
                    self._over_since = pending + self._limit_ns
                self.longest_over_ms = max(self.longest_over_ms, (sampled - self._over_since) * 1e-6)
            else:
                self._over, self._over_since = 0, None
        if not driving:
            self._over, self._over_since, self._rising = 0, None, 0
        if self._window_start is None:
            self._window_start = now_ns
        elif now_ns - self._window_start >= self._window_ns:
            faulty = self._lost or self._window_errors >= self._errors_per_window
            self._rising = self._rising + 1 if faulty and driving else 0
            self._window_errors, self._lost = 0, False
            self._window_start = now_ns
        if self._over >= self._lag_cycles:
            sampled = sample[0] if sample is not None else now_ns
            self.tripped_after_ms = (sampled - (self._over_since or sampled)) * 1e-6
            return "command_lag"
        if self._rising >= self._windows:
            return "link_faults"
        return ""

    def as_dict(self) -> dict[str, float]:
        return {"command_lag_limit_ms": round(self.limit_ms, 3),
                "worst_command_lag_ms": round(self.worst_lag_ms, 3), "mcu_rx_errors": self.rx_errors,
                "mcu_rx_overruns": self.rx_overruns}
