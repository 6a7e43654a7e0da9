"""Helpers of the protocol tests: golden vectors, message comparison, the C++ and Python decoders."""

from __future__ import annotations

import json
import math
import random
import shutil
import struct
import subprocess
from pathlib import Path

import protocol
from protocol.messages import MESSAGES, WIRE_TYPES, spec_of
from protocol.vectors.make import embedded_frame  # noqa: F401 (re-exported for the tests)
from tests.support.repo_paths import REPO

VECTORS = REPO / "protocol" / "vectors"
CPP_INCLUDE = REPO / "arduino" / "clmr_firmware" / "src"
CPP_TOOL = Path(__file__).resolve().parent / "cpp" / "codec_tool.cpp"
HOST_FLAGS = ["-std=c++11", "-O2", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wconversion", "-Wpedantic"]
STAT_NAMES = ("frames", "crc_errors", "framing_errors", "unknown_type", "bad_length", "version_mismatch",
              "bad_value", "seq_gaps", "seq_lost")


def load_vectors(name: str) -> list[dict]:
    return json.loads((VECTORS / name).read_text(encoding="utf-8"))


def vector_message(v: dict):
    """The Python message a golden vector describes."""
    spec = MESSAGES[v["type_id"]]
    values = {k: float(x) if isinstance(x, str) else x for k, x in v["fields"].items()}
    return spec.cls(seq=v["seq"], **values)


def same_message(a, b) -> bool:
    """Equal type, seq and fields, NaN equal to NaN (compared as the binary32 bits on the wire)."""
    if type(a) is not type(b) or a.seq != b.seq:
        return False
    spec = spec_of(a)
    return struct.pack(spec.fmt, *(getattr(a, f.name) for f in spec.fields)) == \
        struct.pack(spec.fmt, *(getattr(b, f.name) for f in spec.fields))


def payload_of(msg) -> bytes:
    spec = spec_of(msg)
    return struct.pack(spec.fmt, *(getattr(msg, f.name) for f in spec.fields))


def is_nan(x) -> bool:
    return isinstance(x, float) and math.isnan(x)


def build_codec_tool(out: Path) -> Path:
    """Build the C++ test driver with host g++ -Wall -Wextra -Werror (and more) against the header."""
    gxx = shutil.which("g++")
    assert gxx, "g++ is required (apt-get install g++)"
    subprocess.run([gxx, *HOST_FLAGS, f"-I{CPP_INCLUDE}", str(CPP_TOOL), "-o", str(out)],
                   check=True, capture_output=True, text=True, timeout=120)
    return out


def cpp_decode(tool: Path, streams: list[bytes]) -> list[tuple[list[tuple[int, int, bytes]], dict]]:
    """Run each stream through a fresh C++ Decoder: per stream, [(type, seq, payload)] and the counters."""
    data = b"".join(struct.pack("<I", len(s)) + s for s in streams)
    proc = subprocess.run([str(tool), "decode"], input=data, capture_output=True, check=True, timeout=120)
    results, msgs = [], []
    for line in proc.stdout.decode().splitlines():
        kind, *rest = line.split()
        if kind == "msg":
            msgs.append((int(rest[0]), int(rest[1]), bytes.fromhex(rest[2]) if len(rest) > 2 else b""))
        elif kind == "stats":
            stats = dict(zip(STAT_NAMES, map(int, rest), strict=True))
        elif kind == "end":
            results.append((msgs, stats))
            msgs = []
    assert len(results) == len(streams)
    return results


def py_decode(stream: bytes, chunk: int = 0):
    """The same through the Python Decoder: [(type, seq, payload)] and the counters."""
    from protocol import Decoder

    dec = Decoder()
    msgs = []
    step = chunk or max(1, len(stream))
    for i in range(0, len(stream), step):
        msgs += dec.feed(stream[i:i + step])
    return [(m.TYPE_ID, m.seq, payload_of(m)) for m in msgs], dec.stats.as_dict()


def _field_range(f) -> tuple[int, int]:
    _, _, _, lo, hi = WIRE_TYPES[f.kind]
    return int(lo if f.lo is None else f.lo), int(hi if f.hi is None else f.hi)


def random_stream(rng: random.Random) -> bytes:
    """Valid frames of random types and values, mixed with garbage, bit flips, truncations (the next
    frame follows without a delimiter), zeros; values at the ends of their ranges often."""
    out = bytearray()
    seq = rng.randrange(0x10000)
    for _ in range(rng.randrange(1, 12)):
        spec = rng.choice(list(MESSAGES.values()))
        values = {}
        for f in spec.fields:
            if f.is_float:
                values[f.name] = rng.choice([0.0, -1.5, 1e30, float("nan"), float("inf"), rng.uniform(-9, 9)])
            else:
                lo, hi = _field_range(f)
                values[f.name] = rng.choice([lo, hi, rng.randint(lo, hi)])
        seq = (seq + rng.choice([1, 1, 1, 2, 0, 40000])) & 0xFFFF
        frame = bytearray(protocol.encode(spec.cls(seq=seq, **values)))
        action = rng.random()
        if action < 0.15:
            flip(frame, rng, rng.randint(1, 3))
        elif action < 0.25:
            frame = frame[:rng.randrange(len(frame))]
        elif action < 0.35:
            out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        elif action < 0.4:
            out += b"\x00" * rng.randint(1, 3)
        out += frame
    if rng.random() < 0.3:
        out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 150)))
    return bytes(out)


