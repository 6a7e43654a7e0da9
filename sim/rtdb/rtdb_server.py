"""The Firebase Realtime Database REST protocol over HTTP/1.1 (standard library only).

Serves ``/<path>.json`` with GET/PUT/PATCH/POST/DELETE (and ``X-HTTP-Method-Override``),
``print=silent``, ``shallow``, ``X-Firebase-ETag`` / ``if-match`` / ``if-none-match``,
``orderBy``/``startAt``/``endAt``/``equalTo``/``limitToFirst``/``limitToLast``, Server-Sent Events
(``Accept: text/event-stream``: ``put``, ``patch``, ``keep-alive``), CORS for the configured
origins only, and Firebase Authentication's password sign-in (:mod:`sim.rtdb.signin`).

Auth: a token from ``?auth=``, ``?access_token=`` or ``Authorization: Bearer``: a local token or
an ID token from the sign-in endpoints becomes the rules' ``auth``; no token means
``auth == null``; an unknown or expired token is refused (401) whatever the rules say.
``Bearer owner`` — the fixed credential firebase-admin sends to a local database — is the
administrator (bypasses the rules, or takes ``auth_variable_override``) only when
``allow_owner`` is on (off by default) and only from a loopback peer.

Resources: at most ``max_connections`` open connections (more are answered 503 and closed,
counted), and at most ``max_connections_per_address`` from one client address (more: 429); a
request's headers and body must arrive within ``request_timeout_s`` of its first byte and an idle
connection closes after ``idle_timeout_s``; a body is read only up to ``max_body_bytes`` when the
request carries a token, ``max_unauth_body_bytes`` (64 KiB) when it does not (sign-in included):
beyond, 413 before the rest is read, and the connection is closed; a stream whose client stops
reading is dropped (counted) once ``max_listener_bytes`` are queued for it or a write blocks
``stream_send_timeout_s``. Each response is sent in one write on a ``TCP_NODELAY`` socket.
"""

from __future__ import annotations

import dataclasses
import io
import ipaddress
import json
import logging
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from jetson.config import bounded

from . import tree
from .rules import Rules
from .signin import AuthError, SignIn, client_key
from .store import FSYNC_MODES, Database, DatabaseClosed, Listener

log = logging.getLogger("clmr.rtdb")

OWNER_TOKEN = "owner"
_ADMIN = object()
_CORS_HEADERS = {
    "Access-Control-Allow-Methods": "GET, PUT, POST, PATCH, DELETE, OPTIONS",
    "Access-Control-Allow-Headers": "Authorization, Content-Type, X-Firebase-ETag, If-Match, "
                                    "If-None-Match, X-HTTP-Method-Override, Cache-Control, Last-Event-ID",
    "Access-Control-Expose-Headers": "ETag",
    "Access-Control-Max-Age": "3600",
}
_BUSY = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nContent-Length: 36\r\n"
         b"Connection: close\r\n\r\n{\"error\":\"too many open connections\"}")
_BUSY_ADDRESS = (b"HTTP/1.1 429 Too Many Requests\r\nContent-Type: application/json\r\nContent-Length: 54\r\n"
                 b"Retry-After: 1\r\nConnection: close\r\n\r\n"
                 b"{\"error\":\"too many open connections from this address\"}")
LINGER_S = 1.0              # after refusing an unread body: how long its rest is discarded, at most
LINGER_BYTES = 1 << 20      # ... and how much of it (then the connection is reset)


