"""The forwarder's core: UART bytes -> decoder -> samples -> bounded backlog -> batched PATCH.

Hardware-free: the UART, the HTTP client, the clock and the lock are adapters (``hw_host`` on
CPython, ``hw_device`` on the ESP32), so the same logic runs under MicroPython and CPython.

- :meth:`Forwarder.ingest` (UART side) never waits for the network: it decodes, pairs the two
  telemetry halves and pushes the sample into the backlog (dropping the oldest when full).
- :meth:`Forwarder.pump` (network side) sends one batch when due: every ``batch_period_ms``, or
  at once while ``batch_max`` samples are waiting (draining a backlog after an outage). One
  PATCH of ``/robots/{robot}`` carries the samples (``runs/{run}/samples/{key}``), a new run's
  ``meta``, the latest sample as ``status`` and the ``forwarder`` counters, atomically.
  A failure puts the batch back and backs off exponentially (``backoff_min_ms`` doubling up to
  ``backoff_max_ms``); sample keys are idempotent, so a retried batch never duplicates.
- Runs: a new run starts with the first sample after start and whenever the sample index goes
  backwards. Its id is the UTC time of its first sample (``20261213T061500Z``), resolved when
  the wall clock is known (NTP), strictly increasing.
"""

import json

import clmr_protocol as P
import db_layout as L
from backlog import Backlog
from telemetry_sample import Merger, index_of, key, record


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def run_id_of(utc):
    """``(Y, M, D, h, m, s, ...)`` -> ``YYYYMMDDThhmmssZ``."""
    return "%04d%02d%02dT%02d%02d%02dZ" % tuple(utc[:6])


