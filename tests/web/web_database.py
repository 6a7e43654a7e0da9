"""The page tests' local databases: the page's origin (the one the database answers CORS for) and a
database with one reader account, shared by the fixtures (conftest.py) and the tests that need their
own settings. Imported as ``web_database`` (this folder is on the path, as for ``web_browser``)."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlsplit

from sim.rtdb import Account, RtdbConfig
from sim.rtdb import start as start_rtdb


def page_origin(web: str) -> str:
    """``http://127.0.0.1:PORT`` of the static server: the one origin the database answers CORS for."""
    parts = urlsplit(web)
    return f"{parts.scheme}://{parts.netloc}"


VIEWER = "viewer@example.org"
API_KEY = "local-test-key"


@contextmanager
def database_with_viewer(web_url: str, **config: object) -> Iterator[tuple]:
    """A local database with one reader account (``VIEWER``) whose password is made here, at run
    time (in no file and no log); yields ``(db, password)``. ``config``: RtdbConfig fields."""
    password = secrets.token_urlsafe(12)
    account = Account.with_password(VIEWER, "viewer-1", password, iterations=1000)
    cfg = RtdbConfig(api_key=API_KEY, port=0, **config)
    with start_rtdb(config=cfg, robots=["clmr-01"], cors_origins=[page_origin(web_url)], allow_owner=True,
                    accounts=[account]) as db:
        yield db, password
