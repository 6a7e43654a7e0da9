"""Firebase Authentication's password sign-in and token refresh, served by the local database, and
the ID tokens it issues judged by the project's rules (device writes its own robot only)."""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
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
    assert fresh["id_token"] == fresh["access_token"] and fresh["refresh_token"] == first["refreshToken"]
    assert fresh["project_id"]
    assert rest("GET", f"{authdb.url}/robots.json?auth={fresh['id_token']}")[0] == 200
    status, again = post(f"{authdb.url}/v1/token?key=k",                # JSON body too
                         {"grant_type": "refresh_token", "refresh_token": first["refreshToken"]})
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
