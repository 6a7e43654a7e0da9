"""Firebase Authentication's password sign-in and token refresh, served by the local database, and
the ID tokens it issues judged by the project's rules (device writes its own robot only)."""

from __future__ import annotations

import http.client
import json
import os
import re
import secrets
import signal
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from urllib.parse import urlencode

import firebase_admin
import pytest
from firebase_admin import db as fdb
from firebase_admin import exceptions

from sim.rtdb import Account, RtdbConfig, start
from sim.rtdb.signin import hash_password

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]
PAGE = "http://127.0.0.1:8124"
FAST = 1000          # PBKDF2 iterations for test accounts (the default is 200,000)


def post(url, body, form=False, headers=None):
    """(status, parsed JSON) of a POST; JSON body unless ``form``."""
    data = urlencode(body).encode() if form else json.dumps(body).encode()
    ctype = "application/x-www-form-urlencoded" if form else "application/json"
    req = urllib.request.Request(url, data=data, method="POST", headers=dict(headers or {}, **{
        "Content-Type": ctype}))
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b"null")


def rest(method, url, body=None):
    data = None if body is None else json.dumps(body).encode()
    try:
        req = urllib.request.Request(url, data=data, method=method)
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b"null")


@pytest.fixture
def users():
    """Random passwords made at run time (never in the repository)."""
    return {"device": ("clmr-01@robots.test", "device-clmr-01", secrets.token_urlsafe(16)),
            "viewer": ("viewer@robots.test", "viewer", secrets.token_urlsafe(16))}


@pytest.fixture
def authdb(users):
    accounts = [Account.with_password(e, u, p, iterations=FAST) for e, u, p in users.values()]
    with start(accounts=accounts, robots=["clmr-01", "clmr-02"], cors_origins=[PAGE],
               config=RtdbConfig(token_ttl_s=2.0)) as db:
        yield db


def sign_in(db, email, password, key="any-key"):
    return post(f"{db.url}/v1/accounts:signInWithPassword?key={key}",
                {"email": email, "password": password, "returnSecureToken": True})


def test_sign_in_answers_as_firebase_does(authdb, users):
    email, uid, password = users["device"]
    status, body = sign_in(authdb, email.upper(), password)        # emails compare case-insensitively
    assert status == 200
    assert body["kind"] == "identitytoolkit#VerifyPasswordResponse" and body["registered"] is True
    assert body["localId"] == uid and body["email"] == email and body["expiresIn"] == "2"
    assert body["idToken"].count(".") == 2 and body["refreshToken"]
    for wrong in ((email, password + "x"), ("nobody@robots.test", password)):
        status, body = sign_in(authdb, *wrong)
        assert status == 400 and body["error"]["code"] == 400
        assert body["error"]["message"] == "INVALID_LOGIN_CREDENTIALS"
    assert sign_in(authdb, email, password, key="")[0] == 403       # no API key
    status, body = post(f"{authdb.url}/identitytoolkit.googleapis.com/v1/accounts:signInWithPassword?key=k",
                        {"email": email, "password": password})
    assert status == 200 and body["localId"] == uid                  # the Auth emulator's layout too
    assert password not in json.dumps(body)


def test_a_configured_api_key_is_required(users):
    email, uid, password = users["viewer"]
    with start(accounts=[Account.with_password(email, uid, password, FAST)],
               config=RtdbConfig(api_key="local-key")) as db:
        status, body = sign_in(db, email, password, key="other")
        assert status == 400 and body["error"]["message"].startswith("API key not valid")
        assert sign_in(db, email, password, key="local-key")[0] == 200


def test_id_tokens_are_judged_by_the_rules(authdb, users):
    device = sign_in(authdb, *users["device"][::2])[1]["idToken"]
    viewer = sign_in(authdb, *users["viewer"][::2])[1]["idToken"]
    base = authdb.url
    assert rest("PUT", f"{base}/robots/clmr-01/status.json?auth={device}", {"x": 1}) == (200, {"x": 1})
    assert rest("PUT", f"{base}/robots/clmr-02/status.json?auth={device}", {"x": 1})[0] == 401
    assert rest("PATCH", f"{base}/robots.json?auth={device}", {"clmr-02/status/x": 2})[0] == 401
    assert rest("GET", f"{base}/robots.json?auth={viewer}") == (200, {"clmr-01": {"status": {"x": 1}}})
    assert rest("PUT", f"{base}/robots/clmr-01/status.json?auth={viewer}", {"x": 3})[0] == 401
    forged = device[:-4] + ("AAAA" if not device.endswith("AAAA") else "BBBB")
    assert rest("GET", f"{base}/robots.json?auth={forged}")[0] == 401


