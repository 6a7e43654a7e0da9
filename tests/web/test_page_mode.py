"""The page in headless Chromium shows the runtime's mode and stop reason: the header says
"tripped" / "e-stop" (with the reason) instead of "live", the Drive card names both, and old data
is called stale whatever it said ("runtime stopped at HH:MM" while the forwarder's heartbeat still
comes). The same page load checks what an owner reads: angles in degrees, duty, the battery's
charge and trend, the events timeline, formatted axis ticks, the researcher panels collapsed, and
the layout at 1280x800 and at phone width (screenshots)."""

from __future__ import annotations

import math
import re
import threading
import time
from datetime import datetime

import firebase_admin
import pytest
from web_browser import assert_no_errors, console
from web_helpers import (
    assert_duties_whole_and_lined_up,
    assert_no_horizontal_overflow,
    chart_tick_labels,
    data_state,
    open_page,
    page_url,
    screenshot_at,
    text,
)
from web_writer import Writer, circle_sample, local_app

from protocol.flags import RunMode, Status, StopReason
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]

STALE_S = 3.0  # long enough for the screenshots of a loaded machine to show live data
DT_S = 0.5     # run time between samples: a few batches span enough time for a battery trend
DUTY = {"duty_drive": 0.37, "duty_steer": -0.12}   # as the forwarder stores 37 % and -12 % (protocol v5)
NO_DUTY = ("duty_drive", "duty_steer")               # not in a run stored before protocol v5


def _batch(first: int, mode: RunMode, reason: StopReason, estop: bool = False, without: tuple = (),
           **extra: float) -> list[dict]:
    """Five samples of the circle with the runtime's mode and reason; the MCU's bits to match; the
    heading unwrapped (one turn more, as the estimator integrates it); the keys ``without`` left out."""
    samples = [circle_sample(i, i * DT_S) for i in range(first, first + 5)]
    armed = mode == RunMode.ARMED
    for s in samples:
        status = s["status"] & ~int(Status.ARMED | Status.ESTOP)
        status |= int(Status.ARMED) if armed else 0
        status |= int(Status.ESTOP) if estop else 0
        s.update(mode=int(mode), reason=int(reason), armed=armed, estop=estop, status=status,
                 theta=s["theta"] + 2 * math.pi, **extra)
        for key in without:
            del s[key]
    return samples


def _wrapped_deg(rad: float) -> float:
    d = math.degrees(rad) % 360.0
    return d - 360.0 if d > 180.0 else d


def _events(driver) -> list[list[str]]:
    """The timeline, newest first: [kind, what, why, clock time, run time] per entry."""
    return driver.execute_script(
        "return [...document.querySelectorAll('#events li')].map((li) => [li.dataset.kind,"
        " li.querySelector('.what').textContent, (li.querySelector('.why') || {}).textContent || '',"
        " li.querySelector('time').textContent, li.querySelector('.muted').textContent]);")


def _heartbeat(writer: Writer, stop: threading.Event) -> None:
    """The forwarder's counters refreshed every 0.5 s with no sample (esp32 heartbeat_ms)."""
    while not stop.wait(0.5):
        writer.ref("forwarder").set({"sent": writer.sent, "dropped": 0, "backlog": 0,
                                     "updated_ms": int(time.time() * 1000)})


def _check_owner_cards(driver, last: dict) -> None:
    """Degrees, duty, the battery's charge and trend, from the latest armed sample."""
    assert text(driver, "pose-heading") == f"{_wrapped_deg(last['theta']):.1f}°"
    assert abs(_wrapped_deg(last["theta"])) <= 180.0 and last["theta"] > 2 * math.pi
    assert text(driver, "pose-steering") == f"{math.degrees(last['delta']):.1f}°"
    assert text(driver, "pose-vel") == f"{last['v']:.3f} m/s, {math.degrees(last['omega']):.1f} °/s"
    _check_duties(driver)
    charge = (last["battery_v"] - 10.5) / (12.6 - 10.5) * 100      # the default pack: 3S LiPo
    assert text(driver, "battery-charge") == f"{charge:.0f} % (3S LiPo)"
    # 12.4 V - 0.01 V/s: 0.6 V/min of the 2.1 V span, 28.6 %/min (once the earlier samples are in)
    wait_for(lambda: text(driver, "battery-trend") == "falling 29 %/min", 5, "the battery's trend")
    assert driver.find_element("id", "battery-trend").get_attribute("data-trend") == "falling"


