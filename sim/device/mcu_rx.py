"""The Mega's receive path of the host link, for the SIL device: what a byte crosses between the
host's write and the firmware's decoder, with a garbage flood as a fault.

    host pty -> USB-serial chip (CHAIN_BYTES) -> UART wire (1 Mbaud) -> receive ring (255 B) -> loop

* **The chain** (the USB-serial chip's buffer): the host's bytes and the flood's garbage queue here
  in order of arrival, up to ``CHAIN_BYTES`` of each. With that much of the host's, the device
  stops reading the pty: the host's bytes wait in the pty's buffer (as they wait in the USB chain);
  garbage offered beyond its share never gets in. So a flood delays the host's Commands by what
  it puts ahead of them.
* **The wire** moves the chain's bytes to the MCU at ``HOST_BAUD / bits_per_byte`` (100 kB/s).
* **The ring** (uart.h, ``kRingBytes - 1``) takes them in the USART's interrupt; a byte arriving when
  it is full is lost: an overrun (``Feedback.rx_overruns``, ``Faults.RX_OVERRUN``), as on the Mega.
* **The loop** takes at most ``rx_bytes_per_ms`` a millisecond from the ring (``[device.firmware]``:
  the firmware's receive budget, 37 B/ms as measured on the simavr rig under a saturating flood,
  sim/device/README.md). The firmware
  takes 64 bytes per loop iteration, then polls its inputs and its watchdog, so a flood slows its
  intake, never its e-stop or its watchdog.

The harness of the simavr rig (arduino/harness/pil_harness.c) builds the same chain in front of
UART0 (``--bridge-bytes``, passed from :data:`CHAIN_BYTES`); the rest is the real firmware.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from .fw_headers import HOST_BAUD, MCU_RX_RING_BYTES

CHAIN_BYTES = 128  # the USB-serial chip's buffer in front of the UART (SIL and the simavr harness)
STEP_S = 0.001  # the path is advanced in steps of at most this (the loop's and the wire's rates)
MIN_WAKE_S = 50e-6  # the device loop wakes no more often than this for the path


@dataclass
class RxPathCounters:
    """What the receive path did since the device started."""

    host_in: int = 0  # host bytes into the chain
    garbage_offered: int = 0  # flood bytes offered
    garbage_in: int = 0  # flood bytes into the chain (the rest found it full)
    overruns: int = 0  # bytes lost at the full ring
    taken: int = 0  # bytes the loop took to the decoder

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class ReceivePath:
    """The chain, the wire, the ring and the loop's budget (see the module); times in seconds."""

    def __init__(self, bytes_per_ms: float, *, bits_per_byte: int = 10, seed: int = 0) -> None:
        self.bytes_per_s = bytes_per_ms * 1000.0  # 0: the loop takes all the wire brings
        self.wire_bytes_per_s = HOST_BAUD / bits_per_byte
        self._chain: deque[tuple[bool, bytearray]] = deque()  # (from the host, bytes), in order
        self.chain_host = self.chain_garbage = 0  # bytes of each in the chain
        self.ring = bytearray()
        self.counters = RxPathCounters()
        self._rng = random.Random(seed)
        self._t: float | None = None
        self._arrivals: deque[tuple[float, float, bytes]] = deque()  # host bytes not yet at the chip
        self._wire_credit = self._loop_credit = self._garbage_credit = 0.0
        self.garbage_bytes_per_s = 0.0
        self._garbage_until: float | None = None

    @property
    def active(self) -> bool:
        """Whether bytes go through the path (a budget, or a flood); else they go straight on."""
        return (self.bytes_per_s > 0.0 or self.garbage_bytes_per_s > 0.0
                or bool(self._chain or self.ring or self._arrivals))

    @property
    def chain_bytes(self) -> int:
        return self.chain_host + self.chain_garbage

    @property
    def chain_full(self) -> bool:
        """The chain holds its share of the host's bytes (and those on the way): read no more of the pty."""
        return self.chain_host + sum(len(a[2]) for a in self._arrivals) >= CHAIN_BYTES

    def _append(self, host: bool, data: bytes) -> None:
        if self._chain and self._chain[-1][0] == host:
            self._chain[-1][1].extend(data)
        else:
            self._chain.append((host, bytearray(data)))
        if host:
            self.chain_host += len(data)
        else:
            self.chain_garbage += len(data)

    def _take_chain(self, n: int) -> bytearray:
        out = bytearray()
        while n > 0 and self._chain:
            host, data = self._chain[0]
            k = min(n, len(data))
            out += data[:k]
            del data[:k]
            n -= k
            if host:
                self.chain_host -= k
            else:
                self.chain_garbage -= k
            if not data:
                self._chain.popleft()
        return out

    def flood(self, bytes_per_s: float, seconds: float | None, now: float) -> None:
        """Garbage offered into the chain at ``bytes_per_s`` from ``now`` for ``seconds`` (None:
        until the next call; 0 stops it)."""
        self.advance(now)
        self.garbage_bytes_per_s = max(0.0, float(bytes_per_s))
        self._garbage_until = None if seconds is None else now + seconds
        self._garbage_credit = 0.0

    def push_host(self, data: bytes, first: float, last: float) -> None:
        """Host bytes that reach the chip evenly from ``first`` to ``last`` (behind what it holds)."""
        if data:
            self._arrivals.append((first, max(first, last), bytes(data)))

    def _arrive(self, until: float) -> None:
        """Move the host bytes that arrived by ``until`` into the chain."""
        q = self._arrivals
        while q and q[0][0] <= until:
            first, last, data = q.popleft()
            n = len(data)
            k = n if last <= until else max(1, min(n, math.ceil(n * (until - first) / (last - first))))
            self._append(True, data[:k])
            self.counters.host_in += k
            if k < n:
                q.appendleft((first + (last - first) * k / n, last, data[k:]))
                return

    def advance(self, now: float) -> tuple[list[tuple[float, float, bytes]], int]:
        """Run the path up to ``now``: the bytes the loop took by then as ``(from, to, bytes)`` spans
        (one per step: taken evenly over it) and the bytes lost at the ring."""
        if self._t is None:
            self._t = min([now, *(a[0] for a in self._arrivals)])
        spans: list[tuple[float, float, bytes]] = []
        lost = 0
        while self._t < now:
            dt = min(STEP_S, now - self._t)
            start = self._t
            self._t += dt
            self._arrive(self._t)
            self._garbage(dt)
            taken = bytearray()
            lost += self._step(dt, taken)
            if taken:
                spans.append((start, self._t, bytes(taken)))
        return spans, lost

    def _garbage(self, dt: float) -> None:
        if self.garbage_bytes_per_s <= 0.0:
            return
        rate = self.garbage_bytes_per_s
        if self._garbage_until is not None:  # the step's share before the flood's end
            assert self._t is not None  # advance() set it
            dt = max(0.0, min(dt, self._garbage_until - (self._t - dt)))
            if self._t >= self._garbage_until:
                self.garbage_bytes_per_s = 0.0
        self._garbage_credit += rate * dt
        n = int(self._garbage_credit)
        self._garbage_credit -= n
        self.counters.garbage_offered += n
        k = max(0, min(n, CHAIN_BYTES - self.chain_garbage))
        if k:
            self._append(False, self._rng.randbytes(k))
            self.counters.garbage_in += k

    def _step(self, dt: float, taken: bytearray) -> int:
        # the wire: no saving up of idle wire time (an empty chain sends nothing)
        held = self.chain_bytes
        self._wire_credit = self._wire_credit + self.wire_bytes_per_s * dt if held else 0.0
        n_in = min(int(self._wire_credit), held)
        self._wire_credit -= n_in
        if self.bytes_per_s > 0.0:
            self._loop_credit += self.bytes_per_s * dt
            can_take = int(self._loop_credit)
        else:
            can_take = len(self.ring) + n_in
        # the ring fills from the wire while the loop drains it: what finds it full is lost
        room = MCU_RX_RING_BYTES - len(self.ring) + can_take
        accepted = min(n_in, max(0, room))
        lost = n_in - accepted
        self.ring += self._take_chain(n_in)[:accepted]
        n_out = min(can_take, len(self.ring))
        taken += self.ring[:n_out]
        del self.ring[:n_out]
        if self.bytes_per_s > 0.0:
            self._loop_credit -= n_out
            if not self.ring:  # an idle loop saves no time for later
                self._loop_credit = min(self._loop_credit, 1.0)
        self.counters.overruns += lost
        self.counters.taken += n_out
        return lost

    def next_due(self, now: float) -> float | None:
        """When the loop next takes something worth a wake-up (a frame's delimiter, or the flood's
        bytes), or None when the path is idle."""
        if self._arrivals and not (self._chain or self.ring):
            return max(now + MIN_WAKE_S, self._arrivals[0][0])
        if not (self._chain or self.ring or self.garbage_bytes_per_s > 0.0):
            return None
        held = self.ring + b"".join(d for _, d in self._chain)
        end = held.find(0) + 1 or len(held) or 1
        rate = self.bytes_per_s or self.wire_bytes_per_s
        wait = max(end / rate, (max(0, end - len(self.ring))) / self.wire_bytes_per_s)
        return now + max(MIN_WAKE_S, min(wait, STEP_S * 5))

    def clear(self) -> None:
        """The MCU restarted or the port vanished: what the chain and the ring held is gone."""
        self._chain.clear()
        self.chain_host = self.chain_garbage = 0
        self.ring.clear()
        self._arrivals.clear()
        self._wire_credit = self._loop_credit = 0.0
