"""Fixtures of the device tests: a SIL device in a thread and a host on its pty."""

from __future__ import annotations

import pytest
from device_host import Host

from sim.device import DeviceConfig, start_device
from sim.device.device_config import SchedulingParams
from sim.sil import SIL_RT_PRIORITY


@pytest.fixture
def device():
    dev = start_device(DeviceConfig(), process=False)
    yield dev
    dev.stop()


@pytest.fixture
def host(device):
    h = Host(device.port)
    yield h
    h.close()


@pytest.fixture
def proc_device():
    """A device in its own process, at real-time priority where permitted: what timing-sensitive
    tests use (no GIL shared with the host, not preempted by other jobs on a shared machine)."""
    cfg = DeviceConfig().with_device(scheduling=SchedulingParams(realtime_priority=SIL_RT_PRIORITY))
    dev = start_device(cfg, process=True)
    yield dev
    dev.stop()