@dataclasses.dataclass(frozen=True)
class RtdbConfig:
    """``clmr rtdb`` settings (TOML table ``[rtdb]`` or command-line flags)."""

    host: str = bounded("127.0.0.1", doc="address to bind; loopback by default")
    port: int = bounded(0, 0, 65535, doc="TCP port; 0 picks a free one")
    keepalive_s: float = bounded(1.0, 0.05, 60.0, unit="s", doc="SSE keep-alive period")
    max_body_bytes: int = bounded(16 << 20, 1024, 256 << 20, unit="B",
                                  doc="largest request body of a request with a token")
    max_unauth_body_bytes: int = bounded(64 << 10, 1024, 256 << 20, unit="B",
                                         doc="largest body of a request without a token (sign-in included)")
    max_listener_events: int = bounded(10000, 10, 10_000_000, doc="SSE backlog before a slow stream is cut")
    max_listener_bytes: int = bounded(8 << 20, 1024, 1 << 30, unit="B",
                                      doc="SSE bytes queued for one stream before it is cut")
    allow_owner: bool = bounded(False, doc="accept firebase-admin's 'Bearer owner' from loopback peers")
    cors_origins: tuple = bounded((), doc="origins answered with CORS headers (exact, e.g. http://127.0.0.1:8080)")
    max_connections: int = bounded(128, 1, 100_000, doc="open connections; more are answered 503")
    max_connections_per_address: int = bounded(32, 1, 100_000,
                                               doc="open connections from one client address; more: 429")
    request_timeout_s: float = bounded(10.0, 0.1, 3600.0, unit="s",
                                       doc="time to receive a request's headers and body")
    idle_timeout_s: float = bounded(15.0, 0.1, 3600.0, unit="s",
                                    doc="lifetime of a connection with no request under way")
    stream_send_timeout_s: float = bounded(10.0, 0.1, 3600.0, unit="s",
                                           doc="a stream write blocked this long drops the stream")
    fsync: str = bounded("batch", choices=FSYNC_MODES, doc="journal durability: always, batch or never")
    fsync_period_s: float = bounded(1.0, 0.01, 60.0, unit="s", doc="fsync=batch: longest delay to disk")
    token_ttl_s: float = bounded(3600.0, 1.0, 86400.0, unit="s", doc="lifetime of a sign-in ID token")
    api_key: str = bounded("", doc="the API key the sign-in endpoints require; empty = any non-empty key")
    signin_address_failures: int = bounded(10, 1, 1_000_000,
                                           doc="failed sign-ins from one address per window; more: 429")
    signin_account_failures: int = bounded(5, 1, 1_000_000,
                                           doc="failed sign-ins for one email per window; more: 429")
    signin_window_s: float = bounded(60.0, 1.0, 86400.0, unit="s", doc="window of the sign-in failure limits")
    signin_refusal_delay_s: float = bounded(1.0, 0.0, 10.0, unit="s",
                                            doc="pause before a 429 of the sign-in limits (no CPU spent)")

    def make_signin(self, accounts: Any = ()) -> SignIn:
        """The sign-in endpoints with this configuration's token life, API key and limits."""
        return SignIn(accounts, token_ttl_s=self.token_ttl_s, api_key=self.api_key or None,
                      address_failures=self.signin_address_failures,
                      account_failures=self.signin_account_failures, window_s=self.signin_window_s)


class RequestError(Exception):
    def __init__(self, status: int, message: str, headers: dict | None = None, body: Any = None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = headers or {}
        self.body = body


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address.split("%")[0]).is_loopback
    except ValueError:
        return False


def _redact(text: str) -> str:
    """A request line for logs, with token values removed."""
    for name in ("auth=", "access_token="):
        start = text.find(name)
        while start >= 0:
            end = len(text)
            for stop in ("&", " "):
                pos = text.find(stop, start)
                if pos >= 0:
                    end = min(end, pos)
            text = text[:start + len(name)] + "***" + text[end:]
            start = text.find(name, start + len(name) + 3)
    return text


