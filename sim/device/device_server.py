"""The SIL device: a real-time loop serving the protocol on a pty, as the Mega firmware does.

One thread runs :meth:`Device.serve`: on the monotonic clock it reads the host's bytes from the
pty (through the fault/wire model of :mod:`sim.device.serial_line`, then the Mega's receive path of
:mod:`sim.device.mcu_rx`: the USB-serial chip, the UART, the ring and the loop's receive budget,
with a garbage flood as a fault), decodes them, lets the
:class:`~sim.device.firmware_model.FirmwareModel` act, integrates the plant (``[device.physics]
engine``'s, :func:`sim.physics.factory.make_plant`, or the one given) up to every event (a command
taking effect, a feedback being sampled) and, between events, in whole steps up to now (so that an
event costs about one plant step), and writes the answers and the periodic FEEDBACK back. Telemetry frames are
relayed out of a second pty, as the Mega does on Serial1. Control calls (faults, outages, a
vanishing port, snapshots) are thread-safe: they run inside the loop between two events.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import select
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

from jetson.realtime import try_realtime
from protocol import Decoder, Encoder
from sim.physics.factory import make_plant

from .device_config import DeviceConfig, FaultParams, SchedulingParams, fault_params
from .feedback_timing import FeedbackTiming
from .firmware_model import FirmwareModel
from .fw_headers import MCU_TX_RING_BYTES
from .mcu_rx import ReceivePath
from .pty_port import PtyPort
from .serial_line import LinkDirection

if TYPE_CHECKING:
    from sim.physics.plant_protocol import SilPlant

IDLE_S = 0.005  # longest sleep without an event (keeps control calls and snapshots responsive)
TX_BACKLOG_BYTES = 16384  # unsent bytes kept for a host that does not read; beyond this they drop
RX_TAIL_BYTES = 4096  # received bytes without a delimiter kept before they go to the decoder as garbage


@dataclasses.dataclass
class PortCounters:
    """The pty side: bytes written, bytes nobody took, vanish/return cycles."""

    written: int = 0
    overflow_dropped: int = 0
    vanishes: int = 0
    returns: int = 0


def apply_scheduling(p: SchedulingParams) -> list[str]:
    """Prioritise and pin the calling thread as configured (:func:`jetson.realtime.try_realtime`); returns
    what could not be done, also printed as a warning."""
    problems = try_realtime(p.realtime_priority, p.cpu) if p.realtime_priority > 0 or p.cpu >= 0 else []
    if problems:
        print("SIL device: " + "; ".join(problems) + " (normal scheduling)", file=sys.stderr)
    return problems


def arrival_time(spans: list[tuple[float, float, bytes]], end: int) -> float:
    """When the byte just before offset ``end`` of the spans' joined bytes arrived (each span's
    bytes evenly from its first to its last time)."""
    start = 0
    for first, last, data in spans:
        if end <= start + len(data):
            return first + (last - first) * max(0, end - start) / max(1, len(data))
        start += len(data)
    return spans[-1][1]


class Device:
    """The SIL device. ``start()`` runs it in a background thread; ``serve()`` runs it in this one."""

    def __init__(self, cfg: DeviceConfig | None = None, *, name: str = "ttyCLMR0",
                 plant: SilPlant | None = None) -> None:
        self.cfg = cfg or DeviceConfig()
        d = self.cfg.device
        # the plant (sim/physics/plant_protocol.py): the one given, else [device.physics] engine's
        self.plant: SilPlant = plant if plant is not None else make_plant(self.cfg)
        self.physics = d.physics.engine if plant is None else type(plant).__name__  # what snapshot() says
        self.host = PtyPort(name)
        self.esp32 = PtyPort(f"{name}-esp32", directory=self.host.directory)
        self.rx = LinkDirection(d.plant.seed * 2 + 1)
        self.tx = LinkDirection(d.plant.seed * 2 + 2, buffer_bytes=MCU_TX_RING_BYTES)
        self.relay = LinkDirection(d.plant.seed * 2 + 3, baud=d.wire.relay_baud,
                                   bits_per_byte=d.wire.bits_per_byte, buffer_bytes=MCU_TX_RING_BYTES)
        self.faults = d.faults
        self._t0_ns = time.monotonic_ns()
        self.rx_path = ReceivePath(d.firmware.rx_bytes_per_ms, bits_per_byte=d.wire.bits_per_byte,
                                   seed=d.plant.seed * 2 + 5)
        self._apply_faults(self.faults)
        self.decoder = Decoder()
        self.encoder = Encoder()
        self.fw = self._new_firmware()
        self.port_counters = PortCounters()
        self._tx_pending = bytearray()
        self.relay_dropped = 0
        self._outage_until = -1.0
        self._vanish_until: float | None = None
        self._reboot_on_return = False
        self._events: list[tuple[float, Callable[[float], None]]] = []
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._rejected_seen = 0
        self._rx_tail = b""
        self._rx_looked = 0.0  # when the loop last took the host's bytes
        self._ready: set[int] = {self.host.fd, self.esp32.fd}  # the first iteration reads both
        self._serving = self._closed = False
        self._flushes_seen = 0
        self._booting_until: float | None = None
        self.resets = 0  # MCU restarts (reset on open, vanish with reboot)
        self.scheduling_problems: list[str] = []
        self.feedback_timing = FeedbackTiming()
        self._plant_dt = d.plant.dt_s
        self._schedule_config_faults(d.faults)
        self._send(self.fw.boot(0.0), 0.0)

    # -- setup -------------------------------------------------------------------------------------

    def _new_firmware(self) -> FirmwareModel:
        return FirmwareModel.of(self.cfg)

    def _apply_faults(self, f: FaultParams) -> None:
        w = self.cfg.device.wire
        for direction, on in ((self.rx, f.direction in ("both", "rx")),
                              (self.tx, f.direction in ("both", "tx"))):
            direction.configure(drop_rate=f.drop_rate if on else 0.0,
                                corrupt_rate=f.corrupt_rate if on else 0.0,
                                latency_s=f.latency_ms * 1e-3 if on else 0.0,
                                jitter_s=f.jitter_ms * 1e-3 if on else 0.0,
                                baud=w.baud, bits_per_byte=w.bits_per_byte, frame_s=w.usb_frame_us * 1e-6)
        if f.garbage_bytes_per_s != self.rx_path.garbage_bytes_per_s:  # a flood from now on, or none
            self.rx_path.flood(f.garbage_bytes_per_s, None, self.now())
        self.faults = f

    def _schedule_config_faults(self, f: FaultParams, which: tuple[str, ...] = ("outage", "vanish")) -> None:
        if "outage" in which and f.outage_at_s >= 0.0 and f.outage_s > 0.0:
            self._at(f.outage_at_s, lambda t: self._outage(t, f.outage_s))
        if "vanish" in which and f.vanish_at_s >= 0.0:
            self._at(f.vanish_at_s, lambda t: self._vanish(t, f.vanish_s, f.vanish_reboot))

    def _at(self, t: float, fn: Callable[[float], None]) -> None:
        self._events.append((t, fn))
        self._events.sort(key=lambda e: e[0])

    # -- clock -------------------------------------------------------------------------------------

    def now(self) -> float:
        """Seconds since the device booted, on the monotonic clock."""
        return (time.monotonic_ns() - self._t0_ns) * 1e-9

    # -- the loop ----------------------------------------------------------------------------------

    def start(self) -> Device:
        """Serve in a daemon thread; returns self."""
        self._thread = threading.Thread(target=self._serve_guarded, name="clmr-sil-device", daemon=True)
        self._thread.start()
        return self

    def _serve_guarded(self) -> None:
        try:
            self.serve()
        except BaseException as exc:  # reported by calls and stop(); the device goes silent
            self.error = exc

    def serve(self) -> None:
        """Run until :meth:`stop` (in this thread)."""
        self._serving = True
        self.scheduling_problems = apply_scheduling(self.cfg.device.scheduling)
        try:
            while not self._stop.is_set():
                self._iterate()
        finally:
            self._close()

    def _iterate(self) -> None:
        now = self.now()
        self._run_calls(now)
        while self._events and self._events[0][0] <= now:
            _, fn = self._events.pop(0)
            fn(now)
        if self._outage_until >= 0.0 and now >= self._outage_until:
            self._outage_until = -1.0
            self.rx.silent = self.tx.silent = False
        if self._vanish_until is not None and now >= self._vanish_until:
            self._return(now)
        # host -> device (read only what select reported readable: no failing reads when idle; with
        # the USB-serial chip full, the host's bytes wait in the pty)
        ready, self._ready = self._ready, set()
        data = self.host.read() if self.host.fd in ready and not self.rx_path.chain_full else b""
        if self.host.flushes != self._flushes_seen:
            self._flushes_seen = self.host.flushes
            if self.cfg.device.firmware.reset_on_open:
                self._reset(now)
        if self._booting_until is not None:
            if now < self._booting_until:
                self._flush(now)
                self._keep_up(now)
                self._sleep(now)
                return
            self._booting_until = None
            self._send(self.fw.boot(now), now)
        if data:  # stamped after the read (added latency is never short); arrived since the last look
            self.rx.push(self.now(), data, since=self._rx_looked)
        self._rx_looked = now
        spans = self.rx.pop_spans(now)
        if self.rx_path.active:  # the chip, the UART, the ring and the loop's budget, in device time
            for first, last, chunk in spans:
                self.rx_path.push_host(chunk, first, last)
            early = self.rx.next_early()  # bytes still on the link may have arrived before now
            spans, lost = self.rx_path.advance(now if early is None else min(now, early))
            if lost:
                self._send(self.fw.on_rx_overruns(lost, now), now)
        if spans:
            self._receive(spans, now)
        if self.esp32.fd in ready:
            self.esp32.read()  # the ESP32 sends nothing the Mega uses: discard
        # time-driven firmware work
        self._send(self.fw.time_driven(now), now)
        if self.fw.feedback_due(now):  # sampled now (a late wake-up is visible in mcu_time_us, as on the MCU)
            slot = self.fw.next_feedback_t
            self._send(self.fw.sample(now, self.plant), now)  # about a plant step: it keeps up (_keep_up)
            self.feedback_timing.add(self.now() - slot)
        # device -> host
        self._flush(now)
        self._keep_up(now)
        self._sleep(now)

    def _keep_up(self, now: float) -> None:
        """Step the plant continuously, in whole steps of ``[device.plant] dt_s`` up to ``now``, with
        the outputs in force: an event (a message, a Feedback due) then finds it at most about a step
        behind, so the Feedback's sampling costs one plant step, not the many since the last event
        (a MuJoCo plant's 5-50 us a step made Feedbacks late at 100 Hz). Only up to ``now``: a message
        that arrives later still acts from its own time."""
        plant, dt = self.plant, self._plant_dt
        steps = math.floor((now - plant.t) / dt + 1e-9)
        if steps >= 1:
            plant.advance(plant.t + steps * dt, self.fw.outputs)

    def _receive(self, spans: list[tuple[float, float, bytes]], now: float) -> None:
        """Decode frame by frame, so that a relayed frame goes out verbatim (the host's bytes).

        Each span's bytes came in since the loop last looked; the loop cannot see when each did, so
        they are taken as arrived evenly over that window (a stalled loop's catch-up spans the
        stall): a relayed frame enters the Serial1 ring when its last byte arrived, as on the Mega.
        """
        data = b"".join(d for _, _, d in spans)
        offset = -len(self._rx_tail)  # the kept tail came before these spans
        *frames, self._rx_tail = (self._rx_tail + data).split(b"\x00")
        if len(self._rx_tail) > RX_TAIL_BYTES:  # no delimiter for long: the decoder counts and discards
            frames.append(self._rx_tail)
            self._rx_tail = b""
        for raw in frames:
            frame = raw + b"\x00"
            offset += len(frame)
            for msg in self.decoder.feed(frame):
                self.plant.advance(now, self.fw.outputs)  # the old outputs act until this message
                self._send(self.fw.on_message(msg, now), now)
                if self.fw.relays(msg):
                    self._relay(frame, arrival_time(spans, offset))
        rejected = self.decoder.stats.rejected()
        if rejected != self._rejected_seen:
            self._send(self.fw.on_rx_errors(rejected - self._rejected_seen, now), now)
            self._rejected_seen = rejected

    def _send(self, msgs: list, now: float) -> None:
        if msgs:
            t = self.now()  # when the bytes leave (>= now): added latency is never short
            for m in msgs:
                self.tx.push(t, self.encoder.encode(m))

    def _relay(self, frame: bytes, arrived: float) -> None:
        """Queue a frame on Serial1 (relay_baud, the firmware's ring of MCU_TX_RING_BYTES) at its
        arrival time: the ring drains in device time, so only a host outrunning Serial1 overflows it."""
        refused = self.relay.counters.overflow
        self.relay.push(arrived, frame)
        if self.relay.counters.overflow != refused:
            self._relay_drop(self.now())

    def _relay_drop(self, now: float) -> None:
        self.relay_dropped += 1
        self._send(self.fw.relay_overflow(self.relay_dropped, now), now)

    def _flush(self, now: float) -> None:
        relayed = self.relay.pop_due(now)
        if relayed and self.esp32.write(relayed) < len(relayed):  # nobody reading the ESP32 side
            self._relay_drop(now)
        data = self.tx.pop_due(now)
        if data:
            if not self.host.present:
                self.tx.counters.lost_silent += len(data)
            else:
                self._tx_pending += data
        if self._tx_pending:
            n = self.host.write(bytes(self._tx_pending))
            self.port_counters.written += n
            del self._tx_pending[:n]
            if len(self._tx_pending) > TX_BACKLOG_BYTES:
                self.port_counters.overflow_dropped += len(self._tx_pending)
                self._tx_pending.clear()

    def _sleep(self, now: float) -> None:
        wake = min(self.fw.next_event(), now + IDLE_S, self.plant.t + self._plant_dt)  # the plant's next step
        for t in (self.rx.next_due(), self.tx.next_due(), self.relay.next_due(),
                  self.fw.input_deadline(), self.rx_path.next_due(now),
                  self._events[0][0] if self._events else None,
                  self._vanish_until, self._booting_until,
                  self._outage_until if self._outage_until >= 0 else None):
            if t is not None:
                wake = min(wake, t)
        if self._tx_pending:
            wake = min(wake, now + 0.0005)
        timeout = max(0.0, wake - self.now())
        fds = [self._wake_r]
        if self.host.present and not self.rx_path.chain_full:
            fds.append(self.host.fd)
        if self.esp32.present:
            fds.append(self.esp32.fd)
        ready, _, _ = select.select(fds, [], [], timeout)
        self._ready = set(ready)
        if self._wake_r in self._ready:
            try:
                os.read(self._wake_r, 512)
            except BlockingIOError:
                pass

    # -- faults --------------------------------------------------------------------------------------

    def _outage(self, now: float, seconds: float) -> None:
        self.rx.silent = self.tx.silent = True
        self._outage_until = now + seconds

    def _vanish(self, now: float, seconds: float | None, reboot: bool) -> None:
        self.host.vanish()
        self.rx.clear()
        self.rx_path.clear()
        self.tx.clear()
        self._tx_pending.clear()
        self.decoder.reset()
        self._rx_tail = b""
        self.port_counters.vanishes += 1
        self._vanish_until = None if seconds is None else now + seconds
        self._reboot_on_return = reboot

    def _return(self, now: float) -> None:
        self._vanish_until = None
        if self.host.present:
            return
        self.host.appear()
        self.port_counters.returns += 1
        if self._reboot_on_return:
            self._reboot(now)
            self._send(self.fw.boot(now), now)

    def _reboot(self, now: float) -> None:
        """The MCU restarts: counters at zero where the robot stands, disarmed, a new clock (the
        caller sends ``fw.boot``'s messages when the firmware starts). A pressed e-stop stays pressed,
        a held reset button held, and the e-stop latch is kept (the firmware's EEPROM byte)."""
        self.plant.advance(now, self.fw.outputs)
        self.plant.reboot()
        old = self.fw
        self.fw = self._new_firmware()
        self.fw.estop_input, self.fw.reset_button = old.estop_input, old.reset_button
        self.fw.eeprom_latch = self.fw.estop = old.eeprom_latch
        self.rx_path.clear()  # the ring dies with the MCU; what the chip held went to a dead UART
        self.fw.boot_t = self.fw.last_cmd_t = now  # micros() restarts here (boot() again at start-up)
        self.encoder = Encoder()
        self.decoder.reset()
        self._rx_tail = b""
        self.resets += 1

    def _reset(self, now: float) -> None:
        """A reset by the opener (DTR): reboot, then stay in the bootloader for ``boot_s``."""
        self._reboot(now)
        self.rx.clear()
        self.tx.clear()  # the MCU's serial buffers die with it
        self._tx_pending.clear()
        self._booting_until = now + self.cfg.device.firmware.boot_s

    # -- control calls (thread-safe) -------------------------------------------------------------------

    def call(self, fn: Callable[[float], Any], timeout: float = 5.0) -> Any:
        """Run ``fn(now)`` inside the loop and return its result (directly when not serving)."""
        if self._thread is None or not self._thread.is_alive():
            if self.error is not None:
                raise RuntimeError(f"the SIL device stopped: {self.error!r}") from self.error
            return fn(self.now())
        fut: Future = Future()
        self._calls.put((fn, fut))
        os.write(self._wake_w, b"x")
        return fut.result(timeout)

    def _run_calls(self, now: float) -> None:
        while True:
            try:
                fn, fut = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn(now))
            except BaseException as exc:
                fut.set_exception(exc)

    def set_faults(self, **changes: Any) -> FaultParams:
        """Change link faults now (keys of ``[device.faults]``: drop_rate, corrupt_rate, direction,
        latency_ms, jitter_ms; the scheduled outage/vanish keys schedule a new event)."""
        def apply(now: float) -> FaultParams:
            f = fault_params(self.faults, changes)
            self._apply_faults(f)
            which = tuple(w for w in ("outage", "vanish") if any(k.startswith(w) for k in changes))
            if which:  # a new scheduled outage / vanish (device time; in the past: at once)
                self._schedule_config_faults(f, which)
            return f
        return self.call(apply)

    def outage(self, seconds: float) -> None:
        """From now on, every byte in both directions is lost for ``seconds`` (the port stays)."""
        self.call(lambda now: self._outage(now, seconds))

    def vanish(self, seconds: float | None = None, *, reboot: bool = False) -> None:
        """The port disappears now (its path too) and returns after ``seconds`` (None: on :meth:`appear`).

        ``reboot``: the MCU restarts when it returns (counters at zero, disarmed, fresh boot Hello).
        """
        self.call(lambda now: self._vanish(now, seconds, reboot))

    def appear(self) -> None:
        """Bring a vanished port back now."""
        self.call(self._return)

    def estop_input(self, pressed: bool) -> None:
        """Press (True) or release (False) the board's hardware e-stop input."""
        def apply(now: float) -> None:
            self.plant.advance(now, self.fw.outputs)
            self._send(self.fw.set_estop_input(bool(pressed), now), now)
        self.call(apply)

    def press_reset_button(self, hold_s: float = 0.05) -> None:
        """Press the board's reset push-button now for ``hold_s`` (a press counts once held for the
        firmware's debounce time; it clears a latched e-stop under the same rule as a RESET edge)."""
        def press(now: float) -> None:
            self._send(self.fw.set_reset_button(True, now), now)
            def release(t: float) -> None:
                self._send(self.fw.set_reset_button(False, t), t)
            self._at(now + max(0.0, float(hold_s)), release)
        self.call(press)

    def flood(self, bytes_per_s: float, seconds: float | None = None) -> None:
        """Garbage offered into the MCU's receive path at ``bytes_per_s`` from now, ahead of the host's
        bytes, for ``seconds`` (None: until ``flood(0)``); see :mod:`sim.device.mcu_rx`."""
        self.call(lambda now: self.rx_path.flood(bytes_per_s, seconds, now))

    def reboot(self) -> None:
        """The MCU restarts now (a watchdog reset, a power cycle without the port going away): disarmed,
        a new boot Hello, the e-stop latch kept."""
        def restart(now: float) -> None:
            self._reboot(now)
            self.tx.clear()
            self._tx_pending.clear()
            self._send(self.fw.boot(now), now)
        self.call(restart)

    def snapshot(self) -> dict:
        """Plant, firmware and link state now, as a plain dict (JSON-ready)."""
        def snap(now: float) -> dict:
            self.plant.advance(now, self.fw.outputs)
            out = self.fw.outputs
            fw = self.fw
            return {
                "t": now,
                "mcu_time_us": fw.mcu_time_us(now),  # micros() now: the plant's time on the MCU clock
                "plant": dataclasses.asdict(self.plant.snapshot()),
                "outputs": dataclasses.asdict(out),
                "armed": fw.armed, "estop": fw.estop, "watchdog_tripped": fw.watchdog_tripped,
                "host_seen": fw.host_seen, "estop_input": fw.estop_input, "status": fw.status,
                "faults": fw.faults, "reset_button": fw.reset_button, "eeprom_latch": fw.eeprom_latch,
                "rx_path": {**self.rx_path.counters.as_dict(), "chain": self.rx_path.chain_bytes,
                            "ring": len(self.rx_path.ring),
                            "garbage_bytes_per_s": self.rx_path.garbage_bytes_per_s},
                "last_cmd_seq": fw.last_cmd_seq, "last_cmd_t": fw.last_cmd_t, "tripped_t": fw.tripped_t,
                "config": dataclasses.asdict(fw.config),
                "firmware": fw.counters.as_dict(),
                "decoder": self.decoder.stats.as_dict(),
                "rx": self.rx.counters.as_dict(), "tx": self.tx.counters.as_dict(),
                "port": {**dataclasses.asdict(self.port_counters), "present": self.host.present,
                         "path": self.host.path, "pty": self.host.pty_path},
                "relay_dropped": self.relay_dropped, "resets": self.resets,
                "physics": self.physics, "feedback_timing": self.feedback_timing.as_dict(),
                "scheduling_problems": list(self.scheduling_problems),
                "booting": self._booting_until is not None,
                "faults_config": dataclasses.asdict(self.faults),
            }
        return self.call(snap)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving and remove the ports (idempotent; also for a device never started)."""
        self._stop.set()
        if self._thread is not None:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass
            self._thread.join(timeout)
        elif not self._serving:
            self._close()

    def _close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.host.close()
        self.esp32.close()
        os.close(self._wake_r)
        os.close(self._wake_w)

    @property
    def port(self) -> str:
        """The host port's stable path: open it with pyserial like ``/dev/ttyACM0``."""
        return self.host.path

    @property
    def telemetry_port(self) -> str:
        """The Serial1 (ESP32) side: relayed telemetry frames come out here."""
        return self.esp32.path

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def loop_thread_id(self) -> int | None:
        """The kernel's id of the loop's thread, where its scheduling is applied (None: not started)."""
        return self._thread.native_id if self._thread is not None else None

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
