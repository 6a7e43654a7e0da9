"""``run.mcap`` encoded and written by a process of its own: the loop's thread only hands records over.

:class:`LogProcess` is the runtime's MCAP sink. In the loop's thread, :meth:`LogProcess.append`
takes the cycle's snapshot as :class:`~jetson.runtime.logs.mcap_log.McapLog` does (its
``CycleSnapshots``: the record, the supervisor's new events, the link counters) and pickles it;
:meth:`LogProcess.drain` writes what is queued into a pipe, never blocking (a full pipe leaves the
rest for the next cycle). The writer process (``python -m jetson.runtime.logs.log_process``, started
when the log opens) reads the pipe and runs an :class:`~jetson.runtime.logs.mcap_log.McapLog` on it:
the JSON encoding, the ``mcap`` Writer, the LZ4 chunks, the writes, an ``fsync`` every second. The
file is the one the loop's own McapLog would write (same channels, schemas, messages, times).

Why a process, not a thread: a thread shares the interpreter lock with the loop, which holds it
for its cycle, its warm-up and its spin (at 1 kHz on the 2-core test machine, 850-900 us of each
1000); a writer thread confined to the rest (about 100 us) fell behind from the start
(``bench/run_logs.py``). The process runs on the CPUs the loop is not pinned to, at SCHED_OTHER.

What is queued in the loop is bounded (``max_backlog`` records: 30 s of cycles in a run); past it
records are dropped, counted, said once as the drops start and again at the end. The writer
ignores SIGINT and SIGTERM (a Ctrl-C at the terminal and a service stop reach the whole process
group): :meth:`LogProcess.close` sends the rest and an end mark, with SIGINT and SIGTERM held off
in the loop's process, and waits for the writer to close the file (the rest, the index, the
summary). Should the loop's process die (SIGKILL), the writer reads the end of the pipe and closes
the file with every record it received, indexed.
"""

from __future__ import annotations

import fcntl
import json
import os
import pickle
import select
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from jetson.runtime.logs.mcap_log import CycleSnapshots, McapLog, backlog_full, run_log_settings, signals_held

PIPE_BYTES = 1 << 20  # the pipe's capacity asked for (Linux; about 1700 records)
WRITE_BYTES = 256 * 1024  # at most this much written to the pipe per drain
SYNC_EVERY_S = 1.0  # the writer fsyncs the file this often
END = "end"
READY = b"ready"
READY_TIMEOUT_S = 30.0  # the writer's start (its imports) waited for at most this long
OPEN = 2**62
_F_SETPIPE_SZ = 1031
_REPO = Path(__file__).resolve().parents[3]  # the folder holding the jetson package


