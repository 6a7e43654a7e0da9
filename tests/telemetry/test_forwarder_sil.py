"""End to end: real frames on a real pty -> the forwarder in host mode -> the local database,
checked through firebase-admin: complete and in order, an outage of 5 s loses nothing, an
overflow is counted exactly, bad bytes and a vanished port do no harm."""

from __future__ import annotations

import json
import queue
import secrets
import threading
import time

import firebase_admin
import pytest
from firebase_admin import db as fdb
from telemetry_frames import Pty, close, expected, frames, in_process

from protocol.database import sample_key
from sim.rtdb import start
from sim.rtdb.forwarder_process import start_forwarder
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(90)]

ROBOT = "clmr-01"


def robot_ref(app, path=""):
    return fdb.reference(f"/robots/{ROBOT}/{path}".rstrip("/"), app=app)


def only_run(app) -> str:
    runs = robot_ref(app, "runs").get(shallow=True) or {}
    assert len(runs) == 1, runs
    return next(iter(runs))


def samples_of(app, run) -> dict:
    return robot_ref(app, f"runs/{run}/samples").order_by_key().get() or {}


def sent_count(app):
    return (robot_ref(app, "forwarder").get() or {}).get("sent", 0)


def fixed_token(tmp_path):
    """A device token that survives database restarts: (token, token file for ``start``)."""
    token = secrets.token_urlsafe(24)
    token_file = tmp_path / "tokens.json"
    token_file.write_text(json.dumps({token: {"uid": f"device-{ROBOT}"}}))
    return token, token_file


def test_a_run_arrives_complete_and_in_order(rtdb, admin_app):
    pty = Pty()
    fwd = start_forwarder(pty.path, rtdb.url, rtdb.device_token(ROBOT), robot=ROBOT)
    order: queue.Queue = queue.Queue()
    reg = robot_ref(admin_app, "status/i").listen(lambda e: order.put(e.data))
    try:
        n = 250
        pty.play(0, n, rate_hz=100.0)
        wait_for(lambda: sent_count(admin_app) == n, 10,
                 lambda: f"{n} samples in the database "
                         f"(forwarder: {robot_ref(admin_app, 'forwarder').get()})")
    finally:
        counters = fwd.stop()
        reg.close()
        pty.close()
    run = only_run(admin_app)
    got = samples_of(admin_app, run)
    assert list(got) == [sample_key(i) for i in range(n)]                     # complete, key order
    bad = [i for i in range(n) if not close(got[sample_key(i)], expected(i))]
    assert not bad, (bad[:3], got[sample_key(bad[0])], expected(bad[0]))
    meta = robot_ref(admin_app, f"runs/{run}/meta").get()
    assert meta["robot"] == ROBOT and abs(meta["started_ms"] - time.time() * 1000) < 60_000
    status = robot_ref(admin_app, "status").get()
    assert status["i"] == n - 1 and status["run"] == run and close(
        {k: v for k, v in status.items() if k not in ("updated_ms", "run")}, expected(n - 1))
    forwarder = robot_ref(admin_app, "forwarder").get()
    assert (forwarder["sent"], forwarder["dropped"], forwarder["backlog"]) == (n, 0, 0)
    assert counters["accepted"] == n and counters["decoder"]["crc_errors"] == 0
    seen = []
    while not order.empty():
        seen.append(order.get())
    seen = [i for i in seen if i is not None]
    assert seen and seen == sorted(seen) and seen[-1] == n - 1          # live status only moves forward
    assert counters["requests"] < n / 3                                  # batched, not one PATCH per sample


def test_a_five_second_outage_loses_nothing(tmp_path):
    token, token_file = fixed_token(tmp_path)
    data = tmp_path / "db.jsonl"
    db = start(data=data, token_file=token_file, allow_owner=True)
    port = db.port
    pty = Pty()
    fwd = start_forwarder(pty.path, db.url, token, robot=ROBOT, backoff_max_ms=500)
    n, rate = 700, 100.0
    writer = threading.Thread(target=pty.play, args=(0, n, rate))
    writer.start()
    try:
        time.sleep(1.0)  # the stream runs before the outage
        db.stop()                                     # the database goes away for 5 s ...
        time.sleep(5.0)  # the outage itself
        db = start(data=data, token_file=token_file, port=port, allow_owner=True)       # ... and comes back
        writer.join()
        app = firebase_admin.initialize_app(options={"databaseURL": db.database_url()}, name="outage")
        try:
            wait_for(lambda: sent_count(app) == n, 15,
                     lambda: f"{n} samples in the database (forwarder: {robot_ref(app, 'forwarder').get()})")
            got = samples_of(app, only_run(app))
            assert list(got) == [sample_key(i) for i in range(n)]
            assert all(close(got[sample_key(i)], expected(i)) for i in range(n))
            forwarder = robot_ref(app, "forwarder").get()
            assert forwarder["dropped"] == 0 and forwarder["failures"] >= 3
        finally:
            firebase_admin.delete_app(app)
    finally:
        fwd.stop()
        db.stop()
        pty.close()


