"""The forwarder's RAM on MicroPython, measured with ``gc.mem_alloc()`` (the test runs it there).

The WebAssembly port never collects (its heap grows instead), so a difference of ``mem_alloc()``
is what a piece of code *allocates*, garbage included: exact for a backlog entry (the objects it
keeps are built alone), an upper bound of the live peak for a send.
"""

import gc

import fwd_config
import telemetry_sample as ts
from backlog import Backlog
from forwarder import Forwarder, StaticToken, Uplink
from forwarder_scenario import Clock


def _alloc(make):
    a0 = gc.mem_alloc()
    kept = make()
    return gc.mem_alloc() - a0, kept


class _Capture:
    """The database: keeps the last body and answers 204."""

    def __init__(self):
        self.body = None

    def request(self, method, url, body, timeout_s, content_type="application/json"):
        self.body = body
        return 204, b""


def entry_bytes(n):
    """Bytes one backlog entry holds: its packed sample, its ``(run, sample)`` tuple, its list slot
    (the list's doubling included: the average over ``n`` pushes)."""
    # a packed sample: a bytes object of SAMPLE_BYTES, what pack() returns (its temporaries left out)
    packed, _ = _alloc(lambda: bytes(ts.SAMPLE_BYTES))
    samples = [bytes(ts.SAMPLE_BYTES) for _ in range(n)]
    backlog = Backlog(n + 1, 1)
    run = "20261217T103000Z"
    pushed, _ = _alloc(lambda: [backlog.push(run, p) for p in samples])
    measuring, _ = _alloc(lambda: [None for p in samples])     # the comprehension's own list
    return packed + (pushed - measuring) / n


def send_bytes(stream, sample_bytes, batch_max):
    """What encoding and sending one full batch allocates (an upper bound of its live peak: the
    records, their JSON text and its bytes, and the garbage a collector would free on the way)."""
    cfg = fwd_config.check({"database_url": "https://example-rtdb.test", "auth": {"token": "t0k"},
                            "capacity": batch_max + 10, "batch_max": batch_max})
    clock, http = Clock(), _Capture()
    fwd = Forwarder(cfg, Uplink(http, cfg["database_url"], cfg["robot"], StaticToken("t0k"), 5.0), clock)
    fwd.ingest(stream[:batch_max * sample_bytes])
    clock.sleep_ms(cfg["batch_period_ms"])
    allocated, sent = _alloc(fwd.pump)
    return {"json": len(http.body), "allocated": allocated, "sent": sent, "samples": fwd.sent}


def measure(stream, sample_bytes, batch_max):
    out = send_bytes(stream, sample_bytes, batch_max)
    out["entry"] = entry_bytes(400)
    return out
