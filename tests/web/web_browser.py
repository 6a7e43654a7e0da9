"""Headless Chromium (Debian's ``chromium`` + ``chromedriver``) driven by Selenium, with the
browser console collected so that tests can assert it stayed clean."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
_TOKEN = re.compile(r"((?:auth|access_token)=)[^&\s#]+")
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--window-size=1400,1800",
)


@contextmanager
def chromium() -> Iterator[webdriver.Chrome]:
    """A fresh headless Chromium with its own profile; browser console messages are logged."""
    profile = tempfile.mkdtemp(prefix="clmr-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    os.environ.setdefault("SE_OFFLINE", "true")  # never let Selenium Manager look for downloads
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def console(driver: webdriver.Chrome) -> list[dict]:
    """Console entries since the last call (each: level, message, source, timestamp)."""
    return list(driver.get_log("browser"))


def errors(entries: list[dict]) -> list[dict]:
    return [e for e in entries if e.get("level") == "SEVERE"]


def redacted(entries: list[dict]) -> list[dict]:
    """Entries with auth tokens masked, for assertion messages (tokens never go into a log)."""
    return [dict(e, message=_TOKEN.sub(r"\1***", str(e.get("message", "")))) for e in entries]


def assert_no_errors(entries: list[dict]) -> None:
    bad = errors(entries)
    assert not bad, f"browser console errors: {redacted(bad)}"


def assert_only_network_errors(entries: list[dict], url: str) -> None:
    """Failed requests to url may be expected (a database that is down); any other error is not."""
    for e in redacted(errors(entries)):
        assert e.get("source") == "network" and url in e["message"], f"unexpected console error: {e}"
