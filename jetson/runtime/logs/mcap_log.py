"""``run.mcap``: the run log Foxglove opens, written with the ``mcap`` package's Writer.

Beside ``cycles.csv`` in every run folder. The channels and their schemas are those of
:mod:`jetson.runtime.logs.log_schemas`: one message per cycle on each per-cycle channel (on a
``foxglove.*`` one, each cycle that has its values: never ``null`` where Foxglove wants a number),
the link counters at :data:`~jetson.runtime.logs.log_schemas.LINK_COUNTERS_HZ`, one ``foxglove.Log``
per supervisor event, the reference path once at the start (a run that follows a trajectory), and
the robot's URDF once at the start (``/robot_description``: Foxglove's 3D panel draws it on
``base_link``; :mod:`jetson.runtime.logs.robot_urdf`).

Timestamps: a message's log time and publish time are the cycle's deadline on the host's
monotonic clock, moved to the Unix epoch by the offset between the two clocks taken once when
the log opens (so they are monotonic, and Foxglove shows wall-clock dates).

Like the CSV log (:class:`~jetson.runtime.logs.cyclelog.BufferedSink`), :meth:`McapLog.append` only
queues the record; the JSON encoding and the Writer's work happen in :meth:`McapLog.drain`. The
runtime's own ``run.mcap`` is an McapLog in a writer process
(:class:`~jetson.runtime.logs.log_process.LogProcess`), fed with the loop's snapshots of each cycle
(:meth:`McapLog.accept`): the loop's thread only hands the record over.
Chunks are small (:data:`CHUNK_BYTES`, LZ4) so that closing one is short; SIGINT and SIGTERM are
held off during a drain in the main thread, so that Ctrl-C never leaves a half-written record;
:meth:`McapLog.close` writes the rest, the index and the summary. Should the writing not keep up,
at most :data:`MAX_BACKLOG_S` of cycles wait; later ones are dropped, counted, and said once as
the drops start.

While the run lasts the file is a valid MCAP data section up to its last flush (every
:data:`~jetson.runtime.logs.cyclelog.FLUSH_EVERY_S`: the chunk in progress is closed and written), with
no index or summary: a writer that is killed leaves such a file (the runtime's writer process,
when it is killed itself; a killed runtime only ends its pipe, and the writer closes the file),
which :func:`salvage` reads back and :func:`rebuild` turns into an indexed one (``clmr log repair``).
"""

from __future__ import annotations

import json
import math
import numbers
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from operator import attrgetter, itemgetter
from pathlib import Path
from typing import IO, Any, List, Tuple, cast, get_type_hints

from mcap.writer import CompressionType, Writer

from jetson.runtime.control_loop.cycle import COLUMNS, CycleRecord
from jetson.runtime.logs.cyclelog import BufferedSink, SpoolFile
from jetson.runtime.logs.log_schemas import (
    CYCLE_CHANNELS,
    DECODER_COUNTERS,
    EVENTS_TOPIC,
    LINK_COUNTERS_HZ,
    LINK_COUNTERS_SCHEMA,
    LINK_COUNTERS_TOPIC,
    LINK_STATS_COUNTERS,
    LOG,
    MESSAGE_ENCODING,
    PATH_TOPIC,
    SCENE_UPDATE,
    SCHEMA_ENCODING,
    Channel,
    counters_message,
    event_message,
    number_text,
    path_message,
    schema_bytes,
    stamp,
)
from jetson.runtime.logs.robot_urdf import URDF_SCHEMA, URDF_TOPIC, robot_urdf
from jetson.runtime.nav.nav_stamps import unix_offset_ns

CHUNK_BYTES = 8 * 1024  # closing a chunk (LZ4, its message index) costs about one record more
RECORD_COST_NS = 400_000  # a generous estimate of one cycle's messages (measured: bench/run_logs.py)
MAX_BACKLOG_S = 30.0  # records waiting beyond this many seconds of cycles are dropped (counted)
PATH_STEP_S = 0.05  # the reference path sampled this often
PATH_MAX_POINTS = 4000
PATH_SPAN_S = 60.0  # the span drawn for a run without a duration
LIBRARY = "clmr"
_HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_Encoded = List[Tuple[int, int, bytes]]  # (channel id, time ns, data)


