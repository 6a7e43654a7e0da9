"""The device-side pieces: every ESP32 module compiles on MicroPython, the config validator (on
MicroPython), the device's HTTP/1.1 client against the local database, and the ID-token sign-in."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from telemetry_frames import FORWARDER_DIR

from sim.rtdb import start
from tests.mpy_runner import run_micropython

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]

DEVICE_MODULES = ["main", "hw_device", "http11", "fwd_loop", "forwarder", "backlog", "telemetry_sample",
                  "fwd_config", "auth_password", "clmr_protocol"]


def test_every_device_module_compiles_on_micropython_and_the_config_checks_run_there():
    sources = {name: (FORWARDER_DIR / f"{name}.py").read_text() for name in DEVICE_MODULES}
    example = (FORWARDER_DIR / "config.example.json").read_text()
    script = """
import json, fwd_config
for name, src in json.loads(open('/data/sources.json').read()).items():
    compile(src, name + '.py', 'exec')
print('compiled', len(json.loads(open('/data/sources.json').read())))
cfg = fwd_config.load(open('/data/example.json').read())
print('example', cfg['robot'], cfg['capacity'], cfg['uart']['baud'])
bad = [{'robot': 'a/b'}, {'capacity': 10, 'batch_max': 25}, {'batch_period_ms': 0}, {'nope': 1},
       {'auth': {}}, {'database_url': 'ftp://x'}, {'uart': {'baud': '9600'}}, {'capacity': 1.5}]
for change in bad:
    raw = json.loads(open('/data/example.json').read())
    raw.update(change)
    try:
        fwd_config.check(raw)
        print('ACCEPTED', change)
    except ValueError as exc:
        print('refused:', exc)
"""
    out = run_micropython(script, modules={"fwd_config": FORWARDER_DIR / "fwd_config.py"},
                          files={"/data/sources.json": json.dumps(sources).encode(),
                                 "/data/example.json": example.encode()})
    lines = out.strip().splitlines()
    assert lines[0] == f"compiled {len(DEVICE_MODULES)}"
    assert lines[1] == "example clmr-01 400 500000"
    refusals = lines[2:]
    assert len(refusals) == 8 and all(r.startswith("refused: config: ") for r in refusals), refusals
    assert "robot must not contain" in refusals[0] and "capacity must be larger" in refusals[1]
    assert "batch_period_ms = 0 is out of range" in refusals[2] and "unknown key 'nope'" in refusals[3]


def test_the_device_http_client_keeps_the_connection_and_survives_a_restart(tmp_path):
    import http11

    token_file = tmp_path / "tokens.json"
    token_file.write_text(json.dumps({"dev-token": {"uid": "device-clmr-01"}}))
    db = start(token_file=token_file)
    client = http11.Http()
    url = db.url + "/robots/clmr-01.json?auth=dev-token"
    try:
        assert client.request("PATCH", url, b'{"a": 1}', 5) == (200, b'{"a":1}')
        sock = client._sock
        assert client.request("PATCH", url + "&print=silent", b'{"b": 2}', 5) == (204, b"")
        assert client._sock is sock                                      # kept alive
        other = db.url + "/robots/clmr-02.json?auth=dev-token"
        assert client.request("PATCH", other, b'{"a": 1}', 5)[0] == 401
        port = db.port
        db.stop()
        with pytest.raises(OSError):
            client.request("PATCH", url, b'{"c": 3}', 5)
        db = start(token_file=token_file, port=port)
        assert client.request("GET", db.url + "/robots/clmr-01.json?auth=dev-token", b"", 5)[0] == 200
        assert client.request("PATCH", url, b'{"c": 3}', 5)[0] == 200
    finally:
        client.close()
        db.stop()


class _IdentityStandIn(BaseHTTPRequestHandler):
    """A stand-in for Firebase Authentication's two REST calls (the real one is not reachable offline)."""

    calls: list = []

    def log_message(self, *args):
        pass

    def do_POST(self):  # noqa: N802
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        self.calls.append((self.path.split("?")[0], body))
        good = {"email": "d@x", "password": "pw", "returnSecureToken": True}
        if self.path.startswith("/signin") and body == good:
            reply, status = {"idToken": "id-1", "refreshToken": "r-1", "expiresIn": "3600"}, 200
        elif self.path.startswith("/refresh") and body.get("refresh_token") == "r-1":
            reply, status = {"id_token": "id-2", "refresh_token": "r-2", "expires_in": "3600"}, 200
        else:
            reply, status = {"error": {"message": "INVALID"}}, 400
        data = json.dumps(reply).encode()
        self.send_response(status)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


