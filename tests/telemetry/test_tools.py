"""``clmr telemetry export|runs|tail`` against the local database filled by the real forwarder."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest
from firebase_admin import db as fdb
from telemetry_frames import Pty, close, expected, frames, in_process, wait_for

from jetson.cli import main as clmr
from jetson.telemetry.records import columns, status_line
from protocol.flags import RunMode, StopReason

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]

ROBOT = "clmr-01"


@pytest.fixture
def filled(rtdb, admin_app):
    """1234 samples of one run, sent by the forwarder (host mode, in process) over a pty."""
    pty = Pty()
    fwd = in_process(pty, rtdb.url, rtdb.device_token(ROBOT), capacity=5000, batch_max=200)
    try:
        pty.write(b"".join(frames(i) for i in range(1234)))
        assert wait_for(lambda: fwd.stats()["sent"] == 1234, 20), fwd.stats()
    finally:
        fwd.stop()
        pty.close()
    return rtdb


def test_export_csv_pages_through_a_whole_run(filled, tmp_path, capsys):
    out = tmp_path / "run.csv"
    args = ["telemetry", "export", "--database-url", filled.url, "--out", str(out), "--page", "500"]
    assert clmr(args) == 0
    assert "1234 samples" in capsys.readouterr().err
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1234
    assert list(rows[0]) == columns()
    for i in (0, 499, 500, 1000, 1233):                       # page boundaries included
        row = rows[i]
        got = {k: (v == "1" if k in ("armed", "estop") else float(v)) for k, v in row.items() if v != ""}
        want = {k: (float(v) if not isinstance(v, bool) else v) for k, v in expected(i).items()}
        assert close(got, want), (i, row)


def test_export_jsonl_of_a_named_run_and_the_runs_listing(filled, admin_app, tmp_path, capsys):
    run = next(iter(fdb.reference(f"/robots/{ROBOT}/runs", app=admin_app).get(shallow=True)))
    assert clmr(["telemetry", "runs", "--database-url", filled.url]) == 0
    listing = capsys.readouterr().out
    assert listing.startswith(run) and "samples=1234" in listing
    out = tmp_path / "run.jsonl"
    assert clmr(["telemetry", "export", "--database-url", filled.url, "--run", run, "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert [json.loads(x)["i"] for x in lines] == list(range(1234))


def test_export_errors_are_clear(rtdb, tmp_path, capsys, monkeypatch):
    out = tmp_path / "x.csv"
    assert clmr(["telemetry", "export", "--database-url", rtdb.url, "--out", str(out)]) == 2
    assert "has no runs" in capsys.readouterr().err
    monkeypatch.delenv("GOOGLE_APPLICATION_CREDENTIALS", raising=False)
    monkeypatch.delenv("FIREBASE_DATABASE_EMULATOR_HOST", raising=False)
    url = "https://example-project.firebaseio.com"
    assert clmr(["telemetry", "export", "--database-url", url, "--out", str(out)]) == 2
    assert "no credentials" in capsys.readouterr().err
    assert clmr(["telemetry", "export", "--database-url", url, "--credentials", str(tmp_path / "none.json"),
                 "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert clmr(["telemetry", "runs", "--database-url", "ftp://x"]) == 2
    assert not out.exists()


def test_tail_prints_each_status_update(rtdb, admin_app):
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "telemetry", "tail", "--json",
                             "--count", "3", "--timeout", "20", "--database-url", rtdb.url],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening" in proc.stderr.readline()
        status = fdb.reference(f"/robots/{ROBOT}/status", app=admin_app)
        for i in range(3):
            status.set(dict(expected(i), run="20261213T000000Z", updated_ms=1))
            wait_for(lambda: False, 0.2)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["i"] for r in records] == [0, 1, 2], err
    assert records[2]["run"] == "20261213T000000Z"


def test_a_status_line_names_the_mode_and_the_stop_reason():
    tripped = dict(expected(3), mode=int(RunMode.TRIPPED), reason=int(StopReason.SPEED_LIMIT), armed=False)
    line = status_line(tripped)
    assert "mode=tripped reason=speed_limit" in line and line.endswith("disarmed")
    assert "mode=armed reason=none" in status_line(dict(expected(1), mode=int(RunMode.ARMED), reason=0))
    unknown = max(StopReason) + 1
    assert f"reason={unknown}" in status_line(dict(expected(1), reason=unknown))    # a newer runtime
    old = {k: v for k, v in expected(1).items() if k not in ("mode", "reason")}     # a v1 record
    assert "mode=- reason=-" in status_line(old)
    assert "mode=- " in status_line(dict(expected(1), mode="tripped"))               # not a code


def test_tail_ends_with_a_message_when_the_database_goes_away(tmp_path):
    from sim.rtdb import start

    db = start()
    cmd = [sys.executable, "-m", "jetson.cli", "telemetry", "tail", "--database-url", db.url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening" in proc.stderr.readline()
        db.stop()                                                      # and it does not come back
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 1 and "stream ended" in err
