"""Link manager: the serial link to the Mega (or the SIL device), never blocking the loop.

:meth:`Link.poll` is called once per cycle and does a bounded, non-blocking amount of work:

``CLOSED`` -(open any pyserial URL)-> ``HELLO`` -(compatible Hello back)-> ``CONFIG``
-(ConfigAck ok or clamped)-> ``UP``.

A vanished port (read/write error), a dead link (no valid frame for ``dead_after_ms``), a
handshake timeout or an incompatible peer closes the port; it is reopened after a backoff that
doubles from ``backoff_initial_s`` to ``backoff_max_s``. The link never arms anything: arming is
the supervisor's, and only through the safe start sequence once the link is ``UP`` again.

A port that cannot be opened is logged at once with the OS's reason, then again at most every
``OPEN_REPORT_EVERY_S`` while retrying. A device path is opened with an exclusive lock (pyserial's
``exclusive``: ``flock``); a port another process holds is named as such, with that process.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

import serial

from jetson.runtime.configuration.settings import LinkConfig
from jetson.runtime.control_loop.rates import RateTable
from protocol import (
    Command,
    Config,
    ConfigAck,
    ConfigResult,
    Decoder,
    EncodeError,
    Encoder,
    Feedback,
    Hello,
    IncompatiblePeer,
    Status,
    check_hello,
)

HOST_SEEN = int(Status.HOST_SEEN)  # a plain int: an IntFlag & costs microseconds (once per frame)

HOST_VERSION = (0, 1, 0)
READ_CHUNK = 4096
OPEN_REPORT_EVERY_S = 5.0  # a port that stays unopenable is reported again this often


def _nonblocking_fd(port: Any) -> int | None:
    """The descriptor of a port opened non-blocking (pyserial's posix ports are), else None."""
    try:
        fd = port.fileno()
        return fd if isinstance(fd, int) and fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_NONBLOCK else None
    except (AttributeError, OSError, ValueError, TypeError, serial.SerialException):
        return None


class PortBusy(serial.SerialException):
    """The port is held (locked) by another process."""


class LinkState(Enum):
    CLOSED = "closed"
    HELLO = "hello"
    CONFIG = "config"
    UP = "up"


@dataclass
class LinkStats:
    opens: int = 0
    open_failures: int = 0
    handshakes: int = 0  # links brought UP
    reconnects: int = 0  # links brought UP after the first
    disconnects: int = 0  # UP links lost
    handshake_timeouts: int = 0
    incompatible: int = 0
    config_clamped: int = 0
    config_rejected: int = 0
    mcu_restarts: int = 0  # the MCU forgot the host behind an open port (handshaken again)
    write_errors: int = 0
    encode_errors: int = 0  # messages refused by the encoder (a value outside its wire range)
    partial_writes: int = 0
    output_discards: int = 0  # backlogs of our writes dropped (a command_lag trip: the stop goes first)
    bytes_in: int = 0
    bytes_out: int = 0
    last_error: str = ""
    outages_s: list = field(default_factory=list)  # UP-lost to UP-again durations

    def as_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in self.__dict__.items() if k != "outages_s"}
        d["max_outage_s"] = max(self.outages_s, default=0.0)
        return d


def port_holders(path: str) -> list[str]:
    """'pid N (command)' of the processes holding an flock on the device ``path`` (Linux /proc/locks)."""
    try:
        st = os.stat(path)
        with open("/proc/locks") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return []
    node = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    pids = sorted({f[4] for f in map(str.split, lines) if len(f) > 5 and f[1] == "FLOCK" and f[5] == node})
    return [f"pid {pid} ({_command(pid)})" for pid in pids]


def _command(pid: str) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace").strip()[:80] or "?"
    except OSError:
        return "?"


