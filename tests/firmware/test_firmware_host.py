"""The firmware's logic compiled for the host (g++ against the HAL shim), and its build products."""

from __future__ import annotations

import re
import subprocess

import pytest

import protocol as P
from sim.device.firmware_model import DUTY_FULL, PWM_HZ, pwm_quantise, pwm_ticks
from sim.device.pil_board import ARDUINO_DIR, BUILD_DIR, ELF

pytestmark = pytest.mark.timeout(240)


def make(*targets: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-C", str(ARDUINO_DIR), *targets], capture_output=True, text=True)


def test_host_unit_tests_pass():
    r = make("host-test")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    m = re.search(r"(\d+) tests, (\d+) failed checks", r.stdout)
    assert m, r.stdout[-2000:]
    assert int(m.group(1)) >= 30 and int(m.group(2)) == 0


def test_boot_config_is_the_message_tables_default():
    assert make("host-test").returncode == 0
    out = subprocess.run([str(BUILD_DIR / "host" / "firmware_tests"), "--boot-config"], capture_output=True,
                         text=True, check=True).stdout
    firmware = {k: int(v) for k, v in (line.split("=") for line in out.split())}
    table = P.Config()
    assert firmware == {k: getattr(table, k) for k in firmware}
    assert set(firmware) == {f for f in table.__dataclass_fields__ if f != "seq"}


def test_sil_device_duty_mapping_is_the_firmwares_bit_for_bit():
    """The SIL device quantises a duty exactly as duty.cpp does, over every wire duty and the
    Config's PWM range (its ends, the boot value, odd frequencies with rounding ties)."""
    assert make("host-test").returncode == 0
    freqs = sorted({*PWM_HZ, 20000, 16001, 17777, 21333, 24999, 30000, 33333, 39999})
    out = subprocess.run([str(BUILD_DIR / "host" / "firmware_tests"), "--duty", *map(str, freqs)],
                         capture_output=True, text=True, check=True).stdout
    rows = [list(map(int, line.split())) for line in out.splitlines()]
    assert [r[0] for r in rows] == freqs
    for hz, period, *ticks in rows:
        assert len(ticks) == DUTY_FULL + 1
        model = [pwm_ticks(d, hz) for d in range(DUTY_FULL + 1)]
        assert {p for _, p in model} == {period}, hz
        bad = [(d, t, m) for d, (t, (m, _)) in enumerate(zip(ticks, model, strict=True)) if t != m]
        assert not bad, (hz, bad[:5])
        assert pwm_quantise(-2500, hz) == -ticks[2500] / period


def test_firmware_builds_fits_and_uses_no_heap(firmware_build):
    size = subprocess.run(["avr-size", "-C", "--mcu=atmega2560", str(ELF)], capture_output=True, text=True,
                          check=True).stdout
    flash = int(re.search(r"Program:\s+(\d+) bytes", size).group(1))
    ram = int(re.search(r"Data:\s+(\d+) bytes", size).group(1))
    assert 0 < flash < 256 * 1024 * 0.25
    assert 0 < ram <= 8192 * 0.25, size  # the aim: RAM <= 25 % of 8 KB
    assert (BUILD_DIR / "clmr_firmware.hex").stat().st_size > flash  # Intel HEX is ~2.8x the binary
    symbols = subprocess.run(["avr-nm", "-C", str(ELF)], capture_output=True, text=True, check=True).stdout
    names = {line.split()[-1] for line in symbols.splitlines() if line.strip()}
    assert not {"malloc", "free", "realloc", "calloc"} & names, "the firmware must not use the heap"
    assert not any(n.startswith("String::") for n in names), "the firmware must not use String"
    # the sketch owns its interrupt vectors (no attachInterrupt trampolines from the core)
    assert "attachInterrupt" not in symbols