def test_an_expired_token_is_refused_and_a_refresh_gives_a_working_one(authdb, users):
    first = sign_in(authdb, *users["viewer"][::2])[1]
    assert rest("GET", f"{authdb.url}/robots.json?auth={first['idToken']}")[0] == 200
    time.sleep(2.2)                                                   # token_ttl_s = 2
    status, body = rest("GET", f"{authdb.url}/robots.json?auth={first['idToken']}")
    assert status == 401 and body == {"error": "Auth token is expired"}
    status, fresh = post(f"{authdb.url}/v1/token?key=k",
                         {"grant_type": "refresh_token", "refresh_token": first["refreshToken"]}, form=True)
    assert status == 200
    assert fresh["token_type"] == "Bearer" and fresh["expires_in"] == "2" and fresh["user_id"] == "viewer"
    assert fresh["id_token"] == fresh["access_token"] and fresh["refresh_token"] != first["refreshToken"]
    assert fresh["project_id"]
    assert rest("GET", f"{authdb.url}/robots.json?auth={fresh['id_token']}")[0] == 200
    status, again = post(f"{authdb.url}/v1/token?key=k",                # JSON body too
                         {"grant_type": "refresh_token", "refresh_token": fresh["refresh_token"]})
    assert status == 200 and again["user_id"] == "viewer"
    status, body = post(f"{authdb.url}/v1/token?key=k", {"grant_type": "refresh_token", "refresh_token": "x"},
                        form=True)
    assert status == 400 and body["error"]["message"] == "INVALID_REFRESH_TOKEN"


def test_the_page_origin_may_sign_in_from_the_browser(authdb, users):
    req = urllib.request.Request(f"{authdb.url}/v1/accounts:signInWithPassword?key=k", method="OPTIONS",
                                 headers={"Origin": PAGE, "Access-Control-Request-Method": "POST",
                                          "Access-Control-Request-Headers": "content-type"})
    with urllib.request.urlopen(req, timeout=5) as resp:
        assert resp.status == 204 and resp.headers["Access-Control-Allow-Origin"] == PAGE
    body = {"email": users["viewer"][0], "password": users["viewer"][2]}
    url = f"{authdb.url}/v1/accounts:signInWithPassword?key=k"
    status, reply = post(url, body, headers={"Origin": PAGE})
    assert status == 200 and reply["localId"] == "viewer"
    assert post(url, body, headers={"Origin": "http://evil.test"})[0] == 403


# ---- clmr rtdb as a process: accounts, the opt-in admin path, the SDK ----------------------------

