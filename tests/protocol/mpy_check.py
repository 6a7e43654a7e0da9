"""Checks the generated ESP32 module against the golden vectors; runs on MicroPython and CPython.

Call ``check(clmr_protocol, frames_json_text, rejects_json_text, streams)``; it raises
AssertionError on the first mismatch and returns a summary line. ``streams`` (bytes) are decoded
and their messages and counters returned for the differential test.
"""

import json
import struct


def _f32(x):
    if isinstance(x, str):
        x = float(x)
    return struct.pack("<f", x)


def _same(spec_fmt, names, got, fields):
    want = tuple(float(fields[k]) if isinstance(fields[k], str) else fields[k] for k in names)
    have = tuple(got[k] for k in names)
    return struct.pack(spec_fmt, *have) == struct.pack(spec_fmt, *want)


def check(cp, frames_text, rejects_text, streams=()):
    frames = json.loads(frames_text)
    rejects = json.loads(rejects_text)
    for v in frames:
        name, fmt, size, names, checks = cp.MESSAGES[v["type_id"]]
        dec = cp.Decoder()
        msgs = dec.feed(bytes.fromhex(v["frame"]))
        assert len(msgs) == 1, (v["type"], dec.stats)
        m = msgs[0]
        assert m["type"] == v["type"] == name and m["seq"] == v["seq"], (m, v)
        assert _same(fmt, names, m, v["fields"]), (m, v)
        values = [float(v["fields"][k]) if isinstance(v["fields"][k], str) else v["fields"][k] for k in names]
        assert cp.encode(name, v["seq"], values).hex() == v["frame"], v["type"]
        # byte by byte gives the same
        dec2 = cp.Decoder()
        got = []
        for b in bytes.fromhex(v["frame"]):
            got += dec2.feed(bytes((b,)))
        assert len(got) == 1 and got[0]["seq"] == v["seq"]
    for r in rejects:
        dec = cp.Decoder()
        msgs = dec.feed(bytes.fromhex(r["stream"]))
        assert [m["type"] for m in msgs] == r["messages"], r["why"]
        assert dec.stats == r["stats"], (r["why"], dec.stats, r["stats"])
    out = []
    for s in streams:
        dec = cp.Decoder()
        msgs = dec.feed(s)
        rows = []
        for m in msgs:
            _, fmt, _, names, _ = cp.MESSAGES[cp.TYPE_IDS[m["type"]]]
            rows.append((cp.TYPE_IDS[m["type"]], m["seq"], struct.pack(fmt, *[m[k] for k in names]).hex()))
        out.append((rows, dec.stats))
    return f"ok frames={len(frames)} rejects={len(rejects)}", out
