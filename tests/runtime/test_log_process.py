"""The MCAP log's writer process (no sim/): the file it writes is the in-process log's, every record
accepted is in it after the close, a stalled writer never blocks the producer, drops are counted
and said, a writer that dies is reported not raised, a killed runtime still leaves an indexed
file, SIGTERM to the whole process group during the close is held, the writer leaves SCHED_FIFO."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from mcap_reading import read_mcap
from test_mcap_log import record

from jetson.runtime.control_loop.supervisor import Event
from jetson.runtime.logs.log_process import LogProcess
from jetson.runtime.logs.log_schemas import LINK_COUNTERS
from jetson.runtime.logs.mcap_log import McapLog, indexed_problem
from tests.support.lateness import bare_lateness_s, slack_s
from tests.support.repo_paths import repo_env
from tests.support.waiting import wait_for

PERIOD_NS = 1_000_000  # 1 kHz


def stamp(i: int) -> int:
    return 10**9 + i * PERIOD_NS


def states(path) -> list[float]:
    """The ``t`` of every /state message, in order."""
    return [v["t"] for v in read_mcap(path).values("/state")]


def unstamped(value):
    """A message's value without its ``timestamp`` fields (each log took its own clock offset)."""
    if isinstance(value, dict):
        return {k: unstamped(v) for k, v in value.items() if k != "timestamp"}
    if isinstance(value, list):
        return [unstamped(v) for v in value]
    return value


def feed(log, n: int, events: list | None = None) -> None:
    for i in range(n):
        if events is not None and i == 7:
            events.append(Event(0.007, "armed", "armed"))
        log.append(record(i), stamp(i))
        log.drain(2**62)


def test_the_writer_process_writes_the_in_process_logs_file(tmp_path):
    """Same channels, schemas, metadata, messages (but for the clock offset each took at its start,
    in the Foxglove stamps) and the same times relative to the first."""
    logs = {}
    for name, kind in (("here", McapLog), ("there", LogProcess)):
        events = [Event(0.0, "starting", "arm_request")]
        log = kind(tmp_path / f"{name}.mcap", metadata={"controller": "x"}, path_xy=[(0.0, 0.0), (1.0, 0.5)],
                   events=events, counters=lambda: tuple(range(len(LINK_COUNTERS))), counters_every=10,
                   urdf="<robot/>")
        feed(log, 60, events)
        assert log.close() == ""
        logs[name] = read_mcap(tmp_path / f"{name}.mcap")
    here, there = logs["here"], logs["there"]
    assert here.counts == there.counts and here.schemas == there.schemas and here.metadata == there.metadata
    for topic, messages in here.messages.items():
        mine = there.messages[topic]
        assert [m.log_time - here.messages[topic][0].log_time for m in messages] == \
               [m.log_time - mine[0].log_time for m in mine], topic
        assert [unstamped(m.value) for m in messages] == [unstamped(m.value) for m in mine], topic
    assert [m.value["message"] for m in there.messages["/events"]] == ["mode=armed reason=armed"]


def test_every_record_accepted_is_in_the_file_after_the_close(tmp_path):
    """No drain ever (nothing sent while the run lasted): the close sends and writes all of it."""
    log = LogProcess(tmp_path / "run.mcap")
    assert log.started == ""
    for i in range(1500):
        log.append(record(i), stamp(i))
    assert log.backlog == 1500
    assert log.close() == ""
    assert indexed_problem(tmp_path / "run.mcap") == ""
    assert states(tmp_path / "run.mcap") == [record(i).t for i in range(1500)]
    assert log.writer["records"] == 1500


def test_a_stalled_writer_never_blocks_the_producer(tmp_path):
    """The writer stopped (SIGSTOP: a disk that hangs): the pipe fills, the loop's appends and
    drains stay in the microseconds (the worst within 50 ms and this run's bare timer lateness), the
    backlog grows; resumed, the close writes everything."""
    log = LogProcess(tmp_path / "run.mcap")
    os.kill(log.pid, signal.SIGSTOP)
    try:
        worst = 0.0
        for i in range(6000):  # more than the pipe holds
            t0 = time.perf_counter()
            log.append(record(i), stamp(i))
            log.drain(2**62)
            worst = max(worst, time.perf_counter() - t0)
        late = bare_lateness_s()  # this run's bare timer lateness: how long the machine keeps a thread off
        assert worst < slack_s(0.05, wakeups=1, lateness_s=late), \
            f"the producer waited {worst * 1e3:.1f} ms (bare timer lateness {late * 1e3:.1f} ms)"
        assert log.backlog > 100  # the pipe was full: the rest waits in the loop's process
    finally:
        os.kill(log.pid, signal.SIGCONT)
    assert log.close() == ""
    assert states(tmp_path / "run.mcap") == [record(i).t for i in range(6000)]


def test_a_full_backlog_drops_records_counts_them_and_says_so(tmp_path):
    said = []
    log = LogProcess(tmp_path / "run.mcap", max_backlog=4, report=said.append)
    for i in range(10):
        log.append(record(i), stamp(i))
    assert log.backlog == 4 and log.dropped == 6
    assert said == ["runtime: run.mcap: 4 records wait to be written: later ones are dropped (counted) while "
                    "the backlog is full (control goes on)"]  # once, as the drops start
    assert log.close() == "run.mcap: 6 records dropped"
    assert len(states(tmp_path / "run.mcap")) == 4