class McapWriter:
    """The ``mcap`` Writer with the run log's schemas and channels registered (a channel on first use)."""

    def __init__(self, path: str | Path, metadata: Mapping[str, str] | None = None, *,
                 chunk_bytes: int = CHUNK_BYTES, autoflush_bytes: int = 0):
        self.path = Path(path)
        self._fh = SpoolFile(self.path)  # written at flush() (or past ``autoflush_bytes``, if > 0)
        self._autoflush = autoflush_bytes
        self._writer = Writer(cast(IO[bytes], self._fh),  # file-like enough: write, tell, flush
                              chunk_size=chunk_bytes, compression=CompressionType.LZ4)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0
        if metadata:
            self._writer.add_metadata("clmr.run", {str(k): str(v) for k, v in metadata.items()})

    def channel(self, topic: str, schema: Mapping[str, Any]) -> int:
        """The id of ``topic`` (registered with ``schema``, a JSON Schema titled by its name, if new)."""
        cid = self._channels.get(topic)
        if cid is None:
            name = schema["title"]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(name, SCHEMA_ENCODING,
                                                                         schema_bytes(schema))
            cid = self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, sid)
        return cid

    def copy_channel(self, channel: Any, schema: Any) -> int:
        """Register a channel read from another file (an ``mcap`` Channel record and its Schema
        record, or None for none) as it was; returns its id here."""
        sid = 0
        if schema is not None:
            have = self._schemas.get(schema.name)
            if have is None:
                have = self._schemas[schema.name] = self._writer.register_schema(schema.name, schema.encoding,
                                                                                 schema.data)
            sid = have
        cid = self._writer.register_channel(channel.topic, channel.message_encoding, sid,
                                            dict(channel.metadata))
        self._channels.setdefault(channel.topic, cid)
        return cid

    def add(self, messages: Iterable[tuple[int, int, bytes]]) -> None:
        """Add ``(channel id, time ns, data)`` messages (log time = publish time)."""
        add = self._writer.add_message
        n = 0
        for cid, ns, data in messages:
            add(cid, ns, data, ns)
            n += 1
        self.messages += n
        if self._autoflush and self._fh.pending > self._autoflush:
            self._fh.flush()

    def flush(self) -> None:
        """Close the chunk in progress and write everything so far to the file (no fsync)."""
        flush = getattr(self._writer, "flush", None)  # mcap >= 1.2; before, chunks close at their size
        if flush is not None:
            flush()
        else:
            self._fh.flush()

    def close(self) -> None:
        """The index and summary, then the file (fsync'd); the file is closed whatever happens."""
        try:
            self._writer.finish()
        finally:
            self._fh.close()


def _columns_getter(columns: Sequence[str]) -> Callable[[Sequence[Any]], tuple]:
    """A record's values of ``columns``, as a tuple (itemgetter: C speed)."""
    index = [COLUMNS.index(c) for c in columns]
    get = itemgetter(*index)
    return (lambda rec: (get(rec),)) if len(index) == 1 else get


class _CycleEncoder:
    """The per-cycle channels' messages of one CycleRecord."""

    def __init__(self, writer: McapWriter, channels: Sequence[Channel] = CYCLE_CHANNELS):
        self._plan = [(writer.channel(ch.topic, ch.schema), _columns_getter(ch.columns), ch)
                      for ch in channels]

    def record(self, rec: Sequence[Any], ns: int, out: _Encoded) -> None:
        sec, nsec = stamp(ns)
        texts = tuple(map(number_text, rec))  # each value once, though several channels show it
        for cid, get, ch in self._plan:
            data = ch.render(get(texts), sec, nsec) if ch.derive is None else ch.message(get(rec), sec, nsec)
            if data is not None:  # None: a foxglove.* message without a value this cycle (Channel.whole)
                out.append((cid, ns, data))


def path_points(trajectory: Any, duration_s: float) -> list[tuple[float, float]]:
    """The trajectory's (x, y) from 0 to ``duration_s`` (``PATH_SPAN_S`` if 0), at most
    ``PATH_MAX_POINTS`` points."""
    span = duration_s if duration_s > 0 else PATH_SPAN_S
    n = min(PATH_MAX_POINTS, max(2, int(math.ceil(span / PATH_STEP_S)) + 1))
    times = [span * i / (n - 1) for i in range(n)]
    ref = trajectory.sample_many(times)
    return list(zip((float(x) for x in ref.x), (float(y) for y in ref.y)))


