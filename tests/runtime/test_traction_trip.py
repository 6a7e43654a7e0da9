"""The traction trip through the whole runtime cycle (jetson/estimation/traction.py wired in
runner.py), against the SIL device's firmware model and plant on an in-process port
(``clmr-sim://``), on a simulated clock.

The model plant's tyres never slip, so the test makes the detector read the launch's own wheel
acceleration as wheelspin: ``[traction] mu_max = 0.1`` (a wheel faster than 0.98 m/s^2 has left the
grip) against a reference that starts at 3 m/s^2. What is checked is the runtime's side: each onset
is a ``wheelspin`` event and cuts the drive-force limit, wheelspin outlasting ``trip_after_s`` is the
latched ``traction`` trip, the Commands then carry no ENABLE and zero duty, and the summary names the
trip and the run's lowest limit. With the detector's defaults the same start drives on untripped.
"""

from __future__ import annotations

import pytest
from test_arming import make_runtime, steps

from jetson.runtime.control_loop.supervisor import Mode
from protocol import CommandFlags

pytestmark = [pytest.mark.unit, pytest.mark.timeout(60)]

FAST_START = {"max_accel": 3.0}  # the launch's acceleration, m/s^2
# 0.98 m/s^2 of wheel acceleration is wheelspin; 0.2 s of it in 5 s trips (each onset is held 0.1 s)
TOUCHY = {"mu_max": 0.1, "slip_accel_factor": 1.0, "trip_after_s": 0.2}


def start(traction: dict):
    """The runtime armed at start on test_arming's board (no IMU: it arms at once); (runtime, board)."""
    rt, mcu = make_runtime(arm=True, reference=FAST_START, traction=traction)
    return rt, mcu.board


def run(rt, seconds: float) -> list:
    return steps(rt, round(seconds * 100))  # 100 Hz


def test_wheelspin_that_lasts_is_a_latched_traction_trip_that_stops_the_motors():
    rt, board = start(TOUCHY)
    done = run(rt, 4.0)
    modes = [s.mode for s in done]
    assert Mode.ARMED in modes and modes[-1] is Mode.TRIPPED
    tripped_at = modes.index(Mode.TRIPPED)
    assert Mode.ARMED not in modes[tripped_at:]  # latched: no arm request, no drive
    reasons = [e.reason for e in rt.supervisor.events]
    assert "wheelspin" in reasons and reasons.index("wheelspin") < reasons.index("traction")
    assert rt.supervisor.reason == "traction" and rt.supervisor.latched
    after = board.commands[-20:]
    assert all(not c.flags & CommandFlags.ENABLE and c.drive_duty == 0 and c.steer_duty == 0 for c in after)
    s = rt.summary_at(done[-1].t)
    assert s["supervisor_trips"] == {"traction": 1}
    tr = s["traction"]
    assert tr["wheelspins"] >= 1
    assert tr["lowest_force_limit_n"] < tr["static_force_limit_n"]  # each onset cut the limit
    # an operator's arm request drives again (here until the touchy detector trips it once more)
    sent = len(board.commands)
    assert Mode.ARMED in [st.mode for st in steps(rt, 30, request="arm")]
    assert any(c.flags & CommandFlags.ENABLE and c.drive_duty != 0 for c in board.commands[sent:])


def test_the_same_fast_start_with_the_detectors_defaults_drives_untripped():
    rt, board = start({})
    done = run(rt, 4.0)
    assert done[-1].mode is Mode.ARMED
    assert "traction" not in rt.summary_at(done[-1].t)["supervisor_trips"]
    assert rt.summary_at(done[-1].t)["traction"]["wheelspins"] == 0
    assert board.commands[-1].flags & CommandFlags.ENABLE and board.commands[-1].drive_duty != 0