def _lock(port: serial.SerialBase, url: str) -> None:
    """flock the port's descriptor exclusively, where pyserial did not (PortBusy if it is held)."""
    try:
        fcntl.flock(port.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (AttributeError, ValueError, TypeError, serial.SerialException):
        return  # no descriptor (a URL handler): nothing to lock
    except OSError as exc:
        port.close()
        raise PortBusy(exc.errno, busy_message(url)) from exc


def busy_message(url: str) -> str:
    holders = port_holders(url)
    return f"{url} is in use by another process" + (f": {', '.join(holders)}" if holders else
                                                    " (it holds the port's exclusive lock)")


def open_port(url: str, baud: int) -> serial.SerialBase:
    """Open a device path or pyserial URL non-blocking (reads return what is there, writes never wait).

    A device path is locked exclusively (``flock``, as pyserial's ``exclusive=True``): a second
    runtime, or any tool that takes the lock, cannot write to the same Mega. PortBusy names the
    process holding it.
    """
    kwargs: dict[str, Any] = {"baudrate": baud, "timeout": 0, "write_timeout": 0}
    if "://" in url:
        return serial.serial_for_url(url, **kwargs)
    try:
        port = serial.serial_for_url(url, exclusive=True, **kwargs)
    except ValueError:  # this platform's pyserial has no exclusive access: lock it ourselves
        port = serial.serial_for_url(url, **kwargs)
        _lock(port, url)
    except serial.SerialException as exc:
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES) and "lock" in str(exc):
            raise PortBusy(exc.errno, busy_message(url)) from exc
        raise
    return port


class McuLink(Protocol):
    """What the runtime's loop (:mod:`jetson.runtime.control_loop.runner`) and the on-blocks session
    (:mod:`jetson.bringup.session`) use of their link to the MCU; :class:`Link` is the one."""

    port: Any  # the open pyserial port, None while closed
    peer: Hello | None  # the MCU's Hello of the handshake
    applied: ConfigAck | None  # the configuration the MCU applied
    fatal: str  # why reconnecting cannot help ('' while it can)
    encoder: Encoder  # its ``next_seq`` is the seq of the next message sent
    decoder: Decoder
    stats: LinkStats

    @property
    def up(self) -> bool:
        """Handshaken: Commands may be sent."""

    def poll(self, now: int | None = None) -> list:
        """Advance the connection; the messages received since the last poll."""

    def await_bytes(self, until_ns: int) -> None:
        """Idle until ``until_ns``, reading what arrives (for the next poll)."""

    def read_arrived(self) -> None:
        """Read what has arrived, without waiting (for the next poll)."""

    def arrival_ns(self, msg: Any) -> int:
        """Host time of the read that brought ``msg``."""

    def send(self, msg: Any, now: int | None = None) -> int | None:
        """Send one message with the next seq; the seq, or None if not sent."""

    def discard_output(self) -> None:
        """Drop the backlog of our writes (the next frame goes out first)."""

    def config_message(self) -> Config:
        """The Config of the handshake."""

    def lost_for_s(self, now: int) -> float:
        """How long the link that was up has been lost (s; 0 while up, or before it ever was)."""

    def report(self, now: int) -> dict[str, Any]:
        """The counters for the summary, an outage still going on included."""

    def close(self) -> None:
        """Close the port on purpose (end of run)."""


