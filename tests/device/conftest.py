"""Fixtures of the device tests: a SIL device in a thread and a host on its pty."""

from __future__ import annotations

import pytest
from device_host import Host

from sim.device import DeviceConfig, start_device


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
    """A device in its own process: what timing-sensitive tests use (no GIL shared with the host)."""
    dev = start_device(DeviceConfig(), process=True)
    yield dev
    dev.stop()
