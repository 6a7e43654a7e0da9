"""The device-side pieces: every ESP32 module compiles on MicroPython, the config validator (on
MicroPython), the device's HTTP/1.1 client against the local database, and the ID-token sign-in."""

from __future__ import annotations

import json
import secrets
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from telemetry_frames import FORWARDER_DIR

from sim.rtdb import start
from tests.mpy_runner import run_micropython

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]

ROOTS = FORWARDER_DIR / "firebase_roots.pem"
DEVICE_MODULES = ["main", "hw_device", "http11", "fwd_loop", "forwarder", "backlog", "telemetry_sample",
                  "fwd_config", "auth_password", "clmr_protocol", "db_layout"]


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
       {'auth': {}}, {'database_url': 'ftp://x'}, {'uart': {'baud': '9600'}}, {'capacity': 1.5},
       {'tls': {'ca_file': ''}}, {'database_url': 'http://192.168.1.5:9000'}, {'keep_every': 0},
       {'tls': {'ca_file': '', 'insecure': True}}, {'database_url': 'http://192.168.1.5:9000',
                                                    'tls': {'ca_file': '', 'insecure': True}}]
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
    import fwd_config

    assert lines[1] == f"example {fwd_config.STRINGS['robot']} {fwd_config.NUMBERS['capacity'][0]} 500000"
    refusals, consented = lines[2:-2], lines[-2:]
    assert len(refusals) == 11 and all(r.startswith("refused: config: ") for r in refusals), refusals
    assert consented == ["ACCEPTED {'tls': {'ca_file': '', 'insecure': True}}",
                         "ACCEPTED {'database_url': 'http://192.168.1.5:9000', 'tls': {'ca_file': '', "
                         "'insecure': True}}"], consented              # "insecure" in so many words
    assert "tls.ca_file is empty" in refusals[8] and "credentials would cross the network" in refusals[9]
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
        assert client.request("PATCH", url + "&print=silent", b'{"b": 2}', 5) == (204, b"")
        assert client.connections == 1                                   # kept alive
        other = db.url + "/robots/clmr-02.json?auth=dev-token"
        assert client.request("PATCH", other, b'{"a": 1}', 5)[0] == 401
        port = db.port
        db.stop()
        with pytest.raises(OSError):
            client.request("PATCH", url, b'{"c": 3}', 5)
        db = start(token_file=token_file, port=port)
        assert client.request("GET", db.url + "/robots/clmr-01.json?auth=dev-token", b"", 5)[0] == 200
        assert client.request("PATCH", url, b'{"c": 3}', 5)[0] == 200
        assert client.connections == 2                                   # one new after the restart
    finally:
        client.close()
        db.stop()


@pytest.fixture
def accounts_db():
    """The local database with the device accounts of two robots (passwords made here, at run time)."""
    from sim.rtdb import Account, RtdbConfig

    passwords = {robot: secrets.token_urlsafe(12) for robot in ("clmr-01", "clmr-02")}
    accounts = [Account.with_password(f"{robot}@devices.example.org", f"device-{robot}", pw, iterations=1000)
                for robot, pw in passwords.items()]
    with start(config=RtdbConfig(api_key="KEY", port=0), robots=[], accounts=accounts,
               allow_owner=True) as db:
        yield db, passwords


def test_password_sign_in_reuses_then_refreshes_the_id_token(accounts_db):
    import http11
    from auth_password import PasswordAuth, endpoints
    from forwarder_scenario import Clock  # the scripted clock: the test moves the ID token's age

    db, passwords = accounts_db
    clock = Clock()
    sign_in, refresh = endpoints(db.url, db.url)                # the local database serves both
    auth = PasswordAuth(http11.Http(), clock, "KEY", "clmr-01@devices.example.org", passwords["clmr-01"], 5,
                        sign_in_url=sign_in, refresh_url=refresh)
    first = auth.token()
    assert first and auth.token() == first                                 # signed in once, reused
    assert db.signin.stats["sign_ins"] == 1 and db.signin.stats["refreshes"] == 0
    clock.now = 3_400_000                                                  # 5 min before expiry
    second = auth.token()
    assert second and db.signin.stats["refreshes"] == 1 and db.signin.stats["sign_ins"] == 1  # refreshed
    wrong = PasswordAuth(http11.Http(), clock, "KEY", "clmr-01@devices.example.org", "not-it", 5,
                         sign_in_url=sign_in, refresh_url=refresh)
    assert wrong.token() is None                                           # refused: no token, no crash
    assert db.signin.stats["refused_sign_ins"] == 1


def _forwarder(db, robot, email, password):
    import fwd_config
    import hw_host
    from fwd_loop import build

    cfg = fwd_config.check({"database_url": db.url, "robot": robot, "capacity": 50, "batch_max": 5,
                            "auth": {"api_key": "KEY", "email": email, "password": password,
                                     "auth_url": db.url, "token_url": db.url}})
    return build(cfg, hw_host)


