"""A small HTTP/1.1 client over ``socket`` (+ ``ssl`` for https) with one kept-alive connection.

The ESP32 uses it instead of ``urequests``, which opens a new TLS connection per request (about
a second on the ESP32): keeping the connection saves the handshake on every batch. It uses only
what MicroPython's and CPython's ``socket``/``ssl`` share, so it is tested on CPython against
the local database. Any transport failure closes the connection and raises OSError.
"""

import socket

try:
    import ssl
except ImportError:      # a firmware without TLS can still reach a local http:// database
    ssl = None


def split_url(url):
    """``https://host:port/path?q`` -> (scheme, host, port, "/path?q")."""
    scheme, _, rest = url.partition("://")
    hostport, slash, path = rest.partition("/")
    host, _, port = hostport.partition(":")
    default = 443 if scheme == "https" else 80
    return scheme, host, int(port) if port else default, slash + path if slash else "/"


UNVERIFIED = ("refusing to send credentials over an unverified TLS connection: set tls.ca_file "
              "(the shipped firebase_roots.pem) or, knowingly, \"insecure\": true in tls")


def read_cadata(path):
    """A CA file's contents for ``load_verify_locations(cadata=)``: text for PEM (one or more
    certificates), bytes for a single DER certificate."""
    with open(path, "rb") as fh:
        data = fh.read()
    return data.decode() if data.lstrip().startswith(b"-----BEGIN") else data


def tls_context(cadata, insecure=False):
    """A client TLS context: verifying against ``cadata`` (PEM text or DER bytes); with no CA,
    CPython's default (system CAs) or, only when ``insecure``, one that verifies nothing. None
    when this ``ssl`` cannot make one (old MicroPython) or MicroPython has no CA and no consent."""
    if ssl is None or not hasattr(ssl, "SSLContext"):
        return None
    if cadata is None and not insecure:
        return ssl.create_default_context() if hasattr(ssl, "create_default_context") else None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if cadata is None:
        if hasattr(ctx, "check_hostname"):
            ctx.check_hostname = False
        ctx.verify_mode = ssl.CERT_NONE
        return ctx
    ctx.verify_mode = ssl.CERT_REQUIRED
    ctx.load_verify_locations(cadata=cadata)
    return ctx


class Http:
    """``Http(ca_file, insecure)``: with a CA file (PEM bundle or DER), the server's certificate is
    verified against it; without one CPython uses the system's CAs, and MicroPython (which knows no
    CAs) refuses https unless ``insecure`` says so in so many words."""

    def __init__(self, ca_file="", insecure=False):
        self._context = None
        self._insecure = bool(insecure) and not ca_file
        if ca_file:
            self._context = tls_context(read_cadata(ca_file))
            if self._context is None:
                raise OSError("this firmware's ssl module cannot verify certificates")
        elif ssl is not None:
            self._context = tls_context(None, self._insecure)
        self._sock = None
        self._file = None
        self._where = None
        self._send = None
        self.connections = 0  # connections opened so far (a kept-alive one serves many requests)

    def close(self):
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock = self._file = self._where = self._send = None

    def _connect(self, scheme, host, port, timeout_s):
        addr = socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM)[0][-1]
        sock = socket.socket()
        sock.settimeout(timeout_s)
        try:
            sock.connect(addr)
            if scheme == "https":
                if ssl is None:
                    raise OSError("this firmware has no ssl module")
                if self._context is not None:
                    sock = self._context.wrap_socket(sock, server_hostname=host)
                elif self._insecure:                   # an old MicroPython, no CA, insecure: true
                    sock = ssl.wrap_socket(sock, server_hostname=host)
                else:
                    raise OSError(UNVERIFIED)
        except Exception:
            sock.close()
            raise
        self._sock = sock
        self.connections += 1
        self._file = sock.makefile("rb") if hasattr(sock, "makefile") else sock
        self._send = sock.sendall if hasattr(sock, "sendall") else sock.write   # MicroPython TLS: write
        self._where = (scheme, host, port)

    def request(self, method, url, body, timeout_s, content_type="application/json"):
        """``(status, body bytes)``; a stale kept-alive connection is retried once on a new one."""
        scheme, host, port, path = split_url(url)
        for attempt in (0, 1):
            fresh = self._sock is None or self._where != (scheme, host, port)
            if fresh:
                self.close()
                self._connect(scheme, host, port, timeout_s)
            try:
                return self._exchange(method, host, path, body, content_type)
            except (OSError, ValueError, IndexError) as exc:
                self.close()
                if fresh or attempt == 1:
                    raise OSError("HTTP %s failed: %r" % (method, exc)) from exc
        raise OSError("unreachable")

    def _exchange(self, method, host, path, body, content_type):
        body = body or b""
        head = "%s %s HTTP/1.1\r\nHost: %s\r\nContent-Type: %s\r\nContent-Length: %d\r\n" \
               "Connection: keep-alive\r\n\r\n" % (method, path, host, content_type, len(body))
        self._send(head.encode() + body)
        status_line = self._file.readline()
        if not status_line:
            raise OSError("connection closed")
        status = int(status_line.split(None, 2)[1])
        length, chunked, close = None, False, False
        while True:
            line = self._file.readline()
            if not line or line in (b"\r\n", b"\n"):
                break
            name, _, value = line.decode().partition(":")
            name, value = name.strip().lower(), value.strip().lower()
            if name == "content-length":
                length = int(value)
            elif name == "transfer-encoding" and "chunked" in value:
                chunked = True
            elif name == "connection" and value == "close":
                close = True
        if chunked:
            data = b""
            while True:
                size = int(self._file.readline().split(b";")[0].strip(), 16)
                if size == 0:
                    self._file.readline()
                    break
                data += self._read(size)
                self._file.readline()
        elif length is not None:
            data = self._read(length)
        elif status in (204, 304):
            data = b""
        else:
            data = self._file.read()
            close = True
        if close:
            self.close()
        return status, data

    def _read(self, n):
        out = b""
        while len(out) < n:
            part = self._file.read(n - len(out))
            if not part:
                raise OSError("connection closed mid-body")
            out += part
        return out
