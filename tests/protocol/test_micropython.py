"""The generated ESP32 module (esp32/clmr_protocol.py) on a real MicroPython interpreter and on
CPython: golden vectors, reject vectors, and the same random streams as the Python codec."""

from __future__ import annotations

import importlib.util
import json
import random
from pathlib import Path

import pytest
from protocol_testlib import REPO, VECTORS, noisy_stream, py_decode, random_stream

from tests.mpy_runner import run_micropython

pytestmark = pytest.mark.timeout(120)
MODULE = REPO / "esp32" / "clmr_protocol.py"
CHECK = Path(__file__).resolve().parent / "mpy_check.py"


def load_file(name: str, path: Path):
    """Import a file under ``name`` on CPython (the ESP32 module and the check script)."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def vectors_text():
    return (VECTORS / "frames.json").read_text(), (VECTORS / "rejects.json").read_text()


def vector_summary() -> str:
    """What mpy_check prints when every golden vector passes."""
    frames, rejects = (json.loads(t) for t in vectors_text())
    return f"ok frames={len(frames)} rejects={len(rejects)}"


def streams(n: int, seed: int) -> list[bytes]:
    """Random streams, and as many noisy ones (frames after garbage or truncated frames)."""
    rng = random.Random(seed)
    return [random_stream(rng) for _ in range(n)] + [noisy_stream(rng, 15)[0] for _ in range(n)]


def expected(stream_list):
    rows = []
    for s in stream_list:
        msgs, stats = py_decode(s)
        rows.append(([[t, q, p.hex()] for t, q, p in msgs], stats))
    return rows


def test_on_cpython_matches_vectors_and_python_codec():
    check = load_file("mpy_check", CHECK)
    cp = load_file("clmr_protocol_esp32", MODULE)
    batch = streams(400, 7)
    summary, out = check.check(cp, *vectors_text(), batch)
    assert summary == vector_summary()
    assert [([list(r) for r in rows], st) for rows, st in out] == expected(batch)


def test_on_micropython_matches_vectors_and_python_codec():
    batch = streams(60, 11)
    frames, rejects = vectors_text()
    files = {"/data/frames.json": frames.encode(), "/data/rejects.json": rejects.encode(),
             "/data/streams.bin": b"".join(len(s).to_bytes(4, "little") + s for s in batch)}
    script = """
import sys, json, clmr_protocol, mpy_check
print(sys.implementation.name)
blob = open("/data/streams.bin", "rb").read()
streams, i = [], 0
while i < len(blob):
    n = int.from_bytes(blob[i:i + 4], "little")
    streams.append(blob[i + 4:i + 4 + n])
    i += 4 + n
summary, out = mpy_check.check(clmr_protocol, open("/data/frames.json").read(),
                               open("/data/rejects.json").read(), streams)
print(summary)
print(json.dumps([[[list(r) for r in rows], st] for rows, st in out]))
"""
    stdout = run_micropython(script, modules={"clmr_protocol": MODULE, "mpy_check": CHECK}, files=files)
    impl, summary, payload = stdout.strip().splitlines()
    assert impl == "micropython"
    assert summary == vector_summary()
    got = json.loads(payload)
    want = [[rows, st] for rows, st in expected(batch)]
    assert got == want
