"""``clmr sil --linger S``: the local database and the page server outlive the run by S seconds."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from jetson.cli import main
from tests.support.repo_paths import repo_env

LINGER_S = 2.0


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=2) as r:
        return r.status, r.read()


@pytest.mark.sil
@pytest.mark.timeout(90)
def test_linger_keeps_the_database_and_page_up_then_ends(tmp_path):
    env = repo_env()
    proc = subprocess.Popen(
        [sys.executable, "-m", "jetson.cli", "sil", "--duration", "0.5", "--linger", str(LINGER_S), "--json",
         "--quiet", "--no-plots", "--out", str(tmp_path / "run")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        for line in proc.stderr:
            lines.append(line)
            if "lingering" in line:
                break
        else:
            pytest.fail("no lingering message:\n" + "".join(lines[-30:]))
        t_linger = time.monotonic()
        m = re.search(r"(http://[\d.:]+)/#db=(http://[\d.:]+)&auth=(\S+?)\)", line)
        assert m, line
        web, db, token = m.groups()
        assert f"{LINGER_S:g} s" in line
        # the run is over, yet the page and the database answer, and hold the run's last status
        assert _get(web + "/index.html")[0] == 200
        status, body = _get(f"{db}/robots/clmr-01/status.json?auth={token}")
        last = json.loads(body)
        assert status == 200 and last["updated_ms"] > 0 and last["run"]
        out, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t_linger
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert LINGER_S - 0.5 <= elapsed <= LINGER_S + 10.0
    assert json.loads(out)["armed_cycles"] > 0  # the summary is still the run's
    with pytest.raises((urllib.error.URLError, ConnectionError, OSError)):
        _get(f"{db}/robots/clmr-01/status.json?auth={token}")  # and afterwards it is gone


def test_linger_out_of_range_is_a_config_error(capsys):
    assert main(["sil", "--linger", "-1", "--no-telemetry"]) == 2
    assert "--linger" in capsys.readouterr().err


def test_the_page_server_takes_a_dropped_connection_quietly(capfd):
    import socket
    import struct
    import threading

    from sim.sil import WEB_DIR, page_server

    server = page_server(str(WEB_DIR))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        s = socket.create_connection(server.server_address, timeout=5)
        s.sendall(b"GET /index.html HTTP/1.1\r\nHost: x")          # headers cut off, then a reset
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()
        with socket.create_connection(server.server_address, timeout=5) as ok:   # and it still serves
            ok.sendall(b"GET /index.html HTTP/1.0\r\n\r\n")
            assert ok.recv(64).startswith(b"HTTP/1.0 200")
    finally:
        server.shutdown()
        server.server_close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ConnectionResetError" not in err, err