def test_a_device_account_writes_its_own_robot_only(accounts_db):
    """database.rules.json on the local database: device-clmr-01, signed in with its password, writes
    /robots/clmr-01 and is refused /robots/clmr-02 (nothing lands there)."""
    import firebase_admin
    from firebase_admin import db as fdb
    from telemetry_frames import frames

    db, passwords = accounts_db
    own = _forwarder(db, "clmr-01", "clmr-01@devices.example.org", passwords["clmr-01"])
    other = _forwarder(db, "clmr-02", "clmr-01@devices.example.org", passwords["clmr-01"])
    for fwd in (own, other):
        fwd.ingest(b"".join(frames(i) for i in range(5)))
        fwd.pump()
    assert own.sent == 5 and own.failures == 0
    assert other.sent == 0 and other.failures == 1 and len(other.backlog) == 5      # 401: kept, retried
    app = firebase_admin.initialize_app(options={"databaseURL": db.database_url()}, name="rules-check")
    try:
        robots = fdb.reference("/robots", app=app).get(shallow=True) or {}
    finally:
        firebase_admin.delete_app(app)
    assert set(robots) == {"clmr-01"}
    assert db.stats["denied"] >= 1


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
    (tmp_path / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    (tmp_path / "server.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM) + key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args):
            pass

        def do_PATCH(self):  # noqa: N802
            self.rfile.read(int(self.headers["Content-Length"]))
            server.requests.append(self.path)
            self.send_response(204)
            self.end_headers()

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    server.requests = []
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
            for ca in ("ca.der", "ca.pem"):                                # one DER certificate, a PEM file
                client = client_class(str(tmp_path / ca))
                assert client.request("PATCH", url, b"{}", 5)[0] == 204    # verified against our CA
                client.close()
            wrong = client_class(str(other / "ca.der"))
            with pytest.raises(OSError):
                wrong.request("PATCH", url, b"{}", 5)                       # not our CA: refused
            shipped = client_class(str(ROOTS))
            with pytest.raises(OSError):
                shipped.request("PATCH", url, b"{}", 5)                     # not a Google Trust Services one
            default = client_class()
            with pytest.raises(OSError):
                default.request("PATCH", url, b"{}", 5)                     # system CAs do not know it
            insecure = client_class("", insecure=True)                     # consent in so many words
            assert insecure.request("PATCH", url, b"{}", 5)[0] == 204
            insecure.close()
        assert len(server.requests) == 2 * 2 + 2                           # only verified or consented ones
    finally:
        server.shutdown()
        server.server_close()


def test_the_default_config_verifies_and_never_sends_credentials_unverified(tmp_path, monkeypatch):
    """With no tls key the forwarder verifies against the shipped roots: a server they do not vouch
    for never sees the request (nor its token). A firmware that knows no CAs (MicroPython without
    a CA file) refuses https unless ``insecure`` is set."""
    import types

    import fwd_config
    import http11
    import hw_host
    from fwd_loop import build
    from telemetry_frames import frames

    server, url = _tls_server(tmp_path)
    base = url.split("/robots/")[0]
    try:
        cfg = fwd_config.check({"database_url": base, "auth": {"token": "device-secret"}})
        assert cfg["tls"] == {"ca_file": "firebase_roots.pem", "insecure": False}
        fwd = build(cfg, hw_host)
        fwd.ingest(b"".join(frames(i) for i in range(cfg["batch_max"])))     # a full batch: due at once
        fwd.pump()
        assert fwd.sent == 0 and fwd.failures == 1 and server.requests == []
        no_cas = types.SimpleNamespace(wrap_socket=lambda sock, server_hostname=None: sock)  # old firmware
        monkeypatch.setattr(http11, "ssl", no_cas)
        with pytest.raises(OSError, match="refusing to send credentials over an unverified TLS"):
            http11.Http().request("PATCH", url, b"{}", 5)
        assert server.requests == []
    finally:
        server.shutdown()
        server.server_close()


def test_the_shipped_roots_are_the_firebase_chain_roots_and_valid():
    """esp32/firebase_roots.pem: GTS Root R1-R4 and the GlobalSign root GTS R1 is cross-signed from,
    self-signed CAs, valid today and for at least another 90 days (refresh: see esp32/README.md)."""
    import datetime

    from cryptography import x509
    from cryptography.x509.oid import NameOID

    certs = x509.load_pem_x509_certificates(ROOTS.read_bytes())
    names = sorted(c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value for c in certs)
    assert names == ["GTS Root R1", "GTS Root R2", "GTS Root R3", "GTS Root R4", "GlobalSign Root CA"]
    soon = datetime.datetime.now(datetime.timezone.utc) + datetime.timedelta(days=90)
    for cert in certs:
        assert cert.subject == cert.issuer
        assert cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert cert.not_valid_after_utc > soon, (cert.subject, cert.not_valid_after_utc)
