"""What the runtime reports to a navigation stack besides odometry: link, supervisor, loop timing.

:class:`NavStatus` is built by the runtime on demand (:meth:`jetson.runtime.nav.nav_input.NavInput.offer`)
from its supervisor, link and the cycle's record; :func:`diagnostic` turns it into the content of
one ``diagnostic_msgs/DiagnosticStatus`` (level, message, key-values; REP-107 levels) and
:func:`status_fields` into the ``status`` object of the UDP reply. Pure functions.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from jetson.runtime.nav.nav_stamps import rounded

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3


class NavStatus(NamedTuple):
    """The runtime's state for a navigation stack, one cycle."""

    stamp_ns: int  # host monotonic time of the measurement the pose comes from (0: none yet)
    mode: str  # supervisor mode: idle, arming, armed, stopped, tripped, ... (Mode.value)
    reason: str  # why not armed ('' / 'none' while armed)
    latched: bool  # a latched trip (needs an arm request)
    link_up: bool
    reference: str  # why the navigation reference is a stop ('' when live): nav_timeout, udp_stop...
    period_error_us: float
    compute_us: float
    feedback_age_us: float
    missed: int  # deadline misses so far
    cycles: int
    accepted: int  # navigation commands accepted
    rejected: int
    period_error_max_us: float = math.nan  # the largest |period error| since the previous report
    compute_max_us: float = math.nan  # the longest compute time since the previous report


class LoopWindow:
    """The largest |period error| and compute time of the cycles since the last :meth:`into`
    (a report at its own rate says the worst cycle in between, not one cycle's snapshot)."""

    def __init__(self) -> None:
        self.period_error_us = self.compute_us = math.nan

    def add(self, period_error_us: float, compute_us: float) -> None:
        """One cycle's timing (NaN is ignored)."""
        self.period_error_us = _nanmax(self.period_error_us, abs(period_error_us))
        self.compute_us = _nanmax(self.compute_us, compute_us)

    def into(self, s: NavStatus) -> NavStatus:
        """``s`` with the window's maxima (merged with any ``s`` has), and the window restarted."""
        pe = _nanmax(self.period_error_us, s.period_error_max_us)
        cu = _nanmax(self.compute_us, s.compute_max_us)
        self.period_error_us = self.compute_us = math.nan
        return s._replace(period_error_max_us=pe, compute_max_us=cu)


def _nanmax(a: float, b: float) -> float:
    """The larger of ``a`` and ``b``, NaN ignored (NaN if both are)."""
    if a != a:
        return b
    return a if b != b or a >= b else b


def _num(x: float) -> Any:
    return rounded(x, 1)


def status_fields(s: NavStatus) -> dict[str, Any]:
    """The UDP reply's ``status`` object (JSON-ready: a value the cycle lacks is null)."""
    return {"mode": s.mode, "reason": s.reason, "latched": s.latched, "link_up": s.link_up,
            "reference": s.reference, "period_error_us": _num(s.period_error_us),
            "compute_us": _num(s.compute_us), "period_error_max_us": _num(s.period_error_max_us),
            "compute_max_us": _num(s.compute_max_us), "feedback_age_us": _num(s.feedback_age_us),
            "missed": s.missed, "cycles": s.cycles, "accepted": s.accepted, "rejected": s.rejected}


def diagnostic(s: NavStatus) -> tuple[int, str, list[tuple[str, str]]]:
    """(level, message, key-values) of the runtime's DiagnosticStatus.

    ERROR: link down or a latched trip; WARN: not armed, or armed with a stopped reference (the
    command timed out); OK: armed and following the navigation stack."""
    if not s.link_up:
        level, message = ERROR, f"link down ({s.reason})"
    elif s.latched:
        level, message = ERROR, f"{s.mode}: {s.reason} (latched: an arm request resets it)"
    elif s.mode != "armed":
        level, message = WARN, f"{s.mode}: {s.reason}"
    elif s.reference:
        level, message = WARN, f"armed, reference stopped ({s.reference})"
    else:
        level, message = OK, "armed, following the navigation commands"
    values = [(k, "" if v is None else str(v)) for k, v in status_fields(s).items()]
    return level, message, values
