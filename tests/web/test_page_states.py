"""The page's visible states when things go wrong: no database, a refused token, the database
vanishing and coming back, malformed samples; and the connection form with its opt-in memory."""

from __future__ import annotations

import json
import secrets
import socket
import time

import firebase_admin
import pytest
from firebase_admin import db as fdb
from web_browser import assert_no_errors, assert_only_network_errors, console
from web_database import API_KEY, VIEWER, page_origin
from web_helpers import data_state, open_page, page_url, sign_in, text
from web_writer import Writer, circle_sample, local_app

from sim.rtdb import start as start_rtdb
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_database_shows_disconnected(web_url, browser, artifacts):
    console(browser)
    dead = f"http://127.0.0.1:{_free_port()}"
    open_page(browser, page_url(web_url, dead, "x"))
    wait_for(lambda: data_state(browser) == "disconnected", 15, "the disconnected state")
    assert text(browser, "data-state") == "disconnected"
    assert "database unreachable" in text(browser, "link-data")
    browser.save_screenshot(str(artifacts / "disconnected.png"))
    assert_only_network_errors(console(browser), dead)


def test_refused_token_is_reported(rtdb, web_url, browser):
    console(browser)
    open_page(browser, page_url(web_url, rtdb.url, "not-a-token"))
    wait_for(lambda: "401" in text(browser, "link-data"), 15, "the HTTP 401 reason")
    assert data_state(browser) == "disconnected"
    assert rtdb.stats["rejected_tokens"] >= 1
    # a corrected link (new fragment) reconnects without a reload, and the token leaves the address
    fragment = page_url("", rtdb.url, rtdb.reader_token).split("#", 1)[1]
    browser.execute_script("window.location.hash = arguments[0]", fragment)
    wait_for(lambda: data_state(browser) == "no-data", 10, "connected with the corrected token")
    assert "auth=" not in browser.current_url
    assert_only_network_errors(console(browser), rtdb.url)


def test_database_restart_reconnects_and_stays_honest(web_url, browser, tmp_path):
    """The database stops (disconnected), comes back on the same address with its data and the same
    reader token: the page reconnects by itself, and since nothing new was written meanwhile it says
    stale, not live."""
    console(browser)
    port = _free_port()
    token = secrets.token_urlsafe(24)
    token_file = tmp_path / "tokens.json"  # a private fixed token, as a user would keep outside the repo
    token_file.write_text(json.dumps({token: {"uid": "reader"}}))
    data = tmp_path / "rtdb.jsonl"
    stale_s = 1.5
    open_to_page = {"cors_origins": [page_origin(web_url)], "allow_owner": True}
    with start_rtdb(port=port, data=data, token_file=token_file, **open_to_page) as first:
        url = first.url
        open_page(browser, page_url(web_url, url, token, stale=stale_s))
        wait_for(lambda: data_state(browser) == "no-data", 10, "connected, no data yet")
        app = local_app(first.database_url())
        try:
            Writer(app).write([circle_sample(0, 0.0)])
        finally:
            firebase_admin.delete_app(app)
        wait_for(lambda: data_state(browser) == "live", 10, "live data")
    wait_for(lambda: data_state(browser) == "disconnected", 15, "disconnected after the database stopped")
    time.sleep(stale_s + 0.5)  # the last sample is now older than the stale threshold
    with start_rtdb(port=port, data=data, token_file=token_file, **open_to_page) as second:
        assert second.url == url
        wait_for(lambda: text(browser, "conn-state") == "database: connected", 20, "reconnected by itself")
        time.sleep(0.5)  # a window in which the state must stay stale
        assert data_state(browser) == "stale", "an old status after a reconnection is not live data"
        assert text(browser, "sample-index") == "0"
    assert_only_network_errors(console(browser), url)


