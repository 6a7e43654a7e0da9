"""State estimation from FEEDBACK, timed by the MCU's microsecond clock.

* drive velocity ``v`` and steering rate ``omega`` (Eq. 4): encoder differences over a window of
  at least ``velocity_window_ms`` (one count of quantisation over a longer time is a smaller
  velocity error), divided by the MCU time between the two samples, not the host's arrival
  times (pty and USB jitter do not enter the estimate). A late, lost or skipped frame changes
  the span, never the ratio: the estimate is the counted travel over the MCU time it took. A
  repeated or older sample (not after the last one on the wrapping u32 clock) is ignored;
* steering angle ``delta`` from the steering encoder or the potentiometer; a sample without a
  pot reading moves the last angle by the steering encoder's increment (the encoder counts from
  where it powered up, so its absolute angle is no stand-in for the pot's);
* homing: every port open resets the Mega and its steering count restarts at 0 wherever the
  wheels point. After each :meth:`Estimator.reset` (a restarted MCU) the encoder's zero is taken
  from the potentiometer (the mean over the first ``HOME_SAMPLES`` samples that read it), so the
  steering zero survives a reset; without a pot the count's zero (the angle at the reset) is the
  centre: the operator's promise that the wheels were centred (:attr:`Estimator.homed_by`). One
  pot reading is far coarser than the encoder (default: 1 ADC count = 0.26 deg, noise 0.5 count;
  0.15 deg per reading), and a zero off by ``e`` turns the heading by ``e s / L`` per metre
  ``s``: the mean of ``HOME_SAMPLES`` = 2500 readings has a standard error of 0.0030 deg
  (``0.15 deg / sqrt(2500)``; 8 readings: 0.054 deg, 4-10 cm of drift over the SIL demo's
  circle). The homing goes on while the robot drives (25 s at 100 Hz, 2.5 s at 1 kHz; a run arms
  after 5 cycles), and each refinement of the zero also corrects the odometry integrated with
  the previous one (to first order: the heading by ``shift * sum(ds / (L cos^2 delta))``, the
  position with it), so the pose ends as if the final zero had been known from the first sample.
  ``clmr sil``'s start (``Runtime(home_before_arm=True)``) holds its arm request for the first
  ``HOME_BEFORE_ARM`` = 250 readings, at rest (2.5 s at 100 Hz: 0.0096 deg), so that the robot
  does not steer by a zero a few readings old (each correction is a jump of the pose the tracking
  law then follows);
  The readings taken while driving carry the pot's own error at those angles (its linearity after
  ``clmr calibrate steering``) into the zero, and the zero takes in the encoder's quantisation at
  the angles driven (what a count cannot tell: up to half a count, 0.019 deg);
* reconnects (:meth:`Estimator.reconnect`): a link can drop and return without the MCU
  restarting. The first feedback of the new connection tells (:func:`bridge_verdict`): its MCU
  clock ran on by the host time elapsed and its counts follow the last ones at a plausible speed
  -> the same boot: the gap is one more feedback interval (the counted travel along the arc at
  the mid steering angle, as below), the homing kept; anything else, or a gap longer than
  ``bridge_gap_s``, -> a reset (the travel during the outage is lost, the steering homed again);
* wiring: an encoder with ``invert`` (``[encoders.<channel>]``) has its raw counts' sign flipped
  here, where the counts are read, and nowhere else;
* odometry ``(x, y, theta)`` integrating Eq. 1 and Eq. 3 over each feedback interval with the
  travelled counts (exact, not the filtered speed) at the interval's mid heading and mid steer.

The ``e_dot`` of Eq. 33 is the controller's own backward difference of the velocity error
(:mod:`jetson.control.controllers`), low-passed on hardware by ``controller.<name>.limits.
edot_filter_tau`` in robot.toml: one definition, used by the simulator and the robot alike.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from jetson.motor import Encoder, SteerSensorParams, count_delta, steer_sensor_angle
from protocol.messages import Feedback

U32 = 1 << 32
U32_HALF = 1 << 31  # MCU time steps of this or more are backwards (serial-number arithmetic)
HOME_SAMPLES = 2500  # pot readings averaged for the steering encoder's zero after a (re)connection
HOME_BEFORE_ARM = 250  # of them, at rest before a start's arm (clmr run --arm, clmr sil): 0.0096 deg
CLOCK_EPS_S = 0.02  # how far the host may misplace the last sample before a gap (its latency, drift)
COUNT_SLACK = 2  # drive counts of quantisation allowed on top of a plausible travel


@dataclass(frozen=True)
class State:
    """The estimate after the latest feedback (SI units; ``t`` is MCU time since the first feedback)."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    delta: float
    omega: float
    battery_v: float
    status: int
    faults: int
    last_cmd_seq: int
    samples: int

    def moved(self, t: float, x: float, y: float, theta: float, delta: float) -> State:
        """This sample at another time, pose and steering angle (speed, rates and the MCU's fields kept)."""
        # the constructor, not dataclasses.replace (several times cheaper: once or twice per cycle)
        return State(t, x, y, theta, self.v, delta, self.omega, self.battery_v, self.status, self.faults,
                     self.last_cmd_seq, self.samples)


