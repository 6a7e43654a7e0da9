"""The MCAP log's writer thread (no sim/): every record accepted reaches the file across a close,
the writer works only in the windows the loop opens, a slow disk never blocks the producer, drops
are counted and said, a writer fault is reported not raised, SIGTERM during the close is held."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest
from mcap_reading import read_mcap
from test_mcap_log import record

from jetson.runtime.logs import cyclelog
from jetson.runtime.logs.log_thread import LogThread
from jetson.runtime.logs.mcap_log import McapLog, indexed_problem
from tests.support.repo_paths import repo_env
from tests.support.waiting import wait_for

PERIOD_NS = 1_000_000  # 1 kHz


def stamp(i: int) -> int:
    return 10**18 + i * PERIOD_NS


def states(path) -> list[float]:
    """The ``t`` of every /state message, in order."""
    return [v["t"] for v in read_mcap(path).values("/state")]


def test_every_record_accepted_is_in_the_file_after_the_close(tmp_path):
    """No window ever opened (the loop never drained): the close writes all of it, indexed."""
    log = LogThread(McapLog(tmp_path / "run.mcap"))
    for i in range(1500):
        log.append(record(i), stamp(i))
    assert log.backlog == 1500
    assert log.close() == "" and not log.alive
    assert indexed_problem(tmp_path / "run.mcap") == ""
    assert states(tmp_path / "run.mcap") == [record(i).t for i in range(1500)]


def test_the_writer_works_only_in_the_windows_the_loop_opens(tmp_path):
    log = LogThread(McapLog(tmp_path / "run.mcap"))
    for i in range(20):
        log.append(record(i), stamp(i))
    time.sleep(0.05)
    assert log.backlog == 20  # no window yet
    log.drain(time.monotonic_ns() - 1)  # a window already over: nothing fits in it
    time.sleep(0.05)
    assert log.backlog == 20
    t0 = time.perf_counter()
    assert log.drain(time.monotonic_ns() + 10**10) == 0  # returns at once: the work is the writer's
    assert time.perf_counter() - t0 < 0.01
    wait_for(lambda: log.backlog == 0, 10.0, lambda: f"the writer to drain the window ({log.backlog} left)")
    assert log.close() == ""
    assert len(states(tmp_path / "run.mcap")) == 20


def test_a_slow_disk_never_blocks_the_producer(tmp_path, monkeypatch):
    """Every write takes 50 ms (an SD card stalling): the loop's appends and drains stay in the
    microseconds while the writer falls behind; the close then writes everything accepted."""
    sink = McapLog(tmp_path / "run.mcap")
    sink.flush_every_ns = 0  # a flush at every drain: every window meets the slow disk
    real_write = os.write
    writes = []

    def slow(fd, data):
        writes.append(len(data))
        time.sleep(0.05)
        return real_write(fd, data)
    monkeypatch.setattr(cyclelog.os, "write", slow)
    log = LogThread(sink)
    worst, most = 0.0, 0
    for i in range(300):
        t0 = time.perf_counter()
        log.append(record(i), stamp(i))
        log.drain(time.monotonic_ns() + 10**9)
        worst = max(worst, time.perf_counter() - t0)
        most = max(most, log.backlog)
        time.sleep(0.001)
    assert worst < 0.02, f"the producer waited {worst * 1e3:.1f} ms"
    assert most > 10 and len(writes) >= 2  # the writer did fall behind, on the slow writes
    assert log.close() == ""
    monkeypatch.undo()
    assert states(tmp_path / "run.mcap") == [record(i).t for i in range(300)]


def test_a_full_backlog_drops_records_counts_them_and_says_so(tmp_path):
    said = []
    log = LogThread(McapLog(tmp_path / "run.mcap", max_backlog=4, report=said.append))
    for i in range(10):
        log.append(record(i), stamp(i))
    assert log.backlog == 4 and log.dropped == 6
    assert said == ["runtime: run.mcap: 4 records wait to be written: later ones are dropped (counted) while "
                    "the backlog is full (control goes on)"]  # once, as the drops start
    assert log.close() == "run.mcap: 6 records dropped"
    assert len(states(tmp_path / "run.mcap")) == 4


def test_a_fault_of_the_writer_is_reported_never_raised(tmp_path, monkeypatch):
    said = []
    sink = McapLog(tmp_path / "run.mcap", report=said.append)

    def broken(*args, **kwargs):
        raise RuntimeError("writer bug")
    monkeypatch.setattr(sink, "drain", broken)
    log = LogThread(sink)
    log.append(record(0), stamp(0))
    log.drain(time.monotonic_ns() + 10**9)
    wait_for(lambda: sink.broken, 10.0, "the fault to stop the log")
    log.append(record(1), stamp(1))  # the loop goes on: never raised into it
    problem = log.close()
    assert "writer bug" in problem and problem.startswith("run.mcap: ")
    assert len(said) == 1 and "this log stops here" in said[0]


def test_the_writer_runs_one_fifo_step_below_the_loop(tmp_path):
    """The loop's SCHED_FIFO is inherited: the writer takes the step below (the loop preempts it,
    nothing else on the loop's CPU comes between them); SCHED_OTHER again for the close."""
    from jetson.realtime import realtime

    got: dict = {}

    def loop() -> None:
        with realtime(10) as problems:
            if problems:
                got["skip"] = problems
                return
            log = LogThread(McapLog(tmp_path / "run.mcap"))
            log.append(record(0), stamp(0))
            wait_for(lambda: log._thread.native_id is not None, 5.0, "the writer's start")
            tid = log._thread.native_id
            wait_for(lambda: os.sched_getparam(tid).sched_priority == 9, 5.0, "the writer's priority")
            got["policy"] = os.sched_getscheduler(tid)
            got["problem"] = log.close()
    t = threading.Thread(target=loop)
    t.start()
    t.join(30)
    if "skip" in got:
        pytest.skip(f"no SCHED_FIFO here: {got['skip']}")
    assert got == {"policy": os.SCHED_FIFO, "problem": ""}


SIGTERM_SCRIPT = """
import os, signal, sys, threading, time
sys.path.insert(0, {tests!r})
from test_mcap_log import record
from jetson.runtime.logs.log_thread import LogThread
from jetson.runtime.logs.mcap_log import McapLog

def terminate(signum, frame):  # clmr run's: a service stop ends the run like Ctrl-C
    raise KeyboardInterrupt
signal.signal(signal.SIGTERM, terminate)
log = LogThread(McapLog({path!r}))
for i in range({n}):
    log.append(record(i), 10**18 + i * 1_000_000)
threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM)).start()  # during the close
try:
    print(repr(log.close()), flush=True)
except KeyboardInterrupt:
    print("interrupted after the close", flush=True)
"""


def test_sigterm_during_the_close_waits_for_the_whole_file(tmp_path):
    """A service stop (SIGTERM, raised as KeyboardInterrupt by clmr run) arriving while the
    writer still has seconds of records: delivered once the file is closed and indexed."""
    n = 8000  # about a second or more of the writer's work
    path = tmp_path / "run.mcap"
    script = SIGTERM_SCRIPT.format(tests=os.path.dirname(__file__), path=str(path), n=n)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", script], env=repo_env(), capture_output=True, text=True,
                       timeout=120)
    took = time.monotonic() - t0
    assert r.stdout.strip() == "interrupted after the close", r.stderr
    assert took > 0.3  # (the close outlasted the signal's 50 ms)
    assert indexed_problem(path) == ""
    assert len(states(path)) == n
