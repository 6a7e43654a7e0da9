"""The far end of a serial port, played by the test over a raw pseudo-terminal pair."""

from __future__ import annotations

import os
import tty
from pathlib import Path

from protocol import Decoder, Encoder


class Pty:
    """A raw pseudo-terminal pair: the test holds the master side, a client opens ``path``.

    With ``link_dir``, ``path`` is a symlink there (a stable name that vanishes with the port, like
    udev's); otherwise it is the slave's own device path. The slave stays open so the path stays valid.
    """

    def __init__(self, link_dir: Path | None = None) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self._link = None
        if link_dir is not None:
            self._link = str(Path(link_dir) / "ttyPEER")
            os.symlink(self.path, self._link)
            self.path = self._link

    def write(self, data: bytes) -> None:
        """All of ``data`` (waits while the pty's buffer is full)."""
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                os.set_blocking(self.master, True)
                view = view[os.write(self.master, view):]
                os.set_blocking(self.master, False)

    def read(self) -> bytes:
        """What the client wrote since the last read (b"" if nothing)."""
        try:
            return os.read(self.master, 65536)
        except BlockingIOError:
            return b""

    def close(self) -> None:
        """The port vanishes: the link (if any) is removed and both ends are closed."""
        if self._link is not None and os.path.lexists(self._link):
            os.unlink(self._link)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class ProtocolPeer(Pty):
    """A :class:`Pty` that speaks the protocol: messages in decoded, messages out stamped with this
    peer's own sequence numbers (``protocol.Encoder``)."""

    def __init__(self, link_dir: Path | None = None, first_seq: int = 0) -> None:
        super().__init__(link_dir)
        self.decoder = Decoder()
        self.encoder = Encoder(first_seq)

    def frame(self, msg) -> bytes:
        """The frame of ``msg`` with this peer's next seq (for tests that splice raw bytes in)."""
        return self.encoder.encode(msg)

    def send(self, *msgs) -> None:
        """Each message framed with the next seq, written in one go."""
        self.write(b"".join(self.frame(m) for m in msgs))

    def messages(self) -> list:
        """The messages the client sent since the last call."""
        return self.decoder.feed(self.read())
