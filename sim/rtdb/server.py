"""The Firebase Realtime Database REST protocol over HTTP/1.1 (standard library only).

Serves ``/<path>.json`` with GET/PUT/PATCH/POST/DELETE (and ``X-HTTP-Method-Override``),
``print=silent``, ``shallow``, ``X-Firebase-ETag`` / ``if-match`` / ``if-none-match``,
``orderBy``/``startAt``/``endAt``/``equalTo``/``limitToFirst``/``limitToLast``, Server-Sent Events
(``Accept: text/event-stream``: ``put``, ``patch``, ``keep-alive``), and CORS for browsers.

Auth: a token from ``?auth=``, ``?access_token=`` or ``Authorization: Bearer``. Known local tokens
become the rules' ``auth``; no token means ``auth == null``; an unknown token is refused (401)
whatever the rules say. ``Bearer owner`` — the fixed credential firebase-admin sends to a local
database — is the administrator (bypasses the rules, or takes ``auth_variable_override``), and
only from a loopback peer; ``allow_owner = false`` turns it off.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import logging
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from jetson.config import bounded

from . import tree
from .rules import Rules
from .store import Database, DatabaseClosed, Listener

log = logging.getLogger("clmr.rtdb")

OWNER_TOKEN = "owner"
_ADMIN = object()
_CORS_HEADERS = {
    "Access-Control-Allow-Origin": "*",
    "Access-Control-Allow-Methods": "GET, PUT, POST, PATCH, DELETE, OPTIONS",
    "Access-Control-Allow-Headers": "Authorization, Content-Type, X-Firebase-ETag, If-Match, "
                                    "If-None-Match, X-HTTP-Method-Override, Cache-Control, Last-Event-ID",
    "Access-Control-Expose-Headers": "ETag",
    "Access-Control-Max-Age": "3600",
}


@dataclasses.dataclass(frozen=True)
class RtdbConfig:
    """``clmr rtdb`` settings (TOML table ``[rtdb]`` or command-line flags)."""

    host: str = bounded("127.0.0.1", doc="address to bind; loopback by default")
    port: int = bounded(0, 0, 65535, doc="TCP port; 0 picks a free one")
    keepalive_s: float = bounded(1.0, 0.05, 60.0, unit="s", doc="SSE keep-alive period")
    max_body_bytes: int = bounded(16 << 20, 1024, 256 << 20, unit="B", doc="largest request body")
    max_listener_events: int = bounded(10000, 10, 10_000_000, doc="SSE backlog before a slow stream is cut")
    allow_owner: bool = bounded(True, doc="accept firebase-admin's 'Bearer owner' from loopback peers")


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


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "clmr-rtdb/1"
    timeout = 300  # s: an idle or stalled connection is closed (SSE streams write every keepalive_s)
    server: RtdbHttpServer

    # ---- plumbing -------------------------------------------------------------------------
    def log_message(self, fmt: str, *args: Any) -> None:
        log.debug("%s %s", self.address_string(), _redact(fmt % args))

    def log_request(self, code: Any = "-", size: Any = "-") -> None:
        log.debug("%s \"%s\" %s", self.address_string(), _redact(self.requestline), code)

    def _send(self, status: int, body: Any = None, headers: dict | None = None, raw: bool = False) -> None:
        payload = b"" if status in (204, 304) else (
            body if raw else json.dumps(body, separators=(",", ":")).encode("utf-8"))
        self.send_response(status)
        for k, v in _CORS_HEADERS.items():
            self.send_header(k, v)
        if status not in (204, 304):
            self.send_header("Content-Type", "application/json; charset=utf-8")
        self.send_header("Content-Length", str(len(payload)))
        self.send_header("Cache-Control", "no-cache")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if payload:
            self.wfile.write(payload)

    def _read_body(self) -> bytes:
        """The raw request body, read whole before anything else so that a refused request
        leaves the kept-alive connection at the next request."""
        limit = self.server.config.max_body_bytes
        if "chunked" in self.headers.get("Transfer-Encoding", "").lower():
            chunks, total = [], 0
            while True:
                try:
                    size = int(self.rfile.readline().split(b";")[0].strip() or b"0", 16)
                except ValueError as exc:
                    self.close_connection = True
                    raise RequestError(400, "bad chunked encoding") from exc
                if size == 0:
                    self.rfile.readline()
                    break
                total += size
                if total > limit:
                    self.close_connection = True
                    raise RequestError(413, "request body too large")
                chunks.append(self.rfile.read(size))
                self.rfile.readline()
            raw = b"".join(chunks)
        else:
            try:
                length = int(self.headers.get("Content-Length", "0"))
            except ValueError as exc:
                self.close_connection = True
                raise RequestError(400, "bad Content-Length") from exc
            if length > limit:
                self.close_connection = True
                raise RequestError(413, "request body too large")
            raw = self.rfile.read(length) if length > 0 else b""
        return raw

    def _body(self) -> Any:
        raw = self._raw_body
        if not raw:
            raise RequestError(400, "Invalid data; couldn't parse JSON object. Empty body.")
        try:
            return tree.loads(raw.decode("utf-8"))
        except (tree.TreeError, UnicodeDecodeError) as exc:
            raise RequestError(400, "Invalid data; couldn't parse JSON object, array, or value.") from exc

    # ---- request parsing ------------------------------------------------------------------
    def _parse(self) -> tuple[tree.Path, dict]:
        parts = urlsplit(self.path)
        url_path = unquote(parts.path)
        if not url_path.endswith(".json"):
            raise RequestError(404, "paths must end in .json (Realtime Database REST API)")
        url_path = url_path[: -len(".json")]
        try:
            path = tree.parse_path(url_path)
        except tree.TreeError as exc:
            raise RequestError(400, str(exc)) from exc
        params = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        return path, params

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
            override = params.get("auth_variable_override")
            if override is None:
                return _ADMIN
            try:
                value = json.loads(override)
            except ValueError as exc:
                raise RequestError(400, "auth_variable_override must be JSON") from exc
            return value if isinstance(value, dict) else None
        auth = self.server.tokens.get(token)
        if auth is None:
            self.server.count("rejected_tokens")
            raise RequestError(401, "Could not parse auth token.")
        return auth

    def _allow(self, auth: Any, path: tree.Path, op: str) -> None:
        if auth is _ADMIN or self.server.rules.allows(auth, path, op):
            return
        self.server.count("denied")
        raise RequestError(401, "Permission denied")

    # ---- dispatch -------------------------------------------------------------------------
    def _dispatch(self, method: str) -> None:
        self.server.count("requests")
        self._raw_body = b""
        try:
            if method in ("PUT", "PATCH", "POST"):
                self._raw_body = self._read_body()
            if self.server.stopping.is_set():
                self.close_connection = True
                raise RequestError(503, "the database is shutting down")
            if method == "POST":
                override = self.headers.get("X-HTTP-Method-Override", "").upper()
                if override in ("PATCH", "DELETE", "PUT"):
                    method = override
            path, params = self._parse()
            auth = self._auth(params)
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

    def _do_put(self, path: tree.Path, params: dict, auth: Any) -> None:
        self._allow(auth, path, "write")
        value = self._body()
        if_match = self.headers.get("If-Match")
        done, stored = self.server.db.put(path, value, if_match=if_match)
        tag = tree.etag(stored) if (if_match is not None or self._wants_etag()) else None
        headers = {"ETag": tag} if tag else {}
        if not done:
            raise RequestError(412, "ETag mismatch", headers, body=tree.render(stored))
        self._reply_written(params, tree.render(stored), headers)

    def _do_patch(self, path: tree.Path, params: dict, auth: Any) -> None:
        value = self._body()
        if not isinstance(value, dict):
            raise RequestError(400, "Invalid data; couldn't parse JSON object.")
        for rel in value:
            self._allow(auth, path + tree.parse_path(rel), "write")
        self.server.db.patch(path, value)
        self._reply_written(params, value)

    def _do_post(self, path: tree.Path, params: dict, auth: Any) -> None:
        value = self._body()
        key = tree.push_id()
        self._allow(auth, path + (key,), "write")
        self.server.db.put(path + (key,), value)
        self._reply_written(params, {"name": key})

    def _do_delete(self, path: tree.Path, params: dict, auth: Any) -> None:
        self._allow(auth, path, "write")
        if_match = self.headers.get("If-Match")
        done, stored = self.server.db.put(path, None, if_match=if_match)
        if not done:
            raise RequestError(412, "ETag mismatch", {"ETag": tree.etag(stored)}, body=tree.render(stored))
        self._reply_written(params, None)

    # ---- streaming ------------------------------------------------------------------------
    def _stream(self, path: tree.Path, auth: Any) -> None:
        self._allow(auth, path, "read")
        db, keepalive = self.server.db, self.server.config.keepalive_s
        listener, initial = db.subscribe(path)
        self.close_connection = True
        try:
            self.send_response(200)
            for k, v in _CORS_HEADERS.items():
                self.send_header(k, v)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-cache")
            self.send_header("Connection", "close")
            self.end_headers()
            self._event("put", (), initial)
            self.server.count("streams")
            while not self.server.stopping.is_set():
                item = listener.next(keepalive)
                if Listener.is_closed(item) or listener.overflowed:
                    break
                if item is None:
                    self.wfile.write(b"event: keep-alive\ndata: null\n\n")
                    self.wfile.flush()
                else:
                    self._event(*item)
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            db.unsubscribe(listener)

    def _event(self, name: str, rel: tree.Path, data: Any) -> None:
        payload = json.dumps({"path": tree.path_text(rel), "data": data}, separators=(",", ":"))
        self.wfile.write(f"event: {name}\ndata: {payload}\n\n".encode())
        self.wfile.flush()


class RtdbHttpServer(ThreadingHTTPServer):
    """The HTTP server: one thread per connection, daemon threads, fast restart on the same port."""

    daemon_threads = True
    allow_reuse_address = True
    block_on_close = False

    def __init__(self, config: RtdbConfig, db: Database, rules: Rules, tokens: dict):
        self.config = config
        self.db = db
        self.rules = rules
        self.tokens = dict(tokens)
        self.stopping = threading.Event()
        self._connections: set = set()
        self.stats = {"requests": 0, "errors": 0, "internal_errors": 0, "denied": 0, "rejected_tokens": 0,
                      "streams": 0}
        self._stats_lock = threading.Lock()
        host = config.host
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, config.port), _Handler)

    def process_request(self, request, client_address):  # noqa: ANN001 (socketserver API)
        with self._stats_lock:
            self._connections.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request):  # noqa: ANN001
        with self._stats_lock:
            self._connections.discard(request)
        super().shutdown_request(request)

    def close_connections(self) -> None:
        """Cut every open connection (kept-alive ones included): a stopped server serves no one."""
        with self._stats_lock:
            conns, self._connections = list(self._connections), set()
        for conn in conns:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def count(self, name: str) -> None:
        with self._stats_lock:
            self.stats[name] += 1
