"""A minimal host for the device tests: pyserial on the device's pty, the protocol codec."""

from __future__ import annotations

import time
from collections.abc import Callable

import serial

from protocol import Command, CommandFlags, Config, ConfigAck, Decoder, Encoder, Feedback, Hello
from tests.support.waiting import wait_for


class Host:
    """Talks to a device port like the runtime does (no runtime logic: the tests drive it)."""

    def __init__(self, path: str) -> None:
        self.ser = serial.Serial(path, 1_000_000, timeout=0)
        self.dec = Decoder()
        self.enc = Encoder()
        self.received: list = []

    def send(self, msg) -> int:
        seq = self.enc.next_seq
        self.ser.write(self.enc.encode(msg))
        return seq

    def pump(self, seconds: float = 0.0) -> list:
        """Read for ``seconds`` (at least once); returns and records what arrived."""
        end = time.monotonic() + seconds
        got: list = []
        while True:
            got += self.dec.feed(self.ser.read(65536))
            if time.monotonic() >= end:
                break
            time.sleep(0.0005)  # the pump's poll period
        self.received += got
        return got

    def until(self, pred: Callable[[object], bool], timeout: float = 2.0,
              what: str = "a message that satisfies the test's predicate"):
        """The first message satisfying ``pred`` that arrives within ``timeout`` (AssertionError if none)."""
        def arrived():
            return next(filter(pred, self.pump(0.002)), None)

        return wait_for(arrived, timeout, f"{what} from the device", period_s=0)

    def handshake(self, **config) -> ConfigAck:
        """Hello then Config; a 1 s watchdog unless given (a loaded CI machine can stall a test's host)."""
        config.setdefault("watchdog_ms", 1000)
        self.ser.write(b"\x00")  # PROTOCOL.md 5: a delimiter first ends whatever garbage came before
        self.send(Hello())
        self.until(lambda m: isinstance(m, Hello), what="the Hello reply")
        self.send(Config(**config))
        return self.until(lambda m: isinstance(m, ConfigAck), what="the ConfigAck")

    def arm(self) -> Feedback:
        self.send(Command(flags=0))
        self.send(Command(flags=int(CommandFlags.ENABLE)))
        return self.until(lambda m: isinstance(m, Feedback) and m.status & 1, what="a Feedback with ARMED")

    def close(self) -> None:
        self.ser.close()
