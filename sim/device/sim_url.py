"""An in-process port: ``clmr-sim://<name>``, the SIL device's firmware model and plant behind a pyserial URL.

No pty, no thread: the far end (:class:`SimBoard`: :class:`~sim.device.firmware_model.FirmwareModel`
and the plant of ``[device.physics]``) runs inside the opener's ``read``/``write`` calls, so the
runtime's :class:`~jetson.runtime.mcu_link.link.Link` opens it with ``serial.serial_for_url`` like
any port and goes through its whole handshake::

    from sim.device.sim_url import SimBoard, SimClock

    clock = SimClock()
    board = SimBoard(cfg, clock=clock)           # registered: board.url is "clmr-sim://board1"
    rt = Runtime(robot_cfg, board.url, clock=clock)
    clock.advance(10_000_000); rt.step(clock())  # one cycle, 10 ms later

**Time.** The board's time is its ``clock`` (host nanoseconds; seconds since the board booted on
the device's side). With a :class:`SimClock` the test moves it, and nothing depends on how fast
the machine is: the same test gives the same frames on every run. Without one the board runs on
the host's monotonic clock (``clmr run --port clmr-sim://...`` style use). At every read and
write the board catches up to now: each Feedback due is sampled at its own slot (the plant
integrated to it with the outputs in force), the firmware's inputs and command watchdog are
polled at each slot and at each host frame, not in between (a watchdog trip or a reset button's
debounce is seen at most one feedback period late, not at its exact microsecond as on the pty
device; and a Log of the poll always goes out before that slot's Feedback).

**Not modelled** (the pty device of :mod:`sim.device.device_server` has them): the wire's baud
rate and faults, the Mega's receive path, the ESP32 relay, reset-on-open. What it has instead, for
tests of the stop rules: :attr:`SimBoard.latency_s` (the host's bytes reach the Mega late: a
link backed up; ``reset_output_buffer`` drops what is still in flight, as the OS buffer),
:attr:`SimBoard.silent` (every byte lost both ways), :meth:`SimBoard.frame_errors` (frames the
Mega's decoder rejected), the e-stop input and the reset button.

**Registration.** pyserial finds a URL's handler as the module ``protocol_<scheme>`` of a package
in ``serial.protocol_handler_packages``; importing this module adds ``sim.device`` there and
registers itself as ``sim.device.protocol_clmr-sim`` (a scheme may hold a hyphen, a module name
may not).
"""

from __future__ import annotations

import itertools
import sys
import time
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import serial
from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from protocol import Command, Decoder, Encoder, TelemetryControl

from .device_config import DeviceConfig
from .firmware_model import FirmwareModel

if TYPE_CHECKING:
    from sim.physics.plant_protocol import SilPlant

SCHEME = "clmr-sim"
_PACKAGE = __name__.rpartition(".")[0]
BOARDS: weakref.WeakValueDictionary[str, SimBoard] = weakref.WeakValueDictionary()
_names = itertools.count(1)


class SimClock:
    """A clock in host nanoseconds that only its owner moves (``clock()`` reads it)."""

    def __init__(self, start_ns: int = 0) -> None:
        self.ns = int(start_ns)

    def __call__(self) -> int:
        return self.ns

    def advance(self, ns: int) -> int:
        """Move on by ``ns``; the new time."""
        self.ns += int(ns)
        return self.ns


