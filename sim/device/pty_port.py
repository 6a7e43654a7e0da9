"""A pseudo-terminal that stands in for the board's serial port, at a stable path that can vanish.

The device owns the master side; a user opens :attr:`PtyPort.path` with pyserial exactly like
``/dev/ttyACM0``. That path is a symlink (like udev's ``/dev/serial/by-id/...``) to the current
``/dev/pts/N``, so the port can *vanish* (master closed: the opener's reads and writes fail, the
path disappears) and *come back* (a new pty behind the same path).

The slave is put in raw mode at creation (no echo, no line editing) and the device keeps one
slave descriptor open itself, so that nothing is echoed or line-buffered before the user opens it,
and a user closing (or being killed) does not hang up the master. Writes to the master never
block: :meth:`write` says how many bytes the pty took (the caller queues or drops the rest).
"""

from __future__ import annotations

import errno
import fcntl
import os
import struct
import tempfile
import termios
import tty
from pathlib import Path

TIOCPKT_FLUSHREAD = 0x01  # packet-mode status bit: the slave flushed its input (tcflush TCIFLUSH)


class PtyPort:
    """One pty pair behind a stable symlink ``path``; ``fd`` is the master (non-blocking) or -1."""

    def __init__(self, name: str = "ttyCLMR0", directory: str | os.PathLike | None = None) -> None:
        self._own_dir = directory is None
        self.directory = Path(tempfile.mkdtemp(prefix="clmr-dev-") if directory is None else directory)
        self.path = str(self.directory / name)
        self.fd = -1
        self._slave_fd = -1
        self.pty_path = ""
        self.opened = 0  # times a pty was created behind the path
        self.flushes = 0  # input flushes by the opener (pyserial does one on every open)
        self.appear()

    @property
    def present(self) -> bool:
        return self.fd >= 0

    def appear(self) -> None:
        """Create a pty and point the stable path at its slave (no-op when present)."""
        if self.present:
            return
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        # packet mode: a master read starts with a status byte, so the opener's input flush
        # (pyserial flushes on open, when a real Mega resets through DTR) is visible here
        fcntl.ioctl(master, termios.TIOCPKT, struct.pack("i", 1))
        os.set_blocking(master, False)
        self.fd, self._slave_fd = master, slave
        self.pty_path = os.ttyname(slave)
        tmp = f"{self.path}.new"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.pty_path, tmp)
        os.replace(tmp, self.path)  # atomic: an opener sees the old link or the new one
        self.opened += 1

    def vanish(self) -> None:
        """Close the pty and remove the path: the opener's I/O fails, reopening finds no such file."""
        if os.path.lexists(self.path):
            os.unlink(self.path)
        for fd in (self.fd, self._slave_fd):
            if fd >= 0:
                os.close(fd)
        self.fd = self._slave_fd = -1

    def read(self, limit: int = 65536) -> bytes:
        """All bytes the opener wrote so far (empty when none or vanished); counts input flushes."""
        if self.fd < 0:
            return b""
        parts = []
        while True:
            try:
                packet = os.read(self.fd, limit)
            except BlockingIOError:
                break
            except OSError as exc:  # EIO: no slave open (cannot happen while we hold one)
                if exc.errno in (errno.EIO, errno.EAGAIN):
                    break
                raise
            if not packet:
                break
            if packet[0] == 0:  # TIOCPKT_DATA
                parts.append(packet[1:])
            elif packet[0] & TIOCPKT_FLUSHREAD:
                self.flushes += 1
        return b"".join(parts)

    def write(self, data: bytes) -> int:
        """Write without blocking; returns how many bytes the pty took (0 when full or vanished)."""
        if not data or self.fd < 0:
            return 0
        try:
            return os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError as exc:
            if exc.errno == errno.EIO:
                return 0
            raise

    def close(self) -> None:
        """Vanish for good and remove the temporary directory."""
        self.vanish()
        if self._own_dir:
            try:
                os.rmdir(self.directory)
            except OSError:
                pass

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
