"""Safety supervisor: decides every cycle whether the motors may move, and says why not.

Modes (each is a :class:`protocol.RunMode` of the same name, sent in telemetry):
``DISCONNECTED`` (no link) -> ``IDLE`` (connected, disarmed: waiting for an operator's arm
request) -> ``STARTING`` (zero commands until ``arm_zero_cycles`` fresh feedbacks in a row) ->
``ARMED`` (the controller drives the motors).

The runtime never arms by itself: an operator's arm request (:meth:`Supervisor.request_arm`: a
key, ``--arm`` at the first connection, an allowed navigation input) grants arming, and the grant
stands until an e-stop, a latched trip, an operator's disarm or a protective stop longer than
``resume_window_s``. An arm request is valid for ``arm_request_timeout_s`` and is dropped by any
stop, link loss or reset. A stop commands zero duty with ENABLE cleared and records the reason
(one :class:`protocol.StopReason` each):

* protective (``link_down``, ``stale_feedback``, ``mcu_watchdog``, ``mcu_not_armed``): the grant
  stands for ``resume_window_s``, so a link healthy again within it re-arms, only through
  ``STARTING``; a longer stop, a host frozen past the window or a Mega restart withdraws the grant
  (``outage``: a new arm request is needed);
* e-stop (``estop``: the MCU reports ESTOP, or the host asks): ``ESTOP`` until a **reset**, its own
  act (:meth:`Supervisor.request_reset`: Commands with RESET and no ENABLE, whose first is the
  rising edge the Mega honours once its e-stop input has been closed 100 ms, PROTOCOL.md 6), or the
  Mega's own reset button; a reset never arms: it ends in ``IDLE`` (``reset``), and arming needs a
  new arm request made after it. An arm request while the e-stop is latched is refused;
* latched (``nonfinite``, ``speed_limit``, ``steer_limit``, ``steer_rate_limit``, ``low_battery``,
  ``battery_sense``, ``mcu_fault``, ``command_lag``, ``link_faults``): ``TRIPPED`` until an arm
  request finds the limit clear;
* not armed (``awaiting_arm``, ``no_reference``, ``operator``, ``reset``, ``outage``): ``IDLE``.

The motion and battery limits are checked while ``STARTING``/``ARMED`` (a trip) and when an arm
request comes (a refusal: the mode stays, the reason says why).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from jetson.runtime.configuration.settings import SupervisorConfig
from jetson.runtime.control_loop.estimator import State
from protocol.flags import Faults, RunMode, Status, StopReason

RECOVERABLE = {"link_down", "stale_feedback", "mcu_watchdog", "mcu_not_armed"}
LATCHED = {"nonfinite", "speed_limit", "steer_limit", "steer_rate_limit", "low_battery", "battery_sense",
           "mcu_fault", "command_lag", "link_faults", "traction"}
# status bits as plain ints: an IntFlag & costs microseconds, several per cycle (hot path)
ESTOP, WATCHDOG_TRIPPED, MCU_ARMED = int(Status.ESTOP), int(Status.WATCHDOG_TRIPPED), int(Status.ARMED)
ESTOP_INPUT, RESET_READY = int(Status.ESTOP_INPUT), int(Status.RESET_READY)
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
    resets: list[Event] = field(default_factory=list)  # each reset: its time, "done" or "refused", the source
    _arm_request_t: float | None = None  # when the pending arm request was made (nan: at the next assess)
    _disarm_request: bool = False
    _reset_source: str = ""  # a pending reset request's source
    _resetting: bool = False
    _resetting_by: str = ""  # the source of the reset in progress
    _protective_since: float | None = None  # a protective stop of the granted robot began then
    _withdrawn: bool = False  # the grant was withdrawn by an outage (the idle reason says so)
    dropped: int = 0  # times the pending requests were dropped: a request held elsewhere (--arm's) checks it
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

    def request_arm(self, t: float | None = None) -> None:
        """An operator's arm request made at run time ``t`` (None: now, i.e. the next :meth:`assess`):
        granted there if it can be, valid for ``arm_request_timeout_s``, dropped by any stop."""
        self._arm_request_t, self._disarm_request = (math.nan if t is None else t), False

    def request_disarm(self) -> None:
        """An operator's disarm: zero commands, the grant withdrawn (IDLE, reason ``operator``)."""
        self._disarm_request = True
        self.drop_requests()

    def request_reset(self, source: str = "terminal") -> None:
        """An operator's reset of a latched e-stop (its own act: it never arms); ``source`` is logged."""
        self._reset_source = source or "operator"

    def drop_requests(self) -> None:
        """Forget the pending arm and reset requests (a stop, a link loss, a reset)."""
        self.dropped += 1
        self._arm_request_t = None
        self._reset_source = ""

    @property
    def arm_pending(self) -> bool:
        return self._arm_request_t is not None

    def _withdraw(self, t: float, why: str) -> None:
        """The grant withdrawn by a protective stop past the resume window (or a frozen host, a Mega
        restart): the robot stays stopped until a new arm request."""
        if not self.granted:
            return
        self.granted = False
        self._withdrawn = True
        self._protective_since = None
        self.drop_requests()
        self.log(f"supervisor: {why}: a new arm request is needed")
        self._enter(Mode.DISCONNECTED if self.mode is Mode.DISCONNECTED else Mode.IDLE, "outage", t)

    def host_gap(self, t: float, gap_s: float) -> None:
        """The host did not run for ``gap_s`` (frozen, suspended): past the resume window the grant goes."""
        if gap_s > self.cfg.resume_window_s and self.mode in (Mode.STARTING, Mode.ARMED, Mode.DISCONNECTED):
            self._withdraw(t, f"the host was frozen for {gap_s:.2f} s (beyond resume_window_s "
                              f"{self.cfg.resume_window_s:g} s)")

    def mcu_restarted(self, t: float, why: str) -> None:
        """The MCU restarted (or its odometry could not be continued) across a reconnect."""
        self._withdraw(t, f"the MCU restarted or the link was lost too long ({why})")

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
        """Stop the motors for ``reason``; an e-stop or a latched reason withdraws the arm grant.
        Any stop drops the pending requests."""
        if self.mode is (Mode.ESTOP if reason == "estop" else Mode.TRIPPED):
            return
        self.drop_requests()
        if reason in RECOVERABLE:
            if self.granted and self._protective_since is None:
                self._protective_since = t
            self._enter(Mode.STARTING if self.granted else Mode.IDLE, reason, t)
            return
        self.granted = False
        self._resetting = False
        self._enter(Mode.ESTOP if reason == "estop" else Mode.TRIPPED, reason, t)

    def note(self, reason: str, t: float) -> None:
        """An event that is no stop (``wheelspin``): in the events and the log."""
        self.events.append(Event(t, self.mode.value, reason))
        self.log(f"{reason} at t = {t:.2f} s")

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
               estop_request: bool = False, mcu_acked: bool = False, reset_acked: bool = False,
               estop_bit_stale: bool = False) -> Mode:
        """Update the mode from this cycle's facts; returns it (ARMED: the controller may drive).

        ``mcu_acked``: the state's feedback echoes a Command sent with ENABLE since arming, so its
        status bits say what the MCU made of our arming (earlier feedback cannot).
        ``reset_acked``: it echoes a Command sent with RESET, so its ESTOP bit is the reset's answer.
        ``estop_bit_stale``: the MCU reported a reset of its own after the state's feedback was
        sampled (:meth:`mcu_reset`), so its ESTOP bit is from before it (the next feedback tells).
        """
        connected = link_up and s is not None
        self._age_requests(t)
        if self._disarm_request:
            self._disarm_request = False
            self.granted = False
            self._protective_since = None
            if self.mode in (Mode.STARTING, Mode.ARMED, Mode.IDLE):
                self._enter(Mode.IDLE, "operator", t)
        mcu_estop = connected and s is not None and bool(s.status & ESTOP) and not estop_bit_stale
        if estop_request or (mcu_estop and not self.resetting):
            self.trip("estop", t)
        if self.mode is Mode.ESTOP:
            return self._estop_cycle(t, s if connected else None, estop_request, reset_acked)
        if self._reset_source:
            self.log("supervisor: reset ignored: no e-stop is latched")
            self._reset_source = ""
        if self.mode is Mode.TRIPPED:
            return self._tripped_cycle(t, s if connected else None)
        since = self._protective_since
        if self.granted and since is not None and t - since > self.cfg.resume_window_s:
            self._withdraw(t, f"a protective stop ({self.reason}) lasted {t - since:.2f} s, beyond "
                              f"resume_window_s {self.cfg.resume_window_s:g} s")
        if not connected:
            if self.mode is not Mode.DISCONNECTED:
                if self.granted and self._protective_since is None:
                    self._protective_since = t
                self.drop_requests()
                self._enter(Mode.DISCONNECTED, "link_down", t)
            return self.mode
        assert s is not None  # connected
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
            self._protective_since = None
            self._enter(Mode.ARMED, "armed", t)
        return self.mode

    def _age_requests(self, t: float) -> None:
        """Stamp a request made between cycles; drop one older than ``arm_request_timeout_s`` and one
        that an armed robot does not need."""
        r = self._arm_request_t
        if r is None:
            return
        if math.isnan(r):
            self._arm_request_t = t
        elif self.mode in (Mode.STARTING, Mode.ARMED) and self.granted:
            self._arm_request_t = None  # already granted: nothing to keep for later
        elif t - r > self.cfg.arm_request_timeout_s:
            self._arm_request_t = None
            self.log("supervisor: arm request dropped: not granted within "
                     f"{self.cfg.arm_request_timeout_s:g} s")

    def _take_arm_request(self) -> bool:
        request, self._arm_request_t = self._arm_request_t is not None, None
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
        self._withdrawn = False
        self._protective_since = None
        self._enter(Mode.STARTING, "arm_request", t)
        return self.mode

    def _idle_cycle(self, t: float, s: State) -> Mode:
        if self._take_arm_request():
            return self._grant(t, s)
        if self.mode is not Mode.IDLE:
            why = "outage" if self._withdrawn else "awaiting_arm" if self.has_reference else "no_reference"
            self._enter(Mode.IDLE, why, t)
        return self.mode

    def _tripped_cycle(self, t: float, s: State | None) -> Mode:
        if s is not None and self._take_arm_request():
            return self._grant(t, s)
        return self.mode

    def _estop_cycle(self, t: float, s: State | None, estop_request: bool, reset_acked: bool) -> Mode:
        """ESTOP: a reset request sends RESET (its first Command is the edge the MCU judges); the
        MCU's answer decides. An arm request is refused: the latch must be reset first."""
        if self._arm_request_t is not None:
            self._arm_request_t = None
            self.log("supervisor: arm request refused: the e-stop is latched; reset it first ([r], "
                     "clmr reset, or the reset button at the robot), then arm")
        if s is None or estop_request:
            self._resetting = False
            return self.mode
        if not self._resetting:
            if self._reset_source:
                self._resetting, self._reset_answers = True, 0
                self._resetting_by, self._reset_source = self._reset_source, ""
                self.log(f"supervisor: resetting the e-stop (RESET, from {self._resetting_by}); the robot "
                         "stays disarmed until a new arm request")
            return self.mode
        if not reset_acked:
            return self.mode
        if not s.status & ESTOP:
            return self._reset_done(t, self._resetting_by)
        self._reset_answers += 1
        if self._reset_answers >= RESET_CONFIRM_FEEDBACKS:
            self._resetting = False
            why = reset_refusal(s.status)
            self.resets.append(Event(t, "refused", f"{self._resetting_by}: {why}"))
            self.log(f"supervisor: e-stop reset at t = {t:.2f} s ({self._resetting_by}) refused by the MCU: "
                     f"{why}")
            self._enter(Mode.ESTOP, "estop", t)
        return self.mode

    def mcu_reset(self, t: float, source: str) -> bool:
        """The Mega reports a reset of its own (``Log(RESET, BUTTON)``: its reset button): the latch
        is clear without our RESET; disarmed until a new arm request, as after ours. Whether it
        ended an e-stop."""
        if self.mode is not Mode.ESTOP:
            return False
        self._reset_done(t, source)
        return True

    def _reset_done(self, t: float, source: str) -> Mode:
        """The MCU's latch is clear: IDLE (``reset``), no grant; arming needs a new request."""
        self._resetting = False
        self.drop_requests()
        self.granted = False
        self._withdrawn = False
        self.resets.append(Event(t, "done", source))
        self.log(f"supervisor: e-stop reset at t = {t:.2f} s ({source}); disarmed until a new arm request")
        self._enter(Mode.IDLE, "reset", t)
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


def reset_refusal(status: int) -> str:
    """Why the MCU kept its e-stop latched after a RESET, from its status bits."""
    if status & ESTOP_INPUT:
        return "the e-stop input is open (close the loop, wait 0.1 s, reset again)"
    if not status & RESET_READY:
        return ("the e-stop input has not been closed long enough (100 ms, PROTOCOL.md 6), or the RESET "
                "was held across its closing: reset again")
    return "the MCU did not take the RESET edge (lost on the link?): reset again"