def _env() -> dict[str, str]:
    """The writer's environment: this process's, with the jetson package found where it is here."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH", "")) if p)
    return env


class LogProcess:
    """The ``run.mcap`` sink whose writing is a process's (see the module); the arguments are
    :class:`~jetson.runtime.logs.mcap_log.McapLog`'s."""

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None,
                 path_xy: Sequence[tuple[float, float]] | None = None, events: list | None = None,
                 counters: Callable[[], Sequence[int]] | None = None, counters_every: int = 10,
                 max_backlog: int = 30_000, report: Callable[[str], None] | None = None,
                 urdf: str | None = None):
        self.path = Path(path)
        self.name = self.path.name
        self.report = report
        self._snap = CycleSnapshots(events, counters, counters_every)
        self._max_backlog = max(1, int(max_backlog))
        self._pending: deque[bytes] = deque()  # pickled snapshots not yet in the pipe (the first: its rest)
        self.rows = 0  # cycles accepted
        self.full = 0  # cycles dropped, the backlog full
        self.error = ""  # the writer could not be reached
        self.unsent = 0  # cycles never sent to it, for that
        self.writer: dict[str, Any] = {}  # the writer's last word: its problem, records, us per record
        spec = {"path": str(self.path), "metadata": dict(metadata or {}), "path_xy": list(path_xy or []),
                "urdf": urdf, "events": events is not None, "counters": counters is not None}
        self._proc, self._fd = _start(spec)
        self.started = self._ready()  # '' once the writer has the file open, else why not

    def _ready(self) -> str:
        """Wait for the writer's first line (the file open), before the loop starts: its records
        then never wait for its imports. '' if it came, else what happened (the log stops)."""
        out = self._proc.stdout
        came = out is not None and bool(select.select([out], [], [], READY_TIMEOUT_S)[0])
        if came and out is not None and out.readline().strip() == READY:
            return ""
        if self._proc.poll() is None:  # still importing after READY_TIMEOUT_S: it will not be waited for
            self._proc.kill()
        self._lost(OSError(0, f"it did not start (exit code {self._proc.wait()})"))
        return self.error

    @property
    def pid(self) -> int:
        """The writer process's id."""
        return self._proc.pid

    @property
    def spool(self) -> None:
        """No file of this process's (the writer fsyncs its own)."""
        return None

    @property
    def backlog(self) -> int:
        """Records queued here, not yet in the pipe."""
        return len(self._pending)

    @property
    def dropped(self) -> int:
        return self.full

    def append(self, rec: Sequence[Any], stamp_ns: int) -> None:
        """One cycle's snapshot, pickled and queued (no I/O)."""
        if self.error:
            self.unsent += 1
            return
        if len(self._pending) >= self._max_backlog:
            self._drop()
            return
        self._pending.append(pickle.dumps(self._snap.take(rec, stamp_ns), pickle.HIGHEST_PROTOCOL))
        self.rows += 1

    def _drop(self) -> None:
        self.full += 1
        if self.full == 1 and self.report is not None:
            self.report(backlog_full(self.name, len(self._pending)))

    def drain(self, until_ns: int = OPEN, now: Any = None) -> int:
        """What is queued into the pipe, as far as it takes it now (never blocks); records sent."""
        if not self._pending or self.error:
            return 0
        batch, size = [], 0
        for item in self._pending:
            batch.append(item)
            size += len(item)
            if size >= WRITE_BYTES:
                break
        try:
            sent = os.write(self._fd, b"".join(batch))
        except BlockingIOError:
            return 0
        except OSError as exc:
            self._lost(exc)
            return 0
        return self._sent(sent)

    def _sent(self, sent: int) -> int:
        """Drop from the queue what ``sent`` bytes took; the records sent whole."""
        whole = 0
        pending = self._pending
        while pending and sent >= len(pending[0]):
            sent -= len(pending.popleft())
            whole += 1
        if sent:
            pending[0] = pending[0][sent:]
        return whole

    def _lost(self, exc: BaseException) -> None:
        """The writer is gone (it crashed): this log stops here, said once."""
        if self.error:
            return
        self.error = f"the writer process ended ({exc.strerror if isinstance(exc, OSError) else exc})"
        self.unsent += len(self._pending)
        self._pending.clear()
        if self.report is not None:
            self.report(f"runtime: {self.name}: {self.error}: this log stops here (control goes on)")

    def close(self) -> str:
        """The rest and the end mark sent, then the writer waited for (it closes the file), with
        Ctrl-C and SIGTERM held off. Returns the problem to report ('' if none)."""
        with signals_held():
            self._finish_sending()
            out, _ = self._proc.communicate()
        return self._problem(out)

    def _finish_sending(self) -> None:
        os.set_blocking(self._fd, True)
        try:
            if not self.error:
                self._pending.append(pickle.dumps((END, self.full), pickle.HIGHEST_PROTOCOL))
                for item in self._pending:
                    _write_all(self._fd, item)
        except OSError as exc:
            self._lost(exc)
        finally:
            self._pending.clear()
            os.close(self._fd)

    def _problem(self, out: bytes) -> str:
        """The writer's last line (its McapLog's problem, kept with its figures in :attr:`writer`),
        or why there is none."""
        lines = out.decode(errors="replace").strip().splitlines()
        try:
            self.writer = json.loads(lines[-1])
            problem = str(self.writer["problem"])
        except (IndexError, ValueError, KeyError, TypeError):
            problem = f"{self.name}: the writer process ended without closing the file " \
                      f"(exit code {self._proc.returncode})"
        if self.error:
            problem = f"{self.name}: {self.error}: {self.unsent} cycles not logged"
        return problem


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _start(spec: Mapping[str, Any]) -> tuple[subprocess.Popen, int]:
    """The writer process, reading the pipe whose write end (non-blocking) is returned; the spec first."""
    r, w = os.pipe()
    try:
        fcntl.fcntl(w, _F_SETPIPE_SZ, PIPE_BYTES)
    except OSError:  # not Linux, or above /proc/sys/fs/pipe-max-size: the default 64 KiB
        pass
    try:
        proc = subprocess.Popen([sys.executable, "-m", "jetson.runtime.logs.log_process", str(r)],
                                pass_fds=(r,), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, env=_env())
    finally:
        os.close(r)
    _write_all(w, pickle.dumps(dict(spec), pickle.HIGHEST_PROTOCOL))
    os.set_blocking(w, False)
    return proc, w


