"""``clmr rtdb`` as a user runs it: a separate process, tokens handed over by file, clean stop on SIGTERM."""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]


def _spawn(*args):
    return subprocess.Popen([sys.executable, "-m", "jetson.cli", "rtdb", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_cli_serves_persists_and_stops_on_sigterm(tmp_path):
    data, tokens = tmp_path / "db.jsonl", tmp_path / "tokens.json"
    proc = _spawn("--port", "0", "--data", str(data), "--tokens-out", str(tokens), "--quiet")
    try:
        line = proc.stdout.readline()
        url = re.search(r"on (http://127\.0\.0\.1:\d+)", line).group(1)
        names = json.loads(tokens.read_text())
        assert (tokens.stat().st_mode & 0o777) == 0o600
        req = urllib.request.Request(f"{url}/robots/clmr-01/status.json?auth={names['device:clmr-01']}",
                                     data=b'{"x": 1}', method="PUT")
        assert urllib.request.urlopen(req, timeout=5).status == 200
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(urllib.request.Request(f"{url}/robots/clmr-01/status.json",
                                                          data=b"2", method="PUT"), timeout=5)
        assert err.value.code == 401
    finally:
        proc.send_signal(signal.SIGTERM)
        out, errs = proc.communicate(timeout=10)
    assert proc.returncode == 0, errs
    assert names["device:clmr-01"] not in out + errs + line      # --quiet: no token in the output
    first = json.loads(data.read_text().splitlines()[0])
    assert first["data"] == {"robots": {"clmr-01": {"status": {"x": 1}}}}


@pytest.mark.parametrize("args,message", [
    (["--rules", "missing-rules.json"], "no such rules file"),
    (["--port", "70000"], "rtdb.port = 70000 is out of range"),
])
def test_cli_bad_options_fail_with_a_clear_message(args, message):
    t0 = time.monotonic()
    proc = _spawn(*args)
    out, errs = proc.communicate(timeout=20)
    assert proc.returncode == 2 and message in errs, errs
    assert time.monotonic() - t0 < 20


def test_cli_on_a_taken_port_names_it_and_suggests_a_free_one():
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        proc = _spawn("--port", str(port))
        out, errs = proc.communicate(timeout=20)
    assert proc.returncode == 2, errs
    assert errs.count("\n") == 1 and "Traceback" not in errs, errs            # one line
    assert f"port {port} on 127.0.0.1" in errs and "in use" in errs and "--port 0" in errs, errs
    assert "token" not in out, out                                            # nothing started


def test_cli_tokens_out_replaces_an_existing_files_mode(tmp_path):
    tokens = tmp_path / "tokens.json"
    tokens.write_text("old content, longer than nothing " * 100)
    tokens.chmod(0o644)
    proc = _spawn("--port", "0", "--tokens-out", str(tokens), "--quiet")
    try:
        proc.stdout.readline()
        assert (tokens.stat().st_mode & 0o777) == 0o600
        assert set(json.loads(tokens.read_text())) == {"reader", "device:clmr-01"}   # truncated, rewritten
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)


def test_cli_tokens_out_never_writes_through_a_symbolic_link(tmp_path):
    target, link = tmp_path / "elsewhere.txt", tmp_path / "tokens.json"
    target.write_text("not yours")
    target.chmod(0o644)
    link.symlink_to(target)
    proc = _spawn("--port", "0", "--tokens-out", str(link), "--quiet")
    out, errs = proc.communicate(timeout=20)
    assert proc.returncode == 2, errs
    assert errs.count("\n") == 1 and "Traceback" not in errs, errs                  # one line
    assert str(link) in errs and "symbolic link" in errs, errs
    assert target.read_text() == "not yours" and (target.stat().st_mode & 0o777) == 0o644


@pytest.mark.parametrize("flag,content", [
    ("--accounts", [{"email": "a@robots.test", "uid": "viewer", "password_hash": "pbkdf2_sha256$1$00$00"}]),
    ("--tokens", {"fixed-token": {"uid": "reader"}}),
])
@pytest.mark.parametrize("mode,words", [(0o644, "readable by group and others"), (0o620, "writable by group"),
                                        (0o606, "readable and writable by others")])
def test_cli_a_secrets_file_others_may_read_or_write_is_refused(tmp_path, flag, content, mode, words):
    path = tmp_path / "secrets.json"
    path.write_text(json.dumps(content))
    path.chmod(mode)
    proc = _spawn("--port", "0", flag, str(path), "--quiet")
    out, errs = proc.communicate(timeout=20)
    assert proc.returncode == 2, errs
    assert errs.count("\n") == 1 and "Traceback" not in errs, errs                  # one line
    assert f"{flag} {path} is {words}" in errs and f"chmod 600 {path}" in errs, errs
    assert "Realtime Database on" not in out
    path.chmod(0o600)                                                               # the fix works
    proc = _spawn("--port", "0", flag, str(path), "--quiet")
    try:
        assert "Realtime Database on" in proc.stdout.readline()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
    assert proc.returncode == 0
