"""The local Realtime Database over raw HTTP: auth rules, bad input, CORS, SSE for browsers, persistence."""

from __future__ import annotations

import http.client
import json
import socket
import time
from urllib.parse import quote, urlsplit

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.rtdb import start
from sim.rtdb.rules import Rules

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]
PAGE = "http://127.0.0.1:8123"     # the page origin these tests configure for CORS


@pytest.fixture
def rtdb(tmp_path):
    """A fresh database with the admin path on (opt-in) and one allowed page origin."""
    with start(data=tmp_path / "rtdb.jsonl", robots=["clmr-01", "clmr-02"], allow_owner=True,
               cors_origins=[PAGE]) as db:
        yield db


def call(db, method, path, body=None, token=None, headers=None, bearer=None):
    """One request on a fresh connection; returns (status, headers, parsed body or None)."""
    host, port = urlsplit(db.url).hostname, urlsplit(db.url).port
    conn = http.client.HTTPConnection(host, port, timeout=5)
    url = path + ((("&" if "?" in path else "?") + "auth=" + quote(token)) if token else "")
    hdrs = dict(headers or {})
    if bearer:
        hdrs["Authorization"] = "Bearer " + bearer
    data = body if isinstance(body, (bytes, type(None))) else json.dumps(body).encode()
    conn.request(method, url, body=data, headers=hdrs)
    resp = conn.getresponse()
    raw = resp.read()
    conn.close()
    return resp.status, dict(resp.getheaders()), (json.loads(raw) if raw else None)


def admin_get(db, path):
    return call(db, "GET", path, bearer="owner")[2]


def test_unauthenticated_and_wrong_token_writes_are_refused(rtdb):
    assert call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1})[0] == 401
    status, _, body = call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, token="not-a-token")
    assert status == 401 and "auth token" in body["error"]
    assert call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, bearer="wrong")[0] == 401
    assert call(rtdb, "PATCH", "/robots/clmr-01.json", {"status/x": 1})[0] == 401
    assert call(rtdb, "POST", "/robots/clmr-01/log.json", {"x": 1})[0] == 401
    assert call(rtdb, "DELETE", "/robots/clmr-01.json")[0] == 401
    assert admin_get(rtdb, "/.json") is None                 # nothing was written
    assert rtdb.stats["denied"] >= 4 and rtdb.stats["rejected_tokens"] == 2


def test_device_writes_only_its_own_robot(rtdb):
    dev = rtdb.device_token("clmr-01")
    assert call(rtdb, "PUT", "/robots/clmr-01/status.json?print=silent", {"x": 1}, token=dev)[0] == 204
    patch = {"status/y": 2, "forwarder/sent": 1}
    assert call(rtdb, "PATCH", "/robots/clmr-01.json", patch, token=dev)[0] == 200
    assert call(rtdb, "PUT", "/robots/clmr-02/status.json", {"x": 9}, token=dev)[0] == 401
    assert call(rtdb, "PUT", "/robots.json", {"clmr-01": {"x": 9}}, token=dev)[0] == 401     # a parent
    assert call(rtdb, "PATCH", "/robots.json", {"clmr-01/a": 1, "clmr-02/a": 1}, token=dev)[0] == 401
    assert call(rtdb, "PUT", "/other.json", 1, token=dev)[0] == 401
    assert admin_get(rtdb, "/.json") == {"robots": {"clmr-01": {"status": {"x": 1, "y": 2},
                                                                "forwarder": {"sent": 1}}}}


def test_reader_reads_robots_but_writes_nothing(rtdb):
    call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, token=rtdb.device_token("clmr-01"))
    reader = rtdb.reader_token
    assert call(rtdb, "GET", "/robots/clmr-01/status.json", token=reader)[2] == {"x": 1}
    assert call(rtdb, "GET", "/robots/clmr-01/status.json", bearer=reader)[2] == {"x": 1}
    assert call(rtdb, "GET", "/robots.json")[0] == 401                     # reading needs a user
    assert call(rtdb, "GET", "/.json", token=reader)[0] == 401             # only /robots is readable
    assert call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 2}, token=reader)[0] == 401
    assert admin_get(rtdb, "/robots/clmr-01/status.json") == {"x": 1}


