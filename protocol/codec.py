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
    BY_CLASS,
    HEADER_BYTES,
    MAX_FRAME_BYTES,
    MESSAGES,
    PROTOCOL_VERSION,
    WIRE_TYPES,
    Hello,
    MessageSpec,
)
from .recovery import CANDIDATES, GUARD_FLIPS, HISTORY_BYTES, guard_length  # noqa: F401 - the codec's API

HELLO_TYPE = BY_CLASS[Hello].type_id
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
        for f, v in zip(spec.fields, values):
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
    framing_errors: int = 0  # bad COBS, over-long run, too short, or bytes rejected before a recovered frame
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
    type, length and field ranges are checked, in that order; a failure drops that frame and counts
    it in :attr:`stats`. A rejected frame may end with an intact one whose delimiter was lost (garbage
    or a truncated frame before it): the shortest valid suffix of a type's length that
    :func:`guard_length` allows is recovered, and the rejected bytes before it count as one
    framing error. An over-long run without 0x00 is one framing error; its last bytes are kept so
    that a frame at its end is recovered too.
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self.peer_version: int | None = None  # header version of the last frame with a bad version
        self.reset()

    def reset(self) -> None:
        """Forget buffered bytes and sequence state (keeps the counters)."""
        self._buf = b""  # the unfinished frame (of an over-long one, its last _MAX_PART bytes)
        self._hist = b""  # stream bytes before _buf (their last HISTORY_BYTES are what counts)
        self._long = False  # _buf is the end of an over-long run, already counted
        self._last_seq: int | None = None
        self._why = ""  # counter of the last rejection by _frame
        self._scan = (0, 0)
        self._peer = 0  # its header version when that counter is version_mismatch

    def feed(self, data: bytes) -> list:
        out: list = []
        try:
            joined = self._buf + data  # bytes + any bytes-like object -> bytes
        except TypeError:
            return out  # not bytes-like: nothing to decode
        parts = joined.split(b"\x00")
        tail = parts.pop()
        if parts:
            frame = self._frame
            append = out.append
            self._scan = (0, 0)  # (index, offset in joined) of a part, for _rejected
            first = 0
            if self._long:  # the end of an over-long run (already counted): only its last frame
                msg = self._rejected(parts, parts[0], joined)
                if msg is not None:
                    append(msg)
                first = 1
            for part in parts[1:] if first else parts:
                if part:
                    msg = frame(part)
                    if msg is None:
                        msg = self._rejected(parts, part, joined)
                    if msg is not None:
                        append(msg)
            head = joined[:len(joined) - len(tail)] if tail else joined
            if len(head) >= HISTORY_BYTES:
                self._hist = head
            else:  # keeps at least HISTORY_BYTES, trimmed now and then (cheaper than each time)
                hist = self._hist + head
                self._hist = hist if len(hist) < 4 * HISTORY_BYTES else hist[-HISTORY_BYTES:]
        if len(tail) > _MAX_PART:
            if not self._long:
                self.stats.framing_errors += 1
                self._long = True
            tail = tail[-_MAX_PART:]
        self._buf = tail
        return out

    def _rejected(self, parts: list, part: bytes, joined: bytes) -> Any:
        """Count the rejected frame ``part`` (one of ``parts``, ``joined`` split at 0x00), or recover
        the frame at its end."""
        st = self.stats
        n = len(part)
        why = None
        if self._long:
            self._long = False  # the over-long run was counted when it became one
        elif n > _MAX_PART:
            st.framing_errors += 1
        else:
            why, peer = self._why, self._peer
        guard = -1
        for length, t in CANDIDATES:
            if length >= n:
                break
            k = n - length
            if part[k + 1] != PROTOCOL_VERSION or part[k + 2] != t:
                continue
            if guard < 0:
                end = self._offset(parts, part) + n  # where its delimiter is in joined
                ctx = joined[end - HISTORY_BYTES:end] if end >= HISTORY_BYTES else \
                    (self._hist[-HISTORY_BYTES:] + joined[:end])[-HISTORY_BYTES:]
                guard = guard_length(ctx)
            if length < guard:
                continue
            msg = self._frame(part[k:])
            if msg is not None:
                if why is not None:
                    st.framing_errors += 1  # the rejected bytes before the recovered frame
                return msg
        if why is not None:
            setattr(st, why, getattr(st, why) + 1)
            if why == "version_mismatch":
                self.peer_version = peer
        return None

    def _offset(self, parts: list, part: bytes) -> int:
        """Where ``part`` (found by identity: at least 13 bytes, so no cached object) starts in the
        joined bytes; continues the last scan, so the scans of one feed are linear in all."""
        j, pos = self._scan  # feed() starts each scan at (0, 0); the parts come in order
        while parts[j] is not part:
            pos += len(parts[j]) + 1
            j += 1
        self._scan = (j, pos)
        return pos

    def _frame(self, enc: bytes) -> Any:
        """One frame (the bytes between two delimiters) -> its message, or None with the counter to
        increment in ``_why`` (the caller counts it, unless a frame at its end is recovered)."""
        n = len(enc)
        if n < _MIN_PART or n > _MAX_PART:
            self._why = "framing_errors"
            return None
        a, b, c = enc[-3:]  # the trailer (protocol.crc.trailer_crc, inlined)
        body = enc[:-3]
        if ((a & b & c) < 0xC0 or c & 0x03
                or _crc_hqx(body, 0xFFFF) != ((a & 0x3F) << 10) | ((b & 0x3F) << 4) | ((c >> 2) & 0x0F)):
            self._why = "crc_errors"
            return None
        try:
            raw = cobs.decode_raw(body)
        except cobs.DECODE_ERRORS:
            self._why = "framing_errors"
            return None
        if len(raw) < HEADER_BYTES:
            self._why = "framing_errors"
            return None
        version, type_id, seq = _unpack_header(raw)
        if version != PROTOCOL_VERSION:
            if type_id != HELLO_TYPE:
                self._why, self._peer = "version_mismatch", version
                return None
            self.stats.version_mismatch += 1  # a Hello of another version is still delivered
            self.peer_version = version
        layout = _LAYOUT.get(type_id)
        if layout is None:
            self._why = "unknown_type"
            return None
        make, size, unpack, checks = layout
        if len(raw) - HEADER_BYTES != size:
            self._why = "bad_length"
            return None
        values = unpack(raw, HEADER_BYTES)
        for i, lo, hi in checks:
            if not lo <= values[i] <= hi:
                self._why = "bad_value"
                return None
        st = self.stats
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
