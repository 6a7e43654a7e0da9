"""An on-blocks session with the Mega (or a stand-in): bounded duty, the watchdog armed, always stopped.

The bring-up tools (``clmr calibrate``, ``clmr bench``, ``clmr jog``) drive the robot with its
wheels lifted through this one class, built on the runtime's own parts
(:func:`jetson.runtime.control_loop.assembly.assemble`): the :class:`~jetson.runtime.mcu_link.link.Link` (any
pyserial URL, Hello/Config handshake with the config's ``link.watchdog_ms``, reconnects), the
:class:`~jetson.runtime.control_loop.estimator.Estimator` (counts -> state), the MCU clock sync, the command
echoes and the :class:`~jetson.runtime.control_loop.supervisor.Supervisor` for arming, through the runtime's
one stop contract (:class:`~jetson.runtime.control_loop.arming.Arming`): an :meth:`Session.arm` is an
operator's arm request, so Commands carry ENABLE only after the safe start; it is refused while an e-stop is
latched, which only :meth:`Session.reset` (its own act, never arming) clears. The supervisor's limits
(``[supervisor]``: speed, steering angle and rate, battery, MCU faults) stop the motors as in a run.

A background thread (scheduled as ``[loop]`` says: ``realtime_priority``, ``cpu``) sends one
Command per control period (``loop.rate_hz``) and reads every Feedback as it arrives
(:class:`Sample`: host arrival time, the frame, the estimate). Duties are fractions of full scale,
positive forward and left per robot.toml's ``invert`` keys (the estimate reads the encoders the
same way; :attr:`Sample.feedback` stays raw); any above the cap given at creation is refused
(:class:`DutyRefused`), never clipped. Any stop (e-stop, watchdog, trip, disarm) forgets the duty
set point: motion resumes only on a new :meth:`Session.set_duty`. Leaving the ``with`` block
(normally, by an exception or Ctrl-C) sends zero commands and closes the port; a dead host
process leaves the Mega's watchdog to stop the motors.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from jetson.config import arg_range
from jetson.realtime import realtime
from jetson.runtime.configuration.robot_config import RobotConfig, load_robot_config
from jetson.runtime.control_loop.actuation import wire_duties
from jetson.runtime.control_loop.arming import Request, Source
from jetson.runtime.control_loop.assembly import assemble
from jetson.runtime.control_loop.clock import FixedRateClock, now_ns
from jetson.runtime.control_loop.estimator import State
from jetson.runtime.control_loop.runner import STOP_FRAMES
from jetson.runtime.control_loop.supervisor import RECOVERABLE, Mode
from protocol import (
    Command,
    CommandFlags,
    ConfigAck,
    Fault,
    Feedback,
    Hello,
    Log,
    Status,
)

ENABLE, RESET, ESTOP = int(CommandFlags.ENABLE), int(CommandFlags.RESET), int(CommandFlags.ESTOP)
MCU_ARMED, MCU_ESTOP = int(Status.ARMED), int(Status.ESTOP)
START_TIMEOUT_S = 10.0  # open, handshake, first Feedback (a Mega boots ~1.5 s after its port opens)
ARM_TIMEOUT_S = 3.0
RESET_TIMEOUT_S = 2.0
DUTY_ARG = arg_range(0.0, 1.0, lo_open=True)  # a tool's duty option: a fraction of full scale in (0, 1]
SECONDS_ARG = arg_range(0.0, 3600.0, lo_open=True, unit="s")  # a tool's time option
SPIN_NS = 200_000
# sweep_phase: the Commands' phase in the Feedback interval moves by 1/PHASE_SWEEP_CYCLES of a period per
# cycle (a full sweep every PHASE_SWEEP_CYCLES Commands: 0.1 s at 500 Hz)
PHASE_SWEEP_CYCLES = 50


def check_duties(max_duty: float, **duties: float) -> None:
    """ValueError unless each duty option (``--drive-duty`` given as ``drive_duty``) is in (0, cap]
    and the cap in (0, 1]: a tool's options, checked before anything starts."""
    for name, d in duties.items():
        if not 0 < d <= max_duty <= 1:
            raise ValueError(f"--{name.replace('_', '-')} {d:g} must be in (0, --max-duty = {max_duty:g}], "
                             "--max-duty <= 1")


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt in the main thread for the block, as Ctrl-C does: a service
    stop or a ``kill`` ends a tool through the session's way out (zero commands first)."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def beside_the_loop(cfg: RobotConfig) -> Iterator[list[str]]:
    """The calling thread (a tool's: its checks, its keys) at SCHED_FIFO one step below the session's
    loop, on its CPU, for the block; nothing when ``[loop] realtime_priority`` is 0. At normal
    priority a busy machine can preempt the tool's thread while it holds the GIL, and the loop,
    waiting for it, misses the Mega's watchdog (a priority inversion). Yields what was not permitted."""
    loop = cfg.runtime.loop
    if loop.realtime_priority <= 0:
        yield []
        return
    with realtime(max(1, loop.realtime_priority - 1), loop.cpu) as problems:
        yield problems


