"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): the framing of the wire protocol.

``encode`` turns any bytes into bytes without 0x00 (one byte of overhead per started 254 bytes),
so 0x00 can delimit frames and a receiver resynchronises at the next 0x00 after any garbage.
``decode`` is strict: a code byte that points past the end, or a 0x00 inside, is an error.
"""

from __future__ import annotations


class CobsError(ValueError):
    """The bytes are not a valid COBS encoding."""


def encode(raw: bytes) -> bytes:
    """COBS-encode ``raw`` (the result holds no 0x00; the delimiter is not appended)."""
    out = bytearray()
    for chunk in bytes(raw).split(b"\x00"):
        # a zero-free run longer than 254 bytes is cut into 254-byte blocks (code 0xFF, no zero implied)
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def decode(enc: bytes) -> bytes:
    """Decode one COBS block (without its delimiter); raises :class:`CobsError` if malformed."""
    n = len(enc)
    if n == 0:
        raise CobsError("empty frame")
    out = bytearray()
    i = 0
    while True:
        code = enc[i]
        if code == 0:
            raise CobsError(f"zero byte at {i}")
        end = i + code
        if end > n:
            raise CobsError(f"code {code} at {i} runs past the end ({n} bytes)")
        block = enc[i + 1:end]
        if 0 in block:
            raise CobsError("zero byte inside a block")
        out += block
        if end == n:
            return bytes(out)
        if code != 0xFF:
            out.append(0)
        i = end
