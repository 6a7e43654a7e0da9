"""Python codec: framing, CRC, round trips, counters, range checks, handshake."""

from __future__ import annotations

import binascii
import dataclasses
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol
from protocol import cobs
from protocol.crc import CRC_CHECK, CRC_POLY, crc16, crc16_reference, crc16_table, trailer, trailer_crc
from protocol.messages import MAX_PAYLOAD_BYTES, MESSAGES, TYPE_ID_DISTANCE, Ping, message

pytestmark = [pytest.mark.unit, pytest.mark.timeout(60)]


def sample_message(spec, k: int = 1):
    """A message of ``spec`` with distinct non-trivial field values (within each field's range)."""
    values = {}
    for i, f in enumerate(spec.fields):
        if f.is_float:
            values[f.name] = (i + 1) * 0.25 * (-1) ** (i + k)
        else:
            hi = 0xFF if f.hi is None else f.hi
            values[f.name] = min(hi, 3 * i + k)
    return spec.cls(seq=100 + k, **values)


def test_crc_parameters_and_check_value():
    assert crc16(b"123456789") == CRC_CHECK == 0x29B1
    for data in (b"", b"\x00", b"\xff" * 7, bytes(range(60))):
        assert crc16(data) == crc16_reference(data)


def test_crc_table_of_the_generated_codecs_is_the_crc():
    table = crc16_table()
    assert len(table) == 256 and table[1] == CRC_POLY
    for reg in (0x0000, 0xFFFF, 0x1234, 0x8001):
        for byte in range(256):
            assert ((reg << 8) & 0xFFFF) ^ table[(reg >> 8) ^ byte] == binascii.crc_hqx(bytes([byte]), reg)


def test_trailer_is_zero_free_and_bijective():
    seen = set()
    for crc in range(0x10000):
        t = trailer(crc)
        assert min(t) >= 0xC0 and trailer_crc(t) == crc
        seen.add(t)
    assert len(seen) == 0x10000
    assert trailer_crc(b"\xc0\x7f\xc0") == -1 and trailer_crc(b"\xc0\xc0\xc1") == -1


COBS_IMPLS = [(cobs.encode_py, cobs.decode_py), (cobs.encode, cobs.decode)]


@pytest.mark.parametrize("impl", COBS_IMPLS, ids=["pure-python", "active"])
@pytest.mark.parametrize("raw", [b"", b"\x00", b"\x00\x00", b"\x11\x00\x22", bytes(range(1, 255)),
                                 bytes(range(256)), b"\x01" * 300, b"\x01" * 508, b"\x01" * 254 + b"\x00"])
def test_cobs_round_trip_has_no_zero(impl, raw):
    enc_fn, dec_fn = impl
    enc = enc_fn(raw)
    assert 0 not in enc
    assert dec_fn(enc) == raw


def test_the_c_extension_is_installed_and_used():
    """The `fast` extra (CI installs it) brings the cobs package with its C extension: a pure-Python
    fallback there would halve decode speed unnoticed, so its absence fails here."""
    from cobs import cobs as pypi  # PyPI package, test and fast extras

    assert pypi.encode.__module__.endswith("_cobs_ext"), \
        "the cobs package runs without its C extension: reinstall it (pip install --force-reinstall cobs)"
    assert cobs.ACCELERATED and cobs.decode_raw is pypi.decode


@given(st.binary(max_size=600))
@settings(max_examples=400, deadline=None)
def test_pure_python_cobs_matches_the_pypi_package(data):
    from cobs import cobs as pypi

    assert cobs.encode_py(data) == pypi.encode(data)
    try:
        want = pypi.decode(data) if data else None
    except pypi.DecodeError:
        want = None
    try:
        got = cobs.decode_py(data)
    except cobs.CobsError:
        got = None
    assert got == want


@pytest.mark.parametrize("impl", COBS_IMPLS, ids=["pure-python", "active"])
@pytest.mark.parametrize("bad", [b"", b"\x05\x01", b"\x02\x00", b"\x03\x01\x00"])
def test_cobs_decode_rejects_malformed(impl, bad):
    with pytest.raises(cobs.CobsError):
        impl[1](bad)


