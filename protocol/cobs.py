"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999): the framing of the wire protocol.

``encode`` turns any bytes into bytes without 0x00 (one byte of overhead per started 254 bytes),
so 0x00 can delimit frames and a receiver resynchronises at the next 0x00 after any garbage.
``decode`` is strict: a code byte that points past the end, or a 0x00 inside, is an error.

When the PyPI package ``cobs`` is installed with its C extension it does the work (about 50x
faster; see bench/protocol.py); otherwise the pure-Python ``encode_py``/``decode_py`` below do.
Both give the same bytes and reject the same inputs (tests/protocol/test_codec.py).
"""

from __future__ import annotations


class CobsError(ValueError):
    """The bytes are not a valid COBS encoding."""


def encode_py(raw: bytes) -> bytes:
    """COBS-encode ``raw`` (the result holds no 0x00; the delimiter is not appended)."""
    out = bytearray()
    chunks = bytes(raw).split(b"\x00")
    last = len(chunks) - 1
    for k, chunk in enumerate(chunks):
        # a zero-free run of 254 bytes or more is cut into 254-byte blocks (code 0xFF, no zero implied)
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
            if k == last and not chunk:
                return bytes(out)  # data ends with a full block: no final code byte
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def decode_py(enc: bytes) -> bytes:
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


def _load_extension():
    """The C functions of the PyPI ``cobs`` package, if installed and in agreement with ours."""
    try:
        from cobs import cobs as ext
    except ImportError:
        return None
    if not getattr(ext.encode, "__module__", "").endswith("_cobs_ext"):
        return None  # the package's own pure-Python fallback: no faster than ours
    probes = (b"", b"\x00", b"\x11\x00\x22", bytes(range(60)), b"\x00" * 7, bytes(range(1, 255)) * 2)
    if any(ext.encode(p) != encode_py(p) or ext.decode(encode_py(p)) != p for p in probes):
        return None
    return ext


_EXT = _load_extension()
ACCELERATED = _EXT is not None

if _EXT is not None:
    _ext_encode, _ext_decode, _ExtError = _EXT.encode, _EXT.decode, _EXT.DecodeError

    def encode(raw: bytes) -> bytes:
        """COBS-encode ``raw`` (C extension)."""
        return _ext_encode(raw)

    def decode(enc: bytes) -> bytes:
        """Decode one COBS block (C extension); raises :class:`CobsError` if malformed."""
        if not enc:
            raise CobsError("empty frame")
        try:
            return _ext_decode(enc)
        except _ExtError as exc:
            raise CobsError(str(exc)) from None
    decode_raw = _ext_decode  # the Decoder's hot path: may raise any of DECODE_ERRORS
    DECODE_ERRORS: tuple = (CobsError, _ExtError)
else:
    encode = encode_py
    decode = decode_py
    decode_raw = decode_py
    DECODE_ERRORS = (CobsError,)