class Forwarder:
    def __init__(self, cfg, uplink, clock, lock=None, log=None):
        self.cfg = cfg
        self.robot = cfg["robot"]
        self.uplink = uplink
        self.clock = clock
        self.lock = lock if lock is not None else _NoLock()
        self.log = log if log is not None else (lambda level, text: None)
        self.decoder = P.Decoder()
        self.merger = Merger()
        self.backlog = Backlog(cfg["capacity"], cfg["batch_max"])
        self.keep_every = cfg.get("keep_every", 1)
        self._nth = 0              # samples seen in this run (thinning: keep every keep_every-th)
        self.thinned = 0
        self._runs = {}            # run number -> [start ticks, run id or None, meta sent?]
        self._run = None
        self._last_index = None
        self._latest = None        # (run number, packed sample, receive ticks)
        self._latest_sent = None
        self._last_rx = None
        self._last_run_secs = -1
        now = clock.ticks_ms()
        self._last_send = now
        self._next_attempt = now
        self._backoff = 0
        self.sent = 0
        self.failures = 0
        self.rejected = 0
        self.nonfinite = 0
        self.requests = 0

    # ---- UART side ------------------------------------------------------------------------
    def ingest(self, data):
        """Feed raw UART bytes; returns the number of samples accepted into the backlog."""
        now = self.clock.ticks_ms()
        n = 0
        with self.lock:
            self._last_rx = now
            for msg in self.decoder.feed(data):
                for packed in self.merger.add(msg):
                    self._accept(packed, now)
                    n += 1
        return n

    def _accept(self, packed, now):
        index = index_of(packed)
        if self._run is None or (self._last_index is not None and index < self._last_index):
            self._run = 0 if self._run is None else self._run + 1
            self._runs[self._run] = [now, None, False]
            self._nth = 0
        self._last_index = index
        self._latest = (self._run, packed, now)      # the status shows every sample, thinned or not
        keep = self._nth % self.keep_every == 0
        self._nth += 1
        if not keep:
            self.thinned += 1
            return
        self.backlog.push(self._run, packed)

    # ---- network side ---------------------------------------------------------------------
    def pump(self):
        """Send one batch if one is due; returns True when a request succeeded."""
        cfg, clock = self.cfg, self.clock
        now = clock.ticks_ms()
        with self.lock:
            if self.merger.pending() and self._last_rx is not None and \
                    clock.ticks_diff(now, self._last_rx) >= cfg["partial_timeout_ms"]:
                for packed in self.merger.flush():
                    self._accept(packed, now)
            if clock.ticks_diff(now, self._next_attempt) < 0:
                return False
            queued = self.backlog.queued()
            since = clock.ticks_diff(now, self._last_send)
            due = queued >= self.backlog.batch_max or \
                (queued > 0 and since >= cfg["batch_period_ms"]) or since >= cfg["heartbeat_ms"]
            if not due:
                return False
            wall = clock.wall_ms()
            if wall is None:               # no wall clock yet (NTP): run ids cannot be named
                return False
            batch = self.backlog.take()
            try:
                body, new_runs, latest = self._body(batch, now, wall)
            except Exception as exc:  # noqa: BLE001 (a sample that cannot be encoded: drop, count)
                self.rejected += self.backlog.done()
                self.log("error", "could not encode a batch: %r" % (exc,))
                return False
        ok = self._send(body)
        with self.lock:
            self._last_send = clock.ticks_ms()
            if ok is True:
                self.sent += self.backlog.done()
                for number in new_runs:
                    self._runs[number][2] = True
                self._latest_sent = latest
                self._backoff = 0
                self._next_attempt = self._last_send
            elif ok is None:               # refused as malformed: never retried, counted
                self.rejected += self.backlog.done()
                self._next_attempt = self._last_send
            else:
                self.backlog.retry()
                self.failures += 1
                self._backoff = min(cfg["backoff_max_ms"], max(cfg["backoff_min_ms"], self._backoff * 2))
                self._next_attempt = clock.ticks_add(self._last_send, self._backoff)
        return ok is True

    def _send(self, body):
        """True: stored; False: retry later; None: refused for good (HTTP 400)."""
        self.requests += 1
        try:
            status = self.uplink.patch(body)
        except OSError as exc:
            self.log("warning", "database unreachable: %r" % (exc,))
            return False
        except Exception as exc:  # noqa: BLE001 (an adapter's surprise: retried like an outage)
            self.log("error", "sending failed: %r" % (exc,))
            return False
        if status == 200 or status == 204:
            return True
        if status == 400:
            self.log("error", "database refused a batch as malformed (HTTP 400)")
            return None
        self.log("warning", "database answered HTTP %d" % status)
        return False

    def _run_id(self, number, now, wall):
        run = self._runs[number]
        if run[1] is None:
            start_ms = wall - self.clock.ticks_diff(now, run[0])
            secs = max(start_ms // 1000, self._last_run_secs + 1)
            self._last_run_secs = secs
            run[1] = run_id_of(self.clock.utc(secs * 1000))
            run.append(secs * 1000)
        return run[1]

    def _body(self, batch, now, wall):
        body = {}
        new_runs = []
        for number, packed in batch:
            rid = self._run_id(number, now, wall)
            rec, bad = record(packed)
            self.nonfinite += bad
            body[L.SAMPLE % (rid, key(rec["i"]))] = rec
            if not self._runs[number][2] and number not in new_runs:
                new_runs.append(number)
                body[L.META % rid] = {"started_ms": self._runs[number][3], "robot": self.robot,
                                              "keep_every": self.keep_every}
        latest = self._latest
        if latest is not None and latest is not self._latest_sent:
            rid = self._run_id(latest[0], now, wall)
            rec, _ = record(latest[1])
            rec["updated_ms"] = wall - self.clock.ticks_diff(now, latest[2])
            rec["run"] = rid
            body[L.STATUS] = rec
        body[L.FORWARDER] = {
            "sent": self.sent + len(batch),
            "dropped": self.backlog.dropped,
            "backlog": len(self.backlog) - len(batch),
            "updated_ms": wall,
            "failures": self.failures,
            "rejected": self.rejected,
            "partial": self.merger.partial,
            "nonfinite": self.nonfinite,
            "thinned": self.thinned,
            "decoder": dict(self.decoder.stats),
        }
        return body, new_runs, latest

    def stats(self):
        with self.lock:
            out = {
                "accepted": self.backlog.accepted, "sent": self.sent, "dropped": self.backlog.dropped,
                "backlog": len(self.backlog), "failures": self.failures, "rejected": self.rejected,
                "partial": self.merger.partial, "nonfinite": self.nonfinite, "requests": self.requests,
                "thinned": self.thinned,
            }
            out["decoder"] = dict(self.decoder.stats)
        return out


class Uplink:
    """PATCH ``{database_url}/robots/{robot}.json`` with the auth token as ``?auth=``."""

    def __init__(self, http, database_url, robot, auth, timeout_s):
        base, _, query = database_url.partition("?")
        self.url = base.rstrip("/") + "/" + L.ROBOTS_PATH + "/" + robot + ".json"
        self.query = (query + "&" if query else "") + "print=silent"
        self.http = http
        self.auth = auth
        self.timeout_s = timeout_s

    def patch(self, body):
        """Returns the HTTP status; raises OSError when the database cannot be reached."""
        token = self.auth.token()
        url = self.url + "?" + self.query + ("&auth=" + token if token else "")
        data = json.dumps(body).encode()
        status, _ = self.http.request("PATCH", url, data, self.timeout_s)
        if status == 401:
            self.auth.invalidate()
        return status


class StaticToken:
    """A fixed token (a local database token, or a legacy database secret)."""

    def __init__(self, token):
        self._token = token

    def token(self):
        return self._token

    def invalidate(self):
        pass
