"""A scripted day in the forwarder's life, runnable on MicroPython and on CPython alike.

Only the network and the clock are scripted (the forwarder's adapters); the decoder, pairing,
backlog, batching, backoff and run logic are the real modules. ``run(stream)`` feeds the byte
stream of 150 samples in odd-sized chunks while the database is up, then down for a while
(3 s: the backlog overflows), then up again, then a restart of the sample index (a new run), and
returns what was sent and the counters. The test runs it on both interpreters and compares.
"""

import json

import fwd_config
from forwarder import Forwarder, StaticToken, Uplink

WALL0 = 1797140000000          # 2026-12-13T03:33:20Z


def utc(ms):
    """(Y, M, D, h, m, s) of a Unix time in ms, integer arithmetic only (days-from-civil inverse)."""
    secs = ms // 1000
    days, rem = secs // 86400, secs % 86400
    z = days + 719468
    era = z // 146097
    doe = z - era * 146097
    yoe = (doe - doe // 1460 + doe // 36524 - doe // 146096) // 365
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    d = doy - (153 * mp + 2) // 5 + 1
    m = mp + 3 if mp < 10 else mp - 9
    y = yoe + era * 400 + (1 if m <= 2 else 0)
    return (y, m, d, rem // 3600, rem % 3600 // 60, rem % 60)


class Clock:
    """The forwarder's clock adapter, scripted: ``now`` (ms) moves only when the test or ``sleep_ms``
    moves it (also used by the memory and sign-in tests)."""

    def __init__(self):
        self.now = 1000

    def ticks_ms(self):
        return self.now

    def ticks_diff(self, a, b):
        return a - b

    def ticks_add(self, a, d):
        return a + d

    def wall_ms(self):
        return WALL0 + self.now

    def utc(self, ms):
        return utc(ms)

    def sleep_ms(self, ms):
        self.now += ms


class Http:
    """The database: up (204) or down (OSError, as a refused connection)."""

    def __init__(self):
        self.up = True
        self.requests = []
        self.calls = 0

    def request(self, method, url, body, timeout_s):
        self.calls += 1
        if not self.up:
            raise OSError("ECONNREFUSED")
        self.requests.append((method, url.split("?")[0], json.loads(body)))
        return 204, b""


def run(stream, sample_bytes):
    cfg = fwd_config.check({"database_url": "https://example-rtdb.test", "robot": "clmr-01",
                            "auth": {"token": "t0k"}, "capacity": 40, "batch_max": 8,
                            "batch_period_ms": 100, "backoff_min_ms": 100, "backoff_max_ms": 800,
                            "heartbeat_ms": 1000})
    clock, http = Clock(), Http()
    fwd = Forwarder(cfg, Uplink(http, cfg["database_url"], cfg["robot"], StaticToken("t0k"), 5.0), clock)
    attempts = []                 # (tick, succeeded) of every request
    pos, tick = 0, 0
    while pos < len(stream) or tick < 300:
        if pos < len(stream):     # about two samples' worth per 20 ms tick, cut at odd places
            end = min(len(stream), pos + 2 * sample_bytes + (tick % 5) - 2)
            fwd.ingest(stream[pos:end])
            pos = end
        if tick == 20:
            http.up = False       # outage of 150 ticks = 3 s: the backlog overflows
        if tick == 170:
            http.up = True
        before = http.calls
        ok = fwd.pump()
        if http.calls != before:
            attempts.append((clock.now, ok))
        clock.sleep_ms(20)
        tick += 1
    return {"requests": http.requests, "attempts": attempts, "stats": fwd.stats()}
