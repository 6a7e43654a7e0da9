"""The local Realtime Database under load and abuse: concurrent methods, depth, short bodies,
empty writes, slow and stuck clients, the connection cap, latency, durability modes."""

from __future__ import annotations

import http.client
import json
import logging
import random
import socket
import statistics
import threading
import time

import firebase_admin
import pytest
from firebase_admin import db as fdb
from firebase_admin import exceptions

from sim.rtdb import RtdbConfig, start
from sim.rtdb.tree import MAX_DEPTH
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(90)]
OWNER = {"Authorization": "Bearer owner"}


@pytest.fixture
def rtdb(tmp_path):
    with start(data=tmp_path / "rtdb.jsonl", robots=["clmr-01", "clmr-02"], allow_owner=True) as db:
        yield db


def request(db, method, path, body=None, headers=None, conn=None):
    """(status, parsed body) on ``conn`` (kept alive) or a fresh connection."""
    own = conn is None
    conn = conn or http.client.HTTPConnection("127.0.0.1", db.port, timeout=10)
    data = body if isinstance(body, (bytes, type(None))) else json.dumps(body).encode()
    conn.request(method, path, body=data, headers=dict(headers or {}))
    resp = conn.getresponse()
    raw = resp.read()
    if own:
        conn.close()
    return resp.status, (json.loads(raw) if raw else None)


def nested(depth, leaf=1):
    value = leaf
    for i in range(depth):
        value = {f"k{i}": value}
    return value


# ---- 1. no 5xx under any mix of concurrent methods ------------------------------------------------

ROUNDS = 40


def _mixed_worker(db, seed, statuses, answers):
    rnd, conn = random.Random(seed), http.client.HTTPConnection("127.0.0.1", db.port, timeout=20)
    big = {f"k{i}": {"v": i, "w": [i, i + 1]} for i in range(3000)}   # wide: rendering takes a while
    for n in range(ROUNDS):
        method = rnd.choice(["GET", "PUT", "PATCH", "POST", "DELETE", "PATCH"])
        if method == "PUT":
            status, body = request(db, "PUT", "/robots/clmr-01/o.json", big, OWNER, conn)
            answers.append(body == json.loads(json.dumps(big)))
        elif method == "PATCH":
            change = {f"k{rnd.randrange(6000)}": n}
            status, _ = request(db, "PATCH", "/robots/clmr-01/o.json", change, OWNER, conn)
        elif method == "POST":
            status, _ = request(db, "POST", "/robots/clmr-01/log.json", {"n": n}, OWNER, conn)
        elif method == "DELETE":
            where = f"/robots/clmr-01/o/k{rnd.randrange(6000)}.json"
            status, _ = request(db, "DELETE", where, None, OWNER, conn)
        else:
            status, _ = request(db, "GET", "/robots/clmr-01.json", None,
                                dict(OWNER, **{"X-Firebase-ETag": "true"}), conn)
        statuses.append(status)
    conn.close()


def test_concurrent_methods_on_one_object_never_answer_5xx():
    with start(allow_owner=True) as db:                     # memory only: the answers are the subject
        _concurrent_methods(db)


