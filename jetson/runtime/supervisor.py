"""Safety supervisor: decides every cycle whether the motors may move, and says why not.

Modes: ``DISCONNECTED`` (no link) -> ``STARTING`` (handshake done; zero commands until
``arm_zero_cycles`` fresh feedbacks in a row) -> ``ARMED`` (the controller drives the motors).
A trip commands zero duty with ENABLE cleared and records the reason:

* recoverable (``link_down``, ``stale_feedback``, ``mcu_watchdog``, ``mcu_not_armed``): once the link
  is healthy again the robot re-arms only through ``STARTING`` (zero commands, then ENABLE);
* e-stop (``estop``: the MCU reports ESTOP, or the host asks): held until the e-stop clears, then
  ``STARTING``;
* latched (``nonfinite``, ``speed_limit``, ``steer_limit``, ``steer_rate_limit``, ``low_battery``,
  ``mcu_fault``): the motors stay off for the rest of the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from jetson.runtime.estimator import State
from jetson.runtime.settings import SupervisorConfig
from protocol.flags import Faults, Status

RECOVERABLE = {"link_down", "stale_feedback", "mcu_watchdog", "mcu_not_armed"}
LATCHED_FAULTS = Faults.OVERCURRENT | Faults.UNDERVOLTAGE | Faults.DRIVE_ENCODER | Faults.STEER_ENCODER
ARM_CONFIRM_CYCLES = 20  # armed this many cycles without the MCU acknowledging an ENABLE command: re-arm


class Mode(Enum):
    DISCONNECTED = "disconnected"
    STARTING = "starting"
    ARMED = "armed"
    ESTOP = "estop"
    TRIPPED = "tripped"  # latched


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
    mode: Mode = Mode.DISCONNECTED
    reason: str = "not connected"
    events: list[Event] = field(default_factory=list)
    trips: dict[str, int] = field(default_factory=dict)
    _zero_ok: int = 0
    _unconfirmed: int = 0
    _last_samples: int = -1

    @property
    def armed(self) -> bool:
        return self.mode is Mode.ARMED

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
        """Stop the motors for ``reason`` (latched unless the reason is recoverable)."""
        if self.mode is Mode.TRIPPED:
            return
        if reason in RECOVERABLE:
            self._enter(Mode.STARTING, reason, t)
        elif reason == "estop":
            self._enter(Mode.ESTOP, reason, t)
        else:
            self._enter(Mode.TRIPPED, reason, t)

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
        if c.min_battery_v > 0 and 0 < s.battery_v < c.min_battery_v:
            return "low_battery"
        if s.faults & LATCHED_FAULTS:
            return "mcu_fault"
        return ""

    def assess(self, t: float, link_up: bool, feedback_age_us: float, s: State | None,
               estop_request: bool = False, mcu_acked: bool = False) -> Mode:
        """Update the mode from this cycle's facts; returns it (ARMED: the controller may drive).

        ``mcu_acked``: the state's feedback echoes a Command sent with ENABLE since arming, so its
        status bits say what the MCU made of our arming (earlier feedback cannot).
        """
        if self.mode is Mode.TRIPPED:
            return self.mode
        if not link_up or s is None:
            if self.mode is not Mode.DISCONNECTED:
                self._enter(Mode.DISCONNECTED, "link_down", t)
            return self.mode
        estop = estop_request or bool(s.status & Status.ESTOP)
        if estop:
            self.trip("estop", t)
            return self.mode
        bad = self.violation(s)
        if bad:
            self.trip(bad, t)
            return self.mode
        fresh = feedback_age_us <= self.stale_us
        new_sample = s.samples != self._last_samples
        self._last_samples = s.samples
        if self.mode in (Mode.DISCONNECTED, Mode.ESTOP):  # this cycle sends the first zero command
            self._enter(Mode.STARTING, "connected" if self.mode is Mode.DISCONNECTED else "estop cleared", t)
            return self.mode
        if self.mode is Mode.ARMED:
            if not fresh:
                self.trip("stale_feedback", t)
            elif mcu_acked and s.status & Status.WATCHDOG_TRIPPED:
                self.trip("mcu_watchdog", t)
            elif mcu_acked and not s.status & Status.ARMED:
                self.trip("mcu_not_armed", t)
            elif not mcu_acked:
                self._unconfirmed += 1
                if self._unconfirmed > ARM_CONFIRM_CYCLES:
                    self.trip("mcu_not_armed", t)
            else:
                self._unconfirmed = 0
            return self.mode
        # STARTING: zero commands until enough fresh feedbacks in a row
        if fresh and new_sample:
            self._zero_ok += 1
        elif not fresh:
            self._zero_ok = 0
        if self._zero_ok >= self.cfg.arm_zero_cycles:
            self._enter(Mode.ARMED, "armed", t)
        return self.mode
