"""The database: one JSON tree behind a lock, a journal file for persistence, and change listeners.

Every write is applied under one lock, appended to the journal (a JSON-lines file: the first
line is a snapshot of the tree, each further line one write) and fanned out to the listeners
whose path it touches, in the order the writes happened. On open the journal is replayed and
compacted to a single snapshot line; a torn last line (a crash mid-write) is skipped and counted,
and a value nested deeper than :data:`tree.MAX_DEPTH` (stored by an older server) is cut, counted
and logged.

Durability (``fsync``): every write is flushed to the operating system before it is answered, so
a killed server loses nothing it acknowledged. A power loss keeps what reached the disk:
``"always"`` fsyncs each write before answering; ``"batch"`` (default) fsyncs at most
``fsync_period_s`` after a write, from a background thread; ``"never"`` leaves it to the OS.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import shutil
import threading
import time
from pathlib import Path as FsPath
from typing import IO, Any

from . import tree
from .tree import Path

log = logging.getLogger("clmr.rtdb")

_CLOSED = object()
FSYNC_MODES = ("always", "batch", "never")


class DatabaseClosed(RuntimeError):
    """A write after :meth:`Database.close` (the server is stopping)."""


class Listener:
    """A change stream at ``path``: a queue of ``(event, relative_path, data)`` tuples.

    ``event`` is ``"put"`` or ``"patch"`` and ``data`` the rendered value serialised as JSON
    text. The queue is bounded in events and in bytes: a listener that falls ``max_events`` or
    ``max_bytes`` behind is marked ``overflowed`` and gets nothing more (its stream then ends and
    the client reconnects, receiving the whole value again).
    """

    def __init__(self, path: Path, max_events: int, max_bytes: int = 8 << 20):
        self.path = path
        self.events: queue.Queue = queue.Queue(max_events)
        self.max_bytes = max_bytes
        self.queued_bytes = 0
        self.overflowed = False
        self._bytes_lock = threading.Lock()

    def offer(self, item: Any) -> None:
        if self.overflowed:
            return
        size = len(item[2]) if isinstance(item, tuple) else 0
        with self._bytes_lock:
            if self.queued_bytes + size > self.max_bytes:
                self.overflowed = True
                return
            self.queued_bytes += size
        try:
            self.events.put_nowait(item)
        except queue.Full:
            self.overflowed = True

    def next(self, timeout: float) -> Any:
        """The next event, ``None`` after ``timeout`` s, or ``_CLOSED`` when the database closed."""
        try:
            item = self.events.get(timeout=timeout)
        except queue.Empty:
            return None
        if isinstance(item, tuple):
            with self._bytes_lock:
                self.queued_bytes -= len(item[2])
        return item

    @staticmethod
    def is_closed(item: Any) -> bool:
        return item is _CLOSED


class Database:
    """Thread-safe JSON tree with Firebase write semantics (see :mod:`sim.rtdb.tree`)."""

    def __init__(self, data_file: str | os.PathLike | None = None, max_listener_events: int = 10000,
                 compact_slack_bytes: int = 16 << 20, max_listener_bytes: int = 8 << 20,
                 fsync: str = "batch", fsync_period_s: float = 1.0):
        """``compact_slack_bytes``: the journal is compacted when it outgrows 4x the last snapshot
        plus this much. ``fsync``: one of :data:`FSYNC_MODES` (see the module's docstring)."""
        if fsync not in FSYNC_MODES:
            raise ValueError(f"fsync must be one of {FSYNC_MODES}, not {fsync!r}")
        self._lock = threading.RLock()
        self._max_bytes = max_listener_bytes
        self._fsync = fsync
        self._fsync_period = fsync_period_s
        self._dirty = threading.Event()
        self.fsyncs = 0
        self.truncated_values = 0
        self._root: Any = None
        self._listeners: set[Listener] = set()
        self._max_events = max_listener_events
        self._compact_slack = compact_slack_bytes
        self.compactions = 0
        self._journal: IO[str] | None = None
        self._journal_bytes = 0
        self._snapshot_bytes = 0
        self.skipped_journal_lines = 0
        self.backup_file: FsPath | None = None
        self.closed = False
        self.data_file = FsPath(data_file) if data_file is not None else None
        if self.data_file is not None:
            self._open_journal()
            if fsync == "batch":
                threading.Thread(target=self._sync_loop, name="clmr-rtdb-fsync", daemon=True).start()

    # ---- reads ----------------------------------------------------------------------------
    def get(self, path: Path) -> Any:
        """The stored (not rendered) value at ``path``; callers must not mutate it."""
        with self._lock:
            return tree.get(self._root, path)

    def read(self, path: Path, fn: Any) -> Any:
        """``fn(stored_value)`` evaluated under the lock (for rendering/querying consistently)."""
        with self._lock:
            return fn(tree.get(self._root, path))

    # ---- writes ---------------------------------------------------------------------------
    def put(self, path: Path, value: Any, if_match: str | None = None, view: Any = None) -> tuple[bool, Any]:
        """Set ``value`` (raw JSON) at ``path``. With ``if_match``, only when the ETag matches.

        Returns ``(done, view(value))`` with ``view`` evaluated under the lock (default: the
        stored value itself, which later writes may mutate); when not done, the value is the
        current one. Deleting what is not there changes nothing and writes no journal line.
        """
        value = tree.normalize(value, levels=tree.MAX_DEPTH - len(path))
        view = view or (lambda v: v)
        with self._lock:
            self._check_open()
            current = tree.get(self._root, path)
            if if_match is not None and tree.etag(current) != if_match:
                return False, view(current)
            if value is None and current is None:
                return True, view(None)
            self._root = tree.set_at(self._root, path, value)
            self._log_write("put", path, value)
            self._notify_put(path, value)
            return True, view(value)

    def patch(self, path: Path, children: dict) -> dict:
        """Multi-location update: each ``relative/path: value`` of ``children`` under ``path``."""
        if not isinstance(children, dict):
            raise tree.TreeError("invalid data; a PATCH body must be an object")
        normalized = {}
        for rel, value in children.items():
            where = tree.parse_path(rel)
            levels = tree.MAX_DEPTH - len(path) - len(where)
            normalized["/".join(where)] = tree.normalize(value, levels=levels)
        paths = sorted(tree.parse_path(k) for k in normalized)
        for a, b in zip(paths, paths[1:], strict=False):   # as Firebase: no path may contain another
            if b[:len(a)] == a:
                raise tree.TreeError(f"invalid data; path {tree.path_text(a)} is an ancestor of "
                                     f"{tree.path_text(b)} in the same update")
        if not normalized:
            return normalized         # an empty update changes nothing: no journal line, no event
        with self._lock:
            self._check_open()
            self._root = tree.update_at(self._root, path, normalized)
            self._log_write("patch", path, normalized)
            self._notify_patch(path, normalized)
        return normalized

    def push(self, path: Path, value: Any) -> str:
        """Store ``value`` under a new time-ordered child key of ``path``; returns the key."""
        key = tree.push_id()
        self.put(path + (key,), value)
        return key

    # ---- listeners ------------------------------------------------------------------------
    def subscribe(self, path: Path) -> tuple[Listener, Any]:
        """A listener at ``path`` and the rendered value there, taken atomically."""
        listener = Listener(path, self._max_events, self._max_bytes)
        with self._lock:
            self._listeners.add(listener)
            return listener, _json(tree.render(tree.get(self._root, path)))

    def unsubscribe(self, listener: Listener) -> None:
        with self._lock:
            self._listeners.discard(listener)

    def _notify_put(self, path: Path, value: Any) -> None:
        for ln in self._listeners:
            if ln.path == path[:len(ln.path)]:
                ln.offer(("put", path[len(ln.path):], _json(tree.render(value))))
            elif path == ln.path[:len(path)]:
                ln.offer(("put", (), _json(tree.render(tree.get(self._root, ln.path)))))

    def _notify_patch(self, path: Path, children: dict) -> None:
        for ln in self._listeners:
            if ln.path == path[:len(ln.path)]:
                rendered = _json({k: tree.render(v) for k, v in children.items()})
                ln.offer(("patch", path[len(ln.path):], rendered))
            elif path == ln.path[:len(path)]:
                below = ln.path[len(path):]
                touched = any(_overlaps(tree.parse_path(k), below) for k in children)
                if touched:
                    ln.offer(("put", (), _json(tree.render(tree.get(self._root, ln.path)))))

    # ---- persistence ----------------------------------------------------------------------
    def _open_journal(self) -> None:
        path = self.data_file
        assert path is not None  # a database with a data file
        if path.exists():
            with path.open("r", encoding="utf-8") as fh:
                for number, line in enumerate(fh, 1):
                    if not line.strip():
                        continue
                    try:
                        entry = json.loads(line)
                        op, where, data = entry["op"], tree.parse_path(entry["path"]), entry["data"]
                        if op == "put":
                            data = tree.normalize(data, levels=1 << 30)   # cut below, after replay
                            self._root = tree.set_at(self._root, where, data)
                        elif op == "patch":
                            self._root = tree.update_at(self._root, where, data)
                        else:
                            raise ValueError(f"unknown op {op!r}")
                    except (ValueError, KeyError, TypeError, RecursionError) as exc:
                        self.skipped_journal_lines += 1
                        log.warning("%s:%d: skipped an unreadable journal line (%s)", path, number, exc)
            if self.skipped_journal_lines:     # keep the file as it was before compaction rewrites it
                stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
                self.backup_file = path.with_name(f"{path.name}.{stamp}.bad")
                shutil.copyfile(path, self.backup_file)
                log.warning("%s: %d unreadable line(s); the original is kept as %s",
                            path, self.skipped_journal_lines, self.backup_file)
            self._cut_too_deep()
        self._compact()

    def _cut_too_deep(self) -> None:
        """Truncate values nested deeper than the limit (written before it existed): counted, logged."""
        self._root, self.truncated_values = tree.prune_deep(self._root)
        if self.truncated_values:
            self._root = tree.normalize(self._root)       # drop objects the cut left empty
            log.warning("%s: cut %d value(s) nested deeper than %d levels", self.data_file,
                        self.truncated_values, tree.MAX_DEPTH)

    def _compact(self) -> None:
        """Rewrite the data file as one snapshot line (atomically) and reopen it for appending."""
        path = self.data_file
        assert path is not None  # a database with a data file (the journal's)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self._journal is not None:
            self._journal.close()
        tmp = path.with_name(path.name + ".tmp")
        line = json.dumps({"op": "put", "path": "/", "data": self._root}, separators=(",", ":")) + "\n"
        with tmp.open("w", encoding="utf-8") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self.compactions += 1
        self._snapshot_bytes = self._journal_bytes = len(line)
        self._journal = path.open("a", encoding="utf-8")

    def _log_write(self, op: str, path: Path, data: Any) -> None:
        if self._journal is None:
            return
        line = json.dumps({"op": op, "path": tree.path_text(path), "data": data},
                          separators=(",", ":")) + "\n"
        self._journal.write(line)
        self._journal.flush()
        if self._fsync == "always":
            os.fsync(self._journal.fileno())
            self.fsyncs += 1
        else:
            self._dirty.set()
        self._journal_bytes += len(line)
        if self._journal_bytes > 4 * self._snapshot_bytes + self._compact_slack:
            self._compact()

    def _sync_loop(self) -> None:
        """``fsync="batch"``: make the journal durable at most ``fsync_period_s`` after a write."""
        while not self.closed:
            self._dirty.wait()
            time.sleep(self._fsync_period)
            self._dirty.clear()
            with self._lock:            # a duplicate descriptor: writers are not held during the sync
                fd = os.dup(self._journal.fileno()) if self._journal is not None else None
            if fd is not None:
                try:
                    os.fsync(fd)
                    self.fsyncs += 1
                finally:
                    os.close(fd)

    @property
    def listener_count(self) -> int:
        """The streams subscribed now."""
        with self._lock:
            return len(self._listeners)

    def abandon(self) -> None:
        """Close the data file as a killed process leaves it: the journal as written, no compaction."""
        with self._lock:
            if self._journal is not None:
                self._journal.close()
                self._journal = None

    def _check_open(self) -> None:
        if self.closed:
            raise DatabaseClosed("the database is closed")

    def close(self) -> None:
        """End every listener stream, compact and close the data file; later writes raise."""
        with self._lock:
            self.closed = True
            self._dirty.set()
            for ln in self._listeners:
                ln.offer(_CLOSED)
            self._listeners.clear()
            if self._journal is not None:
                self._compact()
                self._journal.close()
                self._journal = None


def _json(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"))


def _overlaps(a: Path, b: Path) -> bool:
    """True when one path is a prefix of the other (a write at one touches the other)."""
    n = min(len(a), len(b))
    return a[:n] == b[:n]
