"""The runtime's local control socket: how ``clmr reset`` reaches a runtime that holds the Mega's port.

A Unix stream socket, one per port (``<dir>/<port>.sock``, the port's path made a file name), in
``/run/clmr`` for root, else ``$XDG_RUNTIME_DIR/clmr`` (or ``/tmp/clmr-<uid>``). The socket file is
``0660`` and its folder ``0750``: the Unix permissions decide who is an operator (the runtime's user
and its group; a service gives the group with ``Group=``). Each connection carries one request,
one JSON line: ``{"request": "reset" | "estop" | "disarm" | "status"}``, and gets one JSON line
back: ``{"accepted": true|false, "why": "...", "mode": ..., "reason": ..., "resets": [...]}``.
The requester is known by its credentials (``SO_PEERCRED``: uid, pid), logged with each request.
The loop polls the socket once per cycle without blocking (accepting and reading within a budget).
"""

from __future__ import annotations

import json
import os
import re
import select
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jetson.runtime.control_loop.arming import Request, Source

REQUESTS = ("reset", "estop", "disarm", "status")
MAX_REQUEST_BYTES = 1024
MAX_CLIENTS = 8  # connections waiting for their request line; more are closed at once
CLIENT_TIMEOUT_S = 2.0  # a connection that sends no whole line in this long is closed
SOCKET_MODE, DIR_MODE = 0o660, 0o750


def control_dir() -> Path:
    """The folder of the control sockets for this user."""
    if os.geteuid() == 0:
        return Path("/run/clmr")
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    return Path(xdg) / "clmr" if xdg else Path(f"/tmp/clmr-{os.geteuid()}")


def port_slug(port: str) -> str:
    """A file name for a port (``/dev/clmr-mega`` -> ``dev_clmr-mega``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", port).strip("_")[:100] or "port"


def control_socket_path(setting: str, port: str) -> Path | None:
    """``[loop] control_socket``: '' = none, ``auto`` = :func:`control_dir` / ``<port>.sock``, else a path."""
    if not setting:
        return None
    if setting == "auto":
        return control_dir() / f"{port_slug(port)}.sock"
    return Path(setting)


def _peer(conn: socket.socket) -> str:
    """``uid U pid P`` of a connected peer (Linux ``SO_PEERCRED``), or ''."""
    try:
        pid, uid, _gid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                              struct.calcsize("3i")))
    except (OSError, AttributeError, struct.error):
        return ""
    return f"uid {uid}, pid {pid}"


def _in_use(path: Path) -> bool:
    """Another process listens on ``path``."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(0.2)
        probe.connect(str(path))
        return True
    except OSError:
        return False
    finally:
        probe.close()


class ControlSocket:
    """The listening socket; :meth:`poll` serves the waiting requests through a handler."""

    def __init__(self, path: Path, log: Callable[[str], None] = print) -> None:
        self.path = path
        self.log = log
        self.served = 0
        self.rejected = 0
        path.parent.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
        if path.exists() or path.is_symlink():
            if _in_use(path):
                raise OSError(f"another runtime listens on {path}")
            path.unlink()  # left by a runtime that died
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.bind(str(path))
            os.chmod(path, SOCKET_MODE)
            self._sock.listen(MAX_CLIENTS)
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self._clients: list[tuple[socket.socket, bytearray, float, str]] = []
        # readiness first: a poll(0) costs a tenth of an accept() that fails (and its exception),
        # and the loop asks every cycle while nobody connects
        self._pending = select.poll()
        self._pending.register(self._sock, select.POLLIN)
        log(f"runtime: control socket {path} (clmr reset)")

    def poll(self, handle: Callable[[Request | None, str], dict[str, Any]]) -> None:
        """Accept and read without blocking; each whole request line is answered with
        ``handle(request, why)``'s dict (request None: a status query, or a bad line and why)."""
        if not self._clients and not self._pending.poll(0):
            return  # nobody connecting, nobody waiting for an answer: the common cycle
        now = time.monotonic()
        for _ in range(MAX_CLIENTS):
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.log(f"runtime: control socket: {exc}")
                break
            conn.setblocking(False)
            if len(self._clients) >= MAX_CLIENTS:
                self.rejected += 1
                conn.close()
                continue
            self._clients.append((conn, bytearray(), now, _peer(conn)))
        keep = []
        for conn, buf, since, peer in self._clients:
            try:
                chunk = conn.recv(MAX_REQUEST_BYTES)
            except (BlockingIOError, InterruptedError):
                chunk = None
            except OSError:
                conn.close()
                continue
            if chunk is not None:
                buf += chunk
            if b"\n" in buf or (chunk == b"" and buf):
                self._answer(conn, bytes(buf).split(b"\n", 1)[0], peer, handle)
            elif chunk == b"" or len(buf) > MAX_REQUEST_BYTES or now - since > CLIENT_TIMEOUT_S:
                self.rejected += 1
                conn.close()
            else:
                keep.append((conn, buf, since, peer))
        self._clients = keep

    def _answer(self, conn: socket.socket, line: bytes, peer: str,
                handle: Callable[[Request | None, str], dict[str, Any]]) -> None:
        request, why = parse_request(line, peer)
        if why:
            self.rejected += 1
        reply = handle(request, why)
        try:
            conn.setblocking(True)
            conn.settimeout(0.05)
            conn.sendall((json.dumps(reply) + "\n").encode())
        except OSError:
            pass
        finally:
            conn.close()
        self.served += 1

    def close(self) -> None:
        for conn, *_ in self._clients:
            conn.close()
        self._clients = []
        self._sock.close()
        try:
            self.path.unlink()
        except OSError:
            pass


def parse_request(line: bytes, peer: str) -> tuple[Request | None, str]:
    """(the request, '') for a valid line; (None, '') for a status query; (None, why) for a bad one."""
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None, "not a JSON line"
    name = obj.get("request") if isinstance(obj, dict) else None
    if name not in REQUESTS:
        return None, f"request must be one of {', '.join(REQUESTS)}"
    if name == "status":
        return None, ""
    return Request(name, Source.CONTROL, peer), ""


def ask(path: Path, request: str, timeout_s: float = 1.0) -> dict[str, Any]:
    """One request to a runtime's control socket and its answer (OSError if none listens)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall((json.dumps({"request": request}) + "\n").encode())
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise OSError(f"the runtime's answer is not JSON: {data[:80]!r}") from exc