class McuClock:
    """MCU time -> host monotonic time, from the arrival times of the FEEDBACK frames.

    The offset ``host - mcu`` of the least-delayed frame is the best estimate of the clocks'
    offset (every other frame arrived later than it was sampled); it may rise by at most
    ``drift_ppm`` of the elapsed time, so a crystal slower than the host clock is followed.
    """

    def __init__(self, drift_ppm: float = 200.0):
        self.drift = drift_ppm * 1e-6
        self.reset()

    def reset(self) -> None:
        self.offset_ns: float | None = None
        self._last_host_ns = 0

    def update(self, mcu_t: float, host_ns: int) -> None:
        candidate = host_ns - mcu_t * 1e9
        if self.offset_ns is None:
            self.offset_ns = candidate
        else:
            self.offset_ns = min(self.offset_ns + self.drift * (host_ns - self._last_host_ns), candidate)
        self._last_host_ns = host_ns

    def host_ns(self, mcu_t: float) -> float:
        """Host time at which the MCU clock read ``mcu_t`` (s since the connection's first sample)."""
        return (self.offset_ns or 0.0) + mcu_t * 1e9


def predict(s: State, dt: float, L: float) -> State:
    """The state ``dt`` seconds later at constant ``v`` and ``omega`` (Eq. 1, 3, 4; latency compensation)."""
    if dt <= 0.0:
        return s
    delta = s.delta + s.omega * dt  # Eq. 4
    dth = s.v * math.tan(0.5 * (s.delta + delta)) / L * dt  # Eq. 3
    th = s.theta + 0.5 * dth
    return s.moved(s.t + dt, s.x + s.v * math.cos(th) * dt, s.y + s.v * math.sin(th) * dt, s.theta + dth,
                   delta)


@dataclass(frozen=True)
class Outage:
    """A connection lost: its last sample, when the host clock says it was taken, and the bounds."""

    last: Feedback
    last_host_ns: float
    arrival_ns: Callable[[Feedback], float]  # host time a feedback of the new connection arrived
    max_gap_s: float  # [estimator] bridge_gap_s
    max_speed: float  # m/s no robot's travel exceeds ([supervisor] max_speed: |v| above it trips)
    log: Callable[[str], None]


