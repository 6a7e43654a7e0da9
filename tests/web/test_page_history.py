"""Runs bigger than one query page: the live view's backfill on opening, the history view's paged
reading, and a new run replacing the old one in the live view."""

from __future__ import annotations

import time

import firebase_admin
import pytest
from firebase_admin import db as fdb
from web_browser import assert_no_errors, console
from web_helpers import data_state, open_page, page_url, text
from web_writer import Writer, circle_sample, local_app, sample_key

from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]

N = 4500  # more than two history pages (2000) and more than the live backfill (3000)
RATE_HZ = 50.0
WINDOW_S = 30.0


def _bulk_run(app, run: str, n: int) -> Writer:
    """A finished run of n samples written in a few big PATCHes, then its last status."""
    w = Writer(app, run=run)
    w.start()
    samples = [circle_sample(i, i / RATE_HZ) for i in range(n)]
    ref = fdb.reference(f"robots/{w.robot}/runs/{run}/samples", app=app)
    for k in range(0, n - 1, 1500):
        ref.update({sample_key(s["i"]): s for s in samples[k:min(k + 1500, n - 1)]})
    w.write(samples[-1:])
    return w


def test_backfill_history_paging_and_run_switch(rtdb, web_url, browser, artifacts):
    console(browser)
    app = local_app(rtdb.database_url())
    try:
        first = _bulk_run(app, "20261213T000000Z", N)
        open_page(browser, page_url(web_url, rtdb.url, rtdb.reader_token, window=WINDOW_S, stale=60))
        # live view: the last WINDOW_S seconds of the run, read back when the page opened
        times = [circle_sample(i, i / RATE_HZ)["t"] for i in range(N)]
        in_window = sum(1 for t in times if t >= times[-1] - WINDOW_S)  # the page's rule, same float maths
        assert in_window < N
        wait_for(lambda: text(browser, "chart-points") == str(in_window), 15, "the backfilled window")
        assert text(browser, "sample-index") == str(N - 1)
        assert text(browser, "run-id") == first.run

        # history: the whole run, page after page, nothing twice, nothing missed
        browser.find_element("id", "runs-refresh").click()
        wait_for(lambda: browser.execute_script(
            "return document.getElementById('run-list').value") == first.run, 5, "the run listed")
        t0 = time.monotonic()
        browser.find_element("id", "history-load").click()
        loaded = f"{N} samples over {(N - 1) / RATE_HZ:.1f} s"
        wait_for(lambda: text(browser, "history-info").startswith(loaded), 20, f"all {N} samples loaded")
        wait_for(lambda: text(browser, "chart-points") == str(N), 10, f"{N} points drawn")
        assert text(browser, "samples-received") == "3000"  # the live feed's count: its backfill
        print(f"history of {N} samples loaded and drawn in {time.monotonic() - t0:.2f} s")
        browser.save_screenshot(str(artifacts / "history-long.png"))
        browser.find_element("id", "history-live").click()

        # a new run (the forwarder restarted): the live view starts over with it
        second = Writer(app, run="20261213T010000Z")
        second.start()
        second.write([circle_sample(0, 0.0), circle_sample(1, 0.02)])
        wait_for(lambda: text(browser, "run-id") == second.run, 10, "the new run in the live view")
        wait_for(lambda: text(browser, "chart-points") == "2", 10, "only the new run's samples drawn")
        assert data_state(browser) == "live"
        runs = browser.execute_script(
            "return [...document.querySelectorAll('#run-list option')].map((o) => o.value)")
        assert runs[:2] == [second.run, first.run], runs  # newest first
    finally:
        firebase_admin.delete_app(app)
    assert_no_errors(console(browser))
