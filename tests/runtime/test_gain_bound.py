"""The robot's controller gets the bounds of jetson/control/tuning.py for its loop (Eq. 33's K̂1 and Eq.
47's soft-sign slope, per channel), as ``clmr sim`` bounds a sampled one."""

from __future__ import annotations

import pytest

from jetson.control import make_controller
from jetson.control.tuning import INERTIA_FLOOR, channel_bounds
from jetson.runtime.configuration.robot_config import robot_config
from jetson.runtime.control_loop.assembly import assemble, bound_loop_gains, velocity_lag

pytestmark = pytest.mark.unit


def bounds(cfg, rate):
    return bound_loop_gains(make_controller(cfg.controller, cfg.gains, robot=cfg.robot), cfg, rate)


def k1_of(ctrl, e: float = 1e-6):
    """K̂1 per channel (drive, steer) at an error of ``e`` (Eq. 33: the paper's grows as |e| shrinks)."""
    ctrl.reset()
    r = ctrl.update(0.0, e, e, 0.0, 0.0, 0.0, 0.0, 0.0)
    return r.k1_v, r.k1_omega


def test_the_bounds_follow_the_rate_the_delay_and_the_velocity_window():
    cfg = robot_config({"loop": {"expected_delay_ms": 4.0}, "estimator": {"velocity_window_ms": 10.0}})
    for rate in (25.0, 100.0, 500.0):
        lag = velocity_lag(cfg, 1.0 / rate)  # half the window in whole periods: 20, 5, 5 ms
        assert lag == pytest.approx({25.0: 0.02, 100.0: 0.005, 500.0: 0.005}[rate])
        want = channel_bounds(cfg.gains, 1.0 / rate, 4e-3 + lag)
        got = bounds(cfg, rate)
        assert got is not None
        assert got.k1_max == pytest.approx(want.k1_max, rel=1e-12)
        assert got.slope_max == pytest.approx(want.slope_max, rel=1e-12)
        per_channel = got.k1_max[0] * INERTIA_FLOOR[1] / INERTIA_FLOOR[0]  # the steering's inertia floor
        assert got.k1_max[1] == pytest.approx(per_channel)
    assert bounds(cfg, 25.0).k1_max[0] < bounds(cfg, 100.0).k1_max[0]  # slower loop, smaller bound
    slower = robot_config({"loop": {"expected_delay_ms": 20.0}})
    assert bounds(slower, 100.0).k1_max[0] < bounds(cfg, 100.0).k1_max[0]


def test_off_is_the_papers_law_and_a_tighter_configured_bound_is_kept():
    off = robot_config({"loop": {"gain_bound": "off"}})
    assert bounds(off, 100.0) is None
    paper = make_controller(off.controller, off.gains, robot=off.robot)
    assert k1_of(assemble(off, "loop://").controller) == k1_of(paper)
    assert k1_of(paper)[0] > 1e3  # unbounded: K̂1 = k1 η1^{λ1-1} at a vanishing error
    tight = robot_config({"controller": {"adaptive-nftsmc": {"k1_max": 5.0}}})
    assert k1_of(assemble(tight, "loop://").controller) == (5.0, 5.0)


def test_the_runtime_controller_is_built_with_them():
    cfg = robot_config({"loop": {"rate_hz": 50.0}})
    b = bounds(cfg, 50.0)
    assert b is not None and 0.0 < b.k1_max[1] < b.k1_max[0] < 1e3
    assert k1_of(assemble(cfg, "loop://").controller) == pytest.approx(b.k1_max, rel=1e-12)
    for predictor in ("auto", "off"):  # the velocity loops see the whole delay either way
        other = robot_config({"loop": {"rate_hz": 50.0}, "controller": {"predictor": predictor}})
        assert bounds(other, 50.0) == b


def test_a_bad_value_is_refused_at_load():
    from jetson.config import ConfigError

    with pytest.raises(ConfigError, match="gain_bound"):
        robot_config({"loop": {"gain_bound": "sometimes"}})
    with pytest.raises(ConfigError, match="expected_delay_ms"):
        robot_config({"loop": {"expected_delay_ms": -1.0}})