class _DeadlineReader(io.RawIOBase):
    """A socket reader with a deadline per request, not per byte (a dripping client cannot hold a
    connection): idle until a request's first byte, then ``request_s`` for the whole request."""

    def __init__(self, sock: socket.socket, idle_s: float, request_s: float, count: Any):
        self._sock, self._idle, self._request, self._count = sock, idle_s, request_s, count
        self.deadline: float | None = None
        self._timeout: float | None = None        # what the socket has (a system call to change)

    def readable(self) -> bool:
        return True

    def arm(self) -> None:
        """A new request may start: the next byte starts its clock."""
        self.deadline = None

    def readinto(self, buf: Any) -> int:
        idle = self.deadline is None
        left = self._idle if self.deadline is None else self.deadline - time.monotonic()
        try:
            if left <= 0:
                raise TimeoutError("request not received in time")
            if left != self._timeout:
                self._sock.settimeout(left)
                self._timeout = left
            n = self._sock.recv_into(buf)
        except TimeoutError:
            self._count("idle_closed" if idle else "timeouts")
            raise
        if n and self.deadline is None:
            self.deadline = time.monotonic() + self._request
        return n


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "clmr-rtdb/1"
    disable_nagle_algorithm = True   # TCP_NODELAY: no delayed-ACK stall between responses
    timeout = None                   # deadlines are kept by _DeadlineReader
    server: RtdbHttpServer
    _headers_buffer: list[bytes]     # BaseHTTPRequestHandler's (send_response makes it): not in its stubs

    # ---- plumbing -------------------------------------------------------------------------
    def setup(self) -> None:
        super().setup()
        cfg = self.server.config
        self._reader = _DeadlineReader(self.connection, cfg.idle_timeout_s, cfg.request_timeout_s,
                                       self.server.count)
        self.rfile = io.BufferedReader(self._reader, 65536)
        self._linger = False

    def handle_one_request(self) -> None:
        self._reader.arm()
        self._expect_continue = False
        self._body_done = True          # until a request with a body is parsed (_dispatch)
        try:
            super().handle_one_request()
        except TimeoutError:
            self.close_connection = True

    def handle_expect_100(self) -> bool:
        """``Expect: 100-continue`` is answered only once the body is to be read (``_read_body``):
        a body refused by its size or the request's auth is never asked for."""
        self._expect_continue = True
        return True

    def finish(self) -> None:
        """A connection closed on an unread body: the answer is sent and the write side shut, then
        what the client still sends is discarded (at most ``LINGER_BYTES`` for ``LINGER_S``, never
        kept) so that closing does not reset the connection before the client has read the answer."""
        super().finish()
        if not self._linger:
            return
        try:
            self.connection.shutdown(socket.SHUT_WR)
            end, total, sink = time.monotonic() + LINGER_S, 0, bytearray(65536)
            while total < LINGER_BYTES and (left := end - time.monotonic()) > 0:
                self.connection.settimeout(left)
                n = self.connection.recv_into(sink)
                if not n:
                    break
                total += n
        except OSError:
            pass

    _date = (0, "")

    def date_time_string(self, timestamp: float | None = None) -> str:
        """The ``Date`` header, formatted once a second rather than per response."""
        if timestamp is not None:
            return super().date_time_string(timestamp)
        now = int(time.time())
        if _Handler._date[0] != now:
            _Handler._date = (now, super().date_time_string(now))
        return _Handler._date[1]

    def log_message(self, fmt: str, *args: Any) -> None:
        if log.isEnabledFor(logging.DEBUG):
            log.debug("%s %s", self.address_string(), _redact(fmt % args))

    def log_request(self, code: Any = "-", size: Any = "-") -> None:
        if log.isEnabledFor(logging.DEBUG):
            log.debug("%s \"%s\" %s", self.address_string(), _redact(self.requestline), code)

    def _cors(self) -> dict:
        """CORS headers for an allowed ``Origin`` (none for others: the browser then refuses)."""
        origin = self.headers.get("Origin") if hasattr(self, "headers") else None
        allowed = self.server.config.cors_origins
        if not origin or not (origin in allowed or "*" in allowed):
            return {}
        return dict(_CORS_HEADERS, **{"Access-Control-Allow-Origin": origin, "Vary": "Origin"})

    def _send(self, status: int, body: Any = None, headers: dict | None = None, raw: bool = False) -> None:
        """The whole response (status line, headers, body) in one write. A request body that was
        announced but not read closes the connection after it (what follows is no request)."""
        if not self._body_done:
            self.close_connection = self._linger = True
            headers = dict(headers or {}, Connection="close")
        payload = b"" if status in (204, 304) else (
            body if raw else json.dumps(body, separators=(",", ":")).encode("utf-8"))
        self.send_response(status)
        for k, v in self._cors().items():
            self.send_header(k, v)
        if status not in (204, 304):
            self.send_header("Content-Type", "application/json; charset=utf-8")
        self.send_header("Content-Length", str(len(payload)))
        self.send_header("Cache-Control", "no-cache")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self._headers_buffer.append(b"\r\n" + payload)
        self.flush_headers()     # the socket's timeout is the reader's: at most idle_timeout_s

    def _announces_body(self) -> bool:
        if "chunked" in self.headers.get("Transfer-Encoding", "").lower():
            return True
        length = self.headers.get("Content-Length", "0").strip()
        return not (length.isdigit() and int(length) == 0)

    def _read_body(self, limit: int) -> bytes:
        """The raw request body, at most ``limit`` bytes: a longer one is answered 413 before it is
        read (by its ``Content-Length``; a chunked one once ``limit`` is passed) and the connection
        closed; a short body is refused."""
        if "chunked" in self.headers.get("Transfer-Encoding", "").lower():
            self._continue()
            raw = self._read_chunked(limit)
            self._body_done = True
            return raw
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError as exc:
            raise RequestError(400, "bad Content-Length") from exc
        if length < 0:
            raise RequestError(400, "bad Content-Length")
        if length > limit:
            self.server.count("refused_bodies")
            raise RequestError(413, "request body too large")
        self._continue()
        raw = self.rfile.read(length) if length > 0 else b""
        if len(raw) != length:
            self.close_connection = True
            raise RequestError(400, "request body shorter than its Content-Length")
        self._body_done = True
        return raw

    def _continue(self) -> None:
        if self._expect_continue:
            self._expect_continue = False
            self.wfile.write(b"HTTP/1.1 100 Continue\r\n\r\n")

    def _read_chunked(self, limit: int) -> bytes:
        chunks: list[bytes] = []
        total = 0
        while True:
            line = self.rfile.readline(1024)
            try:
                if not line.endswith(b"\n"):
                    raise ValueError("truncated chunk size")
                size = int(line.split(b";")[0].strip(), 16)
            except ValueError as exc:
                self.close_connection = True
                raise RequestError(400, "bad chunked encoding") from exc
            if size == 0:
                self.rfile.readline(1024)
                return b"".join(chunks)
            total += size
            if total > limit:
                self.server.count("refused_bodies")
                raise RequestError(413, "request body too large")
            chunk = self.rfile.read(size)
            if len(chunk) != size or not self.rfile.readline(1024).endswith(b"\n"):
                self.close_connection = True
                raise RequestError(400, "request body shorter than announced")
            chunks.append(chunk)

    def _body(self) -> Any:
        raw = self._raw_body
        if not raw:
            raise RequestError(400, "Invalid data; couldn't parse JSON object. Empty body.")
        try:
            return tree.loads(raw.decode("utf-8"))
        except (tree.TreeError, UnicodeDecodeError) as exc:
            raise RequestError(400, "Invalid data; couldn't parse JSON object, array, or value.") from exc

    # ---- request parsing ------------------------------------------------------------------
    def _url(self) -> tuple[str, dict]:
        parts = urlsplit(self.path)
        params = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        return unquote(parts.path), params

    @staticmethod
    def _parse(url_path: str) -> tree.Path:
        if not url_path.endswith(".json"):
            raise RequestError(404, "paths must end in .json (Realtime Database REST API)")
        try:
            return tree.parse_path(url_path[: -len(".json")])
        except tree.TreeError as exc:
            raise RequestError(400, str(exc)) from exc

    def _auth(self, params: dict) -> Any:
        """The rules' ``auth`` for this request: ``None``, a dict, or ``_ADMIN``."""
        token = params.get("auth") or params.get("access_token")
        header = self.headers.get("Authorization", "")
        if not token and header:
            scheme, _, value = header.partition(" ")
            if scheme.lower() != "bearer" or not value.strip():
                raise RequestError(401, "Could not parse auth token.")
            token = value.strip()
        if not token:
            return None
        if token == OWNER_TOKEN and self.server.config.allow_owner and _is_loopback(self.client_address[0]):
            return self._owner(params)
        auth = self.server.tokens.get(token) or self.server.signin.verify(token)
        if auth in ("expired", "revoked"):
            self.server.count("rejected_tokens")
            raise RequestError(401, f"Auth token is {auth}")
        if auth is None:
            self.server.count("rejected_tokens")
            raise RequestError(401, "Could not parse auth token.")
        return auth

    @staticmethod
    def _owner(params: dict) -> Any:
        override = params.get("auth_variable_override")
        if override is None:
            return _ADMIN
        try:
            value = json.loads(override)
        except ValueError as exc:
            raise RequestError(400, "auth_variable_override must be JSON") from exc
        return value if isinstance(value, dict) else None

    def _allow(self, auth: Any, path: tree.Path, op: str) -> None:
        if auth is _ADMIN or self.server.rules.allows(auth, path, op):
            return
        self.server.count("denied")
        raise RequestError(401, "Permission denied")

    # ---- dispatch -------------------------------------------------------------------------
    def _dispatch(self, method: str) -> None:
        """A request is judged (origin, path, token) before its body is read; the body is then read
        up to the limit of a request with a token, or the much smaller one of a request without."""
        self.server.count("requests")
        self._raw_body = b""
        self._body_done = not self._announces_body()
        cfg = self.server.config
        unauth_limit = min(cfg.max_unauth_body_bytes, cfg.max_body_bytes)
        try:
            if self.server.stopping.is_set():
                self.close_connection = True
                raise RequestError(503, "the database is shutting down")
            self._check_origin()
            url_path, params = self._url()
            kind = SignIn.route(url_path)
            if kind is not None:
                if method == "POST":
                    self._raw_body = self._read_body(unauth_limit)
                self._sign_in(method, kind, params)
                return
            if method == "POST":
                override = self.headers.get("X-HTTP-Method-Override", "").upper()
                if override in ("PATCH", "DELETE", "PUT"):
                    method = override
            path = self._parse(url_path)
            auth = self._auth(params)
            if method in ("PUT", "PATCH", "POST"):
                self._raw_body = self._read_body(cfg.max_body_bytes if auth is not None else unauth_limit)
            if method == "GET" and "text/event-stream" in self.headers.get("Accept", ""):
                self._stream(path, auth)
                return
            getattr(self, "_do_" + method.lower())(path, params, auth)
        except RequestError as exc:
            self.server.count("errors")
            self._send(exc.status, exc.body if exc.body is not None else {"error": exc.message}, exc.headers)
        except tree.TreeError as exc:
            self.server.count("errors")
            self._send(400, {"error": str(exc)})
        except DatabaseClosed:
            self.close_connection = True
            self._send(503, {"error": "the database is shutting down"})
        except TimeoutError:
            self.close_connection = True
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True
        except Exception:  # noqa: BLE001 (a bug must cost one request, never the server)
            log.exception("internal error on %s", _redact(self.requestline))
            self.server.count("internal_errors")
            self.close_connection = True
            try:
                self._send(500, {"error": "internal error"})
            except OSError:
                pass

    def _check_origin(self) -> None:
        """A browser request from a page whose origin is not allowed is refused before anything."""
        if self.headers.get("Origin") and not self._cors():
            self.server.count("refused_origins")
            raise RequestError(403, "origin not allowed")

    def _sign_in(self, method: str, kind: str, params: dict) -> None:
        if method != "POST":
            raise RequestError(405, "use POST", {"Allow": "POST"})
        try:
            ctype = self.headers.get("Content-Type", "")
            body = self.server.signin.handle(kind, params, ctype, self._raw_body, self.client_address[0])
        except AuthError as exc:
            self.server.count("errors")
            headers = exc.headers
            if exc.status == 429:
                # a pause that costs no CPU: a client guessing as fast as it is answered gets one
                # answer per connection per pause; it waits Retry-After, its connection is not kept
                pause = min(self.server.config.signin_refusal_delay_s, exc.retry_after or 0)
                self.server.stopping.wait(pause)
                headers = dict(headers, Connection="close")
            self._send(exc.status, exc.body(), headers)
            return
        self._send(200, body)

    def do_GET(self) -> None:  # noqa: N802 (http.server naming)
        self._dispatch("GET")

    def do_PUT(self) -> None:  # noqa: N802
        self._dispatch("PUT")

    def do_PATCH(self) -> None:  # noqa: N802
        self._dispatch("PATCH")

    def do_POST(self) -> None:  # noqa: N802
        self._dispatch("POST")

    def do_DELETE(self) -> None:  # noqa: N802
        self._dispatch("DELETE")

    def do_OPTIONS(self) -> None:  # noqa: N802
        self._body_done = not self._announces_body()
        if self.headers.get("Origin") and not self._cors():
            self.server.count("refused_origins")
            self._send(403, {"error": "origin not allowed"})
            return
        self._send(204)

    # ---- methods --------------------------------------------------------------------------
    def _wants_etag(self) -> bool:
        return self.headers.get("X-Firebase-ETag", "").lower() == "true"

    def _do_get(self, path: tree.Path, params: dict, auth: Any) -> None:
        self._allow(auth, path, "read")

        def view(value: Any) -> tuple[Any, str | None]:
            tag = tree.etag(value) if (self._wants_etag() or "If-None-Match" in self.headers) else None
            value = tree.query(value, params)
            if params.get("shallow") == "true":
                value = tree.shallow(value)
            return tree.render(value), tag

        body, tag = self.server.db.read(path, view)
        headers = {"ETag": tag} if tag else {}
        if tag and self.headers.get("If-None-Match") == tag:
            self._send(304, headers=headers)
            return
        self._send(200, body, headers)

    def _reply_written(self, params: dict, body: Any, headers: dict | None = None) -> None:
        if params.get("print") == "silent":
            self._send(204, headers=headers)
        else:
            self._send(200, body, headers)

    def _conditional_write(self, path: tree.Path, value: Any, params: dict) -> None:
        """PUT or DELETE (``value`` None), answered with what was stored, rendered under the lock."""
        if_match = self.headers.get("If-Match")
        tagged = if_match is not None or self._wants_etag()

        def view(stored: Any) -> tuple[Any, str | None]:
            return tree.render(stored), (tree.etag(stored) if tagged or if_match is not None else None)

        done, (rendered, tag) = self.server.db.put(path, value, if_match=if_match, view=view)
        headers = {"ETag": tag} if tag else {}
        if not done:
            raise RequestError(412, "ETag mismatch", headers, body=rendered)
        self._reply_written(params, rendered, headers if tagged else None)

    def _do_put(self, path: tree.Path, params: dict, auth: Any) -> None:
        self._allow(auth, path, "write")
        self._conditional_write(path, self._body(), params)

    def _do_delete(self, path: tree.Path, params: dict, auth: Any) -> None:
        self._allow(auth, path, "write")
        self._conditional_write(path, None, params)

    def _do_patch(self, path: tree.Path, params: dict, auth: Any) -> None:
        value = self._body()
        if not isinstance(value, dict):
            raise RequestError(400, "Invalid data; couldn't parse JSON object.")
        for rel in value or {"": None}:        # an empty update is judged at the path itself
            self._allow(auth, path + tree.parse_path(rel), "write")
        self.server.db.patch(path, value)
        self._reply_written(params, value)

    def _do_post(self, path: tree.Path, params: dict, auth: Any) -> None:
        key = tree.push_id()
        self._allow(auth, path + (key,), "write")
        self.server.db.put(path + (key,), self._body())
        self._reply_written(params, {"name": key})

    # ---- streaming ------------------------------------------------------------------------
    def _stream(self, path: tree.Path, auth: Any) -> None:
        self._allow(auth, path, "read")
        db, cfg = self.server.db, self.server.config
        listener, initial = db.subscribe(path)
        self.close_connection = True
        try:
            self.send_response(200)
            for k, v in self._cors().items():
                self.send_header(k, v)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-cache")
            self.send_header("Connection", "close")
            self._headers_buffer.append(b"\r\n" + _event("put", (), initial))
            self.connection.settimeout(cfg.stream_send_timeout_s)
            self.flush_headers()
            self.server.count("streams")
            self._pump(listener)
        except TimeoutError:
            self.server.count("dropped_streams")
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            db.unsubscribe(listener)

    def _pump(self, listener: Listener) -> None:
        """Write events until the database closes; a stream its client does not read is dropped."""
        while not self.server.stopping.is_set():
            item = listener.next(self.server.config.keepalive_s)
            if Listener.is_closed(item):
                return
            if listener.overflowed:
                self.server.count("dropped_streams")
                return
            self.wfile.write(b"event: keep-alive\ndata: null\n\n" if item is None else _event(*item))