def test_decoder_with_pure_python_cobs(monkeypatch):
    monkeypatch.setattr(cobs, "encode", cobs.encode_py)
    monkeypatch.setattr(cobs, "decode", cobs.decode_py)
    monkeypatch.setattr(cobs, "decode_raw", cobs.decode_py)
    monkeypatch.setattr(cobs, "DECODE_ERRORS", (cobs.CobsError,))
    msgs = [sample_message(s, k) for k in range(2) for s in MESSAGES.values()]
    dec = protocol.Decoder()
    assert dec.feed(b"\x13\x00" + b"".join(protocol.encode(m) for m in msgs)) == msgs
    assert dec.stats.framing_errors == 1


def test_every_message_fits_the_mega_buffer():
    for spec in MESSAGES.values():
        assert spec.size <= MAX_PAYLOAD_BYTES
        frame = protocol.encode(sample_message(spec))
        assert len(frame) == spec.wire_bytes <= protocol.MAX_FRAME_BYTES
    assert max(s.wire_bytes for s in MESSAGES.values()) == 63  # TelemetryControl


@pytest.mark.parametrize("spec", list(MESSAGES.values()), ids=lambda s: s.name)
def test_round_trip_and_layout(spec):
    msg = sample_message(spec)
    frame = protocol.encode(msg)
    assert frame[-1] == 0 and 0 not in frame[:-1]
    enc, tail = frame[:-4], frame[-4:-1]
    assert trailer_crc(tail) == crc16_reference(enc)
    raw = cobs.decode(enc)
    assert raw[:4] == struct.pack("<BBH", protocol.PROTOCOL_VERSION, spec.type_id, msg.seq)
    assert len(raw) == 4 + spec.size
    back = protocol.decode_frame(frame)
    assert back == msg and type(back) is spec.cls
    assert vars(back) == vars(msg) and hash(back) == hash(msg)  # built without __init__: same state


def test_agreed_type_ids_and_first_field():
    names = {s.type_id: s.name for s in MESSAGES.values()}
    assert names == {0x01: "Hello", 0x3D: "Command", 0x54: "Feedback", 0x5B: "Config", 0x67: "ConfigAck",
                     0x97: "TelemetryState", 0xAB: "TelemetryControl", 0xC2: "Ping", 0xCD: "Pong",
                     0xF1: "Fault", 0xFE: "Log"}
    # pairwise at least TYPE_ID_DISTANCE bits apart (the recovery guard's margin, PROTOCOL.md 2)
    ids = sorted(names)
    assert min(bin(a ^ b).count("1") for i, a in enumerate(ids) for b in ids[i + 1:]) >= TYPE_ID_DISTANCE == 4


def test_a_type_id_too_close_to_another_is_refused():
    with pytest.raises(ValueError, match="bits from 0x3D"):
        message(0x3C, "both")(Ping)
    for spec in MESSAGES.values():
        first = dataclasses.fields(spec.cls)[0]
        assert first.name == "seq" and first.default == 0


def test_decoder_splits_stream_in_any_chunking():
    msgs = [sample_message(s, k) for k in range(3) for s in MESSAGES.values()]
    msgs = [dataclasses.replace(m, seq=i) for i, m in enumerate(msgs)]
    stream = b"".join(protocol.encode(m) for m in msgs)
    for chunk in (1, 2, 7, 64, len(stream)):
        dec = protocol.Decoder()
        got = []
        for i in range(0, len(stream), chunk):
            got += dec.feed(stream[i:i + chunk])
        assert got == msgs
        assert dec.stats.frames == len(msgs) and dec.stats.rejected() == 0 and dec.stats.seq_gaps == 0


