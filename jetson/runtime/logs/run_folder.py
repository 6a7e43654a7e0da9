"""A run folder while its run lasts, and after a run that did not end: checkpoints, check, repair.

While a run lasts (:class:`RunFolder`, set up by the runner):

- the folder is locked (``flock`` on the directory, released by the kernel when the process dies,
  even by SIGKILL): a check or a repair never touches a folder whose run is alive;
- ``summary.json`` is written at the start with ``"finished": false`` (the mark of a run that has
  not ended) and rewritten every :data:`CHECKPOINT_EVERY_S` (a checkpoint: the summary so far,
  its percentiles binned, :class:`~jetson.runtime.logs.run_summary.StatsDigest`), atomically: a temporary
  file in the folder, ``fsync``, rename. The checkpoint is computed in the loop's idle time, a
  bounded step at a time; the file is written by a thread of this module (``fsync`` can take
  long on an SD card), which also ``fsync``\\ s the run logs every :data:`SYNC_EVERY_S`;
- the final summary (:func:`write_summary`) says ``"finished": true``.

After a run that did not end (SIGKILL, a crash, a power loss, a full disk): :func:`check` says in
one line per file what is wrong; :func:`repair` drops a torn ``cycles.csv`` tail, rebuilds an
indexed ``run.mcap`` from every complete record (the torn original kept as ``run.mcap.torn``;
cycles the CSV has beyond the file's last one are added from the CSV), and writes ``summary.json``
from ``cycles.csv`` and the last checkpoint, marked ``"recovered": true`` with the reason.
:func:`repair_unfinished` does so for every unfinished folder beside a new run's (``clmr run``).
"""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from jetson.runtime.logs.run_summary import (
    SERIES,
    RunStats,
    StatsDigest,
    format_summary,
    load_log,
    stats_from_log,
    summarise,
)

SUMMARY, SUMMARY_TXT, CONFIG = "summary.json", "summary.txt", "config.json"
CSV, MCAP = "cycles.csv", "run.mcap"
TORN = MCAP + ".torn"  # the original of a rebuilt run.mcap
CHECKPOINT_EVERY_S = 5.0
SYNC_EVERY_S = 1.0  # the run logs are fsync'd this often (off the loop's thread)
STEP_COST_NS = 250_000  # a generous estimate of one checkpoint step (measured: ~50-150 us)
STATE_TOPIC = "/state"

# exit codes of clmr log check / repair
CHECK_OK, CHECK_PROBLEMS, CHECK_NOT_A_RUN, CHECK_IN_USE = range(4)


# -- writing ------------------------------------------------------------------------------------------