def _spawn(*args, env=None):
    return subprocess.Popen([sys.executable, "-m", "jetson.cli", "rtdb", "--port", "0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, **(env or {})))


def _url(proc):
    proc.seen = ""
    for _ in range(10):
        line = proc.stdout.readline()
        proc.seen += line
        match = re.search(r"on (http://127\.0\.0\.1:\d+)", line)
        if match:
            return match.group(1)
    raise AssertionError("no address printed")


def _stop(proc):
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)  # a loaded machine: the exit is asserted, not its speed
    assert proc.returncode == 0, err
    return getattr(proc, "seen", "") + out + err


def test_cli_accounts_from_a_file_and_from_the_environment(tmp_path):
    password, other = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
    accounts = tmp_path / "accounts.json"
    accounts.write_text(json.dumps([{"email": "clmr-01@robots.test", "uid": "device-clmr-01",
                                     "password_hash": hash_password(other, FAST)}]))
    accounts.chmod(0o600)                         # a private file (a readable one is refused)
    proc = _spawn("--quiet", "--accounts", str(accounts), "--user", "viewer@robots.test:viewer",
                  env={"CLMR_RTDB_PASSWORD": password})
    try:
        url = _url(proc)
        key = "?key=k"
        status, body = post(url + "/v1/accounts:signInWithPassword" + key,
                            {"email": "viewer@robots.test", "password": password})
        assert status == 200 and body["localId"] == "viewer"
        status, body = post(url + "/v1/accounts:signInWithPassword" + key,
                            {"email": "clmr-01@robots.test", "password": other})
        assert status == 200 and body["localId"] == "device-clmr-01"
        token = body["idToken"]
        assert rest("PUT", f"{url}/robots/clmr-01/a.json?auth={token}", 1) == (200, 1)
    finally:
        output = _stop(proc)
    assert password not in output and other not in output


def test_cli_generates_and_prints_a_password_once_when_none_is_given():
    proc = _spawn("--quiet", "--user", "viewer@robots.test:viewer",
                  env={"CLMR_RTDB_PASSWORD": ""})
    try:
        url = _url(proc)
    finally:
        output = _stop(proc)
    printed = re.findall(r"password of viewer@robots\.test: (\S+)", output)
    assert len(printed) == 1 and len(printed[0]) >= 12 and url


def test_cli_admin_path_is_off_unless_allowed_and_the_sdk_then_works():
    proc = _spawn("--quiet")
    try:
        url = _url(proc)
        app = firebase_admin.initialize_app(options={"databaseURL": url + "/?ns=clmr"}, name="no-owner")
        try:
            with pytest.raises(exceptions.FirebaseError):
                fdb.reference("/robots", app=app).set({"x": 1})
        finally:
            firebase_admin.delete_app(app)
        assert rest("GET", f"{url}/robots.json?auth=owner")[0] == 401
    finally:
        _stop(proc)
    proc = _spawn("--quiet", "--allow-owner")
    try:
        url = _url(proc)
        app = firebase_admin.initialize_app(options={"databaseURL": url + "/?ns=clmr"}, name="owner")
        try:
            fdb.reference("/robots/clmr-01", app=app).set({"x": 1})
            assert fdb.reference("/robots", app=app).get() == {"clmr-01": {"x": 1}}
        finally:
            firebase_admin.delete_app(app)
    finally:
        _stop(proc)


# ---- abuse: enumeration by timing, guessing, stolen refresh tokens -------------------------------

def post_from(db, path, body, source="127.0.0.1"):
    """(status, headers, parsed JSON) of a JSON POST sent from the loopback address ``source``."""
    conn = http.client.HTTPConnection("127.0.0.1", db.port, timeout=20, source_address=(source, 0))
    try:
        conn.request("POST", path, body=json.dumps(body), headers={"Content-Type": "application/json"})
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), json.loads(resp.read() or b"null")
    finally:
        conn.close()


SIGN_IN_PATH = "/v1/accounts:signInWithPassword?key=k"


def test_an_unknown_email_takes_as_long_as_a_wrong_password(users):
    """The review measured 2.8 ms for an unknown email against 166 ms for a wrong password (a ratio
    of 60)."""
    email, uid, password = users["viewer"]
    cost = 20_000                                      # about 4 ms of PBKDF2 here: well above the noise
    cfg = RtdbConfig(signin_address_failures=1000, signin_account_failures=1000)
    with start(accounts=[Account.with_password(email, uid, password, cost)], config=cfg) as db:
        def attempt(who):
            t0 = time.perf_counter()
            status, _, body = post_from(db, SIGN_IN_PATH, {"email": who, "password": "wrong"})
            assert status == 400 and body["error"]["message"] == "INVALID_LOGIN_CREDENTIALS"
            return time.perf_counter() - t0

        for _ in range(3):                             # warm up both paths
            attempt(email), attempt("nobody@robots.test")
        known, unknown = [], []
        for i in range(60):                            # interleaved, in turn first: load hits both alike
            for who in (email, f"nobody-{i}@robots.test")[:: 1 if i % 2 else -1]:
                (known if who == email else unknown).append(attempt(who))
        wrong, missing = statistics.median(known), statistics.median(unknown)
        # the least time of each: load only ever adds time (a machine that changes speed within the
        # run puts the two medians either side of the change, 25 % apart with no difference in work)
        ratio = min(unknown) / min(known)
        print(f"\nsign-in, median (least): wrong password {wrong * 1e3:.2f} ({min(known) * 1e3:.2f}) ms, "
              f"unknown email {missing * 1e3:.2f} ({min(unknown) * 1e3:.2f}) ms")
        assert 1 / 1.25 < ratio < 1.25, (wrong, missing, ratio)
        assert db.signin.stats["refused_sign_ins"] == 126