def bridge_verdict(last: Feedback, last_host_ns: float, fb: Feedback, fb_host_ns: float,
                   counts_per_m: float, max_gap_s: float, max_speed: float) -> str:
    """Why ``fb`` (the first feedback after a reconnect) may not continue ``last``'s boot ('' if it may).

    The host elapsed time ``A`` (``fb``'s arrival minus ``last``'s sampling, from the clock sync) is
    at least the true gap ``E`` less ``CLOCK_EPS_S`` and at most ``E`` plus ``fb``'s latency. On the
    same boot the MCU clock advanced by ``E``: ``A - slack <= dt <= A + eps`` with ``slack =
    max_gap_s / 2`` (the first frame's latency allowed). A restart during the outage has its clock
    at ``new <= E`` since boot, so ``dt = new - old`` fails that test unless ``old <= slack + eps``
    (the last sample came right after its boot) or ``old >= 2**32 - max_gap_s - eps`` (right
    before its wrap): there the counts decide, a restart's being near zero (``max_speed`` times the
    outage at most)."""
    host_s = (fb_host_ns - last_host_ns) * 1e-9
    if host_s > max_gap_s:
        return f"outage of {host_s * 1e3:.0f} ms longer than bridge_gap_s {max_gap_s * 1e3:.0f} ms"
    dt_us = (fb.mcu_time_us - last.mcu_time_us) % U32
    if dt_us == 0 or dt_us >= U32_HALF:
        return "the MCU clock went back (restarted)"
    dt_s, slack_s = dt_us * 1e-6, 0.5 * max_gap_s
    if not host_s - slack_s <= dt_s <= host_s + CLOCK_EPS_S:
        return f"the MCU clock advanced {dt_s * 1e3:.0f} ms in {host_s * 1e3:.0f} ms of host time (restarted)"
    travel = abs(count_delta(fb.drive_count, last.drive_count))
    if travel > max_speed * dt_s * counts_per_m + COUNT_SLACK:
        return (f"the drive counts jumped {travel / counts_per_m * 1e3:.0f} mm in {dt_s * 1e3:.0f} ms "
                f"(restarted)")
    old_s = last.mcu_time_us * 1e-6
    near_boot_or_wrap = old_s <= slack_s + CLOCK_EPS_S or old_s >= U32 * 1e-6 - max_gap_s - CLOCK_EPS_S
    if near_boot_or_wrap and abs(fb.drive_count) <= max_speed * host_s * counts_per_m + COUNT_SLACK:
        return "the MCU clock is near its boot or its wrap and the counts near zero: a restart is possible"
    return ""


