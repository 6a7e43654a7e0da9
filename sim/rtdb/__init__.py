"""A local Firebase Realtime Database: the REST protocol on loopback, for development, tests and the demo.

Start it from Python::

    from sim.rtdb import start

    with start(data="runs/rtdb.jsonl", robots=["clmr-01"]) as db:   # port 0 = a free port
        db.url                      # "http://127.0.0.1:PORT"  (REST base URL)
        db.database_url("clmr")     # "http://127.0.0.1:PORT/?ns=clmr"  (firebase-admin databaseURL)
        db.emulator_host            # "127.0.0.1:PORT"  (FIREBASE_DATABASE_EMULATOR_HOST)
        db.device_token("clmr-01")  # may write only /robots/clmr-01 (fresh at every start)
        db.reader_token             # may read /robots (the web page, the tools)
    # leaving the block (or db.stop()) ends the streams, saves the data file and frees the port

``start()`` returns once the port is listening (a few ms). The ESP32 forwarder in host mode, as
its own process next to it: ``sim.rtdb.forwarder_process.start_forwarder(port, db.url, token)``.
The rules default to the project's ``esp32/database.rules.json`` (the file deployed to the real
Firebase project), so the local policy and the cloud policy are one definition. From the shell:
``clmr rtdb --help``.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, cast

from protocol.database import DEFAULT_ROBOT_ID

from . import tokens as _tokens
from .rtdb_server import OWNER_TOKEN, RtdbConfig, RtdbHttpServer
from .rules import Rules, RulesError
from .signin import Account, SignIn
from .store import Database

__all__ = ["start", "RunningDatabase", "RtdbConfig", "Rules", "RulesError", "DEFAULT_RULES", "OWNER_TOKEN",
           "PortUnavailable", "Account"]

# The checkout's rules; an installed wheel carries a verbatim copy beside this module (setup.py).
_PACKAGED_RULES = Path(__file__).resolve().parent / "database.rules.json"
DEFAULT_RULES = (_PACKAGED_RULES if _PACKAGED_RULES.is_file()
                 else Path(__file__).resolve().parents[2] / "esp32" / "database.rules.json")


class PortUnavailable(OSError):
    """The server cannot listen on ``host:port`` (taken by another process, not permitted, not a
    local address); ``errno`` and ``strerror`` are the operating system's."""

    def __init__(self, host: str, port: int, cause: OSError) -> None:
        super().__init__(cause.errno, cause.strerror or str(cause))
        self.host = host
        self.port = port

    def __str__(self) -> str:
        return f"cannot listen on {self.host}:{self.port}: {self.strerror}"


class RunningDatabase:
    """A started local database: addresses, tokens, counters, and :meth:`stop`."""

    def __init__(self, server: RtdbHttpServer, thread: threading.Thread, token_names: Mapping[str, str]):
        self._server = server
        self._thread = thread
        self.tokens = dict(token_names)
        self.host, self.port = cast("tuple[str, int]", server.server_address[:2])  # a TCP server's

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    @property
    def emulator_host(self) -> str:
        return self.url[len("http://"):]

    def database_url(self, namespace: str = "clmr") -> str:
        """The ``databaseURL`` that makes firebase-admin talk to this server."""
        return f"{self.url}/?ns={namespace}"

    def device_token(self, robot: str) -> str:
        return self.tokens[f"device:{robot}"]

    @property
    def reader_token(self) -> str:
        return self.tokens[_tokens.READER]

    @property
    def stats(self) -> dict:
        return dict(self._server.stats)

    @property
    def signin(self) -> SignIn:
        return self._server.signin

    @property
    def database(self) -> Database:
        return self._server.db

    @property
    def open_connections(self) -> int:
        """The HTTP connections open now (kept-alive and streaming ones included)."""
        return self._server.open_connections

    def stop(self) -> None:
        """Stop serving, end the SSE streams and save the data file (idempotent)."""
        if self._server.stopping.is_set():
            return
        self._server.stopping.set()
        self._server.shutdown()
        self._server.server_close()
        self._server.close_connections()
        self._server.db.close()
        self._thread.join(timeout=5)

    def __enter__(self) -> RunningDatabase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start(data: str | os.PathLike | None = None, rules: str | os.PathLike | Rules | None = None,
          host: str | None = None, port: int | None = None, robots: Iterable[str] = (DEFAULT_ROBOT_ID,),
          token_file: str | os.PathLike | None = None, config: RtdbConfig | None = None,
          allow_owner: bool | None = None, cors_origins: Iterable[str] | None = None,
          accounts: Iterable[Account] = ()) -> RunningDatabase:
    """Start the server in a background thread and return once it listens.

    ``data``: the persistence file (None = memory only). ``rules``: a rules file or
    :class:`Rules` (default :data:`DEFAULT_RULES`). ``robots``: robots that get a fresh device
    token. ``token_file``: extra fixed tokens ``{"<token>": {"uid": ...}}`` from a private file.
    ``allow_owner``: accept firebase-admin's emulator credential from loopback (off by default;
    tests and tools that drive the SDK turn it on). ``cors_origins``: the page origins answered
    with CORS headers. ``accounts``: :class:`Account` s that may sign in (email and password).
    """
    config = config or RtdbConfig()
    changes: dict[str, Any] = {k: v for k, v in (("host", host), ("port", port), ("allow_owner", allow_owner))
               if v is not None}
    if cors_origins is not None:
        changes["cors_origins"] = tuple(cors_origins)
    if changes:
        config = dataclasses.replace(config, **changes)
    if not isinstance(rules, Rules):
        rules = Rules.load(rules if rules is not None else DEFAULT_RULES)
    names, table = _tokens.generate(robots)
    if token_file is not None:
        table.update(_tokens.load(token_file))
    db = Database(data, max_listener_events=config.max_listener_events,
                  max_listener_bytes=config.max_listener_bytes, fsync=config.fsync,
                  fsync_period_s=config.fsync_period_s)
    signin = config.make_signin(accounts)
    try:
        server = RtdbHttpServer(config, db, rules, table, signin)
    except OSError as exc:
        db.close()
        raise PortUnavailable(config.host, config.port, exc) from exc
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                              name="clmr-rtdb", daemon=True)
    thread.start()
    return RunningDatabase(server, thread, names)
