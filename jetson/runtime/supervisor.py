"""Safety supervisor: decides every cycle whether the motors may move, and says why not.

Modes (each is a :class:`protocol.RunMode` of the same name, sent in telemetry):
``DISCONNECTED`` (no link) -> ``IDLE`` (connected, disarmed: waiting for an operator's arm
request) -> ``STARTING`` (zero commands until ``arm_zero_cycles`` fresh feedbacks in a row) ->
``ARMED`` (the controller drives the motors).

The runtime never arms by itself: an operator's arm request (:meth:`Supervisor.request_arm`: a
key, ``--arm`` at start, ``{"arm": true}`` on the navigation input) grants arming, and the grant
stands until an e-stop, a latched trip or an operator's disarm. A stop commands zero duty with
ENABLE cleared and records the reason (one :class:`protocol.StopReason` each):

* recoverable (``link_down``, ``stale_feedback``, ``mcu_watchdog``, ``mcu_not_armed``): the grant
  stands, so once the link is healthy again the robot re-arms, only through ``STARTING``;
* e-stop (``estop``: the MCU reports ESTOP, or the host asks): ``ESTOP`` until an arm request;
  that request first has the MCU reset its latch (Commands with RESET, no ENABLE) and goes on to
  ``STARTING`` only when the MCU's feedback to a RESET shows ESTOP clear;
* latched (``nonfinite``, ``speed_limit``, ``steer_limit``, ``steer_rate_limit``, ``low_battery``,
  ``battery_sense``, ``mcu_fault``): ``TRIPPED`` until an arm request finds the limit clear;
* not armed (``awaiting_arm``, ``no_reference``, ``operator``): ``IDLE``.

The motion and battery limits are checked while ``STARTING``/``ARMED`` (a trip) and when an arm
request comes (a refusal: the mode stays, the reason says why).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from jetson.runtime.estimator import State
from jetson.runtime.settings import SupervisorConfig
from protocol.flags import Faults, RunMode, Status, StopReason

RECOVERABLE = {"link_down", "stale_feedback", "mcu_watchdog", "mcu_not_armed"}
LATCHED = {"nonfinite", "speed_limit", "steer_limit", "steer_rate_limit", "low_battery", "battery_sense",
           "mcu_fault"}
# status bits as plain ints: an IntFlag & costs microseconds, several per cycle (hot path)
ESTOP, WATCHDOG_TRIPPED, MCU_ARMED = int(Status.ESTOP), int(Status.WATCHDOG_TRIPPED), int(Status.ARMED)
LATCHED_FAULTS = int(Faults.OVERCURRENT | Faults.UNDERVOLTAGE | Faults.DRIVE_ENCODER | Faults.STEER_ENCODER)
ARM_CONFIRM_CYCLES = 20  # armed this many cycles without the MCU acknowledging an ENABLE command: re-arm
RESET_CONFIRM_FEEDBACKS = 3  # feedbacks answering a RESET that still show ESTOP: the reset is refused


class Mode(Enum):
    DISCONNECTED = "disconnected"
    STARTING = "starting"
    ARMED = "armed"
    ESTOP = "estop"
    TRIPPED = "tripped"  # latched until an operator's arm request
    IDLE = "idle"  # connected, disarmed: waiting for an operator's arm request

    @property
    def run_mode(self) -> RunMode:
        """The wire code of this mode (telemetry, the cycle log's ``mode`` column)."""
        return RunMode[self.name]


def stop_reason(reason: str) -> StopReason:
    """The wire code of a supervisor reason; NONE for the reasons that are not stops ('armed', ...)."""
    return StopReason.__members__.get(reason.upper(), StopReason.NONE)


@dataclass
class Event:
    t: float
    mode: str
    reason: str


@dataclass
class Supervisor:
    cfg: SupervisorConfig
    stale_us: int
    steer_trip_rad: float  # robot.delta_max + supervisor.steer_trip_margin_deg
    has_reference: bool = True  # something to follow: without it an arm request is refused
    log: Callable[[str], None] = field(default=lambda msg: None, repr=False)
    mode: Mode = Mode.DISCONNECTED
    reason: str = "not_connected"
    granted: bool = False  # the operator's arm request stands
    events: list[Event] = field(default_factory=list)
    trips: dict[str, int] = field(default_factory=dict)
    _arm_request: bool = False
    _disarm_request: bool = False
    _resetting: bool = False
    _reset_answers: int = 0
    _fault_mask: int = 0  # MCU faults latched before the arm request (the ENABLE edge clears them)
    _zero_ok: int = 0
    _unconfirmed: int = 0
    _last_samples: int = -1

    @property
    def armed(self) -> bool:
        return self.mode is Mode.ARMED

    @property
    def resetting(self) -> bool:
        """The runtime sends Commands with RESET (and never ENABLE) while this is true."""
        return self.mode is Mode.ESTOP and self._resetting

    @property
    def latched(self) -> bool:
        """A latched trip holds the motors off (until an operator's arm request)."""
        return self.mode is Mode.TRIPPED

    def request_arm(self) -> None:
        """An operator's arm request: acted on at the next :meth:`assess`."""
        self._arm_request, self._disarm_request = True, False

    def request_disarm(self) -> None:
        """An operator's disarm: zero commands, the grant withdrawn (IDLE, reason ``operator``)."""
        self._disarm_request, self._arm_request = True, False

    def _enter(self, mode: Mode, reason: str, t: float) -> None:
        if mode is self.mode and reason == self.reason:
            return
        if mode is Mode.TRIPPED or (self.mode is Mode.ARMED and mode is not Mode.ARMED):
            self.trips[reason] = self.trips.get(reason, 0) + 1
        self.mode, self.reason = mode, reason
        self._zero_ok = 0
        self._unconfirmed = 0
        self.events.append(Event(t, mode.value, reason))

    def trip(self, reason: str, t: float) -> None:
        """Stop the motors for ``reason``; an e-stop or a latched reason withdraws the arm grant."""
        if self.mode is Mode.TRIPPED and reason != "estop":
            return
        if reason in RECOVERABLE:
            self._enter(Mode.STARTING if self.granted else Mode.IDLE, reason, t)
            return
        self.granted = False
        self._resetting = False
        self._enter(Mode.ESTOP if reason == "estop" else Mode.TRIPPED, reason, t)

    def violation(self, s: State) -> str:
        """The first limit a state breaks, or ''."""
        c = self.cfg
        values = (s.x, s.y, s.theta, s.v, s.delta, s.omega)
        if not all(math.isfinite(v) for v in values):
            return "nonfinite"
        if abs(s.v) > c.max_speed:
            return "speed_limit"
        if abs(s.delta) > self.steer_trip_rad:
            return "steer_limit"
        if abs(s.omega) > c.max_steer_rate:
            return "steer_rate_limit"
        if c.battery_sense_wired and s.battery_v <= 0:
            return "battery_sense"  # the sense is wired, the MCU reads none: a broken divider or lead
        if c.min_battery_v > 0 and 0 < s.battery_v < c.min_battery_v:
            return "low_battery"
        if s.faults & LATCHED_FAULTS & ~self._fault_mask:
            return "mcu_fault"
        return ""

    def assess(self, t: float, link_up: bool, feedback_age_us: float, s: State | None,
               estop_request: bool = False, mcu_acked: bool = False, reset_acked: bool = False) -> Mode:
        """Update the mode from this cycle's facts; returns it (ARMED: the controller may drive).

        ``mcu_acked``: the state's feedback echoes a Command sent with ENABLE since arming, so its
        status bits say what the MCU made of our arming (earlier feedback cannot).
        ``reset_acked``: it echoes a Command sent with RESET, so its ESTOP bit is the reset's answer.
        """
        connected = link_up and s is not None
        if self._disarm_request:
            self._disarm_request = False
            self.granted = False
            if self.mode in (Mode.STARTING, Mode.ARMED, Mode.IDLE):
                self._enter(Mode.IDLE, "operator", t)
        mcu_estop = connected and bool(s.status & ESTOP)
        if estop_request or (mcu_estop and not self.resetting):
            self.trip("estop", t)
        if self.mode is Mode.ESTOP:
            return self._estop_cycle(t, s if connected else None, estop_request, reset_acked)
        if self.mode is Mode.TRIPPED:
            return self._tripped_cycle(t, s if connected else None)
        if not connected:
            if self.mode is not Mode.DISCONNECTED:
                self._enter(Mode.DISCONNECTED, "link_down", t)
            return self.mode
        if mcu_acked:
            self._fault_mask = 0  # the ENABLE edge cleared the old faults: every fault counts again
        if self.mode in (Mode.STARTING, Mode.ARMED):
            bad = self.violation(s)
            if bad:
                self.trip(bad, t)
                return self.mode
        fresh = feedback_age_us <= self.stale_us
        new_sample = s.samples != self._last_samples
        self._last_samples = s.samples
        if not self.granted:
            return self._idle_cycle(t, s)
        if self.mode in (Mode.DISCONNECTED, Mode.IDLE):  # this cycle sends the first zero command
            self._enter(Mode.STARTING, "connected", t)
            return self.mode
        if self.mode is Mode.ARMED:
            return self._armed_cycle(t, s, fresh, mcu_acked)
        # STARTING: zero commands until enough fresh feedbacks in a row
        if fresh and new_sample:
            self._zero_ok += 1
        elif not fresh:
            self._zero_ok = 0
        if self._zero_ok >= self.cfg.arm_zero_cycles:
            self._enter(Mode.ARMED, "armed", t)
        return self.mode

    def _take_arm_request(self) -> bool:
        request, self._arm_request = self._arm_request, False
        return request

    def _refusal(self, s: State) -> str:
        """Why an arm request cannot be granted now ('' if it can)."""
        if not self.has_reference:
            return "no_reference"
        self._fault_mask = s.faults & LATCHED_FAULTS  # reported before arming: the ENABLE edge clears them
        return self.violation(s)

    def _grant(self, t: float, s: State) -> Mode:
        why = self._refusal(s)
        if why:
            self.log(f"supervisor: arm request refused: {why}")
            self._enter(Mode.IDLE if self.mode is Mode.DISCONNECTED else self.mode, why, t)
            return self.mode
        self.granted = True
        self._enter(Mode.STARTING, "arm_request", t)
        return self.mode

    def _idle_cycle(self, t: float, s: State) -> Mode:
        if self._take_arm_request():
            return self._grant(t, s)
        if self.mode is not Mode.IDLE:
            self._enter(Mode.IDLE, "awaiting_arm" if self.has_reference else "no_reference", t)
        return self.mode

    def _tripped_cycle(self, t: float, s: State | None) -> Mode:
        if s is not None and self._take_arm_request():
            return self._grant(t, s)
        return self.mode

    def _estop_cycle(self, t: float, s: State | None, estop_request: bool, reset_acked: bool) -> Mode:
        """ESTOP: an arm request starts the reset; the MCU's answer to it decides."""
        if s is None or estop_request:
            self._resetting = False
            return self.mode
        if not self._resetting:
            if self._take_arm_request():
                self._resetting, self._reset_answers = True, 0
                self.log("supervisor: arm request: resetting the e-stop "
                         "(RESET, then zero commands, then ENABLE)")
            return self.mode
        if not reset_acked:
            return self.mode
        if not s.status & ESTOP:
            self._resetting = False
            return self._grant(t, s)
        self._reset_answers += 1
        if self._reset_answers >= RESET_CONFIRM_FEEDBACKS:
            self._resetting = False
            self.log("supervisor: e-stop reset refused by the MCU: is the e-stop input still open?")
            self._enter(Mode.ESTOP, "estop", t)
        return self.mode

    def _armed_cycle(self, t: float, s: State, fresh: bool, mcu_acked: bool) -> Mode:
        if not fresh:
            self.trip("stale_feedback", t)
        elif mcu_acked and s.status & WATCHDOG_TRIPPED:
            self.trip("mcu_watchdog", t)
        elif mcu_acked and not s.status & MCU_ARMED:
            self.trip("mcu_not_armed", t)
        elif not mcu_acked:
            self._unconfirmed += 1
            if self._unconfirmed > ARM_CONFIRM_CYCLES:
                self.trip("mcu_not_armed", t)
        else:
            self._unconfirmed = 0
        return self.mode
