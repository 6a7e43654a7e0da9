"""clmr run's console: the log lines above the progress bar (never run into it), and no ``nan`` in
the progress (a run without a tracked reference, as a navigation input's)."""

from __future__ import annotations

import io
import math

import pytest

from jetson.runtime.control_loop.runner import Progress
from jetson.runtime.run_command import LogLines, errors_text, progress_printer

pytestmark = pytest.mark.unit


def progress(t: float, ex: float = math.nan, ey: float = math.nan) -> Progress:
    return Progress(t, t, "armed", "armed", ex, ey, True)


def test_no_nan_in_the_progress_without_a_tracked_reference():
    assert errors_text(progress(1.0), 7) == ""
    assert errors_text(progress(1.0, 0.0012, -0.0004), 1) == "ex=+1.20 mm ey=-0.40 mm"
    out = io.StringIO()
    show = progress_printer(0.0, out)  # no duration: plain lines (the ROS node's runs)
    show(progress(0.5))
    show(progress(1.0, 0.001, 0.002))
    show.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "nan" not in out.getvalue() and "ex=" not in lines[0] and "ex=" in lines[1]


def test_log_lines_print_above_the_bar_never_into_it():
    pytest.importorskip("tqdm")
    out = io.StringIO()
    logs = LogLines(out)
    show = progress_printer(10.0, out, logs)
    show(progress(2.0, 0.001, 0.0))
    logs("runtime: operator: arm")
    show(progress(3.0, 0.001, 0.0))
    show.close()
    logs("after the bar")
    # what a terminal shows: carriage returns redraw the bar's line; each log line is a line of its own
    shown = [seg.split("\r")[-1] for seg in out.getvalue().split("\n")]
    assert "runtime: operator: arm" in shown and "after the bar" in shown
    bar_cleared_first = out.getvalue().split("runtime: operator: arm")[0].rsplit("\r", 2)[-2]
    assert bar_cleared_first.strip() == ""  # the bar's line blanked before the log line is written
    assert logs.bar is None  # closed with the bar