class SimBoard:
    """The Mega of the SIL device without its pty: the firmware model and a plant on ``clock``."""

    def __init__(self, cfg: DeviceConfig | None = None, *, clock: Callable[[], int] | None = None,
                 plant: SilPlant | None = None, name: str | None = None) -> None:
        from sim.physics.factory import make_plant

        self.cfg = cfg or DeviceConfig()
        self.clock = clock or time.monotonic_ns
        self.plant: SilPlant = plant if plant is not None else make_plant(self.cfg)
        self.fw = FirmwareModel.of(self.cfg)
        self.decoder, self.encoder = Decoder(), Encoder()
        self.name = name or f"board{next(_names)}"
        self.latency_s = 0.0  # host -> Mega delay of every byte written from now on
        self.silent = False  # every byte lost, both ways (an outage; the port stays open)
        self.received: list[Any] = []  # every message the Mega decoded from the host, in order
        self.discards = 0  # backlogs of the host's bytes dropped (reset_output_buffer)
        self._boot_ns = self.clock()
        self._in_flight: list[tuple[float, bytes]] = []  # (arrival time, bytes) host -> Mega
        self._rx_tail = b""
        self._to_host = bytearray()
        BOARDS[self.name] = self
        self._send(self.fw.boot(0.0))

    @property
    def url(self) -> str:
        return f"{SCHEME}://{self.name}"

    def now(self) -> float:
        """Seconds since the board booted (the device's time)."""
        return (self.clock() - self._boot_ns) * 1e-9

    # -- what a test looks at --------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.fw.armed

    @property
    def estop(self) -> bool:
        return self.fw.estop

    @property
    def commands(self) -> list[Command]:
        """The Commands the Mega received, in order."""
        return [m for m in self.received if isinstance(m, Command)]

    @property
    def telemetry(self) -> list[TelemetryControl]:
        """The TelemetryControl frames the Mega received (relayed or not)."""
        return [m for m in self.received if isinstance(m, TelemetryControl)]

    # -- what a test does to the board -----------------------------------------------------------

    def estop_input(self, pressed: bool) -> None:
        """Press (True) or release (False) the hardware e-stop input now."""
        t = self.catch_up()
        self._send(self.fw.set_estop_input(bool(pressed), t))

    def reset_button(self, pressed: bool) -> None:
        """The reset push-button's level from now on (a press counts after the firmware's debounce)."""
        t = self.catch_up()
        self._send(self.fw.set_reset_button(bool(pressed), t))

    def frame_errors(self, count: int) -> None:
        """``count`` frames rejected by the Mega's decoder now (``Feedback.rx_errors`` rises)."""
        t = self.catch_up()
        self._send(self.fw.on_rx_errors(count, t))

    # -- the far end's work ----------------------------------------------------------------------

    def catch_up(self) -> float:
        """Bring the firmware and the plant to now, in time order; now (device seconds)."""
        t = self.now()
        fw = self.fw
        while True:
            arrival = self._in_flight[0][0] if self._in_flight else None
            slot = fw.next_feedback_t
            if arrival is not None and arrival <= t and arrival <= slot:
                self._receive(self._in_flight.pop(0)[1], arrival)
            elif slot <= t:
                self._send(fw.time_driven(slot))
                self._send(fw.sample(slot, self.plant))
            else:
                break
        self._send(fw.time_driven(t))  # the Mega's loop runs all the time, not only at the slots
        return t

    def _receive(self, data: bytes, t: float) -> None:
        """The host's bytes at the Mega at ``t``: frame by frame, each message acted on."""
        if self.silent:
            return
        self._send(self.fw.time_driven(t))
        rejected = self.decoder.stats.rejected()
        *frames, self._rx_tail = (self._rx_tail + data).split(b"\x00")
        for raw in frames:
            for msg in self.decoder.feed(raw + b"\x00"):
                self.received.append(msg)
                self.plant.advance(t, self.fw.outputs)  # the old outputs act until this message
                self._send(self.fw.on_message(msg, t))
        if self.decoder.stats.rejected() != rejected:
            self._send(self.fw.on_rx_errors(self.decoder.stats.rejected() - rejected, t))

    def _send(self, msgs: list) -> None:
        if not self.silent:
            for m in msgs:
                self._to_host += self.encoder.encode(m)

    # -- the port's side -------------------------------------------------------------------------

    def host_write(self, data: bytes) -> None:
        t = self.catch_up()
        if self.latency_s > 0:
            self._in_flight.append((t + self.latency_s, bytes(data)))
        else:
            self._receive(bytes(data), t)

    def host_read(self, size: int) -> bytes:
        self.catch_up()
        out = bytes(self._to_host[:size])
        del self._to_host[:size]
        return out

    def host_waiting(self) -> int:
        self.catch_up()
        return len(self._to_host)

    def drop_input(self) -> None:
        """The host discarded what it had not read."""
        self._to_host.clear()

    def in_flight_bytes(self) -> int:
        return sum(len(d) for _, d in self._in_flight)

    def drop_in_flight(self) -> None:
        """The host dropped the backlog of its writes (bytes not yet at the Mega)."""
        self._in_flight.clear()
        self.discards += 1


class Serial(SerialBase):
    """pyserial's port class for ``clmr-sim://<name>``: the registered :class:`SimBoard` of that name."""

    board: SimBoard | None = None

    def open(self) -> None:
        if self.port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        self.board = board_of(self.port)
        self.is_open = True

    def close(self) -> None:
        self.is_open = False
        self.board = None

    def _board(self) -> SimBoard:
        if not self.is_open or self.board is None:
            raise PortNotOpenError()
        return self.board

    def _reconfigure_port(self) -> None:
        pass

    def from_url(self, url: str) -> SimBoard:
        return board_of(url)

    @property
    def in_waiting(self) -> int:
        return self._board().host_waiting()

    def read(self, size: int = 1) -> bytes:
        return self._board().host_read(size)

    def write(self, data: Any) -> int:
        data = bytes(data)
        self._board().host_write(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._board().drop_input()

    def reset_output_buffer(self) -> None:
        self._board().drop_in_flight()

    @property
    def out_waiting(self) -> int:
        return self._board().in_flight_bytes()

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True


def board_of(url: str) -> SimBoard:
    """The registered board a ``clmr-sim://<name>`` URL names (SerialException: none of that name)."""
    scheme, _, name = url.partition("://")
    if scheme.lower() != SCHEME:
        raise SerialException(f"not a {SCHEME}:// URL: {url!r}")
    board = BOARDS.get(name)
    if board is None:
        raise SerialException(f"{url}: no such board (known: {', '.join(sorted(BOARDS)) or 'none'})")
    return board


if _PACKAGE not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(_PACKAGE)
sys.modules[f"{_PACKAGE}.protocol_{SCHEME}"] = sys.modules[__name__]
