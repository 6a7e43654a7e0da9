"""The runtime's state predictor on a link whose Commands reach the Mega 30-40 ms late (100 Hz): the
whole runtime cycle against the SIL device's firmware model and plant on an in-process port
(``clmr-sim://``, sim/device/sim_url.py), on a simulated clock.

With the predictor (``[controller] predictor = "auto"``) the robot tracks without a limit cycle; with
it off it is far worse: the steering rate's error is many times larger (a steering limit cycle on the
lemniscate, tens of mm of position error on the circle). Measured on this harness (12 s, the first
2 s of reference time left out; RMSE of the estimate against the reference, x / y):

| path, delay | auto: x / y mm, ω error rad/s | off: x / y mm, ω error rad/s |
| --- | --- | --- |
| circle, 30 ms | 0.43 / 0.42, 0.20 | 17.2 / 17.6, 4.3 |
| circle, 40 ms | 0.52 / 0.42, 0.41 | 35.1 / 37.3, 3.7 |
| lemniscate, 30 ms | 0.46 / 0.39, 0.20 | 0.60 / 0.59, 2.4, steering limit cycle |
| lemniscate, 40 ms | 0.58 / 0.40, 0.40 | 2.8 / 2.3, 3.9, steering limit cycle |

Both runs have the gains bounded for the same delay (``[loop] expected_delay_ms`` set to it): the
difference is the prediction alone. The steps fall on the Mega's feedback slots, so the feedback's
age is ~0 and the measured command lag (link_health's ``lag_ms``) is the link's delay.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML
from jetson.runtime.control_loop.clock import Tick
from jetson.runtime.control_loop.runner import Runtime
from sim.actuator import stall_limits
from sim.device.device_config import load_device_config
from sim.device.sim_url import SimBoard, SimClock
from sim.metrics import ControlMonitor

pytestmark = pytest.mark.timeout(120)

RATE_HZ = 100.0
SECONDS = 12.0
SETTLE_S = 2.0  # reference time left out of the figures (the start from rest)


def track_run(trajectory: str, delay_ms: float, predictor: str) -> dict:
    """The runtime armed on ``trajectory`` with every Command ``delay_ms`` late at the Mega: the RMSE of
    the estimate against the reference (m), of the steering rate's error (rad/s), the limit cycles per
    channel (sim/metrics.py's detector on the torques, against the motors' stall limits)."""
    cfg = load_robot_config(overrides={
        "loop": {"rate_hz": RATE_HZ, "telemetry_hz": 0.0, "control_socket": "",
                 "expected_delay_ms": delay_ms},  # the gains bounded for it, predictor or not
        "controller": {"predictor": predictor},
        "supervisor": {"max_command_lag_ms": 200.0},  # the delay is the test's, not a fault to trip on
        "reference": {"source": "trajectory", "trajectory": trajectory}})
    clock = SimClock()
    board = SimBoard(load_device_config(DEFAULT_ROBOT_TOML), clock=clock)
    board.latency_s = delay_ms * 1e-3
    rt = Runtime(cfg, board.url, None, log=lambda m: None, arm=True, clock=clock)
    monitor = ControlMonitor(1.0 / RATE_HZ, stall_limits(cfg.motors), 1, True)
    ex, ey, eo, lags = [], [], [], []
    period_ns = round(1e9 / RATE_HZ)
    for _ in range(round(SECONDS * RATE_HZ)):
        clock.advance(period_ns)
        r = rt.step(Tick(0, clock(), clock(), 0), clock() * 1e-9).record
        if r.armed and math.isfinite(r.x_r) and r.t_ref > SETTLE_S:
            ex.append(r.x - r.x_r)
            ey.append(r.y - r.y_r)
            eo.append(r.omega - r.omega_n)
            lags.append(rt.arming.health.lag_ms)
            monitor.sample_torques(r.torque_drive, r.torque_steer)
    assert rt.supervisor.mode.value == "armed", rt.supervisor.reason
    assert len(ex) > 0.8 * (SECONDS - SETTLE_S) * RATE_HZ
    cyc = monitor.result(False)

    def rms(a: list) -> float:
        return float(np.sqrt(np.mean(np.square(a))))

    return {"rmse": max(rms(ex), rms(ey)), "omega": rms(eo), "lag_ms": float(np.median(lags)),
            "limit_cycle": (cyc["limit_cycle_drive"], cyc["limit_cycle_steer"])}


@pytest.mark.parametrize("trajectory", ["circle", "lemniscate"])
@pytest.mark.parametrize("delay_ms", [30.0, 40.0])
def test_with_the_predictor_a_late_link_tracks_without_a_limit_cycle_and_off_is_worse(trajectory, delay_ms):
    on = track_run(trajectory, delay_ms, "auto")
    off = track_run(trajectory, delay_ms, "off")
    assert on["lag_ms"] == pytest.approx(delay_ms, abs=1.0)  # the horizon's lag is the link's delay
    assert on["limit_cycle"] == (False, False), on
    assert on["rmse"] < 2e-3, on  # measured 0.4-0.6 mm
    assert on["omega"] < 1.0, on  # measured 0.2-0.4 rad/s
    # off: the steering rate's error 9-21 x (measured), and a limit cycle or 5 x the position error
    assert off["omega"] > 4.0 * on["omega"], (on, off)
    assert any(off["limit_cycle"]) or off["rmse"] > 5.0 * on["rmse"], (on, off)
