"""Sign-in on the page in headless Chromium against the real local database (`sim.rtdb`, the same
REST endpoints as Firebase Authentication): a wrong password is refused, the right one gives data,
the ID token (short lifetime here) is refreshed before it expires and the streams keep flowing on
the new one; no password and no ID token is ever stored, nor sent to the web server."""

from __future__ import annotations

import json
import threading
import time
from urllib.parse import urlencode

import pytest
from web_browser import assert_only_network_errors, console
from web_database import API_KEY, VIEWER, database_with_viewer
from web_helpers import data_state, open_page, sign_in, text
from web_writer import Writer, local_app

from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

TTL_S = 6           # ID-token lifetime: refreshed after 3 s (half of it, as it is under 10 min)


@pytest.fixture
def signin_db(web_url):
    with database_with_viewer(web_url, token_ttl_s=TTL_S) as pair:
        yield pair


def _storage(driver) -> str:
    return driver.execute_script(
        "const all = {};"
        "for (const s of [window.localStorage, window.sessionStorage])"
        "  for (let i = 0; i < s.length; i++) all[s.key(i)] = s.getItem(s.key(i));"
        "return JSON.stringify(all);")


def test_sign_in_refresh_and_data(signin_db, web_url, browser, artifacts, static_requests):
    db, password = signin_db
    driver = browser
    console(driver)
    address = web_url + "index.html#" + urlencode({"db": db.url, "apiKey": API_KEY})
    open_page(driver, address)
    wait_for(lambda: text(driver, "account") == "not signed in", 10, "the page to say it is not signed in")
    assert driver.find_element("id", "settings-panel").get_attribute("open") is not None
    # the database refuses an anonymous reader: the header asks to sign in, no red "HTTP 401"
    wait_for(lambda: data_state(driver) == "signin", 10, "the header asking to sign in")
    badges = {b: driver.find_element("id", b) for b in ("data-state", "conn-state")}
    assert text(driver, "data-state") == "Sign in"
    assert text(driver, "conn-state") == "database: sign-in needed"
    red = driver.execute_script("return getComputedStyle(document.body).getPropertyValue('--bad').trim()")
    for badge in badges.values():
        assert "401" not in badge.text and badge.get_attribute("data-state") == "signin"
        colour = driver.execute_script("return getComputedStyle(arguments[0]).backgroundColor", badge)
        assert colour != "rgb(198, 40, 40)" and red == "#c62828", colour            # not the alarm red
    assert text(driver, "link-data").startswith("not signed in (HTTP 401")   # the reason, in the Link card
    wait_for(lambda: text(driver, "history-info") == "sign in to list the runs", 5, "the run list's note")
    driver.save_screenshot(str(artifacts / "signin-form.png"))

    sign_in(driver, VIEWER, password + "x")
    wait_for(lambda: "wrong email or password" in text(driver, "signin-state"), 10, "the refusal")
    assert driver.find_element("name", "password").get_attribute("value") == ""   # not kept in the form

    app = local_app(db.database_url())
    writer = Writer(app)
    result = {}
    thread = threading.Thread(target=lambda: result.update(n=writer.run_for(TTL_S * 2.5, 20.0)), daemon=True)
    thread.start()
    try:
        sign_in(driver, VIEWER, password)
        wait_for(lambda: text(driver, "account") == f"signed in as {VIEWER}", 10, "the sign-in")
        wait_for(lambda: data_state(driver) == "live", 10, "live data once signed in")
        driver.save_screenshot(str(artifacts / "signin-live.png"))
        streams, rejected = db.stats["streams"], db.stats["rejected_tokens"]

        refreshes = lambda: int(driver.find_element("id", "signin-state").get_attribute("data-refreshes"))  # noqa: E731
        wait_for(lambda: refreshes() >= 1, TTL_S, "a token refresh before the first token expires")
        wait_for(lambda: db.stats["streams"] >= streams + 2, 5, "both streams reopened with the new token")
        time.sleep(TTL_S - 2)                                       # the first token has expired now
        driver.find_element("id", "runs-refresh").click()           # a read with the current token
        # the options read in one script: the list may be rebuilt between a find and a read
        run_ids = "return [...document.querySelectorAll('#run-list option')].map(o => o.value)"
        wait_for(lambda: writer.run in driver.execute_script(run_ids), 5,
                 "the run list read with the refreshed token")
        assert "unavailable" not in text(driver, "history-info")
        before = int(text(driver, "sample-index"))
        wait_for(lambda: int(text(driver, "sample-index")) > before, 5, "samples still arriving")
        assert data_state(driver) == "live" and refreshes() >= 2
        assert db.stats["rejected_tokens"] == rejected               # no expired token was ever sent
        stored = json.loads(_storage(driver))
        assert password not in json.dumps(stored)
        kept = json.loads(stored.pop("clmr-monitor-session"))
        assert set(kept) == {"db", "email", "refreshToken"}          # the refresh token, for this tab only
        assert not any("auth" in json.loads(v) for v in stored.values() if v.startswith("{"))
        assert not [p for p in static_requests if password in p or "auth=" in p]
        stats = dict(db.signin.stats)
        assert stats["refused_sign_ins"] == 1 and stats["sign_ins"] == 1 and stats["refreshes"] >= 2, stats
    finally:
        thread.join(TTL_S * 3 + 10)
        import firebase_admin

        firebase_admin.delete_app(app)
    entries = console(driver)
    assert_only_network_errors(entries, db.url)                # the anonymous first try and the refusal