def test_a_backlog_overflow_is_counted_exactly(tmp_path):
    token, token_file = fixed_token(tmp_path)
    data = tmp_path / "db.jsonl"
    db = start(data=data, token_file=token_file, allow_owner=True)
    port = db.port
    pty = Pty()
    capacity = 60
    fwd = in_process(pty, db.url, token, capacity=capacity, batch_max=10, backoff_min_ms=50,
                     backoff_max_ms=200)
    try:
        pty.play(0, 20, rate_hz=200.0)
        wait_for(lambda: fwd.stats()["sent"] == 20, 10, "the forwarder to send 20 samples")
        db.stop()
        outage = 200
        for i in range(20, 20 + outage):
            pty.write(frames(i))
            time.sleep(0.001)  # paces the stream
        wait_for(lambda: fwd.stats()["accepted"] == 20 + outage, 10,
                 lambda: f"{20 + outage} samples accepted (forwarder: {fwd.stats()})")
        during = fwd.stats()
        assert during["dropped"] == outage - capacity and during["backlog"] == capacity
        db = start(data=data, token_file=token_file, port=port, allow_owner=True)
        wait_for(lambda: fwd.stats()["backlog"] == 0, 10,
                 lambda: f"an empty backlog (forwarder: {fwd.stats()})")
        app = firebase_admin.initialize_app(options={"databaseURL": db.database_url()}, name="overflow")
        try:
            wait_for(lambda: sent_count(app) == 20 + capacity, 5, f"{20 + capacity} samples in the database")
            forwarder = robot_ref(app, "forwarder").get()
            got = samples_of(app, only_run(app))
        finally:
            firebase_admin.delete_app(app)
        assert forwarder["dropped"] == outage - capacity == fwd.stats()["dropped"]
        assert len(got) + forwarder["dropped"] == 20 + outage               # every sample accounted for
        indices = [v["i"] for v in got.values()]
        assert indices[:20] == list(range(20))                               # before the outage: all
        assert indices[-(capacity - 10):] == list(range(20 + outage - (capacity - 10), 20 + outage))
    finally:
        fwd.stop(drain_ms=0)
        db.stop()
        pty.close()


def test_garbage_on_the_line_and_a_vanished_port_do_no_harm(rtdb, admin_app, tmp_path):
    pty = Pty()
    link = tmp_path / "ttyESP32"                       # a stable path, as udev or the SIL device give
    link.symlink_to(pty.path)
    fwd = in_process(pty, rtdb.url, rtdb.device_token(ROBOT), port=str(link))
    try:
        corrupted = bytearray(frames(3))
        corrupted[10] ^= 0x55                                                # a CRC error in sample 3
        pty.write(frames(0) + b"\x00\xff\xfe garbage \x00" + frames(1) + frames(2) + bytes(corrupted)
                  + b"\x01" * 200 + b"\x00" + frames(4))
        wait_for(lambda: sent_count(admin_app) == 5, 5,
                 lambda: f"5 samples in the database (forwarder: {fwd.stats()})")
        stats = fwd.stats()
        assert stats["decoder"]["crc_errors"] >= 1                            # the flipped bit
        assert stats["decoder"]["crc_errors"] + stats["decoder"]["framing_errors"] >= 3   # and the junk
        assert stats["partial"] == 1                                          # sample 3 lost one half
        got = samples_of(admin_app, only_run(admin_app))
        assert [v["i"] for v in got.values()] == [0, 1, 2, 3, 4]
        assert "x" not in got["0000000003"] and close(got["0000000004"], expected(4))
        pty.close()                                                           # the port vanishes
        wait_for(lambda: fwd.stats()["serial_errors"] > 0, 5, "a serial error counted")
        gone_ms = time.time() * 1000
        wait_for(lambda: robot_ref(admin_app, "forwarder/updated_ms").get() > gone_ms, 5,
                 "a forwarder heartbeat after the port vanished")
        assert fwd.loop.running                                               # still alive, still reporting
        pty = Pty()                                                           # the port comes back
        link.unlink()
        link.symlink_to(pty.path)
        wait_for(lambda: fwd.stats()["serial_opens"] == 2, 5, "the forwarder to reopen the port")
        pty.write(frames(5) + frames(6))
        wait_for(lambda: sent_count(admin_app) == 7, 5,
                 lambda: f"7 samples in the database (forwarder: {fwd.stats()})")
        assert [v["i"] for v in samples_of(admin_app, only_run(admin_app)).values()] == list(range(7))
    finally:
        fwd.stop()
        pty.close()


