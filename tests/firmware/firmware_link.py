"""The host end of the firmware's UART0 pty: pyserial + the Python protocol codec (PIL tests).

Its own module (not conftest.py) so that test modules import it by a name no other test folder uses.
"""

from __future__ import annotations

import collections
from collections.abc import Callable

import serial

import protocol as P
from tests.support.waiting import wait_for


class Link:
    """The host end of the firmware's UART0 pty: pyserial + the Python protocol codec."""

    def __init__(self, port: serial.Serial, first_seq: int = 0):
        self.port = port
        self.decoder = P.Decoder()
        self.encoder = P.Encoder(first_seq)  # a new host numbers its frames afresh
        self.received: list = []  # everything, in order
        self.pending: collections.deque = collections.deque()  # not yet looked at by wait_for

    def send(self, msg) -> int:
        """Send ``msg`` with this host's next seq; returns that seq."""
        seq = self.encoder.next_seq
        self.write(self.encoder.encode(msg))
        return seq

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def command(self, drive: int = 0, steer: int = 0, flags: int = 0) -> int:
        """Send a Command; returns its seq."""
        return self.send(P.Command(drive_duty=drive, steer_duty=steer, flags=flags))

    def pump(self) -> list:
        data = self.port.read(65536)
        new = self.decoder.feed(data) if data else []
        self.received += new
        self.pending.extend(new)
        return new

    def wait_for(self, pred: Callable[[object], bool], timeout_s: float = 2.0,
                 what: str = "a message that satisfies the test's predicate"):
        """The next message that satisfies pred (those before it are consumed); AssertionError on timeout."""
        def next_match():
            self.pump()
            while self.pending:
                m = self.pending.popleft()
                if pred(m):
                    return m
            return None

        return wait_for(next_match, timeout_s, f"{what} from the firmware", period_s=0.002)

    def feedback(self, timeout_s: float = 1.0) -> P.Feedback:
        """The next Feedback the firmware sends from now on (older queued ones are dropped)."""
        self.pump()
        self.pending = collections.deque(m for m in self.pending if not isinstance(m, P.Feedback))
        return self.wait_for(lambda m: isinstance(m, P.Feedback), timeout_s, "the next Feedback")

    def acked(self, seq: int, timeout_s: float = 1.0) -> P.Feedback:
        """The first Feedback that reports Command ``seq`` (or a later one) as accepted."""
        def reports(m) -> bool:
            return isinstance(m, P.Feedback) and ((m.last_cmd_seq - seq) & 0xFFFF) < 0x8000

        return self.wait_for(reports, timeout_s, f"a Feedback acknowledging Command {seq}")

    def handshake(self, config: P.Config | None = None) -> P.Hello:
        self.pump()
        self.pending.clear()
        self.send(P.Hello())
        hello = self.wait_for(lambda m: isinstance(m, P.Hello), what="the Hello reply")
        if config is not None:
            self.send(config)
            ack = self.wait_for(lambda m: isinstance(m, P.ConfigAck), what="the ConfigAck")
            assert ack.result == P.ConfigResult.OK, ack
        return hello

    def arm(self, drive: int = 0, steer: int = 0) -> int:
        self.command(0, 0, 0)
        seq = self.command(drive, steer, P.CommandFlags.ENABLE)
        fb = self.acked(seq)
        if not fb.status & P.Status.ARMED:
            fb = self.feedback()
        assert fb.status & P.Status.ARMED, P.Status(fb.status)
        return seq
