"""The machine's bare timer lateness, measured in the same run as a wall-clock bound it widens.

A test that bounds a real-time reaction (a watchdog trip, the motors stopping) by a fixed margin fails
on a loaded machine for want of CPU, not for a regression. :func:`bare_lateness_s` measures, just
before or after the reaction, how late a bare ``select`` sleep to an absolute grid wakes
(``jetson.realtime.bare_grid_lateness``, as bench/plants.py's ``bare_clock``; runtime code, so the
tests that run on the Jetson's Python 3.8 can use it);
:func:`slack_s` adds that to the margin, so an idle machine keeps the tight bound and a real
regression (a trip a period late) still fails.
"""

from __future__ import annotations

from jetson.realtime import bare_grid_lateness


def bare_lateness_s(period_s: float = 0.002, seconds: float = 0.2) -> float:
    """The largest lateness (s) of ``select`` sleeps to each slot of a ``period_s`` grid for ``seconds``."""
    return max(bare_grid_lateness(period_s, seconds), default=0.0)


def slack_s(margin_s: float, wakeups: int = 2, lateness_s: float | None = None) -> float:
    """``margin_s`` plus ``wakeups`` bare latenesses (each sleeping party in the path may wake that late)."""
    late = bare_lateness_s() if lateness_s is None else lateness_s
    return margin_s + wakeups * late
