"""Hypothesis properties of the Python codec: round trips, any byte stream is safe, 1-3 bit
corruptions are rejected, recovery after garbage, truncated and concatenated frames."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_testlib import same_message

import protocol
from protocol.messages import MESSAGES, WIRE_TYPES

pytestmark = pytest.mark.timeout(120)
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def field_strategy(f):
    if f.is_float:
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    _, _, _, lo, hi = WIRE_TYPES[f.kind]
    lo = int(lo if f.lo is None else f.lo)
    hi = int(hi if f.hi is None else f.hi)
    return st.integers(lo, hi)


def message_strategy(spec):
    return st.builds(spec.cls, seq=st.integers(0, 0xFFFF),
                     **{f.name: field_strategy(f) for f in spec.fields})


MESSAGE = st.one_of([message_strategy(s) for s in MESSAGES.values()])


@pytest.mark.parametrize("spec", list(MESSAGES.values()), ids=lambda s: s.name)
def test_every_type_round_trips(spec):
    @SETTINGS
    @given(message_strategy(spec))
    def check(msg):
        frame = protocol.encode(msg)
        assert len(frame) == spec.wire_bytes <= protocol.MAX_FRAME_BYTES
        (back,) = protocol.Decoder().feed(frame)
        assert same_message(back, msg)

    check()


@SETTINGS
@given(st.lists(st.binary(max_size=200), max_size=8))
def test_any_byte_stream_is_safe(chunks):
    dec = protocol.Decoder()
    for chunk in chunks:
        out = dec.feed(chunk)
        assert isinstance(out, list)
        for m in out:  # whatever is accepted is a well-formed message within its ranges
            protocol.encode(m)
    s = dec.stats
    assert s.frames >= 0 and s.rejected() >= 0


@SETTINGS
@given(MESSAGE, st.sets(st.integers(0, 10_000), min_size=1, max_size=3))
def test_every_1_to_3_bit_corruption_is_rejected(msg, positions):
    frame = bytearray(protocol.encode(msg))
    bits = {p % (len(frame) * 8) for p in positions}
    for b in bits:
        frame[b >> 3] ^= 1 << (b & 7)
    dec = protocol.Decoder()
    assert dec.feed(bytes(frame) + b"\x00") == []
    assert dec.stats.rejected() >= 1


@SETTINGS
@given(st.binary(max_size=300), MESSAGE)
def test_a_frame_after_garbage_and_a_delimiter_is_recovered(garbage, msg):
    dec = protocol.Decoder()
    got = dec.feed(garbage + b"\x00" + protocol.encode(msg))
    assert len(got) >= 1 and same_message(got[-1], msg)


@SETTINGS
@given(st.binary(min_size=1, max_size=300), MESSAGE, MESSAGE)
def test_after_garbage_without_delimiter_at_most_one_frame_is_lost(garbage, first, second):
    dec = protocol.Decoder()
    got = dec.feed(garbage + protocol.encode(first) + protocol.encode(second))
    assert len(got) >= 1 and same_message(got[-1], second)


@SETTINGS
@given(st.lists(MESSAGE, min_size=1, max_size=10), st.data())
def test_truncated_and_concatenated_frames(msgs, data):
    frames = [protocol.encode(m) for m in msgs]
    cut = data.draw(st.integers(0, len(msgs) - 1))
    keep = data.draw(st.integers(0, len(frames[cut]) - 2))
    frames[cut] = frames[cut][:keep] + b"\x00"  # truncated, then the delimiter
    dec = protocol.Decoder()
    stream = b"".join(frames)
    split = data.draw(st.integers(0, len(stream)))
    got = dec.feed(stream[:split]) + dec.feed(stream[split:])
    want = [m for i, m in enumerate(msgs) if i != cut]
    assert len(got) == len(want) and all(same_message(a, b) for a, b in zip(got, want, strict=True))
    assert dec.stats.frames == len(want)
    assert dec.stats.rejected() == (1 if keep else 0)


@SETTINGS
@given(st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=30))
def test_sequence_counters(seqs):
    dec = protocol.Decoder()
    dec.feed(b"".join(protocol.encode(protocol.Ping(seq=s)) for s in seqs))
    steps = [(b - a - 1) & 0xFFFF for a, b in zip(seqs[:-1], seqs[1:], strict=True)]
    assert dec.stats.seq_gaps == sum(1 for d in steps if d)
    assert dec.stats.seq_lost == sum(d for d in steps if 0 < d < 0x8000)


@SETTINGS
@given(MESSAGE)
def test_encoder_seq_advances_and_wraps(msg):
    enc = protocol.Encoder(first_seq=0xFFFE)
    dec = protocol.Decoder()
    got = dec.feed(enc.encode(msg) + enc.encode(msg) + enc.encode(msg))
    assert [m.seq for m in got] == [0xFFFE, 0xFFFF, 0]
    assert dec.stats.seq_gaps == 0
