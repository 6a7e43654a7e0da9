"""CRC-16/CCITT-FALSE: the frame check of the wire protocol.

Parameters (Rocksoft model): width 16, poly 0x1021, init 0xFFFF, refin false, refout false,
xorout 0x0000, check ("123456789") 0x29B1. The standard library's ``binascii.crc_hqx`` is
exactly this CRC when started at 0xFFFF and runs in C, so it is the one used at run time;
:func:`crc16_reference` is the bitwise definition the tests compare it with.
"""

from __future__ import annotations

import binascii

CRC_POLY = 0x1021
CRC_INIT = 0xFFFF
CRC_XOROUT = 0x0000
CRC_CHECK = 0x29B1  # CRC of b"123456789"


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, CRC_INIT)


def crc16_reference(data: bytes) -> int:
    """Bit-by-bit CRC-16/CCITT-FALSE (slow; the definition the fast one is tested against)."""
    crc = CRC_INIT
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc ^ CRC_XOROUT
