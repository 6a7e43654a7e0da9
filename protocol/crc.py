"""CRC-16/CCITT-FALSE and the check trailer of the wire protocol.

CRC parameters (Rocksoft model): width 16, poly 0x1021, init 0xFFFF, refin false, refout false,
xorout 0x0000, check ("123456789") 0x29B1. The standard library's ``binascii.crc_hqx`` is
exactly this CRC when started at 0xFFFF and runs in C, so it is the one used at run time;
:func:`crc16_reference` is the bitwise definition the tests compare it with.

The CRC is computed over the COBS-encoded bytes of a frame and sent as a 3-byte trailer whose
bytes all have their two top bits set (6 CRC bits each, the last two bits zero): the trailer can
never contain the 0x00 delimiter, and each CRC bit maps to exactly one bit on the wire.
"""

from __future__ import annotations

import binascii

CRC_POLY = 0x1021
CRC_INIT = 0xFFFF
CRC_XOROUT = 0x0000
CRC_CHECK = 0x29B1  # CRC of b"123456789"
TRAILER_BYTES = 3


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


def crc16_table() -> list[int]:
    """The byte-wise lookup table of this CRC (MSB first): entry i = the register after shifting the
    byte i through the polynomial, so that ``crc' = (crc << 8) ^ table[(crc >> 8) ^ byte]``."""
    out = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        out.append(crc)
    return out


def trailer(crc: int) -> bytes:
    """The 3 trailer bytes of a 16-bit CRC: 0b11xxxxxx with bits 15..10, 9..4, then 3..0 and 00."""
    return bytes((0xC0 | (crc >> 10), 0xC0 | ((crc >> 4) & 0x3F), 0xC0 | ((crc & 0x0F) << 2)))


def trailer_crc(t: bytes) -> int:
    """The CRC carried by trailer bytes ``t``, or -1 if they are not a well-formed trailer."""
    a, b, c = t
    if (a & b & c) < 0xC0 or c & 0x03:
        return -1
    return ((a & 0x3F) << 10) | ((b & 0x3F) << 4) | ((c >> 2) & 0x0F)