class CycleSnapshots:
    """What is read of a cycle for the MCAP log as it ends, in the loop (the rest is the log's own
    work, in its idle time or its writer process): the cycle's Unix ns, its record, the
    supervisor's events since the last cycle as ``(mode, reason)``, the link counters every
    ``every`` cycles."""

    def __init__(self, events: list | None, counters: Callable[[], Sequence[int]] | None, every: int):
        self._events = events
        self._seen = len(events) if events is not None else 0
        self._counters = counters
        self._every = max(1, int(every))
        self._n = 0
        self._offset = unix_offset_ns()

    def take(self, rec: Sequence[Any], monotonic_ns: int) -> tuple[int, tuple, Any, Any]:
        events = None
        if self._events is not None and len(self._events) != self._seen:
            events = [(e.mode, e.reason) for e in self._events[self._seen:]]
            self._seen = len(self._events)
        counters = None
        if self._counters is not None and self._n % self._every == 0:
            counters = tuple(self._counters())
        self._n += 1
        return monotonic_ns + self._offset, tuple(rec), events, counters


def backlog_full(name: str, waiting: int) -> str:
    """The line said once as an MCAP log's full backlog starts dropping records."""
    return (f"runtime: {name}: {waiting} records wait to be written: later ones are dropped (counted) "
            "while the backlog is full (control goes on)")


class McapLog(BufferedSink):
    """The runtime's ``run.mcap`` sink: :meth:`append` per cycle in the loop, :meth:`drain` in its idle time.

    ``events``: the supervisor's event list (read, never changed: new entries are logged with the
    cycle that added them); ``counters``: a function returning the link counters in
    ``LINK_COUNTERS`` order, called every ``counters_every`` cycles in the loop; ``urdf``: the
    robot's URDF, written once with the first cycle.
    """

    item_cost_ns = RECORD_COST_NS
    flush_cost_ns = RECORD_COST_NS  # closing the chunk in progress and its write (measured: 70 us p50)

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None,
                 path_xy: Sequence[tuple[float, float]] | None = None, events: list | None = None,
                 counters: Callable[[], Sequence[int]] | None = None, counters_every: int = 10,
                 max_backlog: int = 30_000, report: Callable[[str], None] | None = None,
                 urdf: str | None = None):
        super().__init__(report)
        self.path = Path(path)
        self.name = self.path.name
        self._out = McapWriter(path, metadata)
        self._spool = self._out._fh
        self._cycles = _CycleEncoder(self._out)
        self._snap = CycleSnapshots(events, counters, counters_every)
        self._counters_id = self._out.channel(LINK_COUNTERS_TOPIC, LINK_COUNTERS_SCHEMA) if counters else -1
        self._events_id = self._out.channel(EVENTS_TOPIC, LOG) if events is not None else -1
        self._path_xy = list(path_xy) if path_xy else None
        self._urdf = urdf
        self._max_backlog = max(1, int(max_backlog))
        self.full = 0  # records not queued, the backlog full (counted by the loop's thread)
        self.unencodable = 0  # records that could not be encoded (counted by the writer's)
        self._out.flush()  # the header and the metadata at once

    @property
    def messages(self) -> int:
        return self._out.messages

    @property
    def dropped(self) -> int:
        """Records not written: the backlog was full, or could not be encoded."""
        return self.full + self.unencodable

    def append(self, rec: CycleRecord, monotonic_ns: int) -> None:
        """Queue one cycle's record, stamped with the cycle's deadline (host monotonic ns)."""
        if self._refused():
            return
        self._queue(self._snap.take(rec, monotonic_ns))

    def accept(self, item: tuple[int, Sequence[Any], Any, Any]) -> None:
        """Queue a :meth:`CycleSnapshots.take` taken elsewhere (by the loop, for the writer process)."""
        if not self._refused():
            self._queue(item)

    def _refused(self) -> bool:
        """The backlog is full (a drop, counted) or the log has failed (a cycle not logged)."""
        if len(self._pending) < self._max_backlog and not self.broken:
            return False
        self.rows += self.broken  # counted as not logged
        if not self.broken:
            self._drop()
        return True

    def _drop(self) -> None:
        """One record more not queued, the backlog full: counted, and said once when it starts."""
        self.full += 1
        if self.full == 1 and self.report is not None:
            self.report(backlog_full(self.name, len(self._pending)))

    def _format(self, item: tuple[int, CycleRecord, Any, Any]) -> _Encoded:
        try:
            return self._messages(*item)
        except Exception as exc:  # noqa: BLE001  the log never stops the robot's loop: the record is lost
            self.unencodable += 1
            self.error = self.error or f"a record could not be encoded: {exc!r}"
            return []

    def _messages(self, ns: int, rec: CycleRecord, new_events: Any, counters: Any) -> _Encoded:
        out: _Encoded = []
        if self._path_xy is not None:  # once, with the first cycle's time
            out.append((self._out.channel(PATH_TOPIC, SCENE_UPDATE), ns, path_message(ns, self._path_xy)))
            self._path_xy = None
        if self._urdf is not None:
            data = json.dumps({"data": self._urdf}, separators=(",", ":")).encode()
            out.append((self._out.channel(URDF_TOPIC, URDF_SCHEMA), ns, data))
            self._urdf = None
        self._cycles.record(rec, ns, out)
        if new_events:
            out.extend((self._events_id, ns, event_message(ns, mode, reason)) for mode, reason in new_events)
        if counters is not None:
            out.append((self._counters_id, ns, counters_message(counters)))
        return out

    def drain(self, until_ns: int, now=time.monotonic_ns) -> int:
        """As the CSV log's, with Ctrl-C and SIGTERM held off until the batch is in the Writer."""
        with signals_held():
            return super().drain(until_ns, now)

    def _write(self, batch: list[_Encoded]) -> None:
        try:
            for messages in batch:
                self._out.add(messages)
        except (OSError, ValueError):
            raise
        except Exception as exc:  # noqa: BLE001  a Writer fault: keep the loop, stop this log
            raise ValueError(f"the mcap Writer failed: {exc!r}") from exc

    def _flush(self) -> None:
        self._out.flush()

    def close(self) -> str:
        """Write the rest, the index and the summary; returns a problem to report ('' if none)."""
        super().close()
        problems = [f"{self.dropped} records dropped"] if self.dropped else []
        if self.error:
            lost = f": {self.not_logged} cycles not logged" if self.broken and self.not_logged else ""
            problems.append(self.error + lost)
        return f"{self.path.name}: {'; '.join(problems)}" if problems else ""

    def _finish(self) -> None:
        try:
            self._out.close()
        except Exception as exc:  # noqa: BLE001  reported by close(), never raised at the run's end
            self.fail(exc)