class Link:
    def __init__(self, url: str, cfg: LinkConfig, rates: RateTable, drive_cpr: int, steer_cpr: int,
                 log: Callable[[str], None] = print, opener: Callable[[str, int], Any] = open_port,
                 clock: Callable[[], int] = time.monotonic_ns):
        self.url = url
        self.clock = clock  # host ns: read stamps, timeouts (a test's clock for an in-process port)
        self.cfg = cfg
        self.rates = rates
        self.drive_cpr = drive_cpr
        self.steer_cpr = steer_cpr
        self.log = log
        self.opener = opener
        self.decoder = Decoder()
        self.encoder = Encoder()
        self.stats = LinkStats()
        self.state = LinkState.CLOSED
        self.port: Any = None
        self.peer: Hello | None = None
        self.applied: ConfigAck | None = None
        self.last_rx_ns = 0
        self._fd: int | None = None  # the port's descriptor, if non-blocking (read and written directly)
        self.read_ns = 0
        self._early: list = []  # read while the loop idled (await_bytes, read_arrived), for the next poll
        self._arrival: dict[int, int] = {}  # id(message) -> host ns of the read that brought it
        self._retry_at_ns = 0
        self._backoff_s = cfg.backoff_initial_s
        self._deadline_ns = 0
        self._attempts = 0
        self._down_since_ns: int | None = None
        self._up_ns = 0
        self._open_reported_ns: int | None = None  # when an open failure was last logged
        self._open_error = ""
        self.fatal = ""  # set when the peer is incompatible: reconnecting will not help

    @property
    def up(self) -> bool:
        return self.state is LinkState.UP

    # -- connection ------------------------------------------------------------------------------

    def _close(self, why: str, now: int) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001 - a vanished port may fail to close; it is gone anyway
                pass
        if self.state is LinkState.UP:
            self.stats.disconnects += 1
            self._down_since_ns = now
            self.log(f"link: lost ({why}); reconnecting")
        self.port = None
        self._fd = None
        self.state = LinkState.CLOSED
        self.stats.last_error = why
        self._retry_at_ns = now + int(self._backoff_s * 1e9)
        self._backoff_s = min(self._backoff_s * 2, self.cfg.backoff_max_s)

    def lost_for_s(self, now: int) -> float:
        """How long the link that was up has been lost (s; 0 while up, or before it ever was)."""
        return 0.0 if self._down_since_ns is None else (now - self._down_since_ns) * 1e-9

    def report(self, now: int) -> dict[str, Any]:
        """The link's counters for the summary, an outage still going on counted in ``max_outage_s``
        (and as ``outage_ongoing_s``), with the open attempts made meanwhile (``open_failures``)."""
        d = self.stats.as_dict()
        ongoing = self.lost_for_s(now)
        d["outage_ongoing_s"] = ongoing
        d["max_outage_s"] = max(d["max_outage_s"], ongoing)
        return d

    def close(self) -> None:
        """Close the port on purpose (end of run): no reconnect message, no disconnect counted."""
        if self.state is LinkState.UP:
            self.state = LinkState.CONFIG
        self._close("closed by the host", self.clock())

    def _write(self, frame: bytes) -> int | None:
        """Write ``frame`` without blocking: one ``write`` system call on a non-blocking descriptor
        (what the OS took; 0 with its buffer full), else pyserial's. pyserial's non-blocking write
        retries a full buffer in a busy loop until the peer reads: a peer that stops reading would
        hold the loop inside it."""
        if self._fd is None:
            return self.port.write(frame)
        try:
            return os.write(self._fd, frame)
        except BlockingIOError:
            return 0

    def _send_raw(self, frame: bytes, now: int) -> bool:
        try:
            n = self._write(frame)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.stats.write_errors += 1
            self._close(f"write failed: {exc}", now)
            return False
        n = len(frame) if n is None else n
        self.stats.bytes_out += n
        if n < len(frame):
            self.stats.partial_writes += 1  # the peer resynchronises at the next delimiter
            return False
        return True

    def send(self, msg: Any, now: int | None = None) -> int | None:
        """Encode and send one message with the next seq; returns the seq, or None if not sent."""
        if self.port is None:
            return None
        seq = self.encoder.next_seq
        try:
            frame = self.encoder.encode(msg)
        except EncodeError as exc:  # counted and dropped: a bad value never stops the loop
            self.stats.encode_errors += 1
            self.stats.last_error = f"not sent: {exc}"
            return None
        return seq if self._send_raw(frame, self.clock() if now is None else now) else None

    def discard_output(self) -> None:
        """Drop what the OS still holds of our writes (Commands queued behind a flood), then send a
        frame delimiter, so that the next frame goes out first and starts on a frame boundary (a
        lone 0x00 is an empty frame: ignored by every decoder)."""
        if self.port is None:
            return
        try:
            self.port.reset_output_buffer()
            self._write(b"\x00")
        except (serial.SerialException, OSError, ValueError, AttributeError) as exc:
            self.stats.last_error = f"discarding the output failed: {exc}"
            return
        self.stats.output_discards += 1

    @staticmethod
    def _hello() -> Hello:
        return Hello(fw_major=HOST_VERSION[0], fw_minor=HOST_VERSION[1], fw_patch=HOST_VERSION[2])

    def _start_hello(self, now: int) -> None:
        self.state = LinkState.HELLO
        self._deadline_ns = now + int(self.cfg.handshake_timeout_s * 1e9)
        self.send(self._hello(), now)

    def _start_config(self, now: int) -> None:
        self.state = LinkState.CONFIG
        self._deadline_ns = now + int(self.cfg.handshake_timeout_s * 1e9)
        self.send(self.config_message(), now)

    def config_message(self) -> Config:
        return Config(watchdog_ms=self.rates.watchdog_ms, feedback_period_us=self.rates.feedback_period_us,
                      pwm_hz=self.cfg.pwm_hz, drive_cpr=self.drive_cpr, steer_cpr=self.steer_cpr,
                      telemetry_relay=int(self.cfg.telemetry_relay))

    def _try_open(self, now: int) -> None:
        if now < self._retry_at_ns or self.fatal:
            return
        try:
            self.port = self.opener(self.url, self.cfg.baud)
            self.port.reset_input_buffer()
            self._fd = _nonblocking_fd(self.port)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.port = None
            self.stats.open_failures += 1
            self._report_open_failure(str(exc), now)
            self._close(f"open failed: {exc}", now)
            return
        if self._open_reported_ns is not None:
            self.log(f"link: {self.url} opened after {self.stats.open_failures} failed attempts")
            self._open_reported_ns = None
        self.stats.opens += 1
        self.decoder.reset()
        self._attempts = 1
        self._start_hello(now)

    def _report_open_failure(self, why: str, now: int) -> None:
        """Log at once, then again at most every OPEN_REPORT_EVERY_S (or when the reason changes)."""
        last = self._open_reported_ns
        if last is None or why != self._open_error or now - last >= OPEN_REPORT_EVERY_S * 1e9:
            again = "" if last is None else f" (still, after {self.stats.open_failures} attempts)"
            self.log(f"link: cannot open {self.url}: {why}{again}; retrying")
            self._open_reported_ns, self._open_error = now, why
        self.stats.last_error = why

    # -- the per-cycle work ----------------------------------------------------------------------

    def await_bytes(self, until_ns: int) -> None:
        """Idle until ``until_ns``, reading bytes as soon as they arrive.

        The clock sync (``McuClock``) needs each FEEDBACK's arrival time; a loop that read the port
        only at its deadlines would stamp every frame with the deadline and never see the true
        phase of the MCU's sampling. Messages read here are returned by the next :meth:`poll`.
        A port without a file descriptor (some pyserial URLs) just sleeps.
        """
        while self.port is not None:
            timeout = (until_ns - time.monotonic_ns()) * 1e-9
            if timeout <= 0:
                return
            if not self._read_ready(timeout):
                break
        rest = (until_ns - time.monotonic_ns()) * 1e-9
        if rest > 0:
            time.sleep(rest)

    def read_arrived(self) -> None:
        """Read the bytes that have arrived, without waiting: the loop's spin before its deadline
        calls it over and over (``FixedRateClock.wait``'s ``watch``), so that a Feedback arriving
        then is stamped at its arrival and decoded before the cycle. Returned by the next :meth:`poll`."""
        if self.port is not None:
            self._read_ready(0.0)

    def _read_ready(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the port to be readable, then read it (for the next poll).
        False: nothing more to wait for (timed out, readable with nothing to read, or a port
        without a descriptor that select takes)."""
        try:
            ready, _, _ = select.select([self.port.fileno()], [], [], timeout_s)
        except (OSError, ValueError, TypeError, AttributeError, serial.SerialException):
            return False
        if not ready:
            return False
        before = self.stats.bytes_in
        self._early += self._read(self.clock())
        return self.stats.bytes_in != before  # readable but nothing came: don't spin on it

    def arrival_ns(self, msg: Any) -> int:
        """Host time of the read that brought ``msg`` (a message of the last :meth:`poll`)."""
        return self._arrival.get(id(msg), self.read_ns)

    def poll(self, now: int | None = None) -> list:
        """Advance the connection and return the messages received since the last poll."""
        now = self.clock() if now is None else now
        if self.state is LinkState.CLOSED:
            self._early = []
            self._try_open(now)
            if self.port is None:
                return []
        early, self._early = self._early, []
        self._arrival = {id(m): self._arrival[id(m)] for m in early if id(m) in self._arrival}
        msgs = early + self._read(now)
        if self.port is None:
            return []
        if self.state is LinkState.UP:
            if now - self.last_rx_ns > self.rates.dead_us * 1000:
                self._close(f"no valid frame for {self.cfg.dead_after_ms:g} ms", now)
                return []
            if self._forgot_host(msgs, now):  # the MCU restarted behind an open port: handshake again
                self.stats.mcu_restarts += 1
                self.stats.disconnects += 1
                self._down_since_ns = now
                self.log("link: the MCU no longer knows the host (restarted?); handshaking again")
                self._attempts = 1
                self._start_hello(now)
                return []
            return msgs
        self._handshake(msgs, now)
        return [m for m in msgs if isinstance(m, Feedback)] if self.up else []

    def _forgot_host(self, msgs: list, now: int) -> bool:
        """A FEEDBACK without Status.HOST_SEEN, well after the handshake: the MCU lost our Hello."""
        grace = now - self._up_ns > self.cfg.handshake_timeout_s * 1e9
        return grace and any(isinstance(m, Feedback) and not m.status & HOST_SEEN for m in msgs)

    def _read_chunk(self) -> bytes:
        """Up to READ_CHUNK bytes that have arrived: one ``read`` system call on a non-blocking
        descriptor (pyserial's read adds a select and a Python loop: once per cycle), else pyserial."""
        if self._fd is None:
            return self.port.read(READ_CHUNK)
        try:
            return os.read(self._fd, READ_CHUNK)
        except BlockingIOError:
            return b""

    def _read(self, now: int) -> list:
        try:
            data = chunk = self._read_chunk()
            while len(chunk) == READ_CHUNK:
                chunk = self._read_chunk()
                data += chunk
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            self._close(f"read failed: {exc}", now)
            return []
        self.read_ns = self.clock()  # after the read: no byte of ``data`` arrived later
        if not data:
            return []
        self.stats.bytes_in += len(data)
        msgs = self.decoder.feed(data)
        for m in msgs:
            self._arrival[id(m)] = self.read_ns
        if msgs:
            self.last_rx_ns = now
        return msgs

    def _handshake(self, msgs: list, now: int) -> None:
        for m in msgs:
            if self.state is LinkState.HELLO and isinstance(m, Hello):
                try:
                    check_hello(m)
                except IncompatiblePeer as exc:
                    self.stats.incompatible += 1
                    self.fatal = str(exc)
                    self.log(f"link: {exc}")
                    self._close("incompatible peer", now)
                    return
                self.peer = m
                self._attempts = 1
                # The peer's Hello may be its boot Hello (a Mega resets when its port opens and
                # ignores input while booting), not an answer to ours: say Hello once more, so
                # the MCU has surely seen the host before it is asked to arm.
                self.send(self._hello(), now)
                self._start_config(now)
            elif self.state is LinkState.CONFIG and isinstance(m, ConfigAck):
                if m.result == ConfigResult.BUSY:  # still armed from a previous host: disarm, retry
                    self.send(Command(flags=0), now)
                    self._start_config(now)
                    continue
                if m.result == ConfigResult.REJECTED:
                    self.stats.config_rejected += 1
                    self.fatal = f"the MCU rejected the configuration {self.config_message()}"
                    self.log(f"link: {self.fatal}")
                    self._close("config rejected", now)
                    return
                if m.result == ConfigResult.CLAMPED:
                    self.stats.config_clamped += 1
                    self.log(f"link: the MCU clamped the configuration: {m}")
                self.applied = m
                self._up(now)
                return
        if self.state is not LinkState.UP and now > self._deadline_ns:
            if self._attempts < self.cfg.handshake_retries:
                self._attempts += 1
                (self._start_hello if self.state is LinkState.HELLO else self._start_config)(now)
            else:
                self.stats.handshake_timeouts += 1
                self._close(f"no answer to {self.state.value} in {self.cfg.handshake_timeout_s:g} s", now)

    def _up(self, now: int) -> None:
        self.state = LinkState.UP
        self._up_ns = now
        self.last_rx_ns = now
        self._backoff_s = self.cfg.backoff_initial_s
        self.stats.handshakes += 1
        if self.stats.handshakes > 1:
            self.stats.reconnects += 1
        if self._down_since_ns is not None:
            outage = (now - self._down_since_ns) * 1e-9
            self.stats.outages_s.append(outage)
            self.log(f"link: up again after {outage * 1000:.0f} ms")
            self._down_since_ns = None