def test_owner_is_admin_only_when_allowed(tmp_path):
    from sim.rtdb import RtdbConfig

    for db in (start(config=RtdbConfig(allow_owner=False)), start()):     # off unless opted in
        with db:
            assert call(db, "PUT", "/a.json", 1, bearer="owner")[0] == 401
            assert call(db, "GET", "/robots.json", bearer="owner")[0] == 401
            assert call(db, "GET", "/robots.json?auth=owner")[0] == 401
    with start(allow_owner=True) as db:
        assert call(db, "PUT", "/a.json", 1, bearer="owner")[0] == 200
        # firebase-admin's databaseAuthVariableOverride: the rules judge the overridden auth
        over = quote(json.dumps({"uid": "device-clmr-01"}))
        q = f"auth_variable_override={over}"
        assert call(db, "PUT", f"/robots/clmr-01/a.json?{q}", 1, bearer="owner")[0] == 200
        assert call(db, "PUT", f"/robots/clmr-02/a.json?{q}", 1, bearer="owner")[0] == 401


@pytest.mark.parametrize("body", [b"{not json", b'{"x": NaN}', b'{"x": Infinity}', b"", b'{"a.b": 1}',
                                  b'{"x": {".sv": "bogus"}}', b"\xff\xfe"])
def test_bad_bodies_are_refused_and_change_nothing(rtdb, body):
    dev = rtdb.device_token("clmr-01")
    call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, token=dev)
    status, _, reply = call(rtdb, "PUT", "/robots/clmr-01/status.json", body, token=dev)
    assert status == 400 and "error" in reply
    assert call(rtdb, "PATCH", "/robots/clmr-01/status.json", body, token=dev)[0] == 400
    assert admin_get(rtdb, "/robots/clmr-01/status.json") == {"x": 1}


def test_bad_paths_and_queries_are_400_and_the_server_keeps_serving(rtdb):
    assert call(rtdb, "GET", "/robots/a%23b.json", bearer="owner")[0] == 400
    assert call(rtdb, "GET", "/robots", bearer="owner")[0] == 404
    assert call(rtdb, "GET", "/r.json?orderBy=nojson", bearer="owner")[0] == 400
    assert call(rtdb, "GET", "/r.json?limitToLast=3", bearer="owner")[0] == 400
    assert call(rtdb, "GET", '/r.json?orderBy="$key"&limitToLast=-1', bearer="owner")[0] == 400
    assert call(rtdb, "PATCH", "/r.json", [1, 2], bearer="owner")[0] == 400
    # garbage that is not HTTP at all
    with socket.create_connection((urlsplit(rtdb.url).hostname, rtdb.port), timeout=5) as s:
        s.sendall(b"\x00\x01garbage\r\n\r\n")
        s.recv(1000)
    assert call(rtdb, "PUT", "/r.json", 5, bearer="owner")[0] == 200


def test_method_override_for_clients_without_patch(rtdb):
    dev = rtdb.device_token("clmr-01")
    status, _, _ = call(rtdb, "POST", "/robots/clmr-01.json", {"a": 1}, token=dev,
                        headers={"X-HTTP-Method-Override": "PATCH"})
    assert status == 200
    assert admin_get(rtdb, "/robots/clmr-01.json") == {"a": 1}


def test_cors_preflight_and_headers_only_for_the_configured_origin(rtdb):
    status, headers, _ = call(rtdb, "OPTIONS", "/robots.json",
                              headers={"Origin": PAGE, "Access-Control-Request-Method": "GET"})
    assert status == 204
    assert headers["Access-Control-Allow-Origin"] == PAGE
    assert "PATCH" in headers["Access-Control-Allow-Methods"]
    status, headers, _ = call(rtdb, "GET", "/robots.json", token=rtdb.reader_token, headers={"Origin": PAGE})
    assert status == 200 and headers["Access-Control-Allow-Origin"] == PAGE
    status, headers, _ = call(rtdb, "GET", "/robots.json", token=rtdb.reader_token)   # not a browser
    assert status == 200 and "Access-Control-Allow-Origin" not in headers


def test_a_page_of_another_origin_gets_no_cors_and_writes_nothing(rtdb):
    evil = {"Origin": "http://localhost:9999"}
    status, headers, _ = call(rtdb, "OPTIONS", "/a.json", headers=dict(evil, **{
        "Access-Control-Request-Method": "PUT", "Access-Control-Request-Headers": "authorization"}))
    assert status == 403 and "Access-Control-Allow-Origin" not in headers
    # a "simple" request (no preflight) with the admin credential in the URL: refused before anything
    status, headers, _ = call(rtdb, "POST", "/a.json?auth=owner", b"1", headers=dict(evil, **{
        "Content-Type": "text/plain"}))
    assert status == 403 and "Access-Control-Allow-Origin" not in headers
    assert admin_get(rtdb, "/a.json") is None and rtdb.stats["refused_origins"] == 2
    with start() as db:                                   # no origin configured: no page is answered
        assert call(db, "OPTIONS", "/robots.json", headers={"Origin": PAGE})[0] == 403


