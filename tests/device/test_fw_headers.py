"""The SIL device reads the firmware's constants from its headers: the reader, and each value the
Python twin uses against its header's text."""

from __future__ import annotations

import re

import pytest

from protocol.messages import DUTY_FULL_SCALE
from sim.device import fw_headers as H
from sim.device.actuated_robot import BATTERY_FILTER_SAMPLES
from sim.device.device_config import BatteryParams, FirmwareParams, WireParams
from sim.device.firmware_model import DUTY_FULL
from sim.device.pil_board import F_CPU_HZ, HOST_BAUD

pytestmark = pytest.mark.unit

HEADER = """
namespace a { constexpr uint16_t kBase = 0x10U, kTwice = (uint16_t)(kBase * 2);  // two in one
constexpr int16_t kNeg = -(kTwice - 1) / 2; }
constexpr uint32_t kFromMacro = CLMR_BUILD_ID;  /* = 7 in a comment: not a value */
static const uint8_t SCOPED = a::kBase << 1;
enum e { CLMR_CHAR = 'E', CLMR_SUM = CLMR_CHAR + 1 };
namespace b { constexpr uint8_t kSame = 1; constexpr uint8_t kClash = 1; }
namespace c { constexpr uint8_t kSame = 1; constexpr uint8_t kClash = 2; }
"""


def _text(header: str) -> str:
    return (H.FIRMWARE_SRC / header).read_text(encoding="utf-8")


def _literal(header: str, name: str) -> int:
    """``name = <integer>`` in the header's text: an independent check of the reader."""
    m = re.search(rf"\b{name}\s*=\s*(\d+)", _text(header))
    assert m, f"{name} is not an integer literal in {header}"
    return int(m.group(1))


def test_reader_evaluates_expressions_casts_namespaces_and_characters(tmp_path):
    (tmp_path / "x.h").write_text(HEADER, encoding="utf-8")
    c = H.firmware_constants("x.h", root=tmp_path)
    assert (c["kBase"], c["kTwice"], c["kNeg"], c["SCOPED"]) == (16, 32, -15, 32)
    assert (c["CLMR_CHAR"], c["CLMR_SUM"], c["kSame"]) == (ord("E"), ord("E") + 1, 1)
    assert "kFromMacro" not in c  # a build macro has no value in the header


@pytest.mark.parametrize("name", ["kRenamed", "kClash", "kFromMacro"])
def test_a_missing_or_ambiguous_name_fails_loudly_naming_it(tmp_path, name):
    (tmp_path / "x.h").write_text(HEADER, encoding="utf-8")
    c = H.firmware_constants("x.h", root=tmp_path)
    with pytest.raises(H.FirmwareHeaderError, match=rf"{name} .*x\.h"):
        c[name]  # noqa: B018


def test_the_twins_constants_are_the_headers():
    assert H.MCU_TX_RING_BYTES == _literal("uart.h", "kRingBytes") - 1  # one slot stays free
    assert (F_CPU_HZ, HOST_BAUD, WireParams().relay_baud) == (
        _literal("hal.h", "kCpuHz"), _literal("hal.h", "kHostBaud"), _literal("hal.h", "kRelayBaud"))
    fw = FirmwareParams()
    assert (fw.fw_major, fw.fw_minor, fw.fw_patch) == tuple(
        _literal("fw_config.h", f"kVersion{p}") for p in ("Major", "Minor", "Patch"))
    assert round(fw.low_battery_v * 1000) == _literal("fw_config.h", "kLowBatteryMv")
    assert round(fw.undervoltage_v * 1000) == _literal("fw_config.h", "kUndervoltageMv")
    assert BATTERY_FILTER_SAMPLES == 2 ** _literal("fw_config.h", "kBatteryFilterShift")
    step = (_literal("pins.h", "CLMR_ADC_REF_MV") * _literal("pins.h", "CLMR_BATTERY_DIVIDER_X10")
            / (_literal("pins.h", "CLMR_ADC_COUNTS") * 10))
    assert BatteryParams().sense_lsb_mv == pytest.approx(step, rel=1e-12)


def test_one_duty_full_scale_from_the_protocol_to_the_firmware():
    assert "kDutyFull = clmr::proto::DUTY_FULL_SCALE" in _text("duty.h")  # no second literal
    assert H.FIRMWARE_DUTY_FULL == DUTY_FULL == DUTY_FULL_SCALE


def test_the_help_texts_name_the_ring_the_firmware_has():
    docs = [f.metadata for f in WireParams.__dataclass_fields__.values()]
    text = " ".join(str(m) for m in docs)
    assert f"{H.MCU_TX_RING_BYTES}-byte" in text and "127-byte" not in text
