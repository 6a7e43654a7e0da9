"""The firmware plant's edge pacing: a late plant step never bursts its backlog into the MCU (a burst reads as
an overspeed the plant never had: the spurious speed_limit trip of the firmware closed loop)."""

import pytest

from sim.device.pil_board import CATCH_UP, EdgeQueue

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("late_s", [0.02, 0.06, 0.25])
def test_a_late_plant_step_drains_its_backlog_at_a_bounded_rate(late_s):
    q = EdgeQueue()
    plant_rate = 8000.0  # edges/s (0.58 m/s on the default drive encoder)
    t = pending = rate = 0.0  # simulated s; edges the harness still holds; its rate (edges/s)
    worst = 0.0
    catch_up_steps = round((late_s / (CATCH_UP - 1) + 0.1) / 0.002)  # the lag shrinks CATCH_UP - 1 s/s
    for gap in [0.002] * 20 + [late_s] + [0.002] * catch_up_steps:
        t += gap
        pending = max(0.0, pending - rate * gap)  # what the harness emitted meanwhile
        pending += plant_rate * gap  # the plant's motion of the step
        rate = pending / (q.span_us(t, gap * 1e6) * 1e-6)  # encspan spreads all pending over the span
        worst = max(worst, rate)
    assert worst <= CATCH_UP * plant_rate * (1 + 1e-9)
    assert pending <= plant_rate * 0.0021  # caught up: one step's edges left
