"""Golden vectors through the Python codec, checked also against independent COBS and CRC code."""

from __future__ import annotations

import pytest
from cobs import cobs as pypi_cobs  # PyPI package (test extra): an independent COBS
from protocol_testlib import load_vectors, same_message, vector_message

import protocol
from protocol.crc import crc16_reference, trailer_crc

pytestmark = [pytest.mark.unit, pytest.mark.timeout(60)]
FRAMES = load_vectors("frames.json")
REJECTS = load_vectors("rejects.json")


def test_vectors_cover_every_type():
    assert {v["type_id"] for v in FRAMES} == set(protocol.MESSAGES)


@pytest.mark.parametrize("v", FRAMES, ids=lambda v: f"{v['type']}-{v['seq']}")
def test_encode_gives_the_exact_bytes(v):
    assert protocol.encode(vector_message(v)).hex() == v["frame"]


@pytest.mark.parametrize("v", FRAMES, ids=lambda v: f"{v['type']}-{v['seq']}")
def test_decode_gives_the_fields(v):
    (msg,) = protocol.Decoder().feed(bytes.fromhex(v["frame"]))
    assert same_message(msg, vector_message(v))


@pytest.mark.parametrize("v", FRAMES, ids=lambda v: f"{v['type']}-{v['seq']}")
def test_vector_bytes_agree_with_independent_cobs_and_crc(v):
    frame = bytes.fromhex(v["frame"])
    enc, tail = frame[:-4], frame[-4:-1]
    assert frame[-1] == 0
    assert trailer_crc(tail) == crc16_reference(enc)
    raw = pypi_cobs.decode(enc)
    assert raw[0] == protocol.PROTOCOL_VERSION and raw[1] == v["type_id"]
    assert raw[2] | raw[3] << 8 == v["seq"]
    assert pypi_cobs.encode(raw) == enc


@pytest.mark.parametrize("r", REJECTS, ids=lambda r: r["why"])
def test_reject_vectors(r):
    dec = protocol.Decoder()
    msgs = dec.feed(bytes.fromhex(r["stream"]))
    assert [type(m).__name__ for m in msgs] == r["messages"]
    assert dec.stats.as_dict() == r["stats"]


@pytest.mark.parametrize("r", REJECTS, ids=lambda r: r["why"])
def test_reject_vectors_byte_by_byte(r):
    dec = protocol.Decoder()
    msgs = []
    for b in bytes.fromhex(r["stream"]):
        msgs += dec.feed(bytes([b]))
    assert [type(m).__name__ for m in msgs] == r["messages"]
    assert dec.stats.as_dict() == r["stats"]