class Estimator:
    """Feedback -> State. Feed every Feedback in arrival order; :attr:`state` is the latest estimate."""

    def __init__(self, drive: Encoder, steer: Encoder, wheelbase: float, *, window_s: float = 0.01,
                 steer_sensor: SteerSensorParams | None = None, use_sensor: bool = False,
                 x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0):
        self.drive = drive
        self.steer = steer
        self.L = wheelbase
        self.window_s = window_s
        self._window_us = round(window_s * 1e6)
        self.sensor = steer_sensor
        self.use_sensor = use_sensor and steer_sensor is not None
        self._drive_sign = -1 if drive.invert else 1
        self._steer_sign = -1 if steer.invert else 1
        self._pose = [x0, y0, theta0]
        self.reset()

    def reset(self) -> None:
        """Forget the history: the MCU restarted (its counters and clock start again; the pose is kept)."""
        self.state: State | None = None
        self._t_us = 0  # unwrapped MCU time of the last sample
        self._last: Feedback | None = None
        self._delta = 0.0  # steering angle of the last sample
        self._hist: deque[tuple[int, int, float]] = deque()  # (t_us, drive_count, delta)
        self._drive_total = 0  # unwrapped drive counts since the first sample
        self._samples = 0  # the pose is kept: odometry goes on across a reconnect
        self._zero = 0.0  # steering counts (signed) at delta = 0 since the MCU's last reset
        self._home_n = 0  # the pot's zero estimates so far (up to HOME_SAMPLES)
        self._home_sum = 0.0
        # the odometry's sensitivity to the zero while it is homed: d(theta)/d(delta offset) and
        # d(x, y)/d(delta offset) of the pose integrated since the reset (first order)
        self._sens = [0.0, 0.0, 0.0]
        self.homed_by = "power_up"  # "sensor" once the pot gave the zero
        self._outage: Outage | None = None  # a reconnect whose first feedback is still to come
        self.discontinuity = ""  # why the last reconnect could not continue the odometry (caller clears)

    def reconnect(self, clock: McuClock, arrival_ns: Callable[[Feedback], float], *, max_gap_s: float,
                  max_speed: float, log: Callable[[str], None]) -> None:
        """A new connection: no estimate until its first feedback, which tells whether the MCU
        restarted (:meth:`reset`, re-homing) or not (odometry bridged over the gap; see
        :func:`bridge_verdict`). ``clock`` is the sync of the connection lost (before its reset),
        ``arrival_ns`` the host arrival time of a feedback of the new one; the verdict is logged."""
        if self._outage is not None and self.state is None:  # no feedback since the last reconnect
            self._outage = Outage(self._outage.last, self._outage.last_host_ns, arrival_ns, max_gap_s,
                                  max_speed, log)
            return
        if self._last is None or self.state is None or clock.offset_ns is None:
            self.reset()  # nothing to continue (the first connection)
            log(f"runtime: {self.homing_note()}")
            return
        self._outage = Outage(self._last, clock.host_ns(self.state.t), arrival_ns, max_gap_s, max_speed, log)
        self.state = None  # nothing is fresh until the new connection's first feedback

    def _after_outage(self, fb: Feedback, o: Outage) -> None:
        """The first feedback after a reconnect: bridge the gap (same boot) or reset."""
        self._outage = None
        why = bridge_verdict(o.last, o.last_host_ns, fb, o.arrival_ns(fb), self.drive.counts_per_unit,
                             o.max_gap_s, o.max_speed)
        if why:
            self.reset()
            self.discontinuity = why  # the runtime's supervisor withdraws the arm grant (a new arm needed)
            o.log(f"runtime: odometry not bridged: {why}; the travel during the outage is lost; "
                  f"{self.homing_note()}")
            return
        dt_ms = (fb.mcu_time_us - o.last.mcu_time_us) % U32 * 1e-3
        travel_mm = abs(count_delta(fb.drive_count, o.last.drive_count)) / self.drive.counts_per_unit * 1e3
        o.log(f"runtime: the same MCU boot across a {dt_ms:.0f} ms outage: odometry bridged over "
              f"{travel_mm:.0f} mm travelled meanwhile; steering homing kept")

    @property
    def homing(self) -> bool:
        """The steering zero is still being averaged from the pot (fewer than HOME_SAMPLES readings)."""
        return self.sensor is not None and self.sensor.present and self._home_n < HOME_SAMPLES

    @property
    def homing_before_arm(self) -> bool:
        """Fewer than HOME_BEFORE_ARM pot readings in the zero (a start's arm request waits for them)."""
        return self.homing and not self.use_sensor and self._home_n < HOME_BEFORE_ARM

    @property
    def samples(self) -> int:
        """Feedback samples taken since the link came up (the cycle log's ``fb_seq``)."""
        return self._samples

    @property
    def travel(self) -> float:
        """The drive wheel's signed travel since the last reset (m; counts over counts per metre)."""
        return self._drive_total / self.drive.counts_per_unit

    @property
    def last_feedback(self) -> Feedback | None:
        """The Feedback the latest estimate is of (None before any since the last reset)."""
        return self._last

    @property
    def steer_zero(self) -> float:
        """The steering counts (signed for the wiring) at delta = 0, as homed so far."""
        return self._zero

    def take_zero(self, zero: float) -> None:
        """Take ``zero`` (as :attr:`steer_zero`) as the homed zero from the next sample on: no homing."""
        self._zero, self._home_n, self.homed_by = zero, HOME_SAMPLES, "sensor"

    def _homing(self, fb: Feedback) -> None:
        """The steering encoder's zero from the pot (mean of the first HOME_SAMPLES readings); a
        refined zero corrects the odometry integrated with the previous one."""
        if self._home_n >= HOME_SAMPLES or self.sensor is None:
            return
        angle = steer_sensor_angle(fb.steer_sensor, self.sensor)
        if angle is None:
            return
        self._home_n += 1
        self._home_sum += self._steer_sign * fb.steer_count - angle * self.steer.counts_per_unit
        zero = self._home_sum / self._home_n
        if not self.use_sensor:  # a new zero is no motion: the angles kept for the rate move with it
            shift = (zero - self._zero) / self.steer.counts_per_unit
            self._delta -= shift
            self._hist = deque((t, n, d - shift) for t, n, d in self._hist)
            # every angle integrated so far was ``shift`` too high: the pose as with the new zero
            dth, dx, dy = self._sens
            x, y, th = self._pose
            self._pose = [x - shift * dx, y - shift * dy, th - shift * dth]
        self._zero = zero
        self.homed_by = "sensor"

    def homing_note(self) -> str:
        """What the steering zero of a new connection comes from (logged at every connection)."""
        if self.sensor is not None and self.sensor.present:
            return ("steering zero from the potentiometer (homed at every connection; without a reading "
                    "the angle at the Mega's reset is taken as the centre)")
        return ("no steering potentiometer: the steering zero is the angle at the Mega's reset (every port "
                "open): the wheels must be centred then")

    def encoder_angle(self, steer_count: int) -> float:
        """The steering angle of a raw steering count: sign for the wiring, zero from the homing."""
        return (self._steer_sign * steer_count - self._zero) / self.steer.counts_per_unit

    def steer_angle(self, fb: Feedback) -> float:
        """The steering angle of one sample on its own (pot if used and read, else the encoder)."""
        if self.use_sensor:
            assert self.sensor is not None  # use_sensor needs one (__init__)
            angle = steer_sensor_angle(fb.steer_sensor, self.sensor)
            if angle is not None:
                return angle
        return self.encoder_angle(fb.steer_count)

    def _steer_after(self, fb: Feedback, last: Feedback) -> float:
        """The steering angle of ``fb`` following ``last``, without a jump between two sources."""
        if (self.use_sensor and self.sensor is not None  # (use_sensor needs one)
                and steer_sensor_angle(fb.steer_sensor, self.sensor) is None):
            step = self._steer_sign * count_delta(fb.steer_count, last.steer_count)
            return self._delta + step / self.steer.counts_per_unit
        return self.steer_angle(fb)

    def update(self, fb: Feedback) -> State:
        if self._outage is not None:
            self._after_outage(fb, self._outage)
        last = self._last
        self._homing(fb)
        if last is None:
            delta = self.steer_angle(fb)
            v = omega = 0.0
        else:
            dt_us = (fb.mcu_time_us - last.mcu_time_us) % U32
            if dt_us == 0 or dt_us >= U32_HALF:  # repeated, or older than the last: nothing new
                assert self.state is not None  # the last Feedback's (a reconnect's first is never one)
                return self.state
            delta = self._steer_after(fb, last)
            self._t_us += dt_us
            dn = self._drive_sign * count_delta(fb.drive_count, last.drive_count)
            self._drive_total += dn
            ds = dn / self.drive.counts_per_unit
            d_old = self._delta
            x, y, th = self._pose
            # Eq. 3 over the interval at the mid steering angle, then Eq. 1 at the mid heading
            d_mid = 0.5 * (delta + d_old)
            dth = ds * math.tan(d_mid) / self.L
            mid = th + 0.5 * dth
            c, s_ = math.cos(mid), math.sin(mid)
            if not self.use_sensor and self.homing:  # the pose's sensitivity to the zero being homed
                g = ds / (self.L * math.cos(d_mid) ** 2)  # d(dth)/d(delta)
                sens = self._sens
                k = sens[0] + 0.5 * g  # d(mid heading)/d(delta)
                sens[1] -= ds * s_ * k
                sens[2] += ds * c * k
                sens[0] += g
            x += ds * c
            y += ds * s_
            th += dth  # continuous (unwrapped) heading
            self._pose = [x, y, th]
        t_us = self._t_us
        self._hist.append((t_us, self._drive_total, delta))
        # keep the newest sample at least a window old (whole microseconds: a span of exactly one
        # window is one, never two, periods)
        while len(self._hist) > 2 and t_us - self._hist[1][0] >= self._window_us:
            self._hist.popleft()
        if len(self._hist) >= 2:
            t0, n0, d0 = self._hist[0]
            span = (t_us - t0) * 1e-6
            v = (self._drive_total - n0) / self.drive.counts_per_unit / span
            omega = (delta - d0) / span  # Eq. 4: omega = d(delta)/dt
        t = t_us * 1e-6
        self._last = fb
        self._delta = delta
        self._samples += 1
        x, y, th = self._pose
        self.state = State(t, x, y, th, v, delta, omega, fb.battery_mv * 1e-3, fb.status, fb.faults,
                           fb.last_cmd_seq, self._samples)
        return self.state