class SessionError(RuntimeError):
    """The session cannot do what was asked (no link, arming refused, a timeout); says why."""


# stops a loaded host causes (a late feedback or command: the watchdogs did their job), after which
# an on-blocks procedure may arm again and go on: the supervisor's recoverable stops, and "outage",
# one of them that outlasted the resume window (the link lost, or the feedback stale, for longer)
RESUMABLE = frozenset(RECOVERABLE | {"outage"})


class MoveStopped(SessionError):
    """The session left ARMED during a move; ``reason`` is the supervisor's stop reason."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class DutyRefused(ValueError):
    """A duty above the session's cap, or not finite: refused, nothing sent."""


@dataclass(frozen=True)
class Sample:
    """One Feedback: host arrival time (monotonic ns), the frame, the estimate after it, and the
    host time its MCU timestamp maps to (the clock sync's estimate of when it was sampled)."""

    host_ns: int
    sampled_ns: int
    feedback: Feedback
    state: State

    @property
    def status(self) -> int:
        return self.feedback.status


@dataclass(frozen=True)
class Sent:
    """One Command sent: host time (ns), seq, duties (wire units, 1e-4) and flags."""

    host_ns: int
    seq: int
    drive: int
    steer: int
    flags: int


class Session:
    """The on-blocks session; use it as a context manager (``with Session(...) as s:``)."""

    def __init__(self, port: str, cfg: RobotConfig | None = None, *, max_duty: float,
                 log: Callable[[str], None] = print, sweep_phase: bool = False) -> None:
        """``sweep_phase``: the Commands' phase sweeps the Feedback interval (see :meth:`_serve`)."""
        if not (math.isfinite(max_duty) and 0.0 < max_duty <= 1.0):
            raise ValueError(f"max_duty = {max_duty!r}: a fraction of full scale, 0 < max_duty <= 1")
        self.cfg = cfg if cfg is not None else load_robot_config()
        self.port = port
        self.max_duty = max_duty
        self.log = log
        self.sweep_phase = sweep_phase
        parts = assemble(self.cfg, port, log)
        self.rates = parts.rates
        self.link = parts.link
        self.estimator = parts.estimator
        self.mcu_clock = parts.mcu_clock
        self.supervisor = parts.supervisor
        self.supervisor.has_reference = True  # the tool's set point is the reference
        self.stop_flags = parts.stop_flags
        self.arming = parts.arming
        self.samples: list[Sample] = []
        self.sent: list[Sent] = []
        self.faults: list[tuple] = []  # (host ns, Fault)
        self.latency_us: list[float] = []  # Command sent -> first Feedback sampled after the MCU took it
        self.acks: list[ConfigAck] = []  # the ConfigAcks of :meth:`configure`
        self._outbox: list[Any] = []  # messages for the loop thread to send (the port's one writer)
        self.error: BaseException | None = None
        self.stops: list[tuple[int, str]] = []  # (host ns, supervisor reason) each time ARMED was left
        self._cond = threading.Condition()
        self._duty = (0, 0)
        self._silent = False
        self._manual: int | None = None
        self._acked = False
        self._was_up = False
        self._was_armed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_ns = 0
        self._last_ns: int | None = None  # the previous cycle's time (a frozen host is a gap)

    # -- life cycle ----------------------------------------------------------------------------------

    def __enter__(self) -> Session:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, timeout_s: float = START_TIMEOUT_S) -> Session:
        """Open the port, start the loop, wait for the handshake and a first Feedback."""
        self._t0_ns = now_ns()
        self._thread = threading.Thread(target=self._serve, name="bringup-session", daemon=True)
        self._thread.start()
        try:
            self.wait(lambda s: True, timeout_s, f"a Feedback from {self.port} after the handshake")
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Zero commands (the stop mode), then the port closed; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        if self.link.port is not None:
            for _ in range(STOP_FRAMES):
                self._send(0, 0, self.stop_flags, now_ns())
                time.sleep(0.002)
            self.link.close()

    @property
    def peer(self) -> Hello | None:
        """The MCU's Hello (firmware version, capabilities)."""
        return self.link.peer

    @property
    def applied(self) -> ConfigAck | None:
        """The configuration the MCU applied (its ConfigAck)."""
        return self.link.applied

    @property
    def latest(self) -> Sample | None:
        return self.samples[-1] if self.samples else None

    @property
    def armed(self) -> bool:
        """The supervisor is armed and the MCU's feedback to our ENABLE says ARMED."""
        s = self.latest
        return self.supervisor.armed and self._acked and s is not None and bool(s.status & MCU_ARMED)

    # -- what the tools ask --------------------------------------------------------------------------

    def set_duty(self, drive: float, steer: float) -> None:
        """The duties while armed: fractions of full scale, positive = forward / left (a motor with
        ``[motors.<channel>] invert`` gets the other sign on the wire); DutyRefused above the cap."""
        for name, d in (("drive", drive), ("steer", steer)):
            if not (isinstance(d, (int, float)) and math.isfinite(d)) or abs(d) > self.max_duty + 1e-12:
                raise DutyRefused(f"{name} duty {d!r} refused: this session's cap is +-{self.max_duty:g}")
        with self._cond:
            self._duty = wire_duties(drive, steer, self.cfg.motors)

    def stop(self) -> None:
        """Zero duty (still armed)."""
        self.set_duty(0.0, 0.0)

    def _request(self, kind: str) -> str:
        """The operator's request (the terminal's) acted on now; '' or why it was refused."""
        with self._cond:
            self._duty = (0, 0)
            t = (now_ns() - self._t0_ns) * 1e-9
            acted = self.arming.submit([Request(kind, Source.TERMINAL)], t, self.link.up)
            return "" if acted is not None else self.arming.last_refusal

    def arm(self, timeout_s: float = ARM_TIMEOUT_S) -> None:
        """An operator's arm request; returns once the MCU is armed. Refused (SessionError) while an
        e-stop is latched: :meth:`reset` first."""
        why = self._request("arm")
        if why:
            raise SessionError(f"arming refused: {why}")
        try:
            self.wait(lambda s: self.armed, timeout_s, "arming")
        except SessionError as exc:
            sup = self.supervisor
            raise SessionError(f"{exc} (supervisor: {sup.mode.value}, {sup.reason})") from None

    def reset(self, timeout_s: float = RESET_TIMEOUT_S) -> None:
        """The operator's reset of a latched e-stop (RESET: the Mega honours its rising edge once the
        e-stop input has been closed 100 ms); returns once the MCU reports it clear, disarmed (arming
        needs :meth:`arm` after it). SessionError with the MCU's reason when refused."""
        done = len(self.supervisor.resets)
        why = self._request("reset")
        if why:
            raise SessionError(f"reset refused: {why}")
        try:
            self.wait(lambda s: len(self.supervisor.resets) > done, timeout_s, "the MCU's answer to RESET")
        except SessionError:
            raise SessionError(f"reset: no answer from the MCU in {timeout_s:g} s") from None
        last = self.supervisor.resets[-1]
        if last.mode != "done":
            raise SessionError(f"reset refused by the MCU: {last.reason}")

    def disarm(self) -> None:
        """Zero commands (the stop mode), ENABLE cleared, until the next :meth:`arm`."""
        self._request("disarm")

    def estop(self) -> None:
        """Host e-stop: Commands carry ESTOP (the MCU latches it) until a :meth:`reset`."""
        self._request("estop")

    def configure(self, timeout_s: float = 1.0, **changes: int) -> ConfigAck:
        """Disarm, then a Config of the handshake's values with ``changes`` (e.g. ``watchdog_ms=50``):
        the MCU's ConfigAck (applied, clamped or rejected). The Mega takes a Config only while
        disarmed; a reconnect handshakes with robot.toml's values again."""
        self.disarm()
        self.wait(lambda x: not x.status & MCU_ARMED, timeout_s, "the MCU to disarm")
        start = len(self.acks)
        with self._cond:
            self._outbox.append(dataclasses.replace(self.link.config_message(), **changes))
        self.wait(lambda x: len(self.acks) > start, timeout_s, f"the ConfigAck of {changes}")
        return self.acks[-1]

    @contextmanager
    def silent(self) -> Iterator[None]:
        """No Command at all while inside (the host goes silent: the MCU's watchdog must act);
        feedback is still read. The duty set point is zero afterwards."""
        with self._cond:
            self._silent = True
        try:
            yield
        finally:
            with self._cond:
                self._silent = False
                self._duty = (0, 0)

    @contextmanager
    def manual(self, flags: int) -> Iterator[None]:
        """Commands with exactly ``flags`` and zero duty while inside (e.g. ENABLE or no flags during
        a latched e-stop, to see that they do not clear it; RESET to see that it does)."""
        with self._cond:
            self._manual = int(flags)
            self._duty = (0, 0)
        try:
            yield
        finally:
            with self._cond:
                self._manual = None

    @property
    def last_command_ns(self) -> int:
        """Host time of the last Command sent (0 before any)."""
        return self.sent[-1].host_ns if self.sent else 0

    def mark(self) -> int:
        """The number of samples so far: ``samples[mark:]`` are those that come after."""
        return len(self.samples)

    def wait(self, predicate: Callable[[Sample], Any], timeout_s: float, what: str,
             since: int | None = None) -> Sample:
        """The first sample (from ``since``, default: the next one) for which ``predicate`` holds;
        SessionError naming ``what`` after ``timeout_s``, or if the session's loop has failed."""
        deadline = time.monotonic() + timeout_s
        i = self.mark() if since is None else since
        with self._cond:
            while True:
                while i < len(self.samples):
                    if predicate(self.samples[i]):
                        return self.samples[i]
                    i += 1
                self._check()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SessionError(f"timed out after {timeout_s:g} s waiting for {what}"
                                       + (f" ({self.link.stats.last_error})" if not self.link.up else ""))
                self._cond.wait(min(left, 0.05))

    def collect(self, seconds: float) -> list[Sample]:
        """The samples that arrive in the next ``seconds``."""
        start = self.mark()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._check()
            time.sleep(min(0.01, max(0.0, end - time.monotonic())))
        return self.samples[start:]

    def _check(self) -> None:
        if self.error is not None:
            raise SessionError(f"the session's loop failed: {self.error!r}") from self.error
        if self.link.fatal:
            raise SessionError(f"link: {self.link.fatal}")
        if self._stop.is_set():
            raise SessionError("the session is closed")

    # -- the loop ------------------------------------------------------------------------------------

    def _serve(self) -> None:
        """One Command per control period. With ``sweep_phase`` the period is 1/PHASE_SWEEP_CYCLES
        longer, so that each Command lands at another point of the Mega's Feedback interval: the loop
        and the Mega's sampling run at one rate on clocks that agree to a few ppm, and the Commands
        would otherwise reach the Mega at one phase for a whole run, which the motor identification
        (it takes the phase as uniform: :func:`jetson.bringup.identify._design`) cannot tell."""
        loop = self.cfg.runtime.loop
        clock = FixedRateClock(self.rates.period_us * 1000, spin_ns=SPIN_NS)
        sweep = clock.period_ns // PHASE_SWEEP_CYCLES if self.sweep_phase else 0
        try:
            with realtime(loop.realtime_priority, loop.cpu) as problems:  # as clmr run: [loop] says
                for problem in problems:
                    self.log(f"session: realtime setup: {problem}")
                while not self._stop.is_set():
                    self.link.await_bytes(clock.idle_until())
                    tick = clock.wait(watch=self.link.read_arrived)  # a Feedback in the spin read then
                    self._cycle(tick.wake_ns)
                    clock.slew(sweep)
        except BaseException as exc:  # noqa: BLE001 - reported to the caller's next call
            self.error = exc
        finally:
            with self._cond:
                self._cond.notify_all()

    def _cycle(self, now: int) -> None:
        msgs = self.link.poll(now)
        if self.link.up and not self._was_up:  # a new connection: the MCU may have restarted
            self.estimator.reset()
            self.mcu_clock.reset()
            self.arming.connected(self.link.encoder.next_seq)
        self._was_up = self.link.up
        with self._cond:
            t = (now - self._t0_ns) * 1e-9
            if self._last_ns is not None:  # a host frozen past the resume window: a new arm needed
                self.supervisor.host_gap(t, (now - self._last_ns) * 1e-9)
            self._last_ns = now
            self._ingest(msgs, t)
            s = self.estimator.state if self.link.up else None
            age_us = (now - self.mcu_clock.host_ns(s.t)) * 1e-3 if s is not None else math.inf
            next_seq = self.link.encoder.next_seq
            self._acked = self.arming.echoes.acked(s.last_cmd_seq, next_seq)[0] if s is not None else False
            mode = self.arming.assess(t, self.link.up, age_us, s, next_seq, now)
            if self.arming.lag_tripped:
                self.link.discard_output()
            if self._was_armed and mode is not Mode.ARMED:
                self._duty = (0, 0)  # a stop forgets the set point
                self.stops.append((now, self.supervisor.reason))
            self._was_armed = mode is Mode.ARMED
            flags = self._flags(mode)
            drive, steer = self._duty if flags & ENABLE and self._manual is None else (0, 0)
            silent = self._silent
            outbox, self._outbox = self._outbox, []
            self._cond.notify_all()
        for msg in outbox if self.link.up else ():
            self.link.send(msg, now)
        if not silent and self.link.port is not None:
            self._send(drive, steer, flags, now)

    def _flags(self, mode: Mode) -> int:
        if self._manual is not None:
            return self._manual
        return self.arming.flags(mode is Mode.ARMED)

    def _ingest(self, msgs: list, t: float) -> None:
        for m in msgs:
            if isinstance(m, Feedback):
                s = self.estimator.update(m)
                arrived = self.link.arrival_ns(m)
                self.mcu_clock.update(s.t, arrived)
                sampled = int(self.mcu_clock.host_ns(s.t))
                sent = self.arming.feedback(m, sampled, self.link.encoder.next_seq)
                if sent is not None:
                    self.latency_us.append((sampled - sent) * 1e-3)
                self.samples.append(Sample(arrived, sampled, m, s))
            elif isinstance(m, Log):
                self.arming.mcu_log(m, t)
            elif isinstance(m, Fault):
                self.faults.append((self.link.arrival_ns(m), m))
            elif isinstance(m, ConfigAck):  # the answer to configure(): now the config in force
                self.acks.append(m)
                self.link.applied = m

    def _send(self, drive: int, steer: int, flags: int, now: int) -> None:
        seq = self.link.send(Command(self.link.encoder.next_seq, drive, steer, flags), now)
        self.arming.sent(seq, flags, now)
        if seq is not None:
            self.sent.append(Sent(now, seq, drive, steer, flags))
