"""Python codec: ``encode(message) -> bytes`` and the streaming :class:`Decoder`.

Frame on the wire = COBS(header | payload) | trailer | 0x00, with header = version u8, type u8,
seq u16 LE, and trailer = CRC-16/CCITT-FALSE of the COBS bytes in three zero-free bytes
(see PROTOCOL.md).
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass, fields
from typing import Any

from . import cobs
from .crc import TRAILER_BYTES, crc16, trailer
from .messages import (
    HEADER_BYTES,
    MAX_FRAME_BYTES,
    MESSAGES,
    PROTOCOL_VERSION,
    WIRE_TYPES,
    Hello,
    MessageSpec,
)

HELLO_TYPE = Hello.TYPE_ID
_MAX_PART = MAX_FRAME_BYTES - 1  # COBS bytes + trailer, before the delimiter
_MIN_PART = 1 + HEADER_BYTES + TRAILER_BYTES
_HEADER = struct.Struct("<BBH")


class EncodeError(ValueError):
    """A message cannot be encoded: a field is of the wrong type or out of its range."""


class IncompatiblePeer(RuntimeError):
    """The peer's Hello announces a protocol version this codec does not speak."""


def _check_field(spec: MessageSpec, f: Any, value: Any) -> None:
    """Raise EncodeError naming the field if ``value`` does not fit its wire type and range."""
    _, _, _, tlo, thi = WIRE_TYPES[f.kind]
    lo = tlo if f.lo is None else f.lo
    hi = thi if f.hi is None else f.hi
    where = f"{spec.name}.{f.name}"
    if f.is_float:
        if not isinstance(value, (int, float)):
            raise EncodeError(f"{where}: expected a number, got {value!r}")
        if math.isfinite(value) and abs(value) > 3.4028234663852886e38:
            raise EncodeError(f"{where} = {value!r} does not fit a 32-bit float")
        if (f.lo is not None or f.hi is not None) and not lo <= value <= hi:
            raise EncodeError(f"{where} = {value!r} is out of range [{lo}, {hi}]")
        return
    if not isinstance(value, int):
        raise EncodeError(f"{where}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise EncodeError(f"{where} = {value!r} is out of range [{lo}, {hi}] ({f.kind})")


def _range_checks(spec: MessageSpec) -> tuple[tuple[int, float, float], ...]:
    """(field index, lo, hi) of the fields with a declared range; a missing end is the type's limit."""
    out = []
    for i, f in enumerate(spec.fields):
        if f.lo is not None or f.hi is not None:
            _, _, _, tlo, thi = WIRE_TYPES[f.kind]
            out.append((i, tlo if f.lo is None else f.lo, thi if f.hi is None else f.hi))
    return tuple(out)


# class -> (spec, struct, field names, range checks): the encoder's hot path
_PACK = {s.cls: (s, struct.Struct(s.fmt), tuple(f.name for f in s.fields), _range_checks(s))
         for s in MESSAGES.values()}


def encode_payload(msg: Any) -> bytes:
    """The payload bytes of ``msg`` (fields checked against their wire type and range)."""
    entry = _PACK.get(type(msg))
    if entry is None:
        raise EncodeError(f"not a protocol message: {type(msg).__name__}")
    spec, packer, names, checks = entry
    values = [getattr(msg, n) for n in names]
    try:
        for i, lo, hi in checks:
            if not lo <= values[i] <= hi:
                raise ValueError
        return packer.pack(*values)  # struct checks the integer widths and the float range itself
    except (ValueError, TypeError, OverflowError, struct.error):
        for f, v in zip(spec.fields, values, strict=True):
            _check_field(spec, f, v)
        raise EncodeError(f"{spec.name}: cannot encode {values!r}") from None


def encode(msg: Any, version: int = PROTOCOL_VERSION) -> bytes:
    """The whole frame of ``msg`` on the wire, 0x00 delimiter included (raises EncodeError)."""
    payload = encode_payload(msg)
    seq = msg.seq
    if not isinstance(seq, int) or not 0 <= seq <= 0xFFFF:
        raise EncodeError(f"{type(msg).__name__}.seq = {seq!r} is not a u16")
    enc = cobs.encode(_HEADER.pack(version, msg.TYPE_ID, seq) + payload)
    return enc + trailer(crc16(enc)) + b"\x00"


class Encoder:
    """Stamps each message with this sender's next sequence number (wrapping at 2^16), then encodes."""

    def __init__(self, first_seq: int = 0) -> None:
        self.next_seq = first_seq & 0xFFFF

    def encode(self, msg: Any) -> bytes:
        """Frame ``msg`` with the next seq (the seq advances only when encoding succeeds)."""
        frame = encode(_with_seq(msg, self.next_seq))
        self.next_seq = (self.next_seq + 1) & 0xFFFF
        return frame


def _with_seq(msg: Any, seq: int) -> Any:
    if msg.seq == seq:
        return msg
    values = {f.name: getattr(msg, f.name) for f in fields(msg)}
    values["seq"] = seq
    return type(msg)(**values)


@dataclass
class DecoderStats:
    """Counters of a :class:`Decoder` (the C++ decoder keeps the same ones)."""

    frames: int = 0  # valid messages delivered
    crc_errors: int = 0  # CRC mismatch or malformed CRC trailer
    framing_errors: int = 0  # bad COBS, frame longer than MAX_FRAME_BYTES, or too short for header+CRC
    unknown_type: int = 0  # type id not in the table
    bad_length: int = 0  # payload length differs from the type's layout
    version_mismatch: int = 0  # header version differs (a Hello is still delivered)
    bad_value: int = 0  # a field outside its declared range (e.g. a duty beyond +-10000)
    seq_gaps: int = 0  # delivered frames whose seq is not the previous one + 1 (mod 2^16)
    seq_lost: int = 0  # sequence numbers skipped by forward gaps (jumps of 1..32767)

    def rejected(self) -> int:
        """Frames dropped for any reason."""
        return (self.crc_errors + self.framing_errors + self.unknown_type + self.bad_length
                + self.bad_value + self.version_mismatch)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _maker(spec: MessageSpec) -> Any:
    """``make(seq, values) -> message`` for decoded, already checked values: fills the instance dict
    directly, skipping the frozen dataclass __init__ (3x faster); generated like dataclasses' own."""
    targets = "".join(f"d[{f.name!r}], " for f in spec.fields)
    src = (f"def make(seq, values, _new=object.__new__, _cls=_cls):\n"
           f"    m = _new(_cls)\n    d = m.__dict__\n    d['seq'] = seq\n"
           f"    ({targets}) = values\n    return m\n")
    namespace: dict[str, Any] = {"_cls": spec.cls}
    exec(src, namespace)  # source built from the message table only
    return namespace["make"]


# type id -> (message maker, payload size, unpacker, range checks): the hot path reads this only
_LAYOUT = {t: (_maker(s), s.size, struct.Struct(s.fmt).unpack_from, _range_checks(s))
           for t, s in MESSAGES.items()}
_unpack_header = _HEADER.unpack_from
_crc_hqx = binascii.crc_hqx  # = protocol.crc.crc16 with init 0xFFFF, bound for the hot path


class Decoder:
    """Streaming decoder: ``feed(bytes)`` returns the complete valid messages, in order; never raises.

    Bytes are split at 0x00; each frame's CRC is checked, then it is COBS-decoded and its version,
    type, length and field ranges are checked, in that order; a failure drops that frame only and
    counts it in :attr:`stats`. An over-long run without 0x00 is dropped as one framing error.
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = b""
        self._discarding = False
        self._last_seq: int | None = None
        self.peer_version: int | None = None  # header version of the last frame with a bad version

    def reset(self) -> None:
        """Forget buffered bytes and sequence state (keeps the counters)."""
        self._buf = b""
        self._discarding = False
        self._last_seq = None

    def feed(self, data: bytes) -> list:
        out: list = []
        try:
            parts = (self._buf + data).split(b"\x00")  # bytes + any bytes-like object -> bytes
        except TypeError:
            return out  # not bytes-like: nothing to decode
        tail = parts.pop()
        st = self.stats
        append = out.append
        for part in parts:
            if self._discarding:
                self._discarding = False
            elif part:
                msg = self._frame(part, st)
                if msg is not None:
                    append(msg)
        if len(tail) > _MAX_PART:
            if not self._discarding:
                st.framing_errors += 1
                self._discarding = True
            tail = b""
        self._buf = tail
        return out

    def _frame(self, enc: bytes, st: DecoderStats) -> Any:
        """One frame (the bytes between two delimiters) -> its message, or None (counted)."""
        n = len(enc)
        if n < _MIN_PART or n > _MAX_PART:
            st.framing_errors += 1
            return None
        a, b, c = enc[-3:]  # the trailer (protocol.crc.trailer_crc, inlined)
        body = enc[:-3]
        if ((a & b & c) < 0xC0 or c & 0x03
                or _crc_hqx(body, 0xFFFF) != ((a & 0x3F) << 10) | ((b & 0x3F) << 4) | ((c >> 2) & 0x0F)):
            st.crc_errors += 1
            return None
        try:
            raw = cobs.decode_raw(body)
        except cobs.DECODE_ERRORS:
            st.framing_errors += 1
            return None
        if len(raw) < HEADER_BYTES:
            st.framing_errors += 1
            return None
        version, type_id, seq = _unpack_header(raw)
        if version != PROTOCOL_VERSION:
            st.version_mismatch += 1
            self.peer_version = version
            if type_id != HELLO_TYPE:
                return None
        layout = _LAYOUT.get(type_id)
        if layout is None:
            st.unknown_type += 1
            return None
        make, size, unpack, checks = layout
        if len(raw) - HEADER_BYTES != size:
            st.bad_length += 1
            return None
        values = unpack(raw, HEADER_BYTES)
        for i, lo, hi in checks:
            if not lo <= values[i] <= hi:
                st.bad_value += 1
                return None
        last = self._last_seq
        if last is not None and type_id != HELLO_TYPE:
            gap = (seq - last - 1) & 0xFFFF
            if gap:
                st.seq_gaps += 1
                if gap < 0x8000:
                    st.seq_lost += gap
        self._last_seq = seq
        st.frames += 1
        return make(seq, values)


def decode_frame(frame: bytes) -> Any:
    """Decode exactly one frame (delimiter optional); raises ValueError naming the reason."""
    dec = Decoder()
    msgs = dec.feed(bytes(frame).rstrip(b"\x00") + b"\x00")
    if len(msgs) == 1:
        return msgs[0]
    bad = {k: v for k, v in dec.stats.as_dict().items() if v and k not in ("frames",)}
    raise ValueError(f"not one valid frame: {bad or 'no frame'}")


def check_hello(peer: Hello) -> None:
    """Refuse an incompatible peer: raises :class:`IncompatiblePeer` with a clear message."""
    if peer.protocol_version != PROTOCOL_VERSION:
        raise IncompatiblePeer(
            f"peer speaks wire protocol v{peer.protocol_version} (firmware "
            f"{peer.fw_major}.{peer.fw_minor}.{peer.fw_patch}, build {peer.build_id:08x}); "
            f"this host speaks v{PROTOCOL_VERSION}: update the firmware or the host software")
