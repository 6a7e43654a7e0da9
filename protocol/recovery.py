"""The frame-recovery guard of the decoders (PROTOCOL.md section 2), written once.

A rejected frame may end with an intact one whose delimiter was lost; the decoders recover the
shortest valid suffix of a type's length that :func:`guard_length` allows. The Python decoder
(:mod:`protocol.codec`) imports this module; ``python -m protocol.gen`` inlines its code from the
marker below into the ESP32's MicroPython module, where ``crc16``, ``trailer_crc``, ``_CRC_TABLE``,
``PROTOCOL_VERSION``, ``CANDIDATES`` and ``GUARD_FLIPS`` are that module's own. So that part is
MicroPython's Python: no annotations, f-strings or ranges of ``bytes.count``. (The firmware's C++
decoder has the same rule, rendered by ``protocol.gen_cpp``.)
"""

from .crc import crc16, crc16_table, trailer_crc
from .messages import MAX_FRAME_BYTES, MESSAGES, PROTOCOL_VERSION

# Every type has one length on the wire, so the frame that may end at a delimiter is one of these
# suffixes, shortest first.
CANDIDATES = tuple(sorted((s.wire_bytes - 1, t) for t, s in MESSAGES.items()))  # (bytes before 0x00, type)
HISTORY_BYTES = MAX_FRAME_BYTES - 1  # stream bytes before a delimiter the guard looks at (0x00 included)
GUARD_FLIPS = 3  # corruptions of up to this many bits never make the suffix search accept a frame
_CRC_TABLE = tuple(crc16_table())
__all__ = ["CANDIDATES", "GUARD_FLIPS", "HISTORY_BYTES", "crc16", "guard_length", "trailer_crc"]

# --- MicroPython: protocol.gen inlines the module from here on ---


def _popcount_table():
    return bytes(bin(i).count("1") for i in range(256))


_POPCOUNT = _popcount_table()


def _one_flip_syndrome(syn, body_bytes):
    """Whether a CRC mismatch syn is that of at most one flipped bit in a frame whose COBS part
    has body_bytes bytes (a trailer bit flips one CRC bit; a body bit a table entry shifted on)."""
    if syn & (syn - 1) == 0:
        return True
    table = _CRC_TABLE
    for bit in range(8):
        v = table[1 << bit]
        for _ in range(body_bytes):
            if v == syn:
                return True
            v = ((v << 8) & 0xFFFF) ^ table[v >> 8]
    return False


def _crc_within(q, spare):
    """Whether frame bytes q may have a valid CRC once at most spare (0 to 2) bits are flipped. The
    CRC polynomial has the factor x + 1, so the CRC mismatch has the parity of the number of flipped
    bits: an odd one needs one flip (checked), an even one none or two (assumed possible)."""
    tc = trailer_crc(bytes(q[-3:]))
    if tc < 0:
        return spare > 0  # one more flip might mend the trailer: assume it does
    syn = crc16(bytes(q[:-3])) ^ tc
    if syn == 0 or spare == 0:
        return syn == 0
    if (_POPCOUNT[syn >> 8] ^ _POPCOUNT[syn & 0xFF]) & 1:
        return _one_flip_syndrome(syn, len(q) - 3)
    return spare > 1


def _could_be_corrupted(region, type_id, spare):
    """Whether region may become a frame with a valid CRC once its version and type bytes are those
    of type_id, its one 0x00 (if any, then spare is 0) one flipped bit, and at most spare (0 to 2)
    more bits are flipped."""
    q = bytearray(region)
    q[1] = PROTOCOL_VERSION
    q[2] = type_id
    for z in range(len(q)):
        if q[z] == 0:
            for bit in range(8):
                q[z] = 1 << bit
                if _crc_within(q, 0):
                    return True
            return False
    return _crc_within(q, spare)


def _zeros(b, s, e):
    n = 0
    for i in range(s, e):
        if b[i] == 0:
            n += 1
    return n


def guard_length(ctx):
    """Candidates shorter than this must not be recovered at the delimiter after ctx.

    ctx holds the stream bytes before the delimiter (up to HISTORY_BYTES, delimiters included).
    For every type T it asks whether a frame of T ending here (or one byte earlier, its own 0x00
    flipped into the last byte) could have been corrupted into these bytes by GUARD_FLIPS bit flips
    or fewer; a shorter suffix shares that frame's trailer and must not be trusted then. The flips
    needed are those from its version and type bytes to PROTOCOL_VERSION and T, one per 0x00 inside
    it (a frame has none), one byte earlier the bits of the last byte, and whatever its CRC still
    needs: with up to two flips left (none if a 0x00 is inside) the CRC decides, exactly but for an
    even mismatch with two left; otherwise the guard assumes the worst.
    """
    m = len(ctx)
    last = _POPCOUNT[ctx[-1]] if m else 0
    g = 0
    for n_t, t in CANDIDATES:
        for end, cost0, blocks in ((m, 0, n_t), (m - 1, last, n_t + 1)):
            s = end - n_t
            if s < 0 or blocks <= g:
                continue
            a = ctx[s + 1]
            b = ctx[s + 2]
            cost = cost0 + _POPCOUNT[a ^ PROTOCOL_VERSION] + _POPCOUNT[b ^ t]
            if cost > GUARD_FLIPS:
                continue
            zeros = _zeros(ctx, s, end) - (a == 0) - (b == 0)
            spare = GUARD_FLIPS - cost - zeros
            if spare < 0:
                continue
            if zeros > 1 or spare > 2 or (zeros and spare) or _could_be_corrupted(ctx[s:end], t, spare):
                g = blocks
    return g