class signals_held:
    """SIGINT/SIGTERM held off until the block ends, then delivered to the handlers they had.

    In the main thread (where Python runs signal handlers) a handler of its own records what
    arrives during the block; afterwards the old handlers are restored and each signal recorded is
    raised again. (A signal mask would not do: in a process with other threads, rospy's or the
    publisher's, the kernel delivers the signal to one of them and Python still runs the handler
    in the main thread, inside the block.) Elsewhere, or for a handler not set from Python: no-op."""

    def __enter__(self) -> None:
        self._old: dict[int, Any] = {}
        self._caught: list[int] = []
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in _HELD_SIGNALS:
            old = signal.getsignal(sig)
            if old is not None:  # None: set outside Python, could not be restored
                self._old[sig] = signal.signal(sig, self._record)

    def _record(self, signum: int, frame: object) -> None:
        self._caught.append(signum)

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        for sig in dict.fromkeys(self._caught):  # each once, in the order they came
            signal.raise_signal(sig)


def link_counters(link: Any) -> Callable[[], tuple[int, ...]]:
    """A function returning the link's counters in ``LINK_COUNTERS`` order (LinkStats, DecoderStats)."""
    get_link, get_decoder = attrgetter(*LINK_STATS_COUNTERS), attrgetter(*DECODER_COUNTERS)
    return lambda: get_link(link.stats) + get_decoder(link.decoder.stats)


def _urdf_of(cfg: Any) -> str | None:
    """The robot's URDF from its config (None if it has no geometry to draw: never an error here)."""
    try:
        return robot_urdf(cfg.robot, cfg.motors.wheel_radius_m)
    except (AttributeError, TypeError, ValueError):
        return None


