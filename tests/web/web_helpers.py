"""Small helpers of the page's tests: the page address, DOM reads (polling: tests.support.waiting),
the layout at a given viewport size."""

from __future__ import annotations

import base64
import time
from urllib.parse import urlencode

from tests.support.waiting import wait_for


def page_url(web: str, db_url: str, token: str, **params: object) -> str:
    """The page's address for a local database, settings in the fragment (never sent to a server)."""
    return web + "index.html#" + urlencode({"db": db_url, "auth": token, **params})


def open_page(driver, url: str) -> None:
    """Loads url as a new document (a URL differing only in its fragment would not reload), after
    dropping the console entries of the page before (e.g. its reconnections to a stopped database)."""
    driver.get("about:blank")
    driver.get_log("browser")
    driver.get(url)


def text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).get_attribute("textContent").strip()


def data_state(driver) -> str:
    return driver.find_element("id", "data-state").get_attribute("data-state")


def sample_index_advances(driver, reads: int = 4, every_s: float = 0.4) -> None:
    """The sample index the page shows, read ``reads`` times ``every_s`` apart (the page's sample
    period), never goes back and moves on."""
    seen = []
    for _ in range(reads):
        seen.append(int(text(driver, "sample-index")))
        time.sleep(every_s)  # the page's sample period
    assert seen == sorted(seen) and seen[-1] > seen[0], f"sample index did not advance: {seen}"


def sign_in(driver, email: str, password: str) -> None:
    """Fills the page's sign-in form and submits it."""
    form = driver.find_element("id", "signin")
    for name, value in (("email", email), ("password", password)):
        field = form.find_element("name", name)
        field.clear()
        field.send_keys(value)
    driver.find_element("id", "signin-button").click()


def chart_tick_labels(driver) -> list[str]:
    """Every axis tick label of the page's charts, as Chart.js drew them."""
    return driver.execute_script(
        "return [...document.querySelectorAll('canvas[data-chart]')].flatMap((c) => {"
        "  const chart = Chart.getChart(c);"
        "  return chart ? Object.values(chart.scales).flatMap((s) => s.ticks.flatMap((t) => t.label)) : [];"
        "}).map(String);")


def assert_duties_whole_and_lined_up(driver) -> None:
    """Each duty's value whole on one line, its bar below it, and the two bars one above the other
    (narrow cards wrapped the value below its bar, each bar then where its own value's line ended)."""
    boxes = driver.execute_script(
        "return ['duty-drive', 'duty-steer'].map((id) => {"
        "  const dd = document.getElementById(id);"
        "  const v = dd.querySelector('.duty-value'), r = (e) => e.getBoundingClientRect();"
        "  const b = r(dd.querySelector('.duty-bar'));"
        "  return {bar: [b.left, b.top, b.right], value: [r(v).top, r(v).bottom],"
        "          lines: v.getClientRects().length, clipped: v.scrollWidth > v.clientWidth + 1,"
        "          text: v.textContent}; });")
    for b in boxes:
        assert b["lines"] == 1 and not b["clipped"], f"a duty's value broken or cut: {boxes}"
        assert b["bar"][1] >= b["value"][1] - 1.0, f"a duty's bar beside or above its value: {boxes}"
    (l0, _, r0), (l1, _, r1) = boxes[0]["bar"], boxes[1]["bar"]
    assert abs(l0 - l1) < 1.0 and abs(r0 - r1) < 1.0, f"the duty bars do not line up: {boxes}"


def assert_no_horizontal_overflow(driver) -> None:
    """The page scrolls only vertically: nothing visible reaches past the viewport's right edge."""
    found = driver.execute_script(
        "const w = document.documentElement.clientWidth;"
        "const over = [...document.body.querySelectorAll('*')].filter((e) => {"
        "  if (!e.checkVisibility()) return false;"  # e.g. the contents of a closed <details>
        "  const r = e.getBoundingClientRect();"
        "  return r.width > 0 && (r.right > w + 0.5 || r.left < -0.5); })"
        "  .map((e) => `${e.tagName}#${e.id}.${e.className} ${Math.round(e.getBoundingClientRect().left)}"
        "..${Math.round(e.getBoundingClientRect().right)}`);"
        "return {width: w, scroll: document.documentElement.scrollWidth, over: over.slice(0, 12)};")
    assert found["scroll"] <= found["width"] and not found["over"], f"horizontal overflow: {found}"


def screenshot_at(driver, folder, width: int, height: int, name: str, check=None,
                  full_page: str = "") -> None:
    """The page rendered in a width x height viewport (a phone's when narrow: mobile emulation),
    optionally checked there, and saved as folder/name (and the whole page, scrolled, as
    folder/full_page); the browser's own size is restored after."""
    driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
        "width": width, "height": height, "deviceScaleFactor": 1, "mobile": width < 600})
    try:
        ready = "return window.innerWidth === arguments[0]"
        wait_for(lambda: driver.execute_script(ready, width), 5, f"a {width} px wide viewport")
        two_frames = "return new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done)))"
        driver.execute_script(two_frames)
        if check is not None:
            check(driver)
        path = folder / name
        driver.save_screenshot(str(path))
        assert path.stat().st_size > 10_000, "screenshot is (nearly) empty"
        print(f"screenshot: {path}")
        if full_page:
            shot = driver.execute_cdp_cmd("Page.captureScreenshot",
                                          {"format": "png", "captureBeyondViewport": True})
            (folder / full_page).write_bytes(base64.b64decode(shot["data"]))
            print(f"screenshot: {folder / full_page}")
    finally:
        driver.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})
