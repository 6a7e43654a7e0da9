"""The host end of the firmware's UART0 pty: pyserial + the Python protocol codec (PIL tests).

Its own module (not conftest.py) so that test modules import it by a name no other test folder uses.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Callable

import serial

import protocol as P


class Link:
    """The host end of the firmware's UART0 pty: pyserial + the Python protocol codec."""

    def __init__(self, port: serial.Serial):
        self.port = port
        self.decoder = P.Decoder()
        self.seq = 0
        self.received: list = []  # everything, in order
        self.pending: collections.deque = collections.deque()  # not yet looked at by wait_for

    def send(self, msg) -> None:
        self.write(P.encode(dataclasses.replace(msg, seq=self.seq & 0xFFFF)))
        self.seq += 1

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def command(self, drive: int = 0, steer: int = 0, flags: int = 0) -> int:
        """Send a Command; returns its seq."""
        seq = self.seq & 0xFFFF
        self.send(P.Command(drive_duty=drive, steer_duty=steer, flags=flags))
        return seq

    def pump(self) -> list:
        data = self.port.read(65536)
        new = self.decoder.feed(data) if data else []
        self.received += new
        self.pending.extend(new)
        return new

    def wait_for(self, pred: Callable[[object], bool], timeout_s: float = 2.0):
        """The next message that satisfies pred (those before it are consumed); AssertionError on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump()
            while self.pending:
                m = self.pending.popleft()
                if pred(m):
                    return m
            time.sleep(0.002)
        raise AssertionError(f"no matching message within {timeout_s} s (got {len(self.received)} in all)")

    def feedback(self, timeout_s: float = 1.0) -> P.Feedback:
        """The next Feedback the firmware sends from now on (older queued ones are dropped)."""
        self.pump()
        self.pending = collections.deque(m for m in self.pending if not isinstance(m, P.Feedback))
        return self.wait_for(lambda m: isinstance(m, P.Feedback), timeout_s)

    def acked(self, seq: int, timeout_s: float = 1.0) -> P.Feedback:
        """The first Feedback that reports Command ``seq`` (or a later one) as accepted."""
        def reports(m) -> bool:
            return isinstance(m, P.Feedback) and ((m.last_cmd_seq - seq) & 0xFFFF) < 0x8000

        return self.wait_for(reports, timeout_s)

    def handshake(self, config: P.Config | None = None) -> P.Hello:
        self.pump()
        self.pending.clear()
        self.send(P.Hello())
        hello = self.wait_for(lambda m: isinstance(m, P.Hello))
        if config is not None:
            self.send(config)
            ack = self.wait_for(lambda m: isinstance(m, P.ConfigAck))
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
