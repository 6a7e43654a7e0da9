"""Connect the firebase-admin SDK to a Realtime Database: a local one (``clmr rtdb``) or Firebase.

A ``http://`` URL (``http://127.0.0.1:9000``, optionally ``/?ns=NAME``) or the standard
``FIREBASE_DATABASE_EMULATOR_HOST`` variable selects a local database: no credentials. An
``https://`` URL selects a real project: service-account credentials from ``--credentials PATH``
or the standard ``GOOGLE_APPLICATION_CREDENTIALS`` variable. Errors become :class:`SourceError`
with a message that says what to do.
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from jetson.config import bounded
from protocol.database import DEFAULT_ROBOT_ID

CREDENTIALS_ENV = "GOOGLE_APPLICATION_CREDENTIALS"
EMULATOR_ENV = "FIREBASE_DATABASE_EMULATOR_HOST"


class SourceError(RuntimeError):
    """The database cannot be used as given (URL, credentials, SDK)."""


@dataclasses.dataclass(frozen=True)
class TelemetrySource:
    """Where the tools read: database URL, robot id, credentials file (optional)."""

    database_url: str = bounded("http://127.0.0.1:9000",
                                doc="https://... (Firebase) or http://host:port (local)")
    robot: str = bounded(DEFAULT_ROBOT_ID, doc="robot id: /robots/{robot}")
    credentials: str = bounded("", doc="service-account JSON (default: $GOOGLE_APPLICATION_CREDENTIALS)")
    timeout_s: float = bounded(10.0, 0.1, 600.0, unit="s", doc="HTTP timeout of one request")


def _local_url(url: str) -> str:
    parts = urlsplit(url)
    if parse_qs(parts.query).get("ns"):
        return url
    return f"{parts.scheme}://{parts.netloc}/?ns=clmr"


def connect(source: TelemetrySource):
    """A fresh firebase-admin App bound to the source's database (delete it with ``close``)."""
    try:
        import firebase_admin
        from firebase_admin import credentials
    except ImportError as exc:                               # pragma: no cover - install problem
        raise SourceError("firebase-admin is not installed: pip install 'clmr[cloud]'") from exc
    url = source.database_url
    scheme = urlsplit(url).scheme
    options = {"httpTimeout": source.timeout_s}
    name = f"clmr-telemetry-{uuid.uuid4().hex[:8]}"
    if scheme == "http":
        return firebase_admin.initialize_app(options=dict(options, databaseURL=_local_url(url)), name=name)
    if scheme != "https":
        raise SourceError(f"database URL must start with https:// or http://, got {url!r}")
    if os.environ.get(EMULATOR_ENV):
        return firebase_admin.initialize_app(options=dict(options, databaseURL=url), name=name)
    path = source.credentials or os.environ.get(CREDENTIALS_ENV, "")
    if not path:
        raise SourceError(f"no credentials for {url}: pass --credentials FILE (a service-account JSON) "
                          f"or set {CREDENTIALS_ENV}")
    if not Path(path).is_file():
        raise SourceError(f"credentials file {path} does not exist")
    try:
        cred = credentials.Certificate(path)
    except (ValueError, OSError) as exc:
        raise SourceError(f"credentials file {path} is not a service-account key: {exc}") from exc
    return firebase_admin.initialize_app(cred, options=dict(options, databaseURL=url), name=name)


def close(app) -> None:
    import firebase_admin

    firebase_admin.delete_app(app)