def test_a_writer_that_dies_is_reported_never_raised(tmp_path):
    said = []
    log = LogProcess(tmp_path / "run.mcap", report=said.append)
    feed(log, 5)
    os.kill(log.pid, signal.SIGKILL)
    os.waitid(os.P_PID, log.pid, os.WEXITED | os.WNOWAIT)  # gone, every thread (left for the close to reap)
    for i in range(5, 20):  # the loop goes on
        log.append(record(i), stamp(i))
        log.drain(2**62)
    problem = log.close()
    assert problem.startswith("run.mcap: the writer process ended (")
    assert problem.endswith("cycles not logged")
    assert len(said) == 1 and "this log stops here" in said[0]


KILLED_SCRIPT = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from test_mcap_log import record
from jetson.runtime.logs.log_process import LogProcess

log = LogProcess({path!r})
for i in range({n}):
    log.append(record(i), 10**9 + i * 1_000_000)
    log.drain(2**62)
print(log.pid, log.backlog, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_runtime_leaves_an_indexed_file(tmp_path):
    """SIGKILL of the loop's process: the writer reads the end of its pipe and closes the file,
    with every record that reached the pipe whole."""
    n = 3000
    path = tmp_path / "run.mcap"
    script = KILLED_SCRIPT.format(tests=os.path.dirname(__file__), path=str(path), n=n)
    r = subprocess.run([sys.executable, "-c", script], env=repo_env(), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == -signal.SIGKILL, r.stderr
    writer, queued = (int(x) for x in r.stdout.split())  # queued: not yet in the pipe, lost with the process
    wait_for(lambda: _ended(writer), 30.0, "the writer to close the file")
    assert indexed_problem(path) == ""
    got = states(path)
    assert got == [record(i).t for i in range(len(got))] and len(got) >= n - queued - 1  # (one cut in two)


def _ended(pid: int) -> bool:
    """Process ``pid`` has exited (gone, or a zombie its new parent has not reaped)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


SIGTERM_SCRIPT = """
import os, signal, sys, threading
sys.path.insert(0, {tests!r})
from test_mcap_log import record
from jetson.runtime.logs.log_process import LogProcess

def terminate(signum, frame):  # clmr run's: a service stop ends the run like Ctrl-C
    raise KeyboardInterrupt
signal.signal(signal.SIGTERM, terminate)
log = LogProcess({path!r})
for i in range({n}):
    log.append(record(i), 10**9 + i * 1_000_000)
# systemd's stop: SIGTERM to every process of the group, the writer's included, during the close
threading.Timer(0.05, os.killpg, (os.getpgid(0), signal.SIGTERM)).start()
try:
    print(repr(log.close()), flush=True)
except KeyboardInterrupt:
    print("interrupted after the close", flush=True)
"""


def test_sigterm_to_the_group_during_the_close_waits_for_the_whole_file(tmp_path):
    n = 8000  # about a second or more of the writer's work
    path = tmp_path / "run.mcap"
    script = SIGTERM_SCRIPT.format(tests=os.path.dirname(__file__), path=str(path), n=n)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", script], env=repo_env(), capture_output=True, text=True,
                       timeout=120, start_new_session=True)
    assert r.stdout.strip() == "interrupted after the close", r.stderr
    assert time.monotonic() - t0 > 0.3  # (the close outlasted the signal's 50 ms)
    assert indexed_problem(path) == ""
    assert len(states(path)) == n


def test_the_writer_leaves_the_loops_scheduling(tmp_path):
    """Started from a SCHED_FIFO loop pinned to a CPU, the writer is SCHED_OTHER on the others."""
    from jetson.realtime import realtime

    got: dict = {}
    cpus = sorted(os.sched_getaffinity(0))

    def loop() -> None:
        with realtime(10, cpus[0] if len(cpus) > 1 else -1) as problems:
            if problems:
                got["skip"] = problems
                return
            log = LogProcess(tmp_path / "run.mcap")
            pid = log.pid
            got["policy"] = os.sched_getscheduler(pid)
            got["cpus"] = os.sched_getaffinity(pid)
            got["problem"] = log.close()
    t = threading.Thread(target=loop)
    t.start()
    t.join(60)
    if "skip" in got:
        pytest.skip(f"no SCHED_FIFO here: {got['skip']}")
    others = set(cpus[1:]) if len(cpus) > 1 else set(cpus)
    assert got == {"policy": os.SCHED_OTHER, "cpus": others, "problem": ""}


def test_a_writer_that_cannot_start_is_reported_and_the_loop_goes_on(tmp_path):
    said = []
    log = LogProcess(tmp_path / "nowhere" / "run.mcap", report=said.append)  # no such folder
    assert log.started.startswith("the writer process ended (it did not start")
    feed(log, 3)
    assert log.close() == f"run.mcap: {log.started}: 3 cycles not logged"
    assert len(said) == 1 and "this log stops here" in said[0]
