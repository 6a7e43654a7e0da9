"""Host-mode adapters (CPython): pyserial for the UART, http.client for HTTP, the system clocks.

The SIL stack runs the forwarder with these: the device's relay pty stands in for the UART,
a keep-alive HTTP(S) connection for the ESP32's TLS socket.
"""

import http.client
import os
import sys
import threading
import time
from urllib.parse import urlsplit

import serial

import http11


class Clock:
    def ticks_ms(self):
        return int(time.monotonic() * 1000)

    def ticks_diff(self, a, b):
        return a - b

    def ticks_add(self, a, delta):
        return a + delta

    def wall_ms(self):
        return int(time.time() * 1000)

    def utc(self, wall_ms):
        return time.gmtime(wall_ms // 1000)

    def sleep_ms(self, ms):
        time.sleep(ms / 1000.0)


class Uart:
    """A serial port by path; a vanished port is reopened (with a pause), never a crash."""

    def __init__(self, port, baud, log):
        self.port, self.baud, self.log = port, baud, log
        self._serial = None
        self._retry_at = 0.0
        self.errors = 0
        self.opens = 0
        self.opened = threading.Event()

    def read(self):
        """Bytes waiting (up to 50 ms for the first), b"" when none or while the port is gone."""
        if self._serial is None:
            if time.monotonic() < self._retry_at:
                time.sleep(0.05)
                return b""
            try:
                self._serial = serial.Serial(self.port, self.baud, timeout=0.05)
                self.opens += 1
                self.opened.set()
            except (serial.SerialException, OSError) as exc:
                self._gone(exc)
                return b""
        try:
            data = self._serial.read(max(1, self._serial.in_waiting))
            return data
        except (serial.SerialException, OSError, TypeError) as exc:
            self._gone(exc)
            return b""

    def _gone(self, exc):
        self.errors += 1
        if self.errors == 1 or self.errors % 100 == 0:
            self.log("warning", "serial port %s unavailable (%s); retrying" % (self.port, exc))
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:  # noqa: BLE001 (closing a dead port)
                pass
        self._serial = None
        self._retry_at = time.monotonic() + 0.5

    def close(self):
        if self._serial is not None:
            self._serial.close()
            self._serial = None


class Http:
    """One keep-alive connection per host; any transport failure becomes OSError. With a CA file
    (PEM bundle or DER; a relative path is looked up next to this file, as on the device's flash)
    the server is verified against it, else against the system's CAs; ``insecure`` (and no CA
    file) verifies nothing."""

    def __init__(self, ca_file="", insecure=False):
        self._conn = None
        self._where = None
        if ca_file and not os.path.isabs(ca_file) and not os.path.exists(ca_file):
            ca_file = os.path.join(os.path.dirname(os.path.abspath(__file__)), ca_file)
        self._context = http11.tls_context(http11.read_cadata(ca_file) if ca_file else None,
                                           bool(insecure) and not ca_file)

    def request(self, method, url, body, timeout_s, content_type="application/json"):
        """``(status, body bytes)``; raises OSError when the server cannot be reached."""
        parts = urlsplit(url)
        where = (parts.scheme, parts.netloc)
        path = parts.path + ("?" + parts.query if parts.query else "")
        for attempt in (0, 1):                 # a kept-alive connection may have been closed
            if self._conn is None or self._where != where:
                self.close()
                if parts.scheme == "https":
                    conn = http.client.HTTPSConnection(parts.netloc, timeout=timeout_s, context=self._context)
                else:
                    conn = http.client.HTTPConnection(parts.netloc, timeout=timeout_s)
                self._conn, self._where = conn, where
            try:
                self._conn.request(method, path, body=body,
                                   headers={"Content-Type": content_type, "Connection": "keep-alive"})
                resp = self._conn.getresponse()
                data = resp.read()
                if resp.getheader("Connection", "").lower() == "close":
                    self.close()
                return resp.status, data
            except (OSError, http.client.HTTPException) as exc:
                self.close()
                if attempt == 1 or not isinstance(exc, (http.client.RemoteDisconnected, BrokenPipeError,
                                                        ConnectionResetError)):
                    raise OSError(str(exc) or type(exc).__name__) from exc
        raise OSError("unreachable")

    def close(self):
        if self._conn is not None:
            self._conn.close()
            self._conn = None


class Link:
    """The host is always on the network (an outage shows up as a failed request)."""

    def up(self):
        return True


def log(level, text):
    """A log line on stderr; never raises (a reader that went away must not stop the forwarder)."""
    try:
        sys.stderr.write("forwarder %s: %s\n" % (level, text))
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def lock():
    return threading.Lock()


def start_thread(fn):
    t = threading.Thread(target=fn, name="forwarder-uart", daemon=True)
    t.start()
    return t