def test_malformed_samples_are_counted_not_fatal(rtdb, web_url, browser):
    console(browser)
    open_page(browser, page_url(web_url, rtdb.url, rtdb.reader_token, stale=30))
    wait_for(lambda: data_state(browser) == "no-data", 10, "no data yet")
    app = local_app(rtdb.database_url())
    try:
        w = Writer(app)
        w.start()
        w.write([circle_sample(0, 0.0)])
        wait_for(lambda: text(browser, "sample-index") == "0", 10, "the first good sample")
        status = fdb.reference("robots/clmr-01/status", app=app)
        before = int(text(browser, "samples-rejected"))
        status.set({"i": "seven", "t": 0.1, "run": w.run})  # no usable index
        wait_for(lambda: int(text(browser, "samples-rejected")) > before, 10, "the rejection counted")
        status.update({"i": 1, "t": 0.02, "battery_v": "low", "armed": "yes", "faults": 1})
        wait_for(lambda: text(browser, "sample-index") == "1", 10, "a partial sample placed")
        assert text(browser, "battery") == "–"  # a bad field is shown as missing, never as garbage
        assert text(browser, "armed") == "–"
        assert text(browser, "faults") == "0x0001 WATCHDOG"
        w.write([circle_sample(2, 0.04)])
        wait_for(lambda: text(browser, "sample-index") == "2", 10, "good samples after bad ones")
        assert text(browser, "battery").endswith(" V")
    finally:
        firebase_admin.delete_app(app)
    assert_no_errors(console(browser))


def test_connection_form_sign_in_and_opt_in_memory(viewer_db, web_url, browser):
    """Settings through the form, sign-in with email and password; *remember* stores the settings
    but never a token or the password; a reload resumes the tab's session; *Forget* removes them."""
    db, password = viewer_db
    console(browser)
    dead = f"http://127.0.0.1:{_free_port()}"
    browser.get(web_url + f"index.html?db={dead}")
    wait_for(lambda: data_state(browser) == "disconnected", 15, "disconnected from a dead address")
    browser.execute_script("localStorage.clear(); sessionStorage.clear()")
    form = browser.find_element("id", "settings")
    assert not form.find_elements("name", "auth"), "the page must not ask for a token or a secret"
    for name, value in (("db", db.url), ("apiKey", API_KEY)):
        field = form.find_element("name", name)
        field.clear()
        field.send_keys(value)
    browser.find_element("id", "connect").click()
    wait_for(lambda: "401" in text(browser, "link-data"), 10, "refused before signing in")
    assert (data_state(browser), text(browser, "data-state")) == ("signin", "Sign in")
    sign_in(browser, VIEWER, password)
    wait_for(lambda: data_state(browser) == "no-data", 10, "connected once signed in")
    assert browser.execute_script("return localStorage.length") == 0, "stored without being asked"

    form.find_element("name", "remember").click()
    browser.find_element("id", "connect").click()
    stored = json.loads(browser.execute_script("return localStorage.getItem('clmr-monitor-settings')"))
    assert stored["db"] == db.url and stored["apiKey"] == API_KEY and "auth" not in stored
    assert password not in json.dumps(stored)
    browser.get(web_url + "index.html")  # no query: the remembered settings and the tab's session apply
    wait_for(lambda: data_state(browser) == "no-data", 10, "connected from remembered settings")
    assert text(browser, "account") == f"signed in as {VIEWER}"
    assert db.signin.stats["refreshes"] >= 1                      # resumed by a refresh, no password
    assert browser.find_element("name", "remember").is_selected()
    browser.find_element("id", "forget").click()
    assert browser.execute_script("return localStorage.length") == 0
    browser.find_element("id", "signout").click()
    wait_for(lambda: "401" in text(browser, "link-data"), 10, "refused after signing out")
    assert data_state(browser) == "signin"                        # asks to sign in again
    assert browser.execute_script("return sessionStorage.length") == 0
    assert_only_network_errors(console(browser), "127.0.0.1")  # the dead address, the refusals