def read_events(resp, count, timeout=5.0):
    """Parse ``count`` SSE events from an open http.client response."""
    events, deadline, lines = [], time.monotonic() + timeout, []
    while len(events) < count and time.monotonic() < deadline:
        line = resp.fp.readline().decode()
        if line in ("\n", ""):
            if lines:
                fields = dict(ln.split(": ", 1) for ln in lines)
                events.append((fields["event"], json.loads(fields["data"])))
                lines = []
            if line == "":
                break
        else:
            lines.append(line.rstrip("\n"))
    return events


def test_event_stream_with_auth_query_parameter_as_a_browser_uses_it(rtdb):
    dev = rtdb.device_token("clmr-01")
    call(rtdb, "PUT", "/robots/clmr-01/status.json", {"x": 1}, token=dev)
    conn = http.client.HTTPConnection(urlsplit(rtdb.url).hostname, rtdb.port, timeout=5)
    conn.request("GET", "/robots/clmr-01/status.json?auth=" + rtdb.reader_token,
                 headers={"Accept": "text/event-stream", "Origin": PAGE})
    resp = conn.getresponse()
    assert resp.status == 200 and resp.getheader("Content-Type") == "text/event-stream"
    assert resp.getheader("Access-Control-Allow-Origin") == PAGE
    assert read_events(resp, 1) == [("put", {"path": "/", "data": {"x": 1}})]
    call(rtdb, "PATCH", "/robots/clmr-01/status.json", {"x": 2}, token=dev)
    got = read_events(resp, 2, timeout=3)                 # the patch, then a keep-alive (1 s period)
    assert got == [("patch", {"path": "/", "data": {"x": 2}}), ("keep-alive", None)]
    conn.close()
    status, _, _ = call(rtdb, "GET", "/robots/clmr-01/status.json", headers={"Accept": "text/event-stream"})
    assert status == 401                                  # no token: no stream


def test_data_survives_a_restart_and_a_torn_last_line(tmp_path):
    path = tmp_path / "db.jsonl"
    with start(data=path, allow_owner=True) as db:
        call(db, "PUT", "/robots/clmr-01/status.json", {"x": 1}, token=db.device_token("clmr-01"))
        call(db, "PATCH", "/robots/clmr-01.json", {"runs/r/samples/0000000001": {"i": 1}}, bearer="owner")
    with start(data=path, allow_owner=True) as db:
        runs = {"r": {"samples": {"0000000001": {"i": 1}}}}
        assert admin_get(db, "/robots/clmr-01.json") == {"status": {"x": 1}, "runs": runs}
        call(db, "DELETE", "/robots/clmr-01/status.json", bearer="owner")
        db.database.abandon()                            # as if killed: no compaction at stop
        with db.database.data_file.open("a", encoding="utf-8") as journal:  # and killed mid-line
            journal.write('{"op": "put", "path": "/robots/clmr-01/x", "da')
    with start(data=path, allow_owner=True) as db:
        assert db.database.skipped_journal_lines == 1
        assert db.database.backup_file.read_text().endswith('"da')            # the original is kept
        assert admin_get(db, "/robots/clmr-01.json") == {"runs": {"r": {"samples": {"0000000001": {"i": 1}}}}}


def test_the_shipped_rules_file_loads_with_the_policy():
    from sim.rtdb import DEFAULT_RULES

    rules = Rules.load(DEFAULT_RULES)
    dev = {"uid": "device-clmr-01"}
    assert rules.allows(dev, ("robots", "clmr-01", "runs", "r", "samples", "0000000001"), "write")
    assert not rules.allows(dev, ("robots", "clmr-02", "status"), "write")
    assert not rules.allows(dev, ("robots",), "write")
    assert not rules.allows(None, ("robots", "clmr-01"), "write")
    assert not rules.allows(None, ("robots", "clmr-01"), "read")
    assert rules.allows({"uid": "reader"}, ("robots", "clmr-01", "status"), "read")
    assert not rules.allows({"uid": "reader"}, (), "read")
    assert not rules.allows({"uid": "reader"}, ("robots", "clmr-01"), "write")


def test_a_refused_write_leaves_a_kept_alive_connection_usable(rtdb):
    conn = http.client.HTTPConnection(urlsplit(rtdb.url).hostname, rtdb.port, timeout=5)
    conn.request("PATCH", "/robots/clmr-01.json?auth=forged", body=b'{"a": 1}')
    resp = conn.getresponse()
    assert resp.status == 401
    resp.read()
    conn.request("PATCH", "/robots/clmr-01.json?auth=" + rtdb.device_token("clmr-01"), body=b'{"a": 2}')
    resp = conn.getresponse()
    assert resp.status == 200 and json.loads(resp.read()) == {"a": 2}
    conn.close()