def test_password_sign_in_reuses_then_refreshes_the_id_token():
    import http11
    from auth_password import PasswordAuth

    class Clock:
        now = 0

        def ticks_ms(self):
            return self.now

        def ticks_diff(self, a, b):
            return a - b

        def ticks_add(self, a, d):
            return a + d

    server = ThreadingHTTPServer(("127.0.0.1", 0), _IdentityStandIn)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}"
    clock = Clock()
    try:
        auth = PasswordAuth(http11.Http(), clock, "KEY", "d@x", "pw", 5, sign_in_url=base + "/signin?key=",
                            refresh_url=base + "/refresh?key=")
        assert auth.token() == "id-1" and auth.token() == "id-1"            # signed in once, reused
        assert len(_IdentityStandIn.calls) == 1
        clock.now = 3_400_000                                               # 5 min before expiry
        assert auth.token() == "id-2"                                       # refreshed
        refresh = {"grant_type": "refresh_token", "refresh_token": "r-1"}
        assert _IdentityStandIn.calls[-1] == ("/refresh", refresh)
        wrong = PasswordAuth(http11.Http(), clock, "KEY", "d@x", "bad", 5, sign_in_url=base + "/signin?key=")
        assert wrong.token() is None                                        # refused: no token, no crash
    finally:
        server.shutdown()
        server.server_close()


def _tls_server(tmp_path):
    """A loopback HTTPS server (certificate for 127.0.0.1 signed by a CA made here) answering 204."""
    import datetime
    import ipaddress
    import ssl

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    def name(text):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, text)])

    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("test CA")).issuer_name(name("test CA"))
          .public_key(ca_key.public_key()).serial_number(1).not_valid_before(now)
          .not_valid_after(now + datetime.timedelta(days=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    cert = (x509.CertificateBuilder().subject_name(name("127.0.0.1")).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(2).not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    (tmp_path / "ca.der").write_bytes(ca.public_bytes(serialization.Encoding.DER))
    (tmp_path / "server.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM) + key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args):
            pass

        def do_PATCH(self):  # noqa: N802
            self.rfile.read(int(self.headers["Content-Length"]))
            self.send_response(204)
            self.end_headers()

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(tmp_path / "server.pem")
    server.socket = ctx.wrap_socket(server.socket, server_side=True)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"https://127.0.0.1:{server.server_address[1]}/robots/clmr-01.json"


def test_tls_with_a_configured_ca_verifies_the_server(tmp_path):
    import http11
    import hw_host

    server, url = _tls_server(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    _tls_server(other)[0].shutdown()                                   # a second, unrelated CA
    try:
        for client_class in (http11.Http, hw_host.Http):
            client = client_class(str(tmp_path / "ca.der"))
            assert client.request("PATCH", url, b"{}", 5)[0] == 204        # verified against our CA
            client.close()
            wrong = client_class(str(other / "ca.der"))
            with pytest.raises(OSError):
                wrong.request("PATCH", url, b"{}", 5)                       # not our CA: refused
            default = client_class()
            with pytest.raises(OSError):
                default.request("PATCH", url, b"{}", 5)                     # system CAs do not know it
    finally:
        server.shutdown()
        server.server_close()