def test_a_new_run_starts_when_the_sample_index_goes_back(rtdb, admin_app):
    pty = Pty()
    fwd = in_process(pty, rtdb.url, rtdb.device_token(ROBOT))
    try:
        pty.play(0, 30, rate_hz=500.0)
        pty.play(0, 10, rate_hz=500.0)                                        # the runtime restarted
        wait_for(lambda: sent_count(admin_app) == 40, 5, "40 samples in the database")
    finally:
        fwd.stop()
        pty.close()
    runs = sorted(robot_ref(admin_app, "runs").get(shallow=True))
    assert len(runs) == 2 and runs[0] < runs[1]
    assert len(samples_of(admin_app, runs[0])) == 30 and len(samples_of(admin_app, runs[1])) == 10
    assert robot_ref(admin_app, "status/run").get() == runs[1]


def test_a_wrong_token_is_refused_and_nothing_is_written(rtdb, admin_app):
    pty = Pty()
    fwd = in_process(pty, rtdb.url, "forged", backoff_min_ms=50, backoff_max_ms=100)
    try:
        pty.play(0, 20, rate_hz=500.0)
        wait_for(lambda: fwd.stats()["failures"] >= 2, 5, "two failed uploads counted")
        stats = fwd.stats()
        assert stats["sent"] == 0 and stats["backlog"] == 20                  # kept, not lost
    finally:
        fwd.stop(drain_ms=0)
        pty.close()
    assert robot_ref(admin_app).get() is None
    assert rtdb.stats["rejected_tokens"] >= 2


def test_the_sil_device_relays_telemetry_to_the_forwarder_as_the_mega_does(rtdb, admin_app):
    """Frames written to the SIL device's USB pty come out of its Serial1 pty; the forwarder (its own
    process) reads that pty: every frame the device relayed arrives, in order, with its values.
    (The device, like the Mega, drops a frame that does not fit its 255-byte Serial1 ring (uart.h) and
    counts it: two samples written back to back by a late writer can do that on a loaded machine.)"""
    import serial

    from sim.device import start_device

    dev = start_device(process=False, name="ttyCLMRtel")
    fwd = start_forwarder(dev.telemetry_port, rtdb.url, rtdb.device_token(ROBOT), robot=ROBOT)
    n = 75

    def accounted():
        decoded = ((robot_ref(admin_app, "forwarder").get() or {}).get("decoder") or {}).get("frames", 0)
        return decoded + dev.snapshot()["relay_dropped"] == 2 * n

    try:
        with serial.Serial(dev.port, 1_000_000, timeout=0.1) as port:
            t0 = time.monotonic()
            for i in range(n):                      # 25 Hz, the runtime's telemetry rate
                delay = t0 + i / 25.0 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # paces the stream
                port.write(frames(i))
        wait_for(accounted, 10, lambda: "every frame decoded or dropped "
                 f"(forwarder: {robot_ref(admin_app, 'forwarder').get()}, device: {dev.snapshot()})")
        relay_dropped = dev.snapshot()["relay_dropped"]
    finally:
        counters = fwd.stop()
        dev.stop()
    got = samples_of(admin_app, only_run(admin_app))
    indices = [v["i"] for v in got.values()]
    assert indices == sorted(indices) and len(indices) >= n - relay_dropped
    complete = [i for i in indices if len(got[sample_key(i)]) == len(expected(i))]
    assert len(complete) >= n - relay_dropped
    assert all(close(got[sample_key(i)], expected(i)) for i in complete)
    if relay_dropped == 0:                          # the usual case: every sample, complete
        assert indices == list(range(n)) and complete == indices
    assert counters["dropped"] == 0 and counters["decoder"]["crc_errors"] == 0
    assert counters["sent"] == len(indices)


def test_a_bad_forwarder_setting_fails_at_start_with_the_reason(rtdb):
    pty = Pty()
    try:
        with pytest.raises(RuntimeError, match="capacity must be larger than batch_max"):
            start_forwarder(pty.path, rtdb.url, rtdb.device_token(ROBOT), capacity=5, batch_max=10)
    finally:
        pty.close()


def test_the_forwarder_process_stops_when_its_parent_dies(rtdb):
    """A parent killed hard (SIGKILL, a CI timeout) leaves no forwarder behind."""
    import os
    import signal
    import subprocess
    import sys

    pty = Pty()
    script = ("import sys, time\n"
              "from sim.rtdb.forwarder_process import start_forwarder\n"
              "fwd = start_forwarder(sys.argv[1], sys.argv[2], sys.argv[3])\n"
              "print(fwd.proc.pid, flush=True)\n"
              "time.sleep(60)\n")  # the parent lives until the test kills it
    parent = subprocess.Popen([sys.executable, "-c", script, pty.path, rtdb.url, rtdb.device_token(ROBOT)],
                              stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
        parent.wait()

        def gone():
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                return True
            with open(f"/proc/{child}/stat") as fh:       # a zombie waiting for init counts as gone
                return fh.read().split(")")[-1].split()[0] == "Z"

        wait_for(gone, 10, f"forwarder {child} to end with its parent")
    finally:
        parent.kill()
        pty.close()