def _concurrent_methods(rtdb):
    streams = []
    for _ in range(2):                                        # streaming readers of the same object
        conn = http.client.HTTPConnection("127.0.0.1", rtdb.port, timeout=20)
        conn.request("GET", "/robots/clmr-01.json", headers=dict(OWNER, Accept="text/event-stream"))
        streams.append(conn.getresponse())
    statuses, answers = [], []
    threads = [threading.Thread(target=_mixed_worker, args=(rtdb, s, statuses, answers)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(80)
    assert len(statuses) == 8 * ROUNDS
    assert set(statuses) <= {200, 204}, sorted(set(statuses))
    assert answers and all(answers)                           # each PUT answered with what it wrote
    assert rtdb.stats["internal_errors"] == 0
    for resp in streams:
        assert resp.fp.readline().startswith(b"event: put")
        resp.close()


# ---- 2. depth -------------------------------------------------------------------------------------

def test_writes_deeper_than_32_levels_are_refused_and_reads_keep_working(rtdb):
    base = "/robots/clmr-01"                                  # 2 levels
    assert request(rtdb, "PUT", base + "/d.json", nested(MAX_DEPTH - 3), OWNER)[0] == 200
    assert request(rtdb, "PUT", base + "/e.json", nested(MAX_DEPTH - 2), OWNER)[0] == 400
    assert request(rtdb, "PATCH", base + ".json", {"f/g": nested(MAX_DEPTH - 3)}, OWNER)[0] == 400
    deep_path = "/" + "/".join(f"p{i}" for i in range(MAX_DEPTH + 1)) + ".json"
    assert request(rtdb, "PUT", deep_path, 1, OWNER)[0] == 400
    for depth in (500, 900, 100_000):                         # the depths, and past the parser's
        status, body = request(rtdb, "PUT", base + "/x.json", b"[" * depth + b"]" * depth, OWNER)
        assert status == 400 and "error" in body
    status, body = request(rtdb, "GET", "/robots.json", None, OWNER)
    assert status == 200 and set(body["clmr-01"]) == {"d"}
    assert rtdb.stats["internal_errors"] == 0


def test_the_sdk_sees_a_too_deep_write_as_a_firebase_error(rtdb):
    app = firebase_admin.initialize_app(options={"databaseURL": rtdb.database_url()}, name="deep")
    try:
        with pytest.raises(exceptions.InvalidArgumentError):
            fdb.reference("/robots/clmr-01/x", app=app).set(nested(40))
        assert fdb.reference("/robots", app=app).get() is None
    finally:
        firebase_admin.delete_app(app)


def test_a_journal_with_a_too_deep_value_is_cut_at_load_counted_and_logged(tmp_path, caplog):
    path = tmp_path / "old.jsonl"
    snapshot = {"robots": {"clmr-01": {"status": {"x": 1}, "deep": nested(900)}}}
    lines = [{"op": "put", "path": "/", "data": snapshot},
             {"op": "put", "path": "/robots/clmr-02/deep", "data": nested(40)}]
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    with caplog.at_level(logging.WARNING, logger="clmr.rtdb"), start(data=path, allow_owner=True) as db:
        status, body = request(db, "GET", "/robots.json", None, OWNER)
        assert status == 200 and body["clmr-01"]["status"] == {"x": 1}
        assert db.database.truncated_values == 2 and db.database.skipped_journal_lines == 0
        assert "deeper than 32 levels" in caplog.text
        depth, node = 0, body
        while isinstance(node, dict):                         # what is left is within the limit
            node, depth = next(iter(node.values())), depth + 1
        assert depth <= MAX_DEPTH


# ---- 3. short bodies ------------------------------------------------------------------------------

def _raw(db, data, half_close=True):
    with socket.create_connection(("127.0.0.1", db.port), timeout=5) as s:
        s.sendall(data)
        if half_close:
            s.shutdown(socket.SHUT_WR)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
        return out


@pytest.mark.parametrize("body", [
    b"Content-Length: 6\r\n\r\n123",
    b"Transfer-Encoding: chunked\r\n\r\n6\r\n123",
    b"Transfer-Encoding: chunked\r\n\r\n3\r\n123\r\n",
])
def test_a_body_shorter_than_announced_is_refused_and_stores_nothing(rtdb, body):
    token = rtdb.device_token("clmr-01")
    reply = _raw(rtdb, f"PUT /robots/clmr-01/a.json?auth={token} HTTP/1.1\r\nHost: x\r\n".encode() + body)
    assert reply == b"" or reply.startswith(b"HTTP/1.1 400"), reply[:80]
    assert request(rtdb, "GET", "/robots.json", None, OWNER) == (200, None)


# ---- 4. empty writes are authorised and change nothing ------------------------------------------

def test_empty_and_refused_writes_leave_data_and_journal_unchanged(rtdb, tmp_path):
    journal = tmp_path / "rtdb.jsonl"
    dev, reader = rtdb.device_token("clmr-01"), rtdb.reader_token
    assert request(rtdb, "PUT", f"/robots/clmr-01/s.json?auth={dev}", {"x": 1})[0] == 200
    size = journal.stat().st_size
    for _ in range(50):
        assert request(rtdb, "PATCH", "/robots/clmr-01.json", {})[0] == 401
        assert request(rtdb, "PATCH", f"/robots/clmr-01.json?auth={reader}", {})[0] == 401
        assert request(rtdb, "PATCH", f"/robots/clmr-02.json?auth={dev}", {})[0] == 401
        assert request(rtdb, "DELETE", "/robots/clmr-01/none.json")[0] == 401
    assert request(rtdb, "PATCH", f"/robots/clmr-01.json?auth={dev}", {})[0] == 200     # allowed no-op
    assert request(rtdb, "DELETE", f"/robots/clmr-01/none.json?auth={dev}")[0] == 200  # nothing there
    assert journal.stat().st_size == size
    assert request(rtdb, "GET", "/robots.json", None, OWNER) == (200, {"clmr-01": {"s": {"x": 1}}})


# ---- 6. resources ---------------------------------------------------------------------------------

def test_connections_beyond_the_cap_are_refused_counted_and_the_server_recovers():
    with start(config=RtdbConfig(max_connections=4)) as db:
        idle = [socket.create_connection(("127.0.0.1", db.port), timeout=5) for _ in range(4)]
        wait_for(lambda: db.open_connections == 4, 5.0, "4 open connections")
        with socket.create_connection(("127.0.0.1", db.port), timeout=5) as extra:
            assert extra.recv(100).startswith(b"HTTP/1.1 503")
        assert db.stats["refused_connections"] == 1
        for s in idle:
            s.close()
        wait_for(lambda: db.open_connections == 0, 5.0, "every connection closed")
        assert request(db, "GET", f"/robots.json?auth={db.reader_token}") == (200, None)


@pytest.mark.parametrize("part", ["headers", "body"])
def test_a_dripping_client_is_cut_after_the_request_timeout(part):
    with start(config=RtdbConfig(request_timeout_s=0.5)) as db:
        head = f"PUT /robots/clmr-01/a.json?auth={db.device_token('clmr-01')} HTTP/1.1\r\n"
        data = (head + "Host: x\r\nX-Pad: " + "a" * 100).encode() if part == "headers" else \
            (head + "Host: x\r\nContent-Length: 1000\r\n\r\n").encode() + b"1" * 100
        with socket.create_connection(("127.0.0.1", db.port), timeout=5) as s:
            t0, closed = time.monotonic(), False
            for byte in data:                                 # one byte every 20 ms: 2 s in all
                try:
                    s.sendall(bytes([byte]))
                except OSError:
                    closed = True
                    break
                time.sleep(0.02)  # paces the bytes
            s.settimeout(3)
            try:
                closed = closed or s.recv(100) == b""
            except OSError:
                closed = True
            assert closed and time.monotonic() - t0 < 4
        assert db.stats["timeouts"] >= 1


def test_an_idle_kept_alive_connection_is_closed():
    with start(config=RtdbConfig(idle_timeout_s=0.3)) as db:
        conn = http.client.HTTPConnection("127.0.0.1", db.port, timeout=5)
        assert request(db, "GET", f"/robots.json?auth={db.reader_token}", conn=conn)[0] == 200
        wait_for(lambda: db.open_connections == 0, 3, "the idle connection closed")
        assert db.stats["idle_closed"] == 1 and db.stats["timeouts"] == 0


def test_a_stream_that_is_never_read_is_dropped_not_buffered():
    cfg = RtdbConfig(max_listener_bytes=256 << 10, stream_send_timeout_s=1.0)
    with start(config=cfg, allow_owner=True) as db:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", db.port))
        s.sendall(f"GET /robots.json?auth={db.reader_token} HTTP/1.1\r\nHost: x\r\n"
                  "Accept: text/event-stream\r\n\r\n".encode())     # and never reads
        wait_for(lambda: db.stats["streams"] == 1, 5.0, "one open stream")
        blob = "x" * 20_000
        for i in range(200):                                  # 4 MB of events for it
            assert request(db, "PUT", f"/robots/clmr-01/v{i % 5}.json", blob, OWNER)[0] == 200
        wait_for(lambda: db.stats["dropped_streams"] == 1, 10, "the unread stream dropped")
        wait_for(lambda: not db.database.listener_count, 5.0, "no listener left")
        s.close()


# ---- 7. latency -----------------------------------------------------------------------------------

def test_a_kept_alive_small_get_has_no_delayed_ack_stall(rtdb):
    conn = http.client.HTTPConnection("127.0.0.1", rtdb.port, timeout=5)
    request(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, OWNER, conn)
    times = []
    for _ in range(100):
        t0 = time.perf_counter()
        assert request(rtdb, "GET", "/robots/clmr-01/status.json", None, OWNER, conn)[0] == 200
        times.append(time.perf_counter() - t0)
    conn.close()
    assert statistics.median(times) < 0.02                   # the two-packet reply stalled 44 ms


# ---- 8. durability modes --------------------------------------------------------------------------

def test_fsync_modes(tmp_path):
    with start(data=tmp_path / "a.jsonl", config=RtdbConfig(fsync="always"), allow_owner=True) as db:
        for i in range(5):
            request(db, "PUT", f"/a/{i}.json", i, OWNER)
        assert db.database.fsyncs == 5
    with start(data=tmp_path / "b.jsonl", config=RtdbConfig(fsync="batch", fsync_period_s=0.05),
               allow_owner=True) as db:
        for i in range(5):
            request(db, "PUT", f"/a/{i}.json", i, OWNER)
        wait_for(lambda: 1 <= db.database.fsyncs < 5, 5.0, "1 to 4 fsyncs")
    with start(data=tmp_path / "c.jsonl", config=RtdbConfig(fsync="never"), allow_owner=True) as db:
        request(db, "PUT", "/a.json", 1, OWNER)
        time.sleep(0.1)  # a window in which no fsync may happen
        assert db.database.fsyncs == 0


# ---- 9. bodies of requests without a token --------------------------------------------------------

def _answer(sock, timeout=5.0):
    """Everything the server sends until it closes (or ``timeout``): (bytes, closed)."""
    sock.settimeout(timeout)
    out, end = b"", time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            chunk = sock.recv(65536)
            if not chunk:
                return out, True
            out += chunk
    except TimeoutError:
        pass
    return out, False


@pytest.mark.parametrize("target", ["/robots/clmr-01/a.json", "/v1/accounts:signInWithPassword?key=k"])
@pytest.mark.parametrize("expect", [False, True])
def test_an_unauthenticated_body_past_64_kib_is_refused_before_it_is_read(rtdb, target, expect):
    """16 MiB announced and not one byte sent: the 413 comes at once and the connection closes (the
    review: bodies up to 16 MiB were read before the 401; 24 in parallel added 179 MiB)."""
    head = (f"POST {target} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Content-Length: {16 << 20}\r\n" + ("Expect: 100-continue\r\n" if expect else "") + "\r\n")
    with socket.create_connection(("127.0.0.1", rtdb.port), timeout=5) as s:
        t0 = time.monotonic()
        s.sendall(head.encode())
        reply, closed = _answer(s)
    assert reply.startswith(b"HTTP/1.1 413") and b"100 Continue" not in reply, reply[:200]
    assert closed and time.monotonic() - t0 < 3
    assert rtdb.stats["refused_bodies"] == 1


def test_an_unauthenticated_chunked_body_is_cut_at_64_kib(rtdb):
    """Chunks sent up to 80 KiB, then the client waits: the answer comes without the rest."""
    with socket.create_connection(("127.0.0.1", rtdb.port), timeout=5) as s:
        s.sendall(b"PUT /robots/clmr-01/a.json HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n")
        for _ in range(5):
            s.sendall(b"4000\r\n" + b"1" * 0x4000 + b"\r\n")     # 16 KiB each
        reply, closed = _answer(s)
    assert reply.startswith(b"HTTP/1.1 413") and closed, reply[:200]
    assert rtdb.stats["refused_bodies"] == 1


def test_a_bad_token_closes_the_connection_before_its_body_is_read(rtdb):
    with socket.create_connection(("127.0.0.1", rtdb.port), timeout=5) as s:
        s.sendall(b"PUT /robots/clmr-01/a.json?auth=wrong HTTP/1.1\r\nHost: x\r\n"
                  b"Content-Length: 1000000\r\n\r\n")
        reply, closed = _answer(s)
    assert reply.startswith(b"HTTP/1.1 401") and b"Connection: close" in reply and closed, reply[:200]


def test_a_request_with_a_token_keeps_the_larger_body_limit(rtdb):
    token = rtdb.device_token("clmr-01")
    big = {"blob": "x" * (1 << 20)}                                 # 1 MiB: 16 times the anonymous limit
    conn = http.client.HTTPConnection("127.0.0.1", rtdb.port, timeout=10)
    path = f"/robots/clmr-01/big.json?auth={token}&print=silent"
    assert request(rtdb, "PUT", path, big, conn=conn)[0] == 204
    small = {"x": 1}                                                # and the connection is kept
    assert request(rtdb, "PUT", f"/robots/clmr-01/s.json?auth={token}", small, conn=conn) == (200, small)
    assert request(rtdb, "PUT", "/robots/clmr-01/s.json", small, conn=conn)[0] == 401   # small, no token
    conn.close()
    assert rtdb.stats["refused_bodies"] == 0


_BODY_SENDER = r"""
import socket, sys, threading
port = int(sys.argv[1])
answers = []
def send():
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.sendall(b"PUT /robots/clmr-01/a.json HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n")
    chunk = b"10000\r\n" + b"1" * 0x10000 + b"\r\n"
    try:
        for _ in range(256):                                  # 16 MiB
            s.sendall(chunk)
    except OSError:
        pass
    try:
        answers.append(s.recv(12))
    except OSError:
        answers.append(b"reset")
    s.close()
threads = [threading.Thread(target=send) for _ in range(24)]
for t in threads: t.start()
for t in threads: t.join()
print(sum(a.startswith(b"HTTP/1.1 413") for a in answers))
"""


def _rss_kib(pid, field):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise AssertionError(field)


def test_24_parallel_anonymous_16_mib_bodies_cost_the_server_little_memory():
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "rtdb", "--port", "0", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline().split("http://127.0.0.1:")[1].split()[0])
        before = _rss_kib(proc.pid, "VmRSS")
        sender = subprocess.run([sys.executable, "-c", _BODY_SENDER, str(port)], capture_output=True,
                                text=True, timeout=60)
        peak = _rss_kib(proc.pid, "VmHWM")
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    grown = (peak - before) / 1024
    print(f"\nserver peak RSS - RSS before: {grown:.1f} MiB for 24 x 16 MiB anonymous bodies; "
          f"413 read by {sender.stdout.strip()} of 24 senders")
    assert grown < 16, grown                                        # each body cut at 64 KiB
    assert int(sender.stdout) >= 12                                 # most senders even read the 413


# ---- 10. one client cannot take every connection --------------------------------------------------

def test_one_client_holding_idle_sockets_cannot_lock_out_another():
    """The review: 128 idle sockets from one client locked everyone out for 60 s."""
    cfg = RtdbConfig(idle_timeout_s=4.0)
    assert cfg.max_connections_per_address < cfg.max_connections and RtdbConfig().idle_timeout_s <= 15
    with start(config=cfg) as db:
        hog = [socket.create_connection(("127.0.0.1", db.port), timeout=5)
               for _ in range(cfg.max_connections)]
        cap = cfg.max_connections_per_address
        wait_for(lambda: db.open_connections == cap and
                 db.stats["refused_address_connections"] == len(hog) - cap, 5.0, "the address's cap reached")
        t0 = time.monotonic()                                       # another client: served at once
        other = http.client.HTTPConnection("127.0.0.1", db.port, timeout=5, source_address=("127.0.0.2", 0))
        other.request("GET", f"/robots.json?auth={db.reader_token}")
        assert other.getresponse().status == 200 and time.monotonic() - t0 < 1.0
        other.close()
        refused = [s for s in hog if s.recv(100).startswith(b"HTTP/1.1 429")]   # the hog's extra ones
        assert len(refused) == len(hog) - cap
        wait_for(lambda: db.open_connections == 0, 8.0, "the idle sockets closed")
        assert db.stats["idle_closed"] == cap
        assert request(db, "GET", f"/robots.json?auth={db.reader_token}") == (200, None)   # the hog again
        for s in hog:
            s.close()