def test_stop_cuts_kept_alive_connections():
    db = start(allow_owner=True)
    conn = http.client.HTTPConnection(urlsplit(db.url).hostname, db.port, timeout=5)
    conn.request("PUT", "/a.json", body=b"1", headers={"Authorization": "Bearer owner"})
    assert conn.getresponse().read() == b"1"
    db.stop()
    with pytest.raises((OSError, http.client.HTTPException)):
        conn.request("PUT", "/a.json", body=b"2", headers={"Authorization": "Bearer owner"})
        conn.getresponse().read()
    conn.close()


QUERIES = ["", "print=silent", "shallow=true", 'orderBy="$key"&limitToLast=2', 'orderBy="x"&startAt=1',
           "orderBy=1", "limitToFirst=x", 'orderBy="$value"&equalTo=true']
KEYS = st.text(alphabet="ab.$/#0", max_size=3)
JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=4)),
                    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(KEYS, c, max_size=3)),
                    max_leaves=8)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(method=st.sampled_from(["GET", "PUT", "PATCH", "POST", "DELETE", "OPTIONS"]),
       path=st.one_of(st.text(alphabet="/abc.$#[]%?&=-_0123456789 jsonJ\"", max_size=30),
                      st.builds("robots/clmr-01/{}.json?{}".format,
                                st.text(alphabet="/ab.$#[]-_09", max_size=12),
                                st.sampled_from(QUERIES))),
       body=st.one_of(st.binary(max_size=200), st.builds(lambda v: json.dumps(v).encode(), JSON)),
       token=st.sampled_from([None, "owner", "forged", "device", "reader"]),
       accept=st.sampled_from(["", "text/event-stream"]))
def test_random_requests_never_break_the_server(rtdb, method, path, body, token, accept):
    real = {"device": rtdb.device_token("clmr-01"), "reader": rtdb.reader_token}.get(token, token)
    host, port = urlsplit(rtdb.url).hostname, rtdb.port
    conn = http.client.HTTPConnection(host, port, timeout=5)
    headers = {"Accept": accept} if accept else {}
    if real:
        headers["Authorization"] = "Bearer " + real
    try:
        conn.request(method, "/" + quote(path, safe="/.?&=%\"$") if path else "/", body=body or None,
                     headers=headers)
        resp = conn.getresponse()
        assert resp.status < 500
        if resp.getheader("Content-Type") != "text/event-stream":
            resp.read()
    finally:
        conn.close()
    assert rtdb.stats["internal_errors"] == 0
    assert call(rtdb, "GET", "/.json", bearer="owner")[0] == 200          # still serving


def test_a_multi_path_update_with_overlapping_paths_is_refused(rtdb):
    status, _, body = call(rtdb, "PATCH", "/robots/clmr-01.json", {"status": {"x": 1}, "status/y": 2},
                           bearer="owner")
    assert status == 400 and "ancestor" in body["error"]
    assert admin_get(rtdb, "/robots.json") is None


OWNER = {"Authorization": "Bearer owner"}


def test_concurrent_writers_and_a_stream_agree_on_the_final_state(rtdb):
    """Four writers PATCH at once; replaying the stream's events gives exactly the stored tree."""
    import threading

    host, port = urlsplit(rtdb.url).hostname, rtdb.port
    conn = http.client.HTTPConnection(host, port, timeout=10)
    conn.request("GET", "/robots.json?auth=" + rtdb.reader_token, headers={"Accept": "text/event-stream"})
    resp = conn.getresponse()
    assert read_events(resp, 1) == [("put", {"path": "/", "data": None})]

    def writer(w):
        c = http.client.HTTPConnection(host, port, timeout=10)
        for k in range(40):
            body = json.dumps({f"status/w{w}": k, f"runs/r/samples/{w:02d}{k:03d}": {"k": k}}).encode()
            c.request("PATCH", f"/robots/clmr-0{1 + w % 2}.json", body=body, headers=OWNER)
            c.getresponse().read()
        c.close()

    threads = [threading.Thread(target=writer, args=(w,)) for w in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    events = read_events(resp, 160, timeout=10)
    conn.close()
    assert len(events) == 160
    state: dict = {}
    for name, msg in events:
        assert name == "patch"
        robot = msg["path"].strip("/")
        for rel, value in msg["data"].items():
            node = state.setdefault(robot, {})
            *parents, last = rel.split("/")
            for p in parents:
                node = node.setdefault(p, {})
            node[last] = value
    assert state == admin_get(rtdb, "/robots.json")