def run_log_settings(runtime: Any, duration_s: float) -> dict[str, Any]:
    """The MCAP log's arguments for a :class:`~jetson.runtime.control_loop.runner.Runtime`'s run: its
    metadata, its trajectory's path (if it follows one), its supervisor's events, its link's
    counters, its URDF."""
    cfg = runtime.cfg
    rate = cfg.runtime.loop.rate_hz
    ref = cfg.runtime.reference
    traj = runtime.trajectory
    meta = {"controller": cfg.controller, "port": runtime.port, "rate_hz": f"{rate:g}",
            "reference": ref.source, "trajectory": ref.trajectory if traj is not None else "",
            "mode": ref.mode, "duration_s": f"{duration_s:g}", "columns": ",".join(COLUMNS)}
    return {"metadata": meta, "path_xy": path_points(traj, duration_s) if traj is not None else None,
            "events": runtime.supervisor.events, "counters": link_counters(runtime.link),
            "counters_every": max(1, round(rate / LINK_COUNTERS_HZ)),
            "max_backlog": int(rate * MAX_BACKLOG_S), "report": getattr(runtime, "log", None),
            "urdf": _urdf_of(cfg)}


def run_log(path: str | Path, runtime: Any, duration_s: float) -> McapLog:
    """The ``run.mcap`` of a :class:`~jetson.runtime.control_loop.runner.Runtime`'s run, written in
    this process (the runtime's own is written by a process of its own:
    :mod:`~jetson.runtime.logs.log_process`)."""
    return McapLog(path, **run_log_settings(runtime, duration_s))


def _real(v: Any) -> Any:
    """``v`` if it is a real number (bool included), else NaN (null in the message)."""
    return v if isinstance(v, numbers.Real) else math.nan


def write_records(path: str | Path, rows: Iterable[Mapping[str, Any]], start_ns: int,
                  events: Iterable[tuple[float, str, str]] = (),
                  metadata: Mapping[str, str] | None = None,
                  path_xy: Sequence[tuple[float, float]] | None = None) -> dict[str, int]:
    """An MCAP file of records given as mappings by cycles.csv column name, ``t`` in s after
    ``start_ns`` (Unix ns), on the run log's channels: each channel of which a row has at least
    one column (a missing column, or a value that is not a number, is ``null`` on a ``clmr.*``
    channel, and leaves out that row's message on a ``foxglove.*`` one); ``events`` (``(t, mode,
    reason)``, in time order) on ``/events``; ``path_xy`` (if any) on ``/path/reference``, once,
    at the first row's time. Returns the message count per topic."""
    out = McapWriter(path, metadata, autoflush_bytes=1 << 22)
    counts: dict[str, int] = {}
    pending = iter(events)
    event = next(pending, None)
    nan = math.nan

    def add(topic: str, schema: Mapping[str, Any], ns: int, data: bytes) -> None:
        out.add(((out.channel(topic, schema), ns, data),))
        counts[topic] = counts.get(topic, 0) + 1

    try:
        for row in rows:
            ns = start_ns + int(round(float(row.get("t", 0.0)) * 1e9))
            if path_xy is not None:
                add(PATH_TOPIC, SCENE_UPDATE, ns, path_message(ns, path_xy))
                path_xy = None
            while event is not None and start_ns + int(round(event[0] * 1e9)) <= ns:
                ens = start_ns + int(round(event[0] * 1e9))
                add(EVENTS_TOPIC, LOG, ens, event_message(ens, event[1], event[2]))
                event = next(pending, None)
            sec, nsec = stamp(ns)
            for ch in CYCLE_CHANNELS:
                if any(c in row for c in ch.columns):
                    data = ch.message([_real(row.get(c, nan)) for c in ch.columns], sec, nsec)
                    if data is not None:
                        add(ch.topic, ch.schema, ns, data)
        for t, mode, reason in ([event] if event is not None else []) + list(pending):
            ens = start_ns + int(round(t * 1e9))
            add(EVENTS_TOPIC, LOG, ens, event_message(ens, mode, reason))
    finally:
        out.close()
    return counts


# -- a file that did not close: salvage and rebuild ---------------------------------------------------

REPAIR_CHUNK_BYTES = 256 * 1024  # a rebuilt file is written at once: larger chunks compress better
STATE_TOPIC = "/state"  # one message per cycle, with the cycle's run time ``t``


def indexed_problem(path: str | Path) -> str:
    """'' if ``path`` opens with the ``mcap`` package's indexed reader (its summary and
    statistics), else why not."""
    from mcap.reader import make_reader

    try:
        with Path(path).open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception as exc:  # noqa: BLE001  any failure of the reader is the answer
        return f"not closed: no index or summary (the indexed reader: {type(exc).__name__})"
    if summary is None or summary.statistics is None:
        return "not closed: no index or summary"
    return ""


