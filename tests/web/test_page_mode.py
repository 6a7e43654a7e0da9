"""The page in headless Chromium shows the runtime's mode and stop reason: the header says
"tripped" / "e-stop" (with the reason) instead of "live", the Drive card names both, and old data
is called stale whatever it said."""

from __future__ import annotations

import firebase_admin
import pytest
from web_browser import assert_no_errors, console
from web_helpers import data_state, open_page, page_url, text
from web_writer import Writer, circle_sample, local_app

from protocol.flags import RunMode, Status, StopReason
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]

STALE_S = 3.0  # long enough for the screenshots of a loaded machine to show live data


def _batch(first: int, mode: RunMode, reason: StopReason, estop: bool = False) -> list[dict]:
    """Five samples of the circle with the runtime's mode and reason; the MCU's bits to match."""
    samples = [circle_sample(i, i / 50.0) for i in range(first, first + 5)]
    armed = mode == RunMode.ARMED
    for s in samples:
        status = s["status"] & ~int(Status.ARMED | Status.ESTOP)
        status |= int(Status.ARMED) if armed else 0
        status |= int(Status.ESTOP) if estop else 0
        s.update(mode=int(mode), reason=int(reason), armed=armed, estop=estop, status=status)
    return samples


def _header(driver):
    return driver.find_element("id", "data-state")


def _alarm(driver) -> str:
    return _header(driver).get_attribute("data-alarm")


def _shoot_header(driver, artifacts, name: str) -> None:
    path = artifacts / name
    driver.find_element("tag name", "header").screenshot(str(path))
    assert path.stat().st_size > 1_000, "header screenshot is (nearly) empty"
    print(f"screenshot: {path}")


def test_header_and_drive_card_show_a_trip_and_an_estop_with_the_reason(rtdb, web_url, browser, artifacts):
    driver = browser
    console(driver)
    open_page(driver, page_url(web_url, rtdb.url, rtdb.reader_token, stale=STALE_S))
    wait_for(lambda: data_state(driver) == "no-data", 10, "the 'no data yet' state")
    app = local_app(rtdb.database_url())
    try:
        writer = Writer(app)
        writer.start()
        writer.write(_batch(0, RunMode.ARMED, StopReason.NONE))
        wait_for(lambda: text(driver, "sample-index") == "4", 10, "the armed samples")
        assert (text(driver, "data-state"), _alarm(driver)) == ("live", "")
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("armed", "none")

        writer.write(_batch(5, RunMode.TRIPPED, StopReason.SPEED_LIMIT))
        wait_for(lambda: text(driver, "data-state") == "tripped: speed_limit", 5, "the header saying tripped")
        assert _alarm(driver) == "tripped" and data_state(driver) == "live"
        assert driver.find_element("tag name", "body").get_attribute("data-alarm") == "tripped"
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("tripped", "speed_limit")
        assert driver.find_element("id", "run-mode").get_attribute("data-flag") == "alarm"
        assert text(driver, "armed") == "disarmed"
        _shoot_header(driver, artifacts, "header-tripped.png")
        driver.save_screenshot(str(artifacts / "tripped.png"))

        writer.write(_batch(10, RunMode.ESTOP, StopReason.ESTOP, estop=True))
        wait_for(lambda: text(driver, "data-state") == "e-stop", 5, "the header saying e-stop")
        assert _alarm(driver) == "estop" and data_state(driver) == "live"
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("estop", "estop")
        assert text(driver, "estop") == "E-STOP"
        _shoot_header(driver, artifacts, "header-estop.png")

        # no new sample: the header calls the data stale; the Drive card keeps the last mode
        wait_for(lambda: data_state(driver) == "stale", STALE_S + 3, "the stale state")
        assert (text(driver, "data-state"), _alarm(driver)) == ("stale", "")
        assert text(driver, "run-mode") == "estop"

        writer.write(_batch(15, RunMode.ARMED, StopReason.NONE))   # reset and re-armed: live again
        wait_for(lambda: text(driver, "data-state") == "live", 5, "the header saying live again")
        assert _alarm(driver) == "" and text(driver, "run-mode") == "armed"
    finally:
        firebase_admin.delete_app(app)
    assert_no_errors(console(driver))
