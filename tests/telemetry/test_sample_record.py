"""The ESP32's sample record on the real MicroPython interpreter: every field of the protocol's two
telemetry messages arrives, the runtime's mode and stop reason included, and the sizes the
forwarder's README states (packed, on the wire, RAM per backlog entry) are the measured ones."""

from __future__ import annotations

import json
import re

import pytest
from telemetry_frames import FORWARDER_DIR, close, expected, frames

from protocol.flags import RunMode, StopReason
from tests.mpy_runner import run_micropython
from web.telemetry.records import columns

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(120)]

MODULES = ["clmr_protocol", "db_layout", "telemetry_sample", "backlog"]
N = len(RunMode) * len(StopReason)      # samples 0..N-1 carry every (mode, reason) pair (telemetry_frames)
README = (FORWARDER_DIR / "README.md").read_text(encoding="utf-8")

_RECORDS = """
import json, clmr_protocol as P
from telemetry_sample import Merger, record
dec, merger, out = P.Decoder(), Merger(), []
for msg in dec.feed(open('/data/stream.bin', 'rb').read()):
    for packed in merger.add(msg):
        out.append(record(packed)[0])
print(json.dumps(out))
"""

_SIZES = """
import gc, json, telemetry_sample as ts
def allocated(make):
    a0 = gc.mem_alloc()
    kept = make()
    return gc.mem_alloc() - a0, kept
# a packed sample: a bytes object of SAMPLE_BYTES, what pack() returns (its temporaries left out)
packed_bytes, packed = allocated(lambda: bytes(ts.SAMPLE_BYTES))
run = '20261217T103000Z'
entry_bytes, entry = allocated(lambda: (run, packed))
print(json.dumps({'sample_bytes': ts.SAMPLE_BYTES, 'packed': packed_bytes, 'entry': entry_bytes}))
"""


def _modules() -> dict:
    return {name: FORWARDER_DIR / f"{name}.py" for name in MODULES}


def _readme_number(pattern: str) -> list[int]:
    match = re.search(pattern, README)
    assert match, f"esp32/README.md no longer says {pattern!r}"
    return [int(g) for g in match.groups()]


def test_the_record_carries_every_mode_and_reason_on_micropython():
    stream = b"".join(frames(i) for i in range(N))
    got = json.loads(run_micropython(_RECORDS, modules=_modules(), files={"/data/stream.bin": stream}))
    assert [r["i"] for r in got] == list(range(N))            # a pair is out as soon as both halves are in
    bad = [r["i"] for r in got if not close(r, expected(r["i"]))]
    assert not bad, (bad[:3], got[bad[0]] if bad else None)
    pairs = {(RunMode(r["mode"]), StopReason(r["reason"])) for r in got}
    assert len(pairs) == N and all(isinstance(r["mode"], int) for r in got)
    tripped = next(r for r in got if r["mode"] == RunMode.TRIPPED and r["reason"] == StopReason.SPEED_LIMIT)
    assert tripped == got[tripped["i"]]
    assert set(got[0]) == set(columns())                       # the read-back tools' columns, exactly


def test_the_readme_sizes_are_the_measured_ones():
    """README: packed bytes, bytes on the wire, RAM per backlog entry and the default capacity's RAM."""
    sizes = json.loads(run_micropython(_SIZES, modules=_modules()))
    (packed,) = _readme_number(r"packs a sample in (\d+) bytes")
    (wire,) = _readme_number(r"A sample is (\d+) bytes on the wire")
    per_entry, capacity, kbytes = _readme_number(
        r"about (\d+) bytes of RAM each on the ESP32: (\d+) ≈ (\d+) KB")
    assert packed == sizes["sample_bytes"]
    assert wire == len(frames(0))
    ram = sizes["packed"] + sizes["entry"] + 4      # the bytes object, the (run, sample) tuple, a list slot
    assert sizes["packed"] >= sizes["sample_bytes"] and sizes["entry"] > 0
    assert abs(ram - per_entry) <= 0.05 * per_entry, ram
    assert abs(capacity * per_entry / 1000 - kbytes) <= 0.05 * kbytes
    import fwd_config

    assert capacity == fwd_config.NUMBERS["capacity"][0]          # the default the figure is about