def flip(frame: bytearray, rng: random.Random, k: int) -> None:
    """Flip k distinct random bits of ``frame`` in place."""
    for b in rng.sample(range(len(frame) * 8), k):
        frame[b >> 3] ^= 1 << (b & 7)


def uniform_message(rng: random.Random, seq: int):
    """A message of a random type with every field uniform in its range (floats: finite binary32)."""
    spec = rng.choice(list(MESSAGES.values()))
    values = {}
    for f in spec.fields:
        if f.is_float:
            values[f.name] = struct.unpack("<f", struct.pack("<f", rng.uniform(-100.0, 100.0)))[0]
        else:
            values[f.name] = rng.randint(*_field_range(f))
    return spec.cls(seq=seq, **values)


def noisy_stream(rng: random.Random, n: int, prefixed: float = 0.4, corrupted: float = 0.1):
    """``n`` intact frames; before a share ``prefixed`` of them garbage (1-40 random bytes, half of
    the cases) or a truncated frame (the other half), both without a delimiter; before that, with
    probability ``corrupted``, a frame with 1-3 flipped bits. Returns (stream, intact messages, what
    was put before each: a string of "c" (corrupted frame), "g" (garbage) or "t" (truncated))."""
    out = bytearray()
    intact, before = [], []
    seq = rng.randrange(0x10000)
    for _ in range(n):
        kind = ""
        if rng.random() < corrupted:
            bad = bytearray(protocol.encode(uniform_message(rng, rng.randrange(0x10000))))
            flip(bad, rng, rng.randint(1, 3))
            out += bad
            kind = "c"
        r = rng.random()
        if r < prefixed / 2:
            out += bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
            kind += "g"
        elif r < prefixed:
            cut = protocol.encode(uniform_message(rng, rng.randrange(0x10000)))
            out += cut[:rng.randint(1, len(cut) - 2)]
            kind += "t"
        msg = uniform_message(rng, seq)
        seq = (seq + 1) & 0xFFFF
        out += protocol.encode(msg)
        intact.append(msg)
        before.append(kind)
    return bytes(out), intact, before


def recovered_share(sent: list, before: list[str], got: list) -> tuple[int, int]:
    """(delivered, total) of the intact messages that followed garbage or a truncated frame."""
    keys = {message_key(m) for m in got}
    hit = [message_key(m) in keys for m, k in zip(sent, before, strict=True) if "g" in k or "t" in k]
    return sum(hit), len(hit)


def message_key(msg) -> tuple[int, int, bytes]:
    """(type id, seq, payload bytes) of a message: how the differential tests compare them."""
    return msg.TYPE_ID, msg.seq, payload_of(msg)


def delivered_in_order(got: list, sent: list) -> bool:
    """Whether ``got`` is a subsequence of ``sent`` (nothing accepted that was not sent intact)."""
    keys = iter([message_key(m) for m in sent])
    return all(any(k == g for k in keys) for g in (message_key(m) for m in got))
