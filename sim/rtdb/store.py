"""The database: one JSON tree behind a lock, a journal file for persistence, and change listeners.

Every write is applied under one lock, appended to the journal (a JSON-lines file: the first
line is a snapshot of the tree, each further line one write) and fanned out to the listeners
whose path it touches, in the order the writes happened. On open the journal is replayed and
compacted to a single snapshot line; a torn last line (a crash mid-write) is skipped and counted.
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
from typing import Any

from . import tree
from .tree import Path

log = logging.getLogger("clmr.rtdb")

_CLOSED = object()


class DatabaseClosed(RuntimeError):
    """A write after :meth:`Database.close` (the server is stopping)."""


class Listener:
    """A change stream at ``path``: a queue of ``(event, relative_path, data)`` tuples.

    ``event`` is ``"put"`` or ``"patch"``; the queue is bounded, and a listener that falls
    ``max_events`` behind is marked ``overflowed`` (the stream then ends and the client
    reconnects, receiving the whole value again).
    """

    def __init__(self, path: Path, max_events: int):
        self.path = path
        self.events: queue.Queue = queue.Queue(max_events)
        self.overflowed = False

    def offer(self, item: Any) -> None:
        try:
            self.events.put_nowait(item)
        except queue.Full:
            self.overflowed = True

    def next(self, timeout: float) -> Any:
        """The next event, ``None`` after ``timeout`` s, or ``_CLOSED`` when the database closed."""
        try:
            return self.events.get(timeout=timeout)
        except queue.Empty:
            return None

    @staticmethod
    def is_closed(item: Any) -> bool:
        return item is _CLOSED


class Database:
    """Thread-safe JSON tree with Firebase write semantics (see :mod:`sim.rtdb.tree`)."""

    def __init__(self, data_file: str | os.PathLike | None = None, max_listener_events: int = 10000,
                 compact_slack_bytes: int = 16 << 20):
        """``compact_slack_bytes``: the journal is compacted when it outgrows 4x the last snapshot
        plus this much."""
        self._lock = threading.RLock()
        self._root: Any = None
        self._listeners: set[Listener] = set()
        self._max_events = max_listener_events
        self._compact_slack = compact_slack_bytes
        self.compactions = 0
        self._journal = None
        self._journal_bytes = 0
        self._snapshot_bytes = 0
        self.skipped_journal_lines = 0
        self.backup_file: FsPath | None = None
        self.closed = False
        self.data_file = FsPath(data_file) if data_file is not None else None
        if self.data_file is not None:
            self._open_journal()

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
    def put(self, path: Path, value: Any, if_match: str | None = None) -> tuple[bool, Any]:
        """Set ``value`` (raw JSON) at ``path``. With ``if_match``, only when the ETag matches.

        Returns ``(done, stored_value)``; when not done, the value is the current one.
        """
        value = tree.normalize(value)
        with self._lock:
            self._check_open()
            if if_match is not None and tree.etag(tree.get(self._root, path)) != if_match:
                return False, tree.get(self._root, path)
            self._root = tree.set_at(self._root, path, value)
            self._log_write("put", path, value)
            self._notify_put(path, value)
            return True, value

    def patch(self, path: Path, children: dict) -> dict:
        """Multi-location update: each ``relative/path: value`` of ``children`` under ``path``."""
        if not isinstance(children, dict):
            raise tree.TreeError("invalid data; a PATCH body must be an object")
        normalized = {}
        for rel, value in children.items():
            normalized["/".join(tree.parse_path(rel))] = tree.normalize(value)
        paths = sorted(tree.parse_path(k) for k in normalized)
        for a, b in zip(paths, paths[1:], strict=False):   # as Firebase: no path may contain another
            if b[:len(a)] == a:
                raise tree.TreeError(f"invalid data; path {tree.path_text(a)} is an ancestor of "
                                     f"{tree.path_text(b)} in the same update")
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
        listener = Listener(path, self._max_events)
        with self._lock:
            self._listeners.add(listener)
            return listener, tree.render(tree.get(self._root, path))

    def unsubscribe(self, listener: Listener) -> None:
        with self._lock:
            self._listeners.discard(listener)

    def _notify_put(self, path: Path, value: Any) -> None:
        for ln in self._listeners:
            if ln.path == path[:len(ln.path)]:
                ln.offer(("put", path[len(ln.path):], tree.render(value)))
            elif path == ln.path[:len(path)]:
                ln.offer(("put", (), tree.render(tree.get(self._root, ln.path))))

    def _notify_patch(self, path: Path, children: dict) -> None:
        for ln in self._listeners:
            if ln.path == path[:len(ln.path)]:
                ln.offer(("patch", path[len(ln.path):], {k: tree.render(v) for k, v in children.items()}))
            elif path == ln.path[:len(path)]:
                below = ln.path[len(path):]
                touched = any(_overlaps(tree.parse_path(k), below) for k in children)
                if touched:
                    ln.offer(("put", (), tree.render(tree.get(self._root, ln.path))))

    # ---- persistence ----------------------------------------------------------------------
    def _open_journal(self) -> None:
        path = self.data_file
        if path.exists():
            with path.open("r", encoding="utf-8") as fh:
                for number, line in enumerate(fh, 1):
                    if not line.strip():
                        continue
                    try:
                        entry = json.loads(line)
                        op, where, data = entry["op"], tree.parse_path(entry["path"]), entry["data"]
                        if op == "put":
                            self._root = tree.set_at(self._root, where, tree.normalize(data))
                        elif op == "patch":
                            self._root = tree.update_at(self._root, where, data)
                        else:
                            raise ValueError(f"unknown op {op!r}")
                    except (ValueError, KeyError, TypeError) as exc:
                        self.skipped_journal_lines += 1
                        log.warning("%s:%d: skipped an unreadable journal line (%s)", path, number, exc)
            if self.skipped_journal_lines:     # keep the file as it was before compaction rewrites it
                stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
                self.backup_file = path.with_name(f"{path.name}.{stamp}.bad")
                shutil.copyfile(path, self.backup_file)
                log.warning("%s: %d unreadable line(s); the original is kept as %s",
                            path, self.skipped_journal_lines, self.backup_file)
        self._compact()

    def _compact(self) -> None:
        """Rewrite the data file as one snapshot line (atomically) and reopen it for appending."""
        path = self.data_file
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
        self._journal_bytes += len(line)
        if self._journal_bytes > 4 * self._snapshot_bytes + self._compact_slack:
            self._compact()

    def _check_open(self) -> None:
        if self.closed:
            raise DatabaseClosed("the database is closed")

    def close(self) -> None:
        """End every listener stream, compact and close the data file; later writes raise."""
        with self._lock:
            self.closed = True
            for ln in self._listeners:
                ln.offer(_CLOSED)
            self._listeners.clear()
            if self._journal is not None:
                self._compact()
                self._journal.close()
                self._journal = None


def _overlaps(a: Path, b: Path) -> bool:
    """True when one path is a prefix of the other (a write at one touches the other)."""
    n = min(len(a), len(b))
    return a[:n] == b[:n]