def _event(name: str, rel: tree.Path, data: str) -> bytes:
    """One SSE event; ``data`` is the value already serialised as JSON."""
    path = json.dumps(tree.path_text(rel))
    return f'event: {name}\ndata: {{"path":{path},"data":{data}}}\n\n'.encode()


class RtdbHttpServer(ThreadingHTTPServer):
    """The HTTP server: one thread per connection up to ``max_connections``, daemon threads, fast
    restart on the same port."""

    daemon_threads = True
    allow_reuse_address = True
    block_on_close = False
    request_queue_size = 128

    def __init__(self, config: RtdbConfig, db: Database, rules: Rules, tokens: dict,
                 signin: SignIn | None = None):
        self.config = config
        self.db = db
        self.rules = rules
        self.tokens = dict(tokens)
        self.signin = signin or config.make_signin()
        self.stopping = threading.Event()
        self._connections: dict = {}                  # socket -> its client's key (client_key)
        self._per_address: dict[str, int] = {}
        self.stats = {"requests": 0, "errors": 0, "internal_errors": 0, "denied": 0, "rejected_tokens": 0,
                      "streams": 0, "dropped_streams": 0, "refused_connections": 0,
                      "refused_address_connections": 0, "timeouts": 0, "idle_closed": 0,
                      "refused_origins": 0, "refused_bodies": 0}
        self._stats_lock = threading.Lock()
        host = config.host
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, config.port), _Handler)

    def process_request(self, request, client_address):  # noqa: ANN001 (socketserver API)
        """A connection beyond the global cap is answered 503, one beyond its address's cap 429
        (one client cannot take every slot), and closed at once."""
        key = client_key(client_address[0])
        cfg = self.config
        with self._stats_lock:
            busy = None
            if len(self._connections) >= cfg.max_connections:
                busy = _BUSY
            elif self._per_address.get(key, 0) >= min(cfg.max_connections_per_address, cfg.max_connections):
                busy = _BUSY_ADDRESS
                self.stats["refused_address_connections"] += 1
            if busy:
                self.stats["refused_connections"] += 1
            else:
                self._connections[request] = key
                self._per_address[key] = self._per_address.get(key, 0) + 1
        if busy:
            try:
                request.settimeout(0.5)
                request.sendall(busy)
            except OSError:
                pass
            super().shutdown_request(request)
            return
        super().process_request(request, client_address)

    def shutdown_request(self, request):  # noqa: ANN001
        with self._stats_lock:
            key = self._connections.pop(request, None)
            if key is not None:
                left = self._per_address[key] - 1
                if left:
                    self._per_address[key] = left
                else:
                    del self._per_address[key]
        super().shutdown_request(request)

    @property
    def open_connections(self) -> int:
        with self._stats_lock:
            return len(self._connections)

    def close_connections(self) -> None:
        """Cut every open connection (kept-alive ones included): a stopped server serves no one."""
        with self._stats_lock:
            conns, self._connections, self._per_address = list(self._connections), {}, {}
        for conn in conns:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def count(self, name: str) -> None:
        with self._stats_lock:
            self.stats[name] += 1
