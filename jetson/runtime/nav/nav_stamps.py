"""Times and numbers as a navigation stack or a log receives them: host monotonic time on the Unix
(wall) clock, a NaN-safe rounding. Pure helpers shared by the UDP replies, the ROS node, the MCAP
log and the SIL demo (one definition each)."""

from __future__ import annotations

import math
import time


def unix_offset_ns() -> int:
    """Unix time minus host monotonic time, now (ns)."""
    return time.time_ns() - time.monotonic_ns()


def wall_ns(mono_ns: int) -> int:
    """A host monotonic time (ns) on the wall clock: Unix ns (ROS time without /use_sim_time)."""
    return mono_ns + unix_offset_ns()


def split_ns(ns: int) -> tuple[int, int]:
    """``(sec, nsec)`` of a time in ns (a ROS time, Foxglove's ``time``)."""
    return divmod(int(ns), 1_000_000_000)


def rounded(x: float, digits: int) -> float | None:
    """``x`` rounded to ``digits``; None (JSON null) for NaN or an infinity."""
    return round(x, digits) if math.isfinite(x) else None