def test_counters_for_each_kind_of_rejection():
    V = protocol.PROTOCOL_VERSION
    PING, COMMAND = protocol.Ping.TYPE_ID, protocol.Command.TYPE_ID  # type: ignore[attr-defined]
    dec = protocol.Decoder()
    good = protocol.encode(protocol.Ping(seq=1, host_time_us=5))

    def frame(body: bytes) -> bytes:
        enc = cobs.encode(body)
        return enc + trailer(crc16(enc)) + b"\x00"

    bad_crc = bytearray(good)
    bad_crc[5] ^= 0x40
    stream = (bytes(bad_crc)                                            # crc
              + b"\x09\x01\x00"                                         # framing (code past end)
              + frame(bytes([V]) + b"\x7f\x02\x00")                      # unknown type
              + frame(bytes([V, PING, 3, 0, 1]))                        # bad length
              + frame(bytes([V + 1, PING, 4, 0]) + b"\x00" * 4)          # version mismatch
              + frame(struct.pack("<BBHhhB", V, COMMAND, 6, 10001, 0, 1))  # duty out of range
              + b"\xAA" * 200 + b"\x00"                                  # over-long garbage
              + good)
    got = dec.feed(stream)
    assert got == [protocol.Ping(seq=1, host_time_us=5)]
    s = dec.stats
    assert (s.crc_errors, s.unknown_type, s.bad_length, s.version_mismatch, s.bad_value) == (1, 1, 1, 1, 1)
    assert s.framing_errors == 2 and s.frames == 1


def test_decoder_never_raises_on_non_bytes_and_keeps_state():
    dec = protocol.Decoder()
    frame = protocol.encode(protocol.Ping(seq=9, host_time_us=1))
    assert dec.feed(frame[:3]) == []
    assert dec.feed(None) == []  # type: ignore[arg-type]
    assert dec.feed(bytearray(frame[3:])) == [protocol.Ping(seq=9, host_time_us=1)]


def test_sequence_gaps_and_wrap():
    dec = protocol.Decoder()
    seqs = [65534, 65535, 0, 1, 4, 5, 3]
    dec.feed(b"".join(protocol.encode(protocol.Ping(seq=s)) for s in seqs))
    assert dec.stats.frames == 7
    assert dec.stats.seq_gaps == 2  # 1 -> 4 (two lost) and 5 -> 3 (backwards)
    assert dec.stats.seq_lost == 2
    dec.feed(protocol.encode(protocol.Hello(seq=0)))  # a Hello restarts the count
    dec.feed(protocol.encode(protocol.Ping(seq=1)))
    assert dec.stats.seq_gaps == 2


def test_encoder_stamps_wrapping_sequence():
    enc = protocol.Encoder(first_seq=65535)
    dec = protocol.Decoder()
    got = dec.feed(enc.encode(protocol.Ping()) + enc.encode(protocol.Ping()))
    assert [m.seq for m in got] == [65535, 0]


@pytest.mark.parametrize("msg", [
    protocol.Command(drive_duty=10001),
    protocol.Command(steer_duty=-10001),
    protocol.Command(flags=0x10),
    protocol.Command(drive_duty=1.5),
    protocol.Feedback(battery_mv=70000),
    protocol.Ping(host_time_us=-1),
    protocol.Ping(seq=70000),
    protocol.TelemetryState(x=1e39),
    protocol.TelemetryState(x="1"),
])
def test_encode_rejects_out_of_range(msg):
    with pytest.raises(protocol.EncodeError):
        protocol.encode(msg)


def test_nan_telemetry_round_trips():
    back = protocol.decode_frame(protocol.encode(protocol.TelemetryState(x=float("nan"), y=float("inf"))))
    assert back.x != back.x and back.y == float("inf")


def test_incompatible_hello_is_delivered_and_refused():
    enc = cobs.encode(struct.pack("<BBH", 9, 1, 0) + struct.pack("<BBBBII", 9, 2, 0, 1, 0xDEADBEEF, 0))
    frame = enc + trailer(crc16(enc)) + b"\x00"
    dec = protocol.Decoder()
    (hello,) = dec.feed(frame)
    assert dec.stats.version_mismatch == 1
    with pytest.raises(protocol.IncompatiblePeer, match=f"v9.*v{protocol.PROTOCOL_VERSION}"):
        protocol.check_hello(hello)
    protocol.check_hello(protocol.Hello())