def salvaged(path: str | Path) -> Iterator[Any]:
    """Every complete record of an MCAP file read in order, those inside chunks included, up to
    the first that is torn or corrupt (a chunk failing its CRC); the last item yielded is a str:
    why the reading stopped ('' at a proper end)."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    try:
        with Path(path).open("rb") as fh:
            for rec in StreamReader(fh, emit_chunks=True, record_size_limit=1 << 30).records:
                if isinstance(rec, Chunk):
                    yield from breakup_chunk(rec, validate_crc=True)
                else:
                    yield rec
    except Exception as exc:  # noqa: BLE001  a torn tail ends the reading, whatever the reader raises
        yield f"{type(exc).__name__}{f': {exc}' if str(exc) else ''}"
        return
    yield ""


def _csv_value(kind: type, text: Any) -> Any:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return math.nan
    return int(v) if kind is int and math.isfinite(v) else v


def rebuild(src: str | Path, dst: str | Path | None, csv_rows: Iterable[Mapping[str, str]] = (),
            start_ns: int = 0, metadata: Mapping[str, str] | None = None) -> dict[str, Any]:
    """An indexed MCAP at ``dst`` from every complete record of ``src`` (schemas, channels,
    messages, metadata as they were), then the cycles of ``csv_rows`` (``cycles.csv`` rows by
    column name, in order) later than the last ``/state`` message found, on the per-cycle
    channels, timed from that message (or from ``start_ns``, Unix ns of ``t = 0``, when there is
    none). ``dst=None``: only count. Returns ``cycles_mcap`` (``/state`` messages kept),
    ``cycles_csv`` (added from the CSV), ``messages``, ``last_t`` (the file's own last cycle) and
    ``stopped`` (why the reading of ``src`` stopped, '' at a proper end)."""
    from mcap.records import Channel as ChannelRecord
    from mcap.records import Message, Metadata, Schema

    out = McapWriter(dst, None, chunk_bytes=REPAIR_CHUNK_BYTES, autoflush_bytes=1 << 22) \
        if dst is not None else None
    schemas: dict[int, Any] = {}
    channels: dict[int, int] = {}  # the source's channel id -> the new one
    state_ids: set[int] = set()
    report: dict[str, Any] = {"cycles_mcap": 0, "cycles_csv": 0, "messages": 0, "last_t": None, "stopped": ""}
    last_state: tuple[int, bytes] | None = None
    try:
        for rec in salvaged(src) if Path(src).exists() else iter(["no file"]):
            if isinstance(rec, str):
                report["stopped"] = rec
            elif isinstance(rec, Message):
                cid = channels.get(rec.channel_id)
                if cid is None:
                    continue
                if out is not None:
                    out._writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    out.messages += 1
                report["messages"] += 1
                if rec.channel_id in state_ids:
                    report["cycles_mcap"] += 1
                    last_state = (rec.log_time, rec.data)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, ChannelRecord):
                schema = schemas.get(rec.schema_id)
                channels[rec.id] = out.copy_channel(rec, schema) if out is not None else rec.id
                if rec.topic == STATE_TOPIC:
                    state_ids.add(rec.id)
            elif isinstance(rec, Metadata) and out is not None:
                out._writer.add_metadata(rec.name, dict(rec.metadata))
        base_ns, base_t = start_ns, 0.0
        if last_state is not None:
            base_t = float(json.loads(last_state[1])["t"])
            base_ns = last_state[0] - int(round(base_t * 1e9))
            report["last_t"] = base_t
        kinds = get_type_hints(CycleRecord)
        for row in csv_rows:
            t = _csv_value(float, row.get("t"))
            if not math.isfinite(t) or (last_state is not None and t <= base_t + 1e-9):
                continue
            report["cycles_csv"] += 1
            if out is None:
                continue
            ns = base_ns + int(round(t * 1e9))
            sec, nsec = stamp(ns)
            for ch in CYCLE_CHANNELS:
                data = ch.message([_csv_value(kinds[c], row.get(c)) for c in ch.columns], sec, nsec)
                if data is not None:
                    out.add(((out.channel(ch.topic, ch.schema), ns, data),))
        if out is not None and metadata:
            out._writer.add_metadata("clmr.repair", {str(k): str(v) for k, v in metadata.items()})
    finally:
        if out is not None:
            out.close()
    return report
