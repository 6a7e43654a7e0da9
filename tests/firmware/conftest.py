"""Fixtures of the firmware tests: the build (once per session) and a host link over the harness pty."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import serial
from firmware_link import Link

from sim.pil_board import HOST_BAUD, FirmwareHarness, build


@pytest.fixture(scope="session")
def firmware_build() -> None:
    """make -C arduino all harness (the ELF, the HEX and the simavr harness)."""
    build()


@pytest.fixture
def mcu(firmware_build) -> Iterator[tuple[FirmwareHarness, Link]]:
    """A freshly booted simulated Mega (real-time paced) and the host link to it."""
    with FirmwareHarness(speed=1.0, build_first=False) as h:
        port = serial.Serial(h.port_path, HOST_BAUD, timeout=0)
        try:
            h.go()
            yield h, Link(port)
        finally:
            port.close()