def write_atomic(path: Path, data: bytes) -> None:
    """``path`` replaced at once by ``data``: a temporary file in the same folder, fsync, rename,
    fsync of the folder. Raises OSError (the temporary file removed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                if n <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _json_bytes(summary: Mapping[str, Any]) -> bytes:
    return (json.dumps(summary, indent=2) + "\n").encode()


def write_summary(folder: Path, summary: Mapping[str, Any], **marks: Any) -> str:
    """``summary.json`` (with ``"finished": true`` unless ``marks`` say otherwise) and
    ``summary.txt``, atomically; '' or one line saying why they could not be written (never raises)."""
    doc = {**summary, "finished": True, **marks}
    try:
        write_atomic(folder / SUMMARY, _json_bytes(doc))
        try:
            text = format_summary(doc) + "\n"
        except (KeyError, TypeError, ValueError):  # not a whole summary: no text
            return ""
        write_atomic(folder / SUMMARY_TXT, text.encode())
    except OSError as exc:
        return f"{SUMMARY}: not written ({exc.strerror or exc}): the summary printed is the only copy"
    return ""


# -- the lock of a live run -----------------------------------------------------------------------------


class FolderLock:
    """An exclusive ``flock`` on the folder itself, held while the run lasts (the kernel drops it
    when the process dies, SIGKILL included)."""

    def __init__(self, fd: int):
        self._fd: int | None = fd

    @classmethod
    def take(cls, folder: Path) -> FolderLock | None:
        """The lock, or None if another process holds it (or the folder cannot be opened)."""
        import fcntl

        try:
            fd = os.open(folder, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return None
        return cls(fd)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None


# -- while the run lasts ------------------------------------------------------------------------------


def _warm_digest() -> None:
    st = RunStats()
    for name in SERIES:
        getattr(st, name).append(1.0)
    digest = StatsDigest(st)
    while not digest.step():
        pass
    digest.fields()


class RunFolder:
    """A live run's folder: the lock, ``summary.json`` at the start and every CHECKPOINT_EVERY_S,
    the logs' fsync, off the loop's thread.

    ``summary_of(t, stats)`` gives the run's summary at run time ``t`` (the runner's, without
    writing it) with ``stats`` as its statistics (None: exact, from ``stats``' series); ``stats``
    is the run's RunStats, which the loop appends to."""

    def __init__(self, folder: Path, stats: RunStats,
                 summary_of: Callable[[float, dict[str, float] | None], dict[str, Any]],
                 log: Callable[[str], None] = print, checkpoint_every_s: float = CHECKPOINT_EVERY_S):
        self.folder = Path(folder)
        self.log = log
        self.stats = stats
        self._summary_of = summary_of
        self._every = checkpoint_every_s
        self._lock = FolderLock.take(self.folder)
        if self._lock is None:
            raise OSError(errno.EBUSY, "in use by another running clmr run", str(self.folder))
        self.started_unix_ns = time.time_ns()
        self._digest = StatsDigest(stats)
        _warm_digest()  # numpy's first calls are slow: not in the loop's idle time
        self._job: Iterator[None] | None = None
        self._next_t = 0.0
        self._mean_step_ns = STEP_COST_NS / 2
        self._fds: list[Callable[[], int]] = []
        self._pending: bytes | None = None
        self._guard = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self.error = ""  # the checkpoint could not be written (the thread's)
        self._reported = False
        self.checkpoints = 0
        self._write_checkpoint(self._checkpoint_doc(0.0, exact=True))  # the mark, before the loop starts
        self._thread = threading.Thread(target=self._background, name="clmr-run-folder", daemon=True)
        self._thread.start()

    def watch(self, *sinks: Any) -> None:
        """The run logs whose files the thread fsyncs (their SpoolFiles; None is skipped)."""
        for sink in sinks:
            spool = getattr(sink, "spool", None)
            if spool is not None:
                self._fds.append(spool.fileno)

    def _checkpoint_doc(self, t: float, exact: bool = False) -> dict[str, Any]:
        doc = dict(self._summary_of(t, None if exact else self._digest.fields()))
        doc.update(finished=False, checkpoint_t_s=round(t, 3), started_unix_ns=self.started_unix_ns,
                   pid=os.getpid())
        if not exact:
            doc["checkpoint_percentiles"] = "binned, within 1 %"
        return doc

    def _write_checkpoint(self, doc: Mapping[str, Any]) -> None:
        try:
            write_atomic(self.folder / SUMMARY, _json_bytes(doc))
        except OSError as exc:
            self.error = exc.strerror or str(exc)

    def _job_steps(self, t: float) -> Iterator[None]:
        while not self._digest.step():
            yield
        yield
        doc = self._checkpoint_doc(t)
        yield
        data = _json_bytes(doc)
        with self._guard:
            self._pending = data
        self._wake.set()
        self.checkpoints += 1

    def drain(self, until_ns: int, t: float, now: Callable[[], int] = time.monotonic_ns) -> None:
        """The checkpoint's work in the idle time before ``until_ns`` (a step at a time)."""
        if self.error and not self._reported:
            self._reported = True
            self.log(f"runtime: {SUMMARY}: the checkpoint could not be written ({self.error}); "
                     "the run goes on")
        if self._job is None:
            if t < self._next_t:
                return
            self._next_t += self._every  # on the grid of 0, 5, 10 s (a late one does not shift it)
            if self._next_t <= t:
                self._next_t = t + self._every
            self._job = self._job_steps(t)
        cost = max(STEP_COST_NS, 2 * self._mean_step_ns)
        start = now()
        while start + cost < until_ns:
            try:
                next(self._job)
            except StopIteration:
                self._job = None
                return
            end = now()
            self._mean_step_ns += 0.2 * ((end - start) - self._mean_step_ns)
            start = end

    def _background(self) -> None:
        while True:
            self._wake.wait(SYNC_EVERY_S)
            self._wake.clear()
            with self._guard:
                data, self._pending = self._pending, None
            if data is not None and not self._stop:
                self._write_checkpoint_bytes(data)
            for fileno in list(self._fds):
                try:
                    os.fsync(fileno())
                except (OSError, ValueError):
                    pass
            if self._stop:
                return

    def _write_checkpoint_bytes(self, data: bytes) -> None:
        try:
            write_atomic(self.folder / SUMMARY, data)
        except OSError as exc:
            self.error = self.error or (exc.strerror or str(exc))

    def stop(self) -> None:
        """No more checkpoints: the thread ends (after a last fsync of the logs)."""
        self._stop = True
        self._job = None
        self._wake.set()
        self._thread.join(10.0)

    def release(self) -> None:
        """The lock dropped (after the final summary)."""
        self.stop()
        if self._lock is not None:
            self._lock.release()
            self._lock = None


# -- reading a folder --------------------------------------------------------------------------------


def _read_summary(folder: Path) -> tuple[dict[str, Any] | None, str]:
    """(summary.json's object or None, why None: '' when it is missing)."""
    path = folder / SUMMARY
    if not path.exists():
        return None, ""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return None, f"unreadable ({exc})"
    return (doc, "") if isinstance(doc, dict) else (None, "not a JSON object")


def is_run_folder(folder: Path) -> bool:
    return folder.is_dir() and any((folder / n).exists() for n in (CSV, MCAP, TORN, SUMMARY))


def unfinished_reason(folder: Path) -> str:
    """Why the folder's run did not finish ('' if it did, or it was recovered since)."""
    doc, why = _read_summary(folder)
    if doc is None:
        return f"{SUMMARY} {why}" if why else f"no {SUMMARY}"
    if doc.get("recovered") or doc.get("finished", True):  # (a summary without the key: before checkpoints)
        return ""
    at = doc.get("checkpoint_t_s")
    return f"the run did not end (last checkpoint at t = {at:.1f} s)" if isinstance(at, (int, float)) else \
        "the run did not end"


def csv_tail(path: Path, columns: int | None = None) -> tuple[int, int, str]:
    """(complete rows, bytes of a torn tail to drop, why it is torn) of a cycles.csv: a last line
    without its newline, or last lines whose field count is not the header's."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        header = fh.readline()
        if not header.endswith(b"\n"):
            return 0, size, "no complete header line"
        fields = columns or header.count(b",") + 1
        newlines = header.count(b"\n")
        for block in iter(lambda: fh.read(1 << 20), b""):
            newlines += block.count(b"\n")
        good, why = size, ""
        fh.seek(max(0, size - 64 * 1024))
        tail = fh.read()
    if not tail.endswith(b"\n"):
        cut = tail.rfind(b"\n") + 1
        part = tail[cut:]
        good -= len(part)
        why = (f"a last line without its newline ({len(part)} bytes, {part.count(b',') + 1} of {fields} "
               "fields)")
        tail = tail[:cut]
    lines = tail.split(b"\n")[:-1]
    rows = newlines - 1
    while lines and len(lines) > 1 and lines[-1].count(b",") + 1 != fields:  # never the header
        bad = lines.pop()
        good -= len(bad) + 1
        rows -= 1
        why = why or f"a last line of {bad.count(b',') + 1} fields, not {fields}"
    return max(0, rows), size - good, why


def _config(folder: Path) -> dict[str, Any]:
    try:
        doc = json.loads((folder / CONFIG).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _mcap_expected(folder: Path) -> bool:
    loop = (_config(folder).get("runtime") or {}).get("loop") or {}
    return bool(loop.get("mcap_log", True))


def _mcap_cycles(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None  # indexed_problem() found both
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == STATE_TOPIC]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)


def check(folder: Path) -> tuple[int, list[str]]:
    """(exit code, one line per file): CHECK_OK when the folder is complete, CHECK_PROBLEMS when
    something needs ``clmr log repair``, CHECK_NOT_A_RUN, CHECK_IN_USE (its run is alive)."""
    from jetson.runtime.logs.mcap_log import indexed_problem, rebuild

    folder = Path(folder)
    if not is_run_folder(folder):
        return CHECK_NOT_A_RUN, [f"{folder}: not a run folder (no {CSV}, {MCAP} or {SUMMARY})"]
    lock = FolderLock.take(folder)
    if lock is None:
        doc, _ = _read_summary(folder)
        pid = f" (pid {doc['pid']})" if doc and doc.get("pid") else ""
        return CHECK_IN_USE, [f"{folder}: in use by a running clmr run{pid}"]
    lines, bad = [], False
    try:
        path = folder / CSV
        if not path.exists():
            lines.append(f"{CSV}: missing")
            bad = True
        else:
            rows, torn, why = csv_tail(path)  # the header's own columns (a folder of an older version)
            lines.append(f"{CSV}: {why}: `clmr log repair` drops it ({rows} complete rows)" if torn else
                         f"{CSV}: ok, {rows} rows")
            bad |= bool(torn)
        path = folder / MCAP
        if path.exists():
            problem = indexed_problem(path)
            if problem:
                n = rebuild(path, None)["cycles_mcap"]
                lines.append(f"{MCAP}: {problem}: `clmr log repair` rebuilds it ({n} complete cycles)")
                bad = True
            else:
                lines.append(f"{MCAP}: ok, indexed, {_mcap_cycles(path)} cycles")
        elif (folder / TORN).exists():
            lines.append(f"{MCAP}: missing, {TORN} there (a repair that did not end): `clmr log repair`")
            bad = True
        elif _mcap_expected(folder):
            lines.append(f"{MCAP}: missing")
            bad = True
        if (folder / TORN).exists() and path.exists():
            lines.append(f"{TORN}: the torn original of a repaired {MCAP} (kept)")
        doc, why = _read_summary(folder)
        if doc is None:
            lines.append(f"{SUMMARY}: {why or 'missing'}: `clmr log repair` writes it from {CSV}")
            bad = True
        elif doc.get("recovered"):
            lines.append(f"{SUMMARY}: ok, recovered ({doc.get('recovery_reason', '')})")
        elif not doc.get("finished", True):
            lines.append(f"{SUMMARY}: {unfinished_reason(folder)}: `clmr log repair` writes it from {CSV}")
            bad = True
        else:
            lines.append(f"{SUMMARY}: ok, finished")
    finally:
        lock.release()
    return (CHECK_PROBLEMS if bad else CHECK_OK), lines


# -- repair ------------------------------------------------------------------------------------------


def _csv_rows(path: Path) -> Iterator[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        yield from csv.DictReader(fh)


def recovered_summary(folder: Path, reason: str) -> dict[str, Any]:
    """The summary of a run that did not end, from ``cycles.csv`` (its statistics, as far as the
    log has them) and the last checkpoint (link and decoder counters, supervisor trips, events:
    as of that checkpoint), marked ``"recovered": true`` with ``reason``."""
    from jetson.runtime.control_loop.supervisor import Mode

    checkpoint, _ = _read_summary(folder)
    checkpoint = checkpoint or {}
    config = _config(folder)
    loop = (config.get("runtime") or {}).get("loop") or {}
    rate = checkpoint.get("rate_hz") or loop.get("rate_hz") or 100.0
    path = folder / CSV
    d = load_log(path) if path.exists() and path.stat().st_size > 0 else None
    import numpy as np

    d = np.atleast_1d(d) if d is not None and d.dtype.names else None
    st = stats_from_log(d, float(rate)) if d is not None and d.size else RunStats()
    last = d[-1] if d is not None and d.size else None
    t_last = float(last["t"]) if last is not None else 0.0
    s = summarise(st, rate_hz=float(rate), duration_s=t_last, link=dict(checkpoint.get("link") or {}),
                  decoder=dict(checkpoint.get("decoder") or {}),
                  supervisor_trips=dict(checkpoint.get("supervisor_trips") or {}),
                  watchdog_trips=int(checkpoint.get("watchdog_trips") or 0))
    carried = ("finished", "checkpoint_percentiles")  # the checkpoint's other keys carry over (as of then)
    s.update({k: v for k, v in checkpoint.items() if k not in s and k not in carried})
    for key in ("controller", "port"):
        if key not in s and key in config:
            s[key] = config[key]
    if last is not None:
        names = {int(m.run_mode): m.value for m in Mode}
        mode = names.get(int(last["mode"]), "") if math.isfinite(last["mode"]) else ""
        if mode != s.get("final_mode"):
            s["final_reason"] = ""
        s.update(final_mode=mode, reference_time_s=round(float(last["t_ref"]), 3))
    at = checkpoint.get("checkpoint_t_s")
    since = f" and the checkpoint of t = {at:.1f} s" if isinstance(at, (int, float)) else ""
    s.update(finished=False, recovered=True, recovery_reason=reason,
             recovered_from=f"{CSV} ({st.cycles} rows to t = {t_last:.2f} s){since}")
    return s


def _start_from_csv(path: Path) -> int:
    """Unix ns of the run's t = 0 as the CSV's last write says (its mtime less its last row's t):
    for a folder whose summary.json has no start time (written before checkpoints)."""
    try:
        with path.open("rb") as fh:
            fh.seek(max(0, path.stat().st_size - 4096))
            last = fh.read().rstrip(b"\n").rsplit(b"\n", 1)[-1]
        return path.stat().st_mtime_ns - int(float(last.split(b",")[0]) * 1e9)
    except (OSError, ValueError, IndexError):
        return 0


def repair(folder: Path) -> tuple[int, list[str]]:
    """Repair a run folder whose run did not end: (exit code as :func:`check`'s, one line per file)."""
    from jetson.runtime.logs.mcap_log import indexed_problem, rebuild

    folder = Path(folder)
    if not is_run_folder(folder):
        return CHECK_NOT_A_RUN, [f"{folder}: not a run folder (no {CSV}, {MCAP} or {SUMMARY})"]
    lock = FolderLock.take(folder)
    if lock is None:
        return CHECK_IN_USE, [f"{folder}: in use by a running clmr run: not repaired"]
    lines, failed = [], False
    try:
        reason = unfinished_reason(folder)
        csv_path = folder / CSV
        try:
            if csv_path.exists():
                rows, torn, why = csv_tail(csv_path)
                if torn:
                    os.truncate(csv_path, csv_path.stat().st_size - torn)
                    lines.append(f"{CSV}: dropped {why}; {rows} rows")
                else:
                    lines.append(f"{CSV}: ok, {rows} rows")
        except OSError as exc:
            failed = True
            lines.append(f"{CSV}: not repaired ({exc.strerror or exc})")
        mcap_path, torn_path = folder / MCAP, folder / TORN
        src = mcap_path if mcap_path.exists() else torn_path if torn_path.exists() else None
        problem = indexed_problem(src) if src is mcap_path else "missing" if src is not None else ""
        if src is None and _mcap_expected(folder):  # killed before it was made: from the CSV alone
            src, problem = mcap_path, "missing"
        if src is not None and problem:
            tmp = folder / f".{MCAP}.repair"
            try:
                doc, _ = _read_summary(folder)
                start_ns = int((doc or {}).get("started_unix_ns") or 0) or _start_from_csv(csv_path)
                rows_iter = _csv_rows(csv_path) if csv_path.exists() else iter(())
                r = rebuild(src, tmp, rows_iter, start_ns,
                            metadata={"reason": problem, "source": TORN})
                if src is mcap_path and mcap_path.exists():
                    os.replace(mcap_path, torn_path)
                os.replace(tmp, mcap_path)
                _fsync_dir(folder)
                stopped = f"; the reading stopped at {r['stopped']}" if r["stopped"] else ""
                if not torn_path.exists():  # there was no file: the CSV's cycles alone
                    lines.append(f"{MCAP}: written from {CSV} ({r['cycles_csv']} cycles): the file was "
                                 "missing")
                else:
                    lines.append(f"{MCAP}: rebuilt with its index: {r['cycles_mcap']} cycles from the file, "
                                 f"{r['cycles_csv']} from {CSV}{stopped}; the original kept as {TORN}")
            except OSError as exc:
                failed = True
                lines.append(f"{MCAP}: not repaired ({exc.strerror or exc})")
                try:
                    tmp.unlink()
                except OSError:
                    pass
        elif src is mcap_path:
            lines.append(f"{MCAP}: ok")
        if reason:
            s = recovered_summary(folder, reason)
            problem = write_summary(folder, s, finished=False)
            if problem:
                failed = True
                lines.append(problem)
            else:
                lines.append(f"{SUMMARY}: recovered from {s['recovered_from']} ({reason})")
        else:
            lines.append(f"{SUMMARY}: ok")
    finally:
        lock.release()
    return (CHECK_PROBLEMS if failed else CHECK_OK), lines


def unfinished_folders(parent: Path, skip: Sequence[Path] = ()) -> list[Path]:
    """The run folders directly under ``parent`` whose run did not end and that no live run holds."""
    parent = Path(parent)
    if not parent.is_dir():
        return []
    skipped = {Path(p).resolve() for p in skip}
    out = []
    for folder in sorted(parent.iterdir()):
        try:
            if folder.resolve() in skipped or not is_run_folder(folder) or not unfinished_reason(folder):
                continue
        except OSError:
            continue
        lock = FolderLock.take(folder)
        if lock is None:
            continue  # its run is alive
        lock.release()
        out.append(folder)
    return out


def repair_unfinished(parent: Path, skip: Sequence[Path] = ()) -> str:
    """Repair every unfinished run folder under ``parent``: one line saying what was done ('' if
    there was none)."""
    folders = unfinished_folders(parent, skip)
    if not folders:
        return ""
    done = []
    for folder in folders:
        code, lines = repair(folder)
        mcap = next((ln for ln in lines if ln.startswith(f"{MCAP}: rebuilt")), "")
        what = "repaired" if code == CHECK_OK else "repair incomplete"
        note = f"{mcap.split(': ', 1)[1].split(';')[0]}" if mcap else "summary recovered"
        done.append(f"{folder.name} ({what}: {note})")
    return (f"repaired {len(folders)} unfinished run folder{'s' if len(folders) > 1 else ''} under {parent}: "
            + "; ".join(done) + " (clmr log check DIR for details)")
