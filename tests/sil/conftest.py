"""Fixtures of the end-to-end SIL tests: a SIL device in its own process, the runtime against its pty."""

from __future__ import annotations

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides


@pytest.fixture
def sil_config():
    """``sil_config(**overrides)``: the packaged robot.toml with the SIL loop settings and overrides."""
    def make(**overrides):
        return load_robot_config(overrides=merge_tables(sil_overrides(SIL_RT_PRIORITY), overrides))
    return make


@pytest.fixture
def device_for():
    """``device_for(cfg, faults="...")`` starts a device (stopped after the test)."""
    started = []

    def start(cfg, **kwargs):
        dev = launch(cfg, **kwargs)
        started.append(dev)
        return dev

    yield start
    for dev in started:
        dev.stop()
