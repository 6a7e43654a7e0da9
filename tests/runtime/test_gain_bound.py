"""The robot's controller gets Eq. 33's K̂1 bound for its loop, as ``clmr sim`` bounds a sampled one."""

from __future__ import annotations

import pytest

from jetson.control.laws import terminal_gain_bound
from jetson.runtime.configuration.robot_config import robot_config
from jetson.runtime.control_loop.assembly import assemble, loop_gains

pytestmark = pytest.mark.unit


def test_the_bound_follows_the_rate_the_delay_and_the_velocity_window():
    cfg = robot_config({"loop": {"expected_delay_ms": 4.0}, "estimator": {"velocity_window_ms": 10.0}})
    for rate in (25.0, 100.0, 500.0):
        want = terminal_gain_bound(cfg.gains.surface, 1.0 / rate, (4.0 + 5.0) * 1e-3)
        assert loop_gains(cfg, rate).k1_max == pytest.approx(want, rel=1e-12)
    assert loop_gains(cfg, 25.0).k1_max < loop_gains(cfg, 100.0).k1_max  # slower loop, smaller bound
    slower = robot_config({"loop": {"expected_delay_ms": 20.0}})
    assert loop_gains(slower, 100.0).k1_max < loop_gains(cfg, 100.0).k1_max


def test_off_is_the_papers_law_and_a_tighter_configured_bound_is_kept():
    off = robot_config({"loop": {"gain_bound": "off"}})
    assert loop_gains(off, 100.0) == off.gains and off.gains.k1_max == 0.0
    tight = robot_config({"controller": {"adaptive-nftsmc": {"k1_max": 5.0}}})
    assert loop_gains(tight, 100.0).k1_max == 5.0


def test_the_runtime_controller_is_built_with_it():
    cfg = robot_config({"loop": {"rate_hz": 50.0}})
    parts = assemble(cfg, "loop://")
    assert parts.controller.gains.k1_max == pytest.approx(loop_gains(cfg, 50.0).k1_max)
    assert 0.0 < parts.controller.gains.k1_max < 1e3


def test_a_bad_value_is_refused_at_load():
    from jetson.config import ConfigError

    with pytest.raises(ConfigError, match="gain_bound"):
        robot_config({"loop": {"gain_bound": "sometimes"}})
    with pytest.raises(ConfigError, match="expected_delay_ms"):
        robot_config({"loop": {"expected_delay_ms": -1.0}})