def test_failed_sign_ins_are_limited_per_account_and_per_address(users):
    (d_email, d_uid, d_pw), (v_email, v_uid, v_pw) = users["device"], users["viewer"]
    cfg = RtdbConfig(signin_account_failures=3, signin_address_failures=6, signin_window_s=2.0,
                     signin_refusal_delay_s=0.0)
    accounts = [Account.with_password(d_email, d_uid, d_pw, FAST),
                Account.with_password(v_email, v_uid, v_pw, FAST)]
    with start(accounts=accounts, config=cfg) as db:
        for _ in range(3):
            assert post_from(db, SIGN_IN_PATH, {"email": d_email, "password": "guess"})[0] == 400
        status, headers, body = post_from(db, SIGN_IN_PATH, {"email": d_email, "password": d_pw})
        assert status == 429                           # locked: even the right password
        assert 1 <= int(headers["Retry-After"]) <= 2 and headers["Connection"] == "close"
        err = body["error"]
        assert err["code"] == 429 and err["message"].startswith("TOO_MANY_ATTEMPTS_TRY_LATER")
        assert err["status"] == "RESOURCE_EXHAUSTED" and err["errors"][0]["message"] == err["message"]
        assert post_from(db, SIGN_IN_PATH, {"email": v_email, "password": v_pw})[0] == 200   # another account
        for i in range(3):                             # unknown emails count for the address too
            assert post_from(db, SIGN_IN_PATH, {"email": f"x{i}@robots.test", "password": "p"})[0] == 400
        assert post_from(db, SIGN_IN_PATH, {"email": v_email, "password": v_pw})[0] == 429   # the address
        assert post_from(db, SIGN_IN_PATH, {"email": v_email, "password": v_pw}, "127.0.0.2")[0] == 200
        for _ in range(3):                             # an unknown email is locked like a known one
            assert post_from(db, SIGN_IN_PATH, {"email": "ghost@robots.test", "password": "p"},
                             "127.0.0.3")[0] == 400
        ghost = {"email": "ghost@robots.test", "password": "p"}
        assert post_from(db, SIGN_IN_PATH, ghost, "127.0.0.3")[0] == 429
        assert db.signin.stats["refused_sign_ins"] == 9 and db.signin.stats["limited_sign_ins"] == 3
        time.sleep(int(headers["Retry-After"]) + 0.1)  # the window has passed
        status, _, body = post_from(db, SIGN_IN_PATH, {"email": d_email, "password": d_pw})
        assert status == 200 and body["localId"] == d_uid


_GUESSER = r"""
import http.client, json, sys, threading, time
port, seconds = int(sys.argv[1]), float(sys.argv[2])
counts, lock, end = {}, threading.Lock(), time.monotonic() + seconds
def guess(n):
    i = 0
    while time.monotonic() < end:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        body = json.dumps({"email": "viewer@robots.test", "password": f"guess-{n}-{i}"})
        conn.request("POST", "/v1/accounts:signInWithPassword?key=k", body,
                     {"Content-Type": "application/json"})
        status = conn.getresponse().status
        conn.close()
        with lock:
            counts[status] = counts.get(status, 0) + 1
        i += 1
threads = [threading.Thread(target=guess, args=(n,)) for n in range(4)]
for t in threads: t.start()
print("guessing", flush=True)
for t in threads: t.join()
print(json.dumps(counts))
"""


def _get_times(port, token, seconds):
    """Times of small GETs on one kept-alive connection, one after the other for ``seconds``."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    times, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        conn.request("GET", f"/robots/clmr-01/status.json?auth={token}")
        resp = conn.getresponse()
        resp.read()
        assert resp.status == 200
        times.append(time.perf_counter() - t0)
    conn.close()
    return times


def _cpu_s(pid):
    """User + system CPU seconds of a process so far."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _percentile(values, q):
    return sorted(values)[min(len(values) - 1, int(q * len(values)))]


