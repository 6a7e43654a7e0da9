"""The page during a short SIL run, the whole chain for real: `clmr sil` (SIL device on a pty and
the runtime) -> telemetry relay pty -> the ESP32 forwarder in host mode -> the local Realtime
Database -> the page in headless Chromium. Samples arrive (DOM), the data turns stale after the run
stops, the console stays clean, screenshots are kept."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from web_browser import console, errors
from web_helpers import data_state, open_page, page_url, text, wait_for

from sim.rtdb.forwarder import start_forwarder

pytestmark = [pytest.mark.browser, pytest.mark.sil, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "clmr-01"
RUN_S = 4.0
STALE_S = 1.5
RELAY = re.compile(r"telemetry relay: (\S+?)\)")


def _start_sil(out: Path) -> tuple[subprocess.Popen, str]:
    """`clmr sil` for RUN_S seconds; returns the process and its telemetry relay pty."""
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--duration", str(RUN_S), "--no-plots", "--quiet",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    found: list[str] = []
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            m = RELAY.search(line)
            if m and not found:
                found.append(m.group(1))

    threading.Thread(target=read, daemon=True).start()
    wait_for(lambda: found or proc.poll() is not None, 30, "the SIL device's telemetry relay pty")
    if not found:
        pytest.fail("clmr sil printed no telemetry relay: " + "".join(lines)[-2000:])
    proc.lines = lines  # type: ignore[attr-defined]
    return proc, found[0]


def _count_samples(db_url: str, token: str, run: str) -> int:
    url = f"{db_url}/robots/{ROBOT}/runs/{run}/samples.json?shallow=true&auth={token}"
    with urllib.request.urlopen(url, timeout=5) as resp:
        return len(json.loads(resp.read() or b"null") or {})


def test_page_during_a_short_sil_run(rtdb, web_url, browser, artifacts, tmp_path):
    driver = browser
    console(driver)
    open_page(driver, page_url(web_url, rtdb.url, rtdb.reader_token, stale=STALE_S))
    wait_for(lambda: data_state(driver) == "no-data", 10, "the 'no data yet' state")

    sil, relay = _start_sil(tmp_path / "run")
    fwd = None
    try:
        fwd = start_forwarder(relay, rtdb.url, rtdb.device_token(ROBOT), robot=ROBOT)
        wait_for(lambda: data_state(driver) == "live", 20, "live samples from the SIL run")
        seen = []
        for _ in range(4):
            seen.append(int(text(driver, "sample-index")))
            time.sleep(0.4)
        assert seen == sorted(seen) and seen[-1] > seen[0], f"sample index did not advance: {seen}"
        assert text(driver, "armed") == "ARMED"
        assert text(driver, "faults") == "none"
        driver.save_screenshot(str(artifacts / "sil-live.png"))

        assert sil.wait(timeout=RUN_S + 30) == 0, "".join(sil.lines)[-2000:]
        counters = fwd.stop()
        fwd = None
        assert counters.get("dropped", 0) == 0, counters
    finally:
        if fwd is not None:
            fwd.stop()
        if sil.poll() is None:
            sil.kill()
            sil.wait()

    run = text(driver, "run-id")
    stored = _count_samples(rtdb.url, rtdb.reader_token, run)
    assert stored >= RUN_S * 25 * 0.8, f"only {stored} samples stored for a {RUN_S} s run"
    # every stored sample reached the page (the stream plus catch-up queries) and is drawn
    wait_for(lambda: text(driver, "samples-received") == str(stored), 10, f"{stored} samples on the page")
    wait_for(lambda: text(driver, "chart-points") == str(stored), 5, f"{stored} points drawn")
    assert text(driver, "samples-rejected") == "0"
    assert text(driver, "battery").endswith(" V")

    wait_for(lambda: data_state(driver) == "stale", STALE_S + 5, "the stale state after the run")
    assert text(driver, "conn-state") == "database: connected"
    driver.save_screenshot(str(artifacts / "sil-stale.png"))
    print(f"SIL run {run}: {stored} samples shown; screenshots in {artifacts}")
    bad = errors(console(driver))
    assert not bad, f"browser console errors: {bad}"
