"""``clmr telemetry export|runs|tail`` against the local database filled by the real forwarder."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import time

import pytest
from firebase_admin import db as fdb
from telemetry_frames import FORWARDER_DIR, Pty, close, expected, frames, in_process

from jetson.cli import main as clmr
from protocol.database import sample_key
from protocol.flags import RunMode, StopReason
from tests.support.waiting import wait_for
from web.telemetry.records import columns, status_line

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]

ROBOT = "clmr-01"


@pytest.fixture
def filled(rtdb, admin_app):
    """1234 samples of one run, sent by the forwarder (host mode, in process) over a pty."""
    pty = Pty()
    fwd = in_process(pty, rtdb.url, rtdb.device_token(ROBOT), capacity=5000, batch_max=200)
    try:
        pty.write(b"".join(frames(i) for i in range(1234)))
        wait_for(lambda: fwd.stats()["sent"] == 1234, 20,
                 lambda: f"1234 samples sent (forwarder: {fwd.stats()})")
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
            time.sleep(0.2)  # paces the status writes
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

    db = start(allow_owner=True)
    cmd = [sys.executable, "-m", "jetson.cli", "telemetry", "tail", "--database-url", db.url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening" in proc.stderr.readline()
        db.stop()                                                      # and it does not come back
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 1 and "stream ended" in err


EVERY = 4            # the runtime sends telemetry every 4th cycle: sample indices 0, 4, 8, ...


def _fill(rtdb, indices, **settings) -> None:
    """The forwarder (host mode, in process) sends the samples with these indices over a pty."""
    pty = Pty()
    fwd = in_process(pty, rtdb.url, rtdb.device_token(ROBOT), capacity=5000, batch_max=200, **settings)
    try:
        pty.write(b"".join(frames(i) for i in indices))
        keep = settings.get("keep_every", 1)
        want = -(-len(indices) // keep)                      # the first of every `keep` samples
        wait_for(lambda: fwd.stats()["sent"] == want, 20,
                 lambda: f"{want} samples sent (forwarder: {fwd.stats()})")
    finally:
        fwd.stop()
        pty.close()


def test_export_counts_missing_samples_against_the_telemetry_period(rtdb, admin_app, tmp_path, capsys):
    indices = [i for i in range(0, 4000, EVERY) if i not in (400, 404, 2000)]       # three lost
    _fill(rtdb, indices)
    out = tmp_path / "run.csv"
    assert clmr(["telemetry", "export", "--database-url", rtdb.url, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"{len(indices)} samples" in err and f"every {EVERY}, 3 missing" in err, err


def test_export_of_a_complete_downsampled_run_reports_nothing_missing(rtdb, admin_app, tmp_path, capsys):
    _fill(rtdb, list(range(0, 2000, EVERY)), keep_every=5)                          # every 5th stored
    run = next(iter(fdb.reference(f"/robots/{ROBOT}/runs", app=admin_app).get(shallow=True)))
    assert fdb.reference(f"/robots/{ROBOT}/runs/{run}/meta/keep_every", app=admin_app).get() == 5
    assert fdb.reference(f"/robots/{ROBOT}/forwarder/thinned", app=admin_app).get() == 400
    assert clmr(["telemetry", "export", "--database-url", rtdb.url, "--out", str(tmp_path / "r.jsonl")]) == 0
    err = capsys.readouterr().err
    assert "100 samples" in err and f"every {EVERY * 5}, 0 missing" in err, err
    assert fdb.reference(f"/robots/{ROBOT}/status/i", app=admin_app).get() == 1996  # the live view: all


def test_missing_samples_and_index_step():
    from web.telemetry.records import index_step, missing_samples

    assert missing_samples([]) == (0, 1) and missing_samples([7]) == (0, 1)
    assert missing_samples([0, 4, 8, 16]) == (1, 4)
    assert missing_samples(list(range(10))) == (0, 1)
    assert index_step([0, 8, 12, 24]) == 4


def test_runs_lists_start_times_as_dates(filled, admin_app, capsys):
    import datetime

    run = next(iter(fdb.reference(f"/robots/{ROBOT}/runs", app=admin_app).get(shallow=True)))
    started = fdb.reference(f"/robots/{ROBOT}/runs/{run}/meta/started_ms", app=admin_app).get()
    assert clmr(["telemetry", "runs", "--database-url", filled.url]) == 0
    line = capsys.readouterr().out.strip()
    when = datetime.datetime.fromtimestamp(started / 1000, datetime.timezone.utc)
    when = when.strftime("%Y-%m-%d %H:%M:%S")
    assert line == f"{run}  started {when} UTC  samples=1234"
    assert str(started) not in line


def _old_run(app, run: str, started_ms: int, n: int) -> None:
    ref = fdb.reference(f"/robots/{ROBOT}/runs/{run}", app=app)
    ref.set({"meta": {"started_ms": started_ms, "robot": ROBOT},
             "samples": {sample_key(i): expected(i) for i in range(n)}})


def test_prune_is_a_counted_dry_run_unless_confirmed(rtdb, admin_app, capsys, monkeypatch):
    import time as _time

    now = int(_time.time() * 1000)
    day = 86_400_000
    _old_run(admin_app, "20261101T080000Z", now - 30 * day, 7)
    _old_run(admin_app, "20261110T080000Z", now - 20 * day, 5)
    _old_run(admin_app, "20261215T080000Z", now - 2 * day, 3)
    runs = fdb.reference(f"/robots/{ROBOT}/runs", app=admin_app)
    args = ["telemetry", "prune", "--database-url", rtdb.url, "--robot", ROBOT, "--older-than", "7d"]
    monkeypatch.setattr("sys.stdin.isatty", lambda: False)            # a script: never deletes by itself
    assert clmr(args) == 0
    out, err = capsys.readouterr()
    assert out.count("samples=") == 2 and "20261101T080000Z" in out and "20261215T080000Z" not in out
    assert "2 runs of clmr-01 (12 samples)" in err and "dry run: nothing deleted" in err
    assert len(runs.get(shallow=True)) == 3
    monkeypatch.setattr("sys.stdin.isatty", lambda: True)             # at a terminal: asks
    monkeypatch.setattr("builtins.input", lambda question: "n")
    assert clmr(args) == 0 and len(runs.get(shallow=True)) == 3
    monkeypatch.setattr("builtins.input", lambda question: "y")
    assert clmr(args) == 0 and set(runs.get(shallow=True)) == {"20261215T080000Z"}
    assert "deleted 2 runs (12 samples)" in capsys.readouterr().err
    _old_run(admin_app, "20261101T080000Z", now - 30 * day, 2)
    monkeypatch.setattr("builtins.input", lambda question: pytest.fail("--yes must not ask"))
    assert clmr([*args, "--yes"]) == 0 and set(runs.get(shallow=True)) == {"20261215T080000Z"}
    assert clmr([*args[:-1], "seven days"]) == 2 and "duration" in capsys.readouterr().err


def test_prune_keeps_the_run_being_written(rtdb, admin_app, capsys):
    import time as _time

    now = int(_time.time() * 1000)
    _old_run(admin_app, "20261101T080000Z", now - 30 * 86_400_000, 4)          # a long run, still going
    fdb.reference(f"/robots/{ROBOT}/status", app=admin_app).set({"i": 3, "run": "20261101T080000Z",
                                                                  "updated_ms": now})
    assert clmr(["telemetry", "prune", "--database-url", rtdb.url, "--older-than", "1d", "--yes"]) == 0
    assert "0 runs" in capsys.readouterr().err
    left = fdb.reference(f"/robots/{ROBOT}/runs", app=admin_app).get(shallow=True)
    assert left == {"20261101T080000Z": True}


def _readme_table() -> tuple[int, list[list[float]]]:
    text = (FORWARDER_DIR / "README.md").read_text(encoding="utf-8")
    section = text.split("## Retention and size", 1)[1].split("\n## ", 1)[0]
    cells = r" \| ([\d.]+)" * 4
    rows = re.findall(r"^\| (\d+)(?: \(all\))?" + cells + r" \|$", section, re.M)
    assert len(rows) >= 3, "esp32/README.md: the retention table is missing"
    per_sample = re.search(r"about (\d+) bytes\s+per sample as the database holds it", section)
    assert per_sample, "esp32/README.md: the stored bytes per sample are missing"
    return int(per_sample.group(1)), [[float(x) for x in row] for row in rows]


def test_the_retention_figures_are_the_stored_ones(filled, capsys):
    """esp32/README.md's table: bytes per sample as the database stores a run, and for each
    keep_every the rates at the runtime's default telemetry rate."""
    import json as _json
    import urllib.request

    from jetson.runtime.configuration.settings import LoopConfig

    rate = LoopConfig().telemetry_hz
    url = f"{filled.url}/robots/{ROBOT}/runs.json?auth={filled.reader_token}"
    runs = _json.loads(urllib.request.urlopen(url, timeout=10).read())
    samples = next(iter(runs.values()))["samples"]
    stored = len(_json.dumps(samples, separators=(",", ":"))) / len(samples)
    per_sample, rows = _readme_table()
    assert per_sample == pytest.approx(stored, rel=0.05)
    for keep, hz, bps, hours, days in rows:
        assert hz == pytest.approx(rate / keep, rel=0.01)
        assert bps == pytest.approx(hz * per_sample, rel=0.01)
        assert hours == pytest.approx(1e9 / bps / 3600, rel=0.02)
        assert days == pytest.approx(hours / 24, rel=0.03)


def test_a_local_database_without_the_admin_path_says_how_to_let_the_tools_in(tmp_path, capsys):
    from sim.rtdb import start

    with start(data=tmp_path / "rtdb.jsonl", robots=[ROBOT], port=0) as db:   # allow_owner off: the default
        assert clmr(["telemetry", "runs", "--database-url", db.url]) == 1
    err = capsys.readouterr().err
    assert "refused" in err and "--allow-owner" in err and "Traceback" not in err