def _check_duties(driver) -> None:
    """The duties as signed percentages with their direction, a bar from the centre each way, and
    the Duty chart's latest points in percent."""
    assert text(driver, "duty-drive") == "+37 % forward"
    assert text(driver, "duty-steer") == "−12 % right"
    bars = driver.execute_script(
        "return ['duty-drive', 'duty-steer'].map((id) => { const dd = document.getElementById(id);"
        " const bar = dd.querySelector('.duty-bar').getBoundingClientRect();"
        " const fill = dd.querySelector('.duty-fill').getBoundingClientRect();"
        " const at = (x) => (x - bar.left) / bar.width;"
        " return [dd.dataset.side, at(fill.left), at(fill.right)]; });")
    (drive_side, d0, d1), (steer_side, s0, s1) = bars
    assert drive_side == "pos" and abs(d0 - 0.5) < 0.03 and abs(d1 - (0.5 + 0.37 / 2)) < 0.03, bars
    assert steer_side == "neg" and abs(s0 - (0.5 - 0.12 / 2)) < 0.03 and abs(s1 - 0.5) < 0.03, bars
    last = driver.execute_script(
        "const ch = Chart.getChart(document.querySelector('[data-chart=\"duty\"]'));"
        "return ch.data.datasets.map((d) => d.data[d.data.length - 1].y);")
    assert last == [pytest.approx(37.0), pytest.approx(-12.0)], last


