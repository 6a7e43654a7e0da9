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
import urllib.request
from pathlib import Path

import pytest
from web_browser import assert_no_errors, assert_only_network_errors, console
from web_helpers import data_state, open_page, page_url, sample_index_advances, text

from protocol.flags import Faults, RunMode, StopReason
from sim.rtdb.forwarder_process import start_forwarder
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.sil, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "clmr-01"
RUN_S = 4.0
STALE_S = 1.5
RELAY = re.compile(r"relay: (\S+?)\)")  # "SIL device on PTY (Serial1 relay: PTY)"
PAGE = re.compile(r"monitoring page: (\S+)")


def _start_sil(out: Path, pattern: re.Pattern, *extra: str) -> tuple[subprocess.Popen, str]:
    """`clmr sil` for RUN_S seconds; returns the process and the first match of pattern in its output."""
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--duration", str(RUN_S), "--no-plots", "--quiet",
           "--out", str(out), *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    found: list[str] = []
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            m = pattern.search(line)
            if m and not found:
                found.append(m.group(1))

    threading.Thread(target=read, daemon=True).start()
    wait_for(lambda: found or proc.poll() is not None, 30, f"clmr sil to print {pattern.pattern!r}")
    if not found:
        proc.kill()
        pytest.fail(f"clmr sil printed no {pattern.pattern!r}: " + "".join(lines)[-2000:])
    proc.lines = lines  # type: ignore[attr-defined]
    return proc, found[0]


def _watch_samples_arrive(driver) -> None:
    wait_for(lambda: data_state(driver) == "live", 20, "live samples from the SIL run")
    sample_index_advances(driver)


def _get(db_url: str, token: str, path: str, query: str = "") -> object:
    url = f"{db_url}/robots/{ROBOT}/{path}.json?auth={token}{query}"
    with urllib.request.urlopen(url, timeout=5) as resp:
        return json.loads(resp.read() or b"null")


def _faults_text(faults: int) -> str:
    """What the page must show for a faults value: hex and the protocol's bit names, or none."""
    names = [f.name for f in Faults if faults & f]
    return f"0x{faults:04X} {', '.join(names)}" if names else "none"


def _duty_text(duty: float, words: tuple[str, str]) -> str:
    """What the page must show for a stored duty (a fraction): the signed percent and its direction."""
    p = round(duty * 100)
    return "0 %" if p == 0 else f"{'+' if p > 0 else '−'}{abs(p)} % {words[0] if p > 0 else words[1]}"


def test_page_during_a_short_sil_run_then_stale(rtdb, web_url, browser, artifacts, tmp_path):
    driver = browser
    console(driver)
    open_page(driver, page_url(web_url, rtdb.url, rtdb.reader_token, stale=STALE_S))
    wait_for(lambda: data_state(driver) == "no-data", 10, "the 'no data yet' state")

    # the SIL run without its own telemetry stack: this test's database outlives the run
    sil, relay = _start_sil(tmp_path / "run", RELAY, "--no-telemetry")
    fwd = None
    try:
        fwd = start_forwarder(relay, rtdb.url, rtdb.device_token(ROBOT), robot=ROBOT)
        _watch_samples_arrive(driver)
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
    stored = len(_get(rtdb.url, rtdb.reader_token, f"runs/{run}/samples", "&shallow=true") or {})
    assert stored >= RUN_S * 25 / 2, f"only {stored} samples stored for a {RUN_S} s run at 25 Hz"
    # every stored sample reached the page (the stream plus catch-up queries) and is drawn
    wait_for(lambda: text(driver, "samples-received") == str(stored), 10, f"{stored} samples on the page")
    wait_for(lambda: text(driver, "chart-points") == str(stored), 5, f"{stored} points drawn")
    assert text(driver, "samples-rejected") == "0"
    # the cards show the final status as stored
    status = _get(rtdb.url, rtdb.reader_token, "status")
    assert status["run"] == run
    assert text(driver, "sample-index") == str(status["i"])
    assert text(driver, "battery") == f"{status['battery_v']:.2f} V"
    assert text(driver, "armed") == ("ARMED" if status["armed"] else "disarmed")
    assert -1 <= status["duty_drive"] <= 1 and -1 <= status["duty_steer"] <= 1     # fractions (protocol v5)
    assert text(driver, "duty-drive") == _duty_text(status["duty_drive"], ("forward", "reverse"))
    assert text(driver, "duty-steer") == _duty_text(status["duty_steer"], ("left", "right"))
    assert text(driver, "faults") == _faults_text(status["faults"])
    mode = RunMode(status["mode"]).name.lower()                                  # the runtime's own mode,
    assert text(driver, "run-mode") in (mode, f"runtime stopped (last: {mode})",  # marked as the last one
                                        f"no new data (last: {mode})")          # once the run has ended
    assert text(driver, "stop-reason") == StopReason(status["reason"]).name.lower()

    wait_for(lambda: data_state(driver) == "stale", STALE_S + 5, "the stale state after the run")
    assert re.fullmatch(r"(runtime stopped at|no data since) \d\d:\d\d", text(driver, "data-state"))
    assert text(driver, "conn-state") == "database: connected"
    driver.save_screenshot(str(artifacts / "sil-stale.png"))
    print(f"SIL run {run}: {stored} samples shown; screenshots in {artifacts}")
    assert_no_errors(console(driver))


def test_the_address_clmr_sil_prints(browser, artifacts, tmp_path):
    """`clmr sil` with its own database, forwarder and page server: the printed address works; when
    the run ends its database goes too, and the page says so."""
    console(browser)
    sil, url = _start_sil(tmp_path / "run", PAGE)
    try:
        assert url.startswith("http://127.0.0.1:") and "#db=" in url and "auth=" in url, url
        db_url = url.split("#db=", 1)[1].split("&", 1)[0]
        open_page(browser, url)
        _watch_samples_arrive(browser)
        assert "auth=" not in browser.current_url
        assert sil.wait(timeout=RUN_S + 30) == 0, "".join(sil.lines)[-2000:]
    finally:
        if sil.poll() is None:
            sil.kill()
            sil.wait()
    wait_for(lambda: data_state(browser) == "disconnected", 15, "disconnected once clmr sil has exited")
    browser.save_screenshot(str(artifacts / "sil-ended.png"))
    assert_only_network_errors(console(browser), db_url)  # failed reconnections to the stopped database
