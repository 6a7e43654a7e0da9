"""Read the agreed layout (``/robots/{robot}/...``) through firebase-admin: runs, pages of samples, status."""

from __future__ import annotations

import datetime
import math
import queue
import threading
import time
from collections.abc import Iterator, Mapping
from typing import Any

from firebase_admin import db

from protocol.database import robot_path, sample_key

from .records import ordered_samples


def _ref(app, robot: str, name: str = "", *parts: str):
    """The SDK's reference to ``name`` of the layout (protocol.database) for ``robot``."""
    return db.reference("/" + robot_path(robot, name, *parts), app=app)


def runs(app, robot: str) -> list[str]:
    """Run ids of a robot, oldest first (they are UTC start times)."""
    return sorted((_ref(app, robot, "runs").get(shallow=True) or {}).keys())


def run_meta(app, robot: str, run: str) -> dict:
    return _ref(app, robot, "meta", run).get() or {}


def samples(app, robot: str, run: str, page: int = 1000) -> Iterator[Mapping[str, Any]]:
    """Every sample of a run in index order, ``page`` at a time (``orderBy="$key"`` + ``startAt``)."""
    ref = _ref(app, robot, "samples", run)
    start = None
    while True:
        query = ref.order_by_key()
        if start is not None:
            query = query.start_at(start)
        batch = ordered_samples(query.limit_to_first(page + (start is not None)).get())
        if start is not None and batch and sample_key(batch[0].get("i", -1)) == start:
            batch = batch[1:]
        if not batch:
            return
        yield from batch
        start = sample_key(batch[-1]["i"])


def sample_count(app, robot: str, run: str) -> int:
    return len(_ref(app, robot, "samples", run).get(shallow=True) or {})


def run_started_ms(app, robot: str, run: str) -> int | None:
    """A run's start (wall-clock ms): its ``meta.started_ms``, else the UTC time its id names."""
    started = run_meta(app, robot, run).get("started_ms")
    if isinstance(started, (int, float)) and not isinstance(started, bool) and math.isfinite(started):
        return int(started)
    try:
        when = datetime.datetime.strptime(run, "%Y%m%dT%H%M%SZ").replace(tzinfo=datetime.timezone.utc)
    except ValueError:
        return None
    return int(when.timestamp() * 1000)


def old_runs(app, robot: str, cutoff_ms: int) -> list[tuple[str, int, int]]:
    """``(run, started_ms, samples)`` of the runs that started before ``cutoff_ms``, oldest first.
    A run of unknown start is never listed, nor the run the status names while its status is
    newer than the cutoff (it is still being written)."""
    live = status(app, robot)
    current = live.get("run") if (live.get("updated_ms") or 0) >= cutoff_ms else None
    out = []
    for run in runs(app, robot):
        started = run_started_ms(app, robot, run)
        if started is not None and started < cutoff_ms and run != current:
            out.append((run, started, sample_count(app, robot, run)))
    return out


def delete_run(app, robot: str, run: str) -> None:
    _ref(app, robot, "run", run).delete()


def status(app, robot: str) -> dict:
    return _ref(app, robot, "status").get() or {}


def forwarder(app, robot: str) -> dict:
    return _ref(app, robot, "forwarder").get() or {}


class StreamEnded(RuntimeError):
    """The live stream stopped and will not come back by itself."""


class StatusStream:
    """Live status records (``/robots/{robot}/status``) from the SDK's streaming listener.

    Puts and patches are merged into the current record; :meth:`next` returns the next changed
    record (or None after ``timeout``). :meth:`close` stops the listener.
    """

    def __init__(self, app, robot: str):
        self._queue: queue.Queue = queue.Queue()
        self._current: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._reg = _ref(app, robot, "status").listen(self._on_event)

    def _on_event(self, event) -> None:
        with self._lock:
            path = event.path.strip("/")
            if event.event_type == "put" and not path:
                self._current = dict(event.data or {})
            elif event.event_type == "put":
                if event.data is None:
                    self._current.pop(path.split("/")[0], None)
                else:
                    self._current[path.split("/")[0]] = event.data
            elif event.event_type == "patch" and isinstance(event.data, dict):
                self._current.update(event.data)
            if self._current:
                self._queue.put(dict(self._current))

    def next(self, timeout: float | None = None) -> dict | None:
        """The next record; None after ``timeout`` s; StreamEnded if the SDK's listener died
        (the database went away for good: the SDK reconnects once, then gives up)."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = 0.5 if end is None else max(0.0, min(0.5, end - time.monotonic()))
            try:
                return self._queue.get(timeout=wait)
            except queue.Empty:
                pass
            thread = getattr(self._reg, "_thread", None)
            if thread is not None and not thread.is_alive():
                raise StreamEnded("the database stream ended (unreachable or refused)")
            if end is not None and time.monotonic() >= end:
                return None

    def close(self) -> None:
        self._reg.close()
