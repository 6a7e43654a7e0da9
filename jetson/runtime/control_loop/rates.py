"""The rate table: every period of the runtime derived from one loop rate, checked for consistency.

The loop rate fixes the control period; the Mega's feedback period equals it (one FEEDBACK per
cycle), telemetry is decimated to about ``telemetry_hz``, and the watchdog and stale-feedback
limits must span enough periods to ride out one late cycle. At a real baud rate the frames of
one period must fit the wire: this is checked here, before the loop starts, rather than found
as a growing latency on the robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from jetson.config import ConfigError
from protocol.messages import BY_CLASS, Command, Feedback, TelemetryControl, TelemetryState

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
WIRE_BUDGET = 0.8  # use at most this share of the wire per direction


@dataclass(frozen=True)
class RateTable:
    """Periods (integer microseconds) and decimations of one run."""

    rate_hz: float
    period_us: int
    feedback_period_us: int
    telemetry_every: int  # send telemetry every this many cycles (0 = never)
    watchdog_ms: int
    stale_us: int
    dead_us: int
    up_bytes_per_period: float  # host -> MCU, averaged
    down_bytes_per_period: float  # MCU -> host

    @property
    def telemetry_hz(self) -> float:
        return self.rate_hz / self.telemetry_every if self.telemetry_every else 0.0

    def rows(self) -> list[tuple[str, str]]:
        """(name, value) pairs for printing."""
        return [
            ("control rate", f"{self.rate_hz:g} Hz (period {self.period_us} us)"),
            ("feedback period", f"{self.feedback_period_us} us"),
            ("telemetry", f"every {self.telemetry_every} cycles ({self.telemetry_hz:.1f} Hz)"
             if self.telemetry_every else "off"),
            ("MCU watchdog", f"{self.watchdog_ms} ms"),
            ("stale feedback", f"{self.stale_us / 1000:g} ms"),
            ("dead link", f"{self.dead_us / 1000:g} ms"),
            ("wire load", f"up {self.up_bytes_per_period:.0f} B, down {self.down_bytes_per_period:.0f} B "
                          "per period"),
        ]


def wire_bytes(cls: type) -> int:
    return BY_CLASS[cls].wire_bytes


def rate_table(rate_hz: float, *, telemetry_hz: float, watchdog_ms: int, stale_ms: float,
               dead_ms: float, baud: int | None = None) -> RateTable:
    """Derive and check the run's periods; ConfigError says which limit is broken and by how much.

    ``baud`` None skips the wire check. The Mega's USB port is a real UART at ``link.baud``
    behind its USB bridge, so the runtime always checks it.
    """
    if not 1.0 <= rate_hz <= 1000.0:
        raise ConfigError(f"loop.rate_hz = {rate_hz!r} is out of range (allowed: 1 <= value <= 1000 Hz)")
    period_us = round(1e6 / rate_hz)
    every = max(1, round(rate_hz / telemetry_hz)) if telemetry_hz > 0 else 0
    min_watchdog_ms = 3 * period_us / 1000
    if watchdog_ms < min_watchdog_ms:
        raise ConfigError(f"link.watchdog_ms = {watchdog_ms} is shorter than 3 control periods "
                          f"({min_watchdog_ms:g} ms at {rate_hz:g} Hz)")
    if stale_ms * 1000 < 2 * period_us:
        raise ConfigError(f"supervisor.feedback_stale_ms = {stale_ms:g} is shorter than 2 feedback "
                          f"periods ({2 * period_us / 1000:g} ms at {rate_hz:g} Hz)")
    if dead_ms < stale_ms:
        raise ConfigError(f"link.dead_after_ms = {dead_ms:g} must be at least "
                          f"supervisor.feedback_stale_ms = {stale_ms:g}")
    telemetry = (wire_bytes(TelemetryState) + wire_bytes(TelemetryControl)) / every if every else 0.0
    up = wire_bytes(Command) + telemetry
    down = float(wire_bytes(Feedback))
    table = RateTable(rate_hz, period_us, period_us, every, int(watchdog_ms), round(stale_ms * 1000),
                      round(dead_ms * 1000), up, down)
    if baud is not None:
        budget = baud / BITS_PER_BYTE * period_us * 1e-6 * WIRE_BUDGET
        worst = max(up, down)
        if worst > budget:
            max_rate = baud / BITS_PER_BYTE * WIRE_BUDGET / worst
            raise ConfigError(f"link.baud = {baud} cannot carry {worst:.0f} B per period at {rate_hz:g} Hz "
                              f"(budget {budget:.0f} B): use loop.rate_hz <= {max_rate:.0f} or a faster link")
    return table


def runtime_rates(rt: Any) -> RateTable:
    """The rate table of a run's ``[link]``, ``[loop]`` and ``[supervisor]`` sections (ConfigError
    names the keys at odds): checked before anything starts."""
    return rate_table(rt.loop.rate_hz, telemetry_hz=rt.loop.telemetry_hz, watchdog_ms=rt.link.watchdog_ms,
                      stale_ms=rt.supervisor.feedback_stale_ms, dead_ms=rt.link.dead_after_ms,
                      baud=rt.link.baud)
