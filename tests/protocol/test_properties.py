"""Hypothesis properties of the Python codec: round trips, any byte stream is safe, 1-3 bit
corruptions are rejected (alone, between frames, and where a valid frame hides at their end),
recovery after garbage and truncated frames, concatenated frames."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_testlib import (
    delivered_in_order,
    embedded_frame,
    noisy_stream,
    recovered_share,
    same_message,
)

import protocol
from protocol.codec import CANDIDATES, GUARD_FLIPS, guard_length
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
    got = []
    for chunk in chunks:
        out = dec.feed(chunk)
        assert isinstance(out, list)
        got += out
    stream = b"".join(chunks)
    for m in got:  # whatever is accepted is a well-formed message within its ranges, sent as such
        assert protocol.encode(m)[:-1] in stream
    s = dec.stats
    assert s.frames == len(got)
    # every complete non-empty frame is counted once (an over-long one, or one that was partly
    # recovered, may count twice: the framing error and the recovered frame)
    complete = [p for p in stream.split(b"\x00")[:-1] if p]
    assert s.frames + s.rejected() >= len(complete)
    assert s.rejected() <= 2 * len(complete) + 1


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
@given(MESSAGE, MESSAGE, MESSAGE, st.sets(st.integers(0, 10_000), min_size=1, max_size=3))
def test_a_corrupted_frame_between_two_frames_is_never_accepted(before, msg, after, positions):
    """1-3 flipped bits (the delimiter included): nothing but the intact neighbours comes out, whatever
    the suffix search finds at the end of the corrupted frame or of the one it merged with."""
    frame = bytearray(protocol.encode(msg))
    for b in {p % (len(frame) * 8) for p in positions}:
        frame[b >> 3] ^= 1 << (b & 7)
    got = protocol.Decoder().feed(protocol.encode(before) + bytes(frame) + protocol.encode(after))
    assert delivered_in_order(got, [before, after])
    assert same_message(got[0], before)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(1, 4))
def test_noisy_stream_gives_only_intact_frames_in_order(seed, chunk):
    """Garbage, truncated and corrupted frames before 40 % of the intact ones: every message that
    comes out was sent intact, in order; every intact frame with nothing before it comes out."""
    stream, sent, before = noisy_stream(random.Random(seed), 40)
    dec = protocol.Decoder()
    got = []
    for i in range(0, len(stream), chunk * 17):
        got += dec.feed(stream[i:i + chunk * 17])
    assert delivered_in_order(got, sent)
    keys = {(m.TYPE_ID, m.seq) for m in got}
    assert all((m.TYPE_ID, m.seq) in keys for m, k in zip(sent, before, strict=True) if not k)


def test_at_least_99_percent_of_frames_after_garbage_or_truncation_are_recovered():
    """The figure of PROTOCOL.md section 2 (bench/protocol.py prints it too): 40 % of 12000 intact
    frames follow garbage or a truncated frame, 10 % a corrupted one; none of those is accepted.
    (Protocol version 3's adjacent type ids gave 98.8 % and 96.9 %: the guard refused a truncated frame
    of a type one bit from another's.)"""
    stream, sent, before = noisy_stream(random.Random(2026), 12_000)
    got = protocol.Decoder().feed(stream)
    assert delivered_in_order(got, sent)
    hit, total = recovered_share(sent, before, got)
    assert total > 4000
    assert len(got) >= 0.99 * len(sent)
    assert hit >= 0.99 * total


def test_the_guard_keeps_a_valid_frame_hidden_in_a_corrupted_one_from_being_accepted():
    """A TelemetryState frame that ends with a whole valid Ping (same trailer): every 1-bit and a
    sample of the 2- and 3-bit corruptions of its first bytes leave the Ping valid on its own, so the
    suffix search finds it; the guard refuses it, and nothing is accepted."""
    outer, inner = embedded_frame()
    (whole,) = protocol.Decoder().feed(outer)
    assert isinstance(whole, protocol.TelemetryState)
    ping_len = len(inner) - 1
    assert ping_len in {n for n, _ in CANDIDATES}
    rng = random.Random(5)
    prefix_bits = (len(outer) - 1 - ping_len) * 8
    cases = [[b] for b in range(prefix_bits)]
    cases += [rng.sample(range(prefix_bits), k) for k in (2, 3) for _ in range(400)]
    for bits in cases:
        bad = bytearray(outer)
        for b in bits:
            bad[b >> 3] ^= 1 << (b & 7)
        if 0 in bad[:-1]:
            continue  # a flip made a delimiter: covered by the exhaustive tests
        assert protocol.Decoder().feed(bytes(bad)) == [], bits
        (alone,) = protocol.Decoder().feed(bytes(bad[-len(inner):]))  # the Ping is valid on its own
        assert isinstance(alone, protocol.Ping)
        assert guard_length(bytes(bad[:-1])) > ping_len >= 0 and len(bits) <= GUARD_FLIPS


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