# -- the writer process ----------------------------------------------------------------------------


def _own_scheduling() -> None:
    """SCHED_OTHER, on the CPUs the loop is not pinned to (if any): the loop's class and pinning
    are inherited through fork. Best effort."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        others = set(range(os.cpu_count() or 1)) - os.sched_getaffinity(0)
        if others:
            os.sched_setaffinity(0, others)
    except (AttributeError, OSError):
        pass


def _items(fh: IO[bytes]) -> Iterator[Any]:
    """The snapshots as they arrive, to the end mark (its drop count) or the end of the pipe (a
    record cut there: the loop's process died in the middle of a write)."""
    while True:
        try:
            yield pickle.load(fh)
        except (EOFError, pickle.UnpicklingError, ValueError, TypeError):
            return


def _sink(spec: Mapping[str, Any]) -> McapLog:
    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)
    return McapLog(spec["path"], metadata=spec["metadata"], path_xy=spec["path_xy"] or None,
                   events=[] if spec["events"] else None, counters=(lambda: ()) if spec["counters"] else None,
                   max_backlog=2**62, report=say, urdf=spec["urdf"])


def _sync(sink: McapLog) -> None:
    """The file to the disk (a power loss keeps what was fsync'd); a failure is the next write's."""
    if sink.spool is not None and not sink.broken:
        try:
            os.fsync(sink.spool.fileno())
        except OSError:
            pass


def write(fh: IO[bytes]) -> dict[str, Any]:
    """The writer's work: the spec, then every snapshot into an McapLog, written as it comes; at
    the end its problem ('' if none), the records and what writing one took (us, p50 and p99)."""
    sink = _sink(pickle.load(fh))
    print(READY.decode(), flush=True)
    next_sync = time.monotonic() + SYNC_EVERY_S
    costs: list[int] = []
    for item in _items(fh):
        if item[0] == END:
            sink.full += int(item[1])
            break
        sink.accept(item)
        t0 = time.perf_counter_ns()
        sink.drain(OPEN)
        costs.append(time.perf_counter_ns() - t0)
        if time.monotonic() >= next_sync:
            next_sync = time.monotonic() + SYNC_EVERY_S
            _sync(sink)
    costs.sort()
    pick = (lambda q: costs[min(len(costs) - 1, int(q * len(costs)))] * 1e-3) if costs else (lambda q: 0.0)
    return {"problem": sink.close(), "records": len(costs), "us_p50": pick(0.5), "us_p99": pick(0.99)}


def main(argv: Sequence[str]) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    _own_scheduling()
    with os.fdopen(int(argv[0]), "rb") as fh:
        result = write(fh)
    try:
        print(json.dumps(result), flush=True)
    except OSError:  # the loop's process is gone: the file is closed all the same
        pass
    return 0


def run_log(path: str | Path, runtime: Any, duration_s: float) -> LogProcess:
    """:func:`~jetson.runtime.logs.mcap_log.run_log`'s ``run.mcap``, written by a writer process."""
    return LogProcess(path, **run_log_settings(runtime, duration_s))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