def _check_ticks_and_research_panels(driver) -> None:
    labels = chart_tick_labels(driver)
    assert len(labels) > 20, labels
    bad = [x for x in labels if not re.fullmatch(r"-?\d+(\.\d+)?", x)]
    assert not bad, f"unformatted axis ticks: {bad}"
    panel = driver.find_element("id", "research")
    gains = driver.find_element("css selector", '[data-chart="gains"]')
    assert panel.get_attribute("open") is None and not gains.is_displayed(), \
        "researcher panels shown by default"
    panel.find_element("tag name", "summary").click()
    drawn = ("const c = document.querySelector(arguments[0]); const ch = Chart.getChart(c);"
             "return c.clientHeight > 100 && ch.data.datasets[0].data.length > 0"
             " && ch.scales.y.ticks.length > 1")
    wait_for(lambda: gains.is_displayed() and driver.execute_script(drawn, '[data-chart="gains"]')
             and driver.execute_script(drawn, '[data-chart="eps"]'), 5,
             "the researcher panels drawn once opened")
    panel.find_element("tag name", "summary").click()                # closed again for the screenshots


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
        writer.write(_batch(0, RunMode.IDLE, StopReason.AWAITING_ARM, without=NO_DUTY))
        wait_for(lambda: text(driver, "sample-index") == "4", 10, "the idle samples")
        assert text(driver, "duty-drive") == text(driver, "duty-steer") == "–"   # samples without duties
        armed = _batch(5, RunMode.ARMED, StopReason.NONE, **DUTY)
        writer.write(armed)
        wait_for(lambda: text(driver, "sample-index") == "9", 10, "the armed samples")
        assert (text(driver, "data-state"), _alarm(driver)) == ("live", "")
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("armed", "none")
        _check_owner_cards(driver, armed[-1])

        writer.write(_batch(10, RunMode.TRIPPED, StopReason.SPEED_LIMIT))
        wait_for(lambda: text(driver, "data-state") == "tripped: speed_limit", 5, "the header saying tripped")
        assert _alarm(driver) == "tripped" and data_state(driver) == "live"
        assert driver.find_element("tag name", "body").get_attribute("data-alarm") == "tripped"
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("tripped", "speed_limit")
        assert driver.find_element("id", "run-mode").get_attribute("data-flag") == "alarm"
        assert text(driver, "armed") == "disarmed"
        _shoot_header(driver, artifacts, "header-tripped.png")
        driver.save_screenshot(str(artifacts / "tripped.png"))
        _check_ticks_and_research_panels(driver)
        # the owner's layout at a desktop's and at a phone's size: no sideways scrolling on the phone
        duties = assert_duties_whole_and_lined_up
        screenshot_at(driver, artifacts, 1280, 800, "owner-1280x800.png", check=duties)
        screenshot_at(driver, artifacts, 1024, 768, "owner-1024x768.png", check=duties)

        def phone(d) -> None:
            assert_no_horizontal_overflow(d)
            duties(d)
        screenshot_at(driver, artifacts, 390, 844, "owner-390x844.png", check=phone,
                      full_page="owner-390-full.png")

        writer.write(_batch(15, RunMode.ESTOP, StopReason.ESTOP, estop=True))
        wait_for(lambda: text(driver, "data-state") == "e-stop", 5, "the header saying e-stop")
        assert _alarm(driver) == "estop" and data_state(driver) == "live"
        assert (text(driver, "run-mode"), text(driver, "stop-reason")) == ("estop", "estop")
        assert text(driver, "estop") == "E-STOP"
        _shoot_header(driver, artifacts, "header-estop.png")
        # the timeline, newest first: each transition with its reason, clock time and run time
        wait_for(lambda: len(_events(driver)) == 4, 5, "four events in the timeline")
        events = _events(driver)
        assert [e[:3] for e in events] == [["estop", "e-stop", "estop"], ["trip", "tripped", "speed_limit"],
                                           ["arm", "armed", ""], ["mode", "idle", "awaiting_arm"]], events
        assert all(re.fullmatch(r"\d\d:\d\d:\d\d", e[3]) for e in events), events
        times = [f"t {k * DT_S:.2f} s" for k in (15, 10, 5)] + ["t 0.00 s · run start"]
        assert [e[4] for e in events] == times, events
        last_written = int(time.time() * 1000)

        # no new sample while the forwarder's heartbeat goes on: the runtime has stopped, and the
        # header says when instead of a stale "e-stop"; the Drive card says so too
        stop = threading.Event()
        beat = threading.Thread(target=_heartbeat, args=(writer, stop), daemon=True)
        beat.start()
        try:
            wait_for(lambda: data_state(driver) == "stale", STALE_S + 3, "the stale state")
            said = text(driver, "data-state")
            at = {datetime.fromtimestamp((last_written + d) / 1000).strftime("%H:%M")
                  for d in (-2000, 0, 2000)}
            assert said in {f"runtime stopped at {hm}" for hm in at}, said
            assert _alarm(driver) == ""
            assert text(driver, "run-mode") == "runtime stopped (last: estop)"
            assert driver.find_element("id", "card-mode").get_attribute("data-stale") == "1"
            _shoot_header(driver, artifacts, "header-stopped.png")
        finally:
            stop.set()
            beat.join(5)

        writer.write(_batch(20, RunMode.ARMED, StopReason.NONE))   # reset and re-armed: live again
        wait_for(lambda: text(driver, "data-state") == "live", 5, "the header saying live again")
        assert _alarm(driver) == "" and text(driver, "run-mode") == "armed"
        wait_for(lambda: _events(driver)[0][:2] == ["arm", "armed"], 5, "the re-arm in the timeline")
    finally:
        firebase_admin.delete_app(app)
    assert_no_errors(console(driver))
