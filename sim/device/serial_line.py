"""One direction of the serial link between host and device: fault injection and wire time.

Bytes entering a :class:`LinkDirection` may be dropped or get a bit flipped (per-byte
probabilities), are delayed by a fixed latency plus uniform jitter (order is kept, as on a real
wire), and, with a baud rate, leave no faster than the wire carries them; with a sender buffer
(the MCU's transmit ring), a chunk that does not fit behind the bytes still waiting is refused
whole, as the firmware's ``host_write`` / ``relay_write`` do; with a frame time, bytes are handed
over only at frame boundaries (USB full-speed frames of the Mega's USB-serial bridge). A silent
link (an outage) loses everything pushed into it.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass


@dataclass
class LinkCounters:
    """What one direction did to the bytes it carried."""

    bytes_in: int = 0
    bytes_out: int = 0
    dropped: int = 0  # lost by the drop rate
    corrupted: int = 0  # one bit flipped
    lost_silent: int = 0  # lost to an outage or a vanished port
    overflow: int = 0  # whole chunks refused because the sender's buffer was full (wire time only)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class LinkDirection:
    """A FIFO of byte chunks, each due at a time (seconds on the device's monotonic clock)."""

    def __init__(self, seed: int, *, drop_rate: float = 0.0, corrupt_rate: float = 0.0,
                 latency_s: float = 0.0, jitter_s: float = 0.0, baud: int = 0,
                 bits_per_byte: int = 10, buffer_bytes: int = 0, frame_s: float = 0.0) -> None:
        self._rng = random.Random(seed)
        self.counters = LinkCounters()
        self._queue: deque[tuple[float, bytes, float]] = deque()  # (due, bytes, due of the first byte)
        self._last_due = 0.0
        self._wire_free = 0.0
        self.silent = False
        self.buffer_bytes = buffer_bytes
        self.configure(drop_rate=drop_rate, corrupt_rate=corrupt_rate, latency_s=latency_s,
                       jitter_s=jitter_s, baud=baud, bits_per_byte=bits_per_byte, frame_s=frame_s)

    def configure(self, *, drop_rate: float, corrupt_rate: float, latency_s: float, jitter_s: float,
                  baud: int, bits_per_byte: int, frame_s: float = 0.0) -> None:
        """Change the fault rates, latency and wire rate (bytes already queued keep their times)."""
        self.drop_rate = drop_rate
        self.corrupt_rate = corrupt_rate
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.byte_time_s = bits_per_byte / baud if baud > 0 else 0.0
        self.frame_s = frame_s  # > 0: bytes are handed over only at these boundaries (USB frames)

    def _mangle(self, data: bytes) -> bytes:
        if self.drop_rate <= 0.0 and self.corrupt_rate <= 0.0:
            return data
        rnd = self._rng.random
        out = bytearray()
        for b in data:
            if rnd() < self.drop_rate:
                self.counters.dropped += 1
                continue
            if rnd() < self.corrupt_rate:
                b ^= 1 << self._rng.randrange(8)
                self.counters.corrupted += 1
            out.append(b)
        return bytes(out)

    def push(self, now: float, data: bytes, since: float | None = None) -> None:
        """Bytes that entered the link at ``now`` (or evenly over ``since .. now``, see :meth:`pop_spans`)."""
        if not data:
            return
        self.counters.bytes_in += len(data)
        if self.byte_time_s > 0.0 and self.buffer_bytes > 0:
            backlog = max(0.0, self._wire_free - now) / self.byte_time_s
            if backlog + len(data) > self.buffer_bytes + 1e-9:  # the sender's ring is full: refused whole
                self.counters.overflow += 1
                return
        if self.silent:
            self.counters.lost_silent += len(data)
            return
        data = self._mangle(data)
        if not data:
            return
        due = now + self.latency_s
        if self.jitter_s > 0.0:
            due += self._rng.random() * self.jitter_s
        if self.byte_time_s > 0.0:
            self._wire_free = max(self._wire_free, now) + len(data) * self.byte_time_s
            due = max(due, self._wire_free + self.latency_s)
        if self.frame_s > 0.0:
            due = math.ceil(due / self.frame_s) * self.frame_s
        due = max(due, self._last_due)  # a wire keeps the order
        early = max(self._last_due, due - (now - since)) if since is not None and since < now else due
        self._last_due = due
        self._queue.append((due, data, early))

    def pop_spans(self, now: float) -> list[tuple[float, float, bytes]]:
        """The chunks due by ``now`` as ``(first, last, bytes)``: the chunk's bytes arrive evenly
        from ``first`` to ``last`` (equal unless pushed with ``since``)."""
        q = self._queue
        spans = []
        while q and q[0][0] <= now:
            due, data, early = q.popleft()
            spans.append((early, due, data))
            self.counters.bytes_out += len(data)
        return spans

    def pop_due(self, now: float) -> bytes:
        """All bytes due by ``now``, joined (empty when none)."""
        return b"".join(data for _, _, data in self.pop_spans(now))

    def next_due(self) -> float | None:
        """When the next chunk is due (None when the link is empty)."""
        return self._queue[0][0] if self._queue else None

    def next_early(self) -> float | None:
        """When the next chunk's first byte arrives (see :meth:`pop_spans`; None when empty): what
        follows this link sees no byte of it before then."""
        return self._queue[0][2] if self._queue else None

    def clear(self, lost: bool = True) -> None:
        """Forget what is in flight (a vanished port loses it)."""
        if lost:
            self.counters.lost_silent += sum(len(d) for _, d, _ in self._queue)
        self._queue.clear()