def test_password_guessing_does_not_slow_the_gets_of_others(tmp_path):
    """The review: 13 guesses/s took a normal GET from 1.6 to 9.5 ms (p50) on a loaded machine. With
    the limits, past the first few guesses an attacker gets 429 answers that cost no hash and come
    after a pause. (Without them, on a quiet machine of 2 cores: 30-40 guesses/s, 5-6 s of the
    server's CPU in 4 s beyond the GETs', GET p50 unchanged, p99 0.25 -> 5-8 ms.)"""
    tokens = tmp_path / "tokens.json"
    proc = _spawn("--quiet", "--user", "viewer@robots.test:viewer", "--tokens-out", str(tokens),
                  env={"CLMR_RTDB_PASSWORD": secrets.token_urlsafe(16)})      # the default 200,000 rounds
    try:
        port = int(_url(proc).rsplit(":", 1)[1])
        reader = json.loads(tokens.read_text())["reader"]
        _get_times(port, reader, 0.2)                                 # warm up
        cpu0 = _cpu_s(proc.pid)
        quiet = _get_times(port, reader, 1.5)
        cpu1 = _cpu_s(proc.pid)
        guesser = subprocess.Popen([sys.executable, "-c", _GUESSER, str(port), "4"], stdout=subprocess.PIPE,
                                   text=True)
        assert guesser.stdout.readline().strip() == "guessing"        # started (the interpreter's start)
        loaded = _get_times(port, reader, 3.5)                        # while it guesses
        out, _ = guesser.communicate(timeout=60)
        per_get = (cpu1 - cpu0) / len(quiet)
        extra = _cpu_s(proc.pid) - cpu1 - per_get * len(loaded)     # the server's CPU beyond the GETs'
        counts = {int(k): v for k, v in json.loads(out).items()}
    finally:
        _stop(proc)
    (q50, q99), (l50, l99) = ((statistics.median(t), _percentile(t, 0.99)) for t in (quiet, loaded))
    print(f"\nGET p50 / p99: quiet {q50 * 1e3:.2f} / {q99 * 1e3:.2f} ms, during guessing {l50 * 1e3:.2f} / "
          f"{l99 * 1e3:.2f} ms; server CPU beyond the GETs' {extra:.2f} s; guesses answered {counts}")
    assert counts.get(400, 0) <= 5 and counts.get(429, 0) >= 4          # 5 failures per email per minute
    assert sum(counts.values()) <= 4 * 4 + 5 + 4                         # then 1 answer/s per connection
    assert l50 < max(1.5 * q50, q50 + 0.0005), (q50, l50)
    assert l99 < 3 * q99 + 0.002, (q99, l99)
    assert extra < 1.0, extra                 # 5 hashes: 0.2 s; guessing without the limits: 6 s


def refresh(db, token):
    return post(f"{db.url}/v1/token?key=k", {"grant_type": "refresh_token", "refresh_token": token},
                form=True)


def test_refresh_tokens_rotate_and_a_reused_one_revokes_its_family(authdb, users):
    first = sign_in(authdb, *users["viewer"][::2])[1]
    chain, ids = [first["refreshToken"]], [first["idToken"]]
    for _ in range(3):                                               # each refresh: a new refresh token
        status, body = refresh(authdb, chain[-1])
        assert status == 200 and body["refresh_token"] not in chain
        chain.append(body["refresh_token"])
        ids.append(body["id_token"])
    assert refresh(authdb, chain[1])[1]["error"]["message"] == "TOKEN_EXPIRED"    # a used one: dead ...
    status, body = refresh(authdb, chain[-1])                         # ... and it took the live one along
    assert status == 400 and body["error"]["message"] == "INVALID_REFRESH_TOKEN"
    revoked = (401, {"error": "Auth token is revoked"})
    for token in ids:                                                 # and the family's ID tokens
        assert rest("GET", f"{authdb.url}/robots.json?auth={token}") == revoked
    other = sign_in(authdb, *users["viewer"][::2])[1]                 # another sign-in: its own family
    status, body = refresh(authdb, other["refreshToken"])
    assert status == 200 and rest("GET", f"{authdb.url}/robots.json?auth={body['id_token']}")[0] == 200
    assert refresh(authdb, "never-issued")[1]["error"]["message"] == "INVALID_REFRESH_TOKEN"
    assert authdb.signin.stats["revoked_families"] == 1
