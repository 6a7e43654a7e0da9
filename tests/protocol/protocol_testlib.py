"""Helpers of the protocol tests: golden vectors, message comparison, the C++ and Python decoders."""

from __future__ import annotations

import json
import math
import shutil
import struct
import subprocess
from pathlib import Path

from protocol.messages import MESSAGES, spec_of

REPO = Path(__file__).resolve().parents[2]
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
