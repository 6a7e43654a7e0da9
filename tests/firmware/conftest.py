"""Fixtures of the firmware tests: the build (once per session) and a host link over the harness pty."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import pytest
import serial
from firmware_link import Link

from sim.device.pil_board import HOST_BAUD, FirmwareHarness, build


@pytest.fixture(scope="session")
def firmware_build() -> None:
    """make -C arduino all harness (the ELF, the HEX and the simavr harness)."""
    build()


@contextlib.contextmanager
def _booted(speed: float) -> Iterator[tuple[FirmwareHarness, Link]]:
    """A freshly booted simulated Mega at ``speed`` (1.0: paced to the wall clock; 0.0: free) and the
    host link to it."""
    with FirmwareHarness(speed=speed, build_first=False) as h:
        port = serial.Serial(h.port_path, HOST_BAUD, timeout=0)
        try:
            h.go()
            yield h, Link(port)
        finally:
            port.close()


@pytest.fixture
def mcu(firmware_build) -> Iterator[tuple[FirmwareHarness, Link]]:
    """A freshly booted simulated Mega (real-time paced) and the host link to it."""
    with _booted(1.0) as pair:
        yield pair


@pytest.fixture
def fast_mcu(firmware_build) -> Iterator[tuple[FirmwareHarness, Link]]:
    """A simulated Mega running free (as fast as the host allows, not paced to the wall clock)."""
    with _booted(0.0) as pair:
        yield pair
