"""The page in headless Chromium during a short run: samples arrive (seen in the DOM), the data
turns stale after the run stops, the history view shows the whole run, the console stays clean."""

from __future__ import annotations

import re
import threading
import time

import firebase_admin
import pytest
from web_browser import assert_no_errors, console
from web_helpers import data_state, open_page, page_url, sample_index_advances, text
from web_writer import Writer, circle_sample, local_app

from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]

STALE_S = 1.5
RUN_S = 4.0
RATE_HZ = 50.0


def _shoot(driver, artifacts, name: str) -> None:
    path = artifacts / name
    driver.save_screenshot(str(path))
    assert path.stat().st_size > 10_000, "screenshot is (nearly) empty"
    print(f"screenshot: {path}")


def test_live_run_then_stale_then_history(rtdb, web_url, browser, artifacts, static_requests):
    driver = browser
    console(driver)  # drop entries of earlier tests
    open_page(driver, page_url(web_url, rtdb.url, rtdb.reader_token, stale=STALE_S))
    wait_for(lambda: data_state(driver) == "no-data", 10, "the 'no data yet' state on an empty database")
    assert text(driver, "data-state") == "no data yet"
    assert "auth=" not in driver.current_url, "the token must not stay in the address bar"
    assert static_requests and not [p for p in static_requests if "auth" in p], "token sent to the web server"

    app = local_app(rtdb.database_url())
    try:
        writer = Writer(app)
        result = {}
        thread = threading.Thread(target=lambda: result.update(n=writer.run_for(RUN_S, RATE_HZ)), daemon=True)
        thread.start()

        # samples arriving: the index shown advances while the run goes on
        wait_for(lambda: data_state(driver) == "live", 10, "the live state")
        sample_index_advances(driver)
        assert text(driver, "run-id") == writer.run

        thread.join(RUN_S + 10)
        assert not thread.is_alive()
        ended = writer.status_written
        n = result["n"]
        assert n == int(RUN_S * RATE_HZ) + 1
        state = data_state(driver)
        if time.monotonic() - ended < STALE_S - 0.3:  # (a slow machine may already be past it)
            assert state == "live", "stale too early"

        # every sample reached the page (stream + catch-up queries), and the charts draw them
        wait_for(lambda: text(driver, "samples-received") == str(n), 10, f"{n} samples received")
        wait_for(lambda: text(driver, "chart-points") == str(n), 5, f"{n} points drawn")
        last = circle_sample(n - 1, (n - 1) / RATE_HZ)
        assert text(driver, "sample-index") == str(n - 1)
        assert text(driver, "battery") == f"{last['battery_v']:.2f} V"
        assert text(driver, "armed") == "ARMED"
        assert text(driver, "estop") == "released"
        assert text(driver, "faults") == "none"
        assert text(driver, "duty-drive") == f"+{round(100 * last['duty_drive'])} % forward"
        assert "ARMED" in text(driver, "status-bits")
        assert text(driver, "samples-rejected") == "0"
        _shoot(driver, artifacts, "live.png")

        wait_for(lambda: data_state(driver) == "stale", STALE_S + 3, "the stale state after the run")
        assert time.monotonic() - ended >= STALE_S - 0.3
        # the writer (the forwarder) fell silent too: the header says since when, not why
        said = text(driver, "data-state")
        assert re.fullmatch(r"no data since \d\d:\d\d", said), said
        assert text(driver, "run-mode") == "no new data (last: armed)"
        assert text(driver, "conn-state") == "database: connected"
        _shoot(driver, artifacts, "stale.png")

        # history view of the same run, read back page by page
        driver.find_element("id", "runs-refresh").click()
        runs = "return [...document.querySelectorAll('#run-list option')].map((o) => o.value)"
        wait_for(lambda: writer.run in driver.execute_script(runs), 5, "the run in the run list")
        driver.execute_script(
            "const s = document.getElementById('run-list'); s.value = arguments[0];"
            "s.dispatchEvent(new Event('change'));", writer.run)
        driver.find_element("id", "history-load").click()
        wait_for(lambda: text(driver, "history-info").startswith(f"{n} samples"), 10, "the run loaded")
        assert text(driver, "view-title") == f"History: run {writer.run}"
        wait_for(lambda: text(driver, "chart-points") == str(n), 5, "the history drawn")
        assert "RMS position error" in text(driver, "history-info")
        # the run's duties in the Duty chart, in % (the samples hold fractions)
        duty = driver.execute_script(
            "const ch = Chart.getChart(document.querySelector('[data-chart=\"duty\"]'));"
            "return ch.data.datasets.map((d) => [d.data.length, d.data[d.data.length - 1].y]);")
        want = [[n, pytest.approx(100 * last[key])] for key in ("duty_drive", "duty_steer")]
        assert duty == want, duty
        # the run's timeline: armed from its first sample, timed from the run's meta/started_ms
        events = driver.execute_script(
            "return [...document.querySelectorAll('#events li')].map((li) => [li.dataset.kind,"
            " li.querySelector('time').textContent, li.querySelector('.muted').textContent])")
        assert len(events) == 1 and events[0][0] == "arm" and events[0][2] == "t 0.00 s · run start", events
        assert re.fullmatch(r"\d\d:\d\d:\d\d", events[0][1]), events
        _shoot(driver, artifacts, "history.png")
        driver.find_element("id", "history-live").click()
        assert text(driver, "view-title") == "Live"
    finally:
        firebase_admin.delete_app(app)

    assert_no_errors(console(driver))
