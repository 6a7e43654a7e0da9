"""Fixtures of the monitoring page's tests: the local Realtime Database (``sim.rtdb.start``), a
loopback static server for ``web/``, headless Chromium, and the screenshot folder."""

from __future__ import annotations

import functools
import os
import threading
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from web_browser import chromium
from web_database import database_with_viewer, page_origin

from sim.rtdb import start as start_rtdb

WEB = Path(__file__).resolve().parents[2] / "web"
ARTIFACTS = Path(os.environ.get("CLMR_WEB_ARTIFACTS") or Path(__file__).with_name("artifacts"))


REQUESTS: list[str] = []  # every path the static server was asked for


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, fmt: str, *args: object) -> None:  # keep test output clean
        pass

    def log_request(self, code: object = "-", size: object = "-") -> None:
        REQUESTS.append(self.path)


@pytest.fixture
def static_requests() -> list[str]:
    """Paths requested from the static server (to check that no token ever reaches it)."""
    return REQUESTS


@pytest.fixture(scope="session")
def web_url() -> Iterator[str]:
    """``web/`` served as static files on loopback, as a user would with ``python -m http.server``."""
    handler = functools.partial(_QuietHandler, directory=str(WEB))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()
    server.server_close()


@pytest.fixture
def rtdb(web_url):
    """A fresh, empty local database on a free port: CORS for the page's origin only, and
    firebase-admin's emulator credential accepted (the tests write with it)."""
    with start_rtdb(robots=["clmr-01"], port=0, cors_origins=[page_origin(web_url)], allow_owner=True) as db:
        yield db


@pytest.fixture
def viewer_db(web_url):
    """``(db, password)``: a fresh local database with the reader account ``VIEWER``."""
    with database_with_viewer(web_url) as pair:
        yield pair


@pytest.fixture(scope="session")
def browser():
    """One headless Chromium for all the page's tests (each test opens the page anew)."""
    with chromium() as driver:
        yield driver


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    print(f"\nweb test artifacts (screenshots): {ARTIFACTS}")
    return ARTIFACTS
