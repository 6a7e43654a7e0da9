"""``clmr calibrate odometry``: on the floor, driving, what the odometry's model takes from the geometry.

Unlike the other procedures this one drives the robot on the floor, slowly, through the same
session (the watchdog armed, ``--duty`` the largest duty sent), with robot.toml as it is (the
``invert`` keys, the steering homed from the pot, the wheel radius and the wheelbase the runtime
uses): what it measures is the error of those. The tool's thread follows a speed and a steering
angle at every Feedback (:class:`Follower`: a PI on the speed through the drive's inverse motor
model, a PD on the angle through the steering's); the IMU's yaw rate (protocol v4 Feedback,
:class:`jetson.estimation.imu.ImuReader`, its bias learnt while the robot first stands) is the
reference for the turning.

* ``--distance D``: straight ahead (the steering held at its centre, the estimate's zero) over D
  metres by the encoder at ``--speed``, then the robot stands and the operator types the distance
  its rear axle travelled, measured with a tape (``true_distance_m``). The counted distance ``s_c``
  (counts / the config's counts per metre) against the true ``s`` gives the effective rolling
  radius ``r_eff = r s / s_c`` (``[motors] wheel_radius_m``: the encoder's counts per metre scale
  by ``s_c / s``; the tyre's creep included). A tape measures the chord of a path that curved: the
  gyro's heading change ``dtheta`` over the run gives the arc ``s = chord (dtheta/2) / sin(dtheta/2)``
  (a constant curvature). Over the cruise the heading's change per metre is the curvature: by Eq. 3
  (``theta' = v tan(delta) / L``), ``tan(delta_true) = L dtheta / ds``, so the true angle was
  ``atan(L dtheta / ds)`` where the estimate read ``delta_est``: the steering offset
  ``delta0 = atan(L dtheta / ds) - delta_est`` (the angle the wheels point left when the estimate
  says 0; ``ds`` from the corrected radius). With a pot the runtime's zero is ``[encoders.steer_sensor]
  center_adc``: the overlay moves it by ``-counts_per_rad delta0`` so that zero yaw rate is
  ``delta = 0``. Without one there is no key (the zero is where the wheels point at the Mega's
  reset): the offset is printed, to centre the wheels by.
* ``--circle``: the steering held at ``--steer-deg`` and the speed at each of ``--speeds`` in turn;
  over each one's steady part, the curvature ``kappa = dtheta / ds`` (gyro over encoder), the lateral
  acceleration ``a_y = v r`` and the mean estimated angle. The kinematic model (Eq. 3:
  ``tan(delta) = L kappa``) with an understeer term, ``tan(delta) = L_eff kappa + K a_y``, fitted by
  least squares over the speeds (:func:`circle_fit`): ``L_eff`` is the zero-``a_y`` wheelbase
  (``[robot] L``); ``K`` (rad per m/s^2; the usual ``delta = L/R + K a_y`` for small angles) has no
  key in robot.toml (nothing reads it): it is printed and written as a comment. One speed gives
  ``L_eff = v tan(delta) / r`` and no ``K``. Run it after ``--distance`` with its overlay merged:
  ``kappa`` takes the wheel radius, ``delta`` the trim.

The measurements are printed as they are made (before a question or a later run could fail).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from jetson.bringup.calibrate_common import CalibrationError, Operator, Report, rearm
from jetson.bringup.session import Sample, Session, SessionError
from jetson.estimation.imu import G, ImuReader
from jetson.motor import count_delta, drive_actuator, drive_encoder, steer_actuator
from jetson.runtime.configuration.robot_config import RobotConfig

ACCEL = 0.5  # m/s^2: the speed's ramps (no wheelspin: the launch from rest at 35 N)
SETTLE_S = 0.6  # after a ramp, before a measurement window (the speed loop's and the tyres' transient)
MEASURE_S = 1.5  # a circle's window at each speed
STILL_MARGIN_S = 0.5  # standing beyond [imu] standstill_s: the gyro's bias from this much standing
HOME_TIMEOUT_S = 4.0  # the pot's first readings (the estimator's homing before an arm)
STEER_TOLERANCE = math.radians(0.3)
STEER_TIMEOUT_S = 3.0
STEER_NEAR = math.radians(2.0)  # after STEER_TIMEOUT_S this close is good enough (the windows read the angle)
STOP_TIMEOUT_S = 4.0
SPEED_KP, SPEED_KI = 6.0, 8.0  # 1/s, 1/s^2: the speed loop as the robot's mass would feel it
STEER_WN, STEER_ZETA, STEER_KI = 15.0, 1.0, 5.0  # rad/s, -, 1/s: the steering hold
STEER_SLEW = 2.0  # rad/s: the steering's set point moves to a new angle at this rate
STEER_KI_BAND = math.radians(2.0)  # the integral only this close to the set point (no wind-up on a step)
MIN_WINDOW_M = 0.1  # a window shorter than this tells nothing
CIRCLE_TRIES = 3  # a circle's speed held again after a stop in its settling or its window


@dataclass
class Track:
    """A run's samples as the analysis reads them (MCU time, the IMU's yaw rate bias-corrected)."""

    t: list[float] = field(default_factory=list)  # s, MCU time since the session's first Feedback
    mcu_us: list[int] = field(default_factory=list)  # the Feedback's own stamp (u32)
    travel: list[float] = field(default_factory=list)  # m since the first sample, the config's radius
    yaw_rate: list[float | None] = field(default_factory=list)  # rad/s over the interval before; None: none
    delta: list[float] = field(default_factory=list)  # rad, the estimate
    bias: float = 0.0  # the gyro bias taken off (rad/s)
    bias_known: bool = False  # the robot stood long enough before the run for a bias

    def rates(self) -> list[float | None]:
        """The yaw rate over each interval: a Feedback without an IMU sample (at a feedback rate near the
        IMU's) takes the next reading's mean (after the last one: the last's); None before the first."""
        out: list[float | None] = list(self.yaw_rate)
        known = [i for i, r in enumerate(out) if r is not None]
        if not known:
            return out
        later = out[known[-1]]
        for i in range(len(out) - 1, known[0] - 1, -1):
            if out[i] is None:
                out[i] = later
            else:
                later = out[i]
        return out

    def index(self, t: float) -> int:
        """The first sample at or after MCU time ``t``."""
        for i, ti in enumerate(self.t):
            if ti >= t:
                return i
        return len(self.t)


@dataclass(frozen=True)
class Window:
    """The means over a steady part ``[i0, i1]`` of a track."""

    t0: float
    t1: float
    mcu_us: tuple[int, int]
    ds: float  # m travelled (the config's radius)
    dtheta: float  # rad turned (the gyro)
    delta: float  # rad, the estimated steering angle's mean over the distance (as Eq. 3 integrates it)
    v: float  # m/s, ds over the time
    a_y: float  # m/s^2, the mean of v r (the config's radius)
    imu_share: float  # of the intervals with an IMU reading

    @property
    def curvature(self) -> float:
        return self.dtheta / self.ds if self.ds else math.nan


def track(samples: Sequence[Sample], cfg: RobotConfig) -> Track:
    """The samples as a :class:`Track`: the drive's counts as the estimator reads them (its invert),
    the IMU through :class:`ImuReader` (fed from the first sample, so the bias is the standing one)."""
    enc = drive_encoder(cfg.motors, cfg.encoders)
    sign = -1 if enc.invert else 1
    imu = ImuReader(cfg.runtime.imu)
    out, total = Track(), 0
    for i, x in enumerate(samples):
        if i:
            total += sign * count_delta(x.feedback.drive_count, samples[i - 1].feedback.drive_count)
        reading = imu.update(x.state.t, x.feedback)
        out.t.append(x.state.t)
        out.mcu_us.append(x.feedback.mcu_time_us)
        out.travel.append(total / enc.counts_per_unit)
        out.yaw_rate.append(reading.yaw_rate if reading is not None and reading.bias_known else None)
        out.delta.append(x.state.delta)
        if reading is not None:
            out.bias, out.bias_known = reading.bias, reading.bias_known
    return out


def window(tr: Track, t0: float, t1: float, scale: float = 1.0) -> Window:
    """The means over MCU times ``[t0, t1]``; ``scale`` multiplies the counted travel (the corrected
    radius over the config's). The heading change integrates each Feedback's mean yaw rate over the
    interval it is the mean of (the previous Feedback's time to its own); the steering angle is
    weighted by the distance of each interval (a moment at rest turns nothing)."""
    i0, i1 = tr.index(t0), min(tr.index(t1), len(tr.t) - 1)
    if i1 - i0 < 2:
        raise CalibrationError(f"no samples between {t0:.2f} and {t1:.2f} s")
    rates = tr.rates()
    dtheta, ay, n = 0.0, 0.0, i1 - i0
    seen = sum(1 for r in tr.yaw_rate[i0 + 1:i1 + 1] if r is not None)
    for i in range(i0 + 1, i1 + 1):
        r = rates[i]
        if r is not None:
            dtheta += r * (tr.t[i] - tr.t[i - 1])
            ay += scale * (tr.travel[i] - tr.travel[i - 1]) * r
    ds = scale * (tr.travel[i1] - tr.travel[i0])
    span = tr.t[i1] - tr.t[i0]
    steps = [(abs(tr.travel[i] - tr.travel[i - 1]), 0.5 * (tr.delta[i] + tr.delta[i - 1]))
             for i in range(i0 + 1, i1 + 1)]
    moved = sum(d for d, _ in steps)
    delta = sum(d * a for d, a in steps) / moved if moved > 0 else sum(tr.delta[i0:i1 + 1]) / (n + 1)
    return Window(tr.t[i0], tr.t[i1], (tr.mcu_us[i0], tr.mcu_us[i1]), ds, dtheta, delta, ds / span,
                  ay / span, seen / n)


def heading_change(tr: Track, i0: int = 0, i1: int | None = None) -> float:
    """The gyro's heading change (rad) from sample ``i0`` to ``i1`` (default: the last)."""
    i1 = len(tr.t) - 1 if i1 is None else i1
    rates = tr.rates()
    return sum((rates[i] or 0.0) * (tr.t[i] - tr.t[i - 1]) for i in range(i0 + 1, i1 + 1))


# -- the analysis (pure) ------------------------------------------------------------------------------


def arc_length(chord: float, dtheta: float) -> float:
    """The arc of constant curvature whose chord is ``chord`` and whose heading turns by ``dtheta``."""
    half = 0.5 * abs(dtheta)
    return chord if half < 1e-9 else chord * half / math.sin(half)


def rolling_radius(radius_m: float, counted_m: float, true_m: float) -> float:
    """The effective rolling radius: the config's ``radius_m`` counted ``counted_m`` where the robot
    travelled ``true_m`` (the counts per metre scale by ``counted_m / true_m``)."""
    if not (counted_m > 0.0 and true_m > 0.0):
        raise CalibrationError(f"counted {counted_m:.4f} m for a true {true_m:.4f} m: nothing to scale by")
    return radius_m * true_m / counted_m


def steering_offset(L: float, dtheta: float, ds: float, delta_est: float) -> float:
    """Eq. 3 read backwards, ``tan(delta) = L dtheta / ds``: the true angle less the estimate's mean
    over the window (rad; positive: the wheels point left of what the estimate says)."""
    if not ds > 0.0:
        raise CalibrationError(f"a window of {ds:.4f} m: no curvature")
    return math.atan(L * dtheta / ds) - delta_est


def pot_centre(center_adc: float, counts_per_rad: float, offset: float) -> float:
    """``center_adc`` such that the estimate reads the true angle (``(adc - c) / k = delta_true``)."""
    return center_adc - counts_per_rad * offset


@dataclass(frozen=True)
class CircleFit:
    """``tan(delta) = L kappa + K a_y`` over the circles' windows."""

    L: float
    K: float | None  # rad per m/s^2 (None: one speed only)
    residual_rad: float  # rms of tan(delta) less the fit's (0 with as many windows as unknowns)
    points: tuple[tuple[float, float, float], ...]  # (kappa 1/m, a_y m/s^2, tan(delta)) per window


def circle_fit(points: Sequence[tuple[float, float, float]]) -> CircleFit:
    """Least squares of ``tan(delta) = L kappa + K a_y`` (Eq. 3 with an understeer term) over
    ``(kappa, a_y, tan(delta))`` points; with one point (or one lateral acceleration) ``K`` is
    not known and ``L = tan(delta) / kappa``."""
    pts = tuple(points)
    if not pts or any(not k for k, _, _ in pts):
        raise CalibrationError("no circle with a curvature to fit")
    ays = [a for _, a, _ in pts]
    if len(pts) == 1 or max(ays) - min(ays) < 0.05 * max(abs(a) for a in ays):
        L = sum(tn / k for k, _, tn in pts) / len(pts)
        res = math.sqrt(sum((tn - L * k) ** 2 for k, _, tn in pts) / len(pts))
        return CircleFit(L, None, res, pts)
    skk = sum(k * k for k, _, _ in pts)
    ska = sum(k * a for k, a, _ in pts)
    saa = sum(a * a for _, a, _ in pts)
    skt = sum(k * tn for k, _, tn in pts)
    sat = sum(a * tn for _, a, tn in pts)
    det = skk * saa - ska * ska
    L = (skt * saa - sat * ska) / det
    K = (skk * sat - ska * skt) / det
    res = math.sqrt(sum((tn - L * k - K * a) ** 2 for k, a, tn in pts) / len(pts))
    return CircleFit(L, K, res, pts)


# -- driving ------------------------------------------------------------------------------------------


class Follower:
    """A speed and a steering angle followed at every Feedback, by the tool's thread.

    The speed: a PI on the estimate's error, as a force on the robot's mass (``SPEED_KP``,
    ``SPEED_KI``) plus the set point's acceleration, through the drive's inverse motor model at the
    measured speed (its back-EMF) and battery. The steering: its set point slewed to ``delta_ref`` at
    ``STEER_SLEW``, a PD on the angle with the stiffness and damping of a ``STEER_WN`` second-order
    system on ``[robot]``'s steering inertia (the motor's own back-EMF damping counted in), a slow
    integral near the set point for a steady torque (tyre scrub), through the steering's inverse model
    at zero rate. Duties beyond the session's cap are clipped to it.
    """

    def __init__(self, s: Session, cfg: RobotConfig) -> None:
        self.s = s
        self.drive, self.steer = drive_actuator(cfg.motors), steer_actuator(cfg.motors)
        self.mass, self.inertia = cfg.robot.mass, cfg.robot.inertia_w
        self.nominal_v = cfg.runtime.actuation.nominal_battery_v
        self.v_ref = self.a_ref = self.delta_ref = 0.0
        self.travel = 0.0  # m since the follower started, the estimate's counts
        self._enc = drive_encoder(cfg.motors, cfg.encoders)
        self._last: Sample | None = None
        self._delta_cmd: float | None = None  # the slewed set point (None: from the first sample's angle)
        self.reset()

    def reset(self) -> None:
        """The integrators cleared (after a stop: the duty set point was forgotten)."""
        self._force_i = 0.0
        self._torque_i = 0.0

    def follow(self, x: Sample, drive: bool = True) -> None:
        st = x.state
        last, self._last = self._last, x
        dt = min(max((st.t - last.state.t) if last is not None else 0.0, 0.0), 0.05)
        if last is not None:
            sign = -1 if self._enc.invert else 1
            self.travel += sign * count_delta(x.feedback.drive_count, last.feedback.drive_count) / \
                self._enc.counts_per_unit
        v_bat = st.battery_v if st.battery_v > 0.0 else self.nominal_v
        cap = self.s.max_duty
        drive_duty = 0.0
        if drive:
            e = self.v_ref - st.v
            force = self.mass * (SPEED_KP * e + self.a_ref) + self._force_i
            drive_duty = self.drive.duty_for(force, st.v, v_bat)
            if abs(drive_duty) < cap:  # no wind-up against the cap
                self._force_i += self.mass * SPEED_KI * e * dt
            drive_duty = min(max(drive_duty, -cap), cap)
        else:
            self._force_i = 0.0
        cmd = st.delta if self._delta_cmd is None else self._delta_cmd
        cmd += min(max(self.delta_ref - cmd, -STEER_SLEW * dt), STEER_SLEW * dt)
        self._delta_cmd = cmd
        e_d = cmd - st.delta
        stiffness = self.inertia * STEER_WN ** 2
        damping = max(2.0 * STEER_ZETA * STEER_WN * self.inertia - self.steer.linear(1.0, v_bat)[1], 0.0)
        torque = stiffness * e_d - damping * st.omega + self._torque_i
        steer_duty = self.steer.duty_for(torque, 0.0, v_bat)
        if abs(steer_duty) < cap and abs(self.delta_ref - st.delta) < STEER_KI_BAND:
            self._torque_i += stiffness * STEER_KI * e_d * dt
        steer_duty = min(max(steer_duty, -cap), cap)
        self.s.set_duty(drive_duty, steer_duty)

    def next(self, what: str) -> Sample:
        """The next Feedback (re-arming after a recoverable stop: the speed's set point then starts from
        the speed the stop left, so a ramp goes on from there)."""
        rearmed = not self.s.armed
        if rearmed:
            rearm(self.s, what)
            self.reset()
        x = self.s.wait(lambda _: True, 0.5, f"a feedback while {what}")
        if rearmed:
            self.v_ref, self.a_ref = x.state.v, 0.0
        return x


def stand(s: Session, seconds: float) -> None:
    """Zero duty (the bridge brakes: both counts still, so the IMU's bias is learnt) for ``seconds``,
    and on while the steering's zero is still taken from the pot's first readings (the estimator's
    ``HOME_BEFORE_ARM``; at most HOME_TIMEOUT_S more)."""
    s.stop()
    s.collect(seconds)
    left = HOME_TIMEOUT_S
    while s.estimator.homing_before_arm and left > 0:
        s.collect(0.1)
        left -= 0.1


def steer_to(f: Follower, delta: float) -> None:
    """The steering to ``delta`` standing (the drive braked), held there until it is within
    STEER_TOLERANCE and slow for 0.2 s; after STEER_TIMEOUT_S within STEER_NEAR will do (the
    measurement reads the angle it drove at), else SessionError."""
    f.delta_ref, f.v_ref, f.a_ref = delta, 0.0, 0.0
    t0 = since = None
    while True:
        x = f.next("steering to the start angle")
        f.follow(x, drive=False)
        t0 = x.state.t if t0 is None else t0
        if abs(x.state.delta - delta) < STEER_TOLERANCE and abs(x.state.omega) < 0.2:
            since = x.state.t if since is None else since
            if x.state.t - since >= 0.2:
                return
        else:
            since = None
        if x.state.t - t0 > STEER_TIMEOUT_S:
            if abs(x.state.delta - delta) < STEER_NEAR:
                f.s.log(f"calibrate: the steering at {math.degrees(x.state.delta):+.2f} deg for "
                        f"{math.degrees(delta):+.2f} deg after {STEER_TIMEOUT_S:g} s: driving on")
                return
            f.s.stop()
            raise SessionError(f"the steering did not settle at {math.degrees(delta):+.1f} deg in "
                               f"{STEER_TIMEOUT_S:g} s (it reads {math.degrees(x.state.delta):+.2f} deg)")


def ramp_to(f: Follower, v: float, *, hold_s: float = 0.0, until_m: float | None = None,
            what: str) -> tuple[float, float]:
    """The speed set point ramped to ``v`` at ACCEL, then held for ``hold_s`` or until the follower has
    travelled ``until_m``; returns the MCU times the hold began and ended."""
    x = f.next(what)
    t_last = x.state.t
    start_hold: float | None = None
    while True:
        f.follow(x)
        x = f.next(what)
        dt = x.state.t - t_last
        t_last = x.state.t
        step = ACCEL * dt
        if abs(v - f.v_ref) > step:
            f.a_ref = math.copysign(ACCEL, v - f.v_ref)
            f.v_ref += math.copysign(step, v - f.v_ref)
            continue
        f.v_ref, f.a_ref = v, 0.0
        start_hold = x.state.t if start_hold is None else start_hold
        if until_m is not None:
            if f.travel >= until_m:
                return start_hold, x.state.t
        elif x.state.t - start_hold >= hold_s:
            return start_hold, x.state.t


def come_to_rest(f: Follower, what: str) -> None:
    """Ramp the speed to 0, then brake until the drive count stands for 0.3 s (steering still held)."""
    ramp_to(f, 0.0, what=what)
    last, since, t0 = None, None, None
    while True:
        x = f.next(what)
        f.follow(x, drive=False)
        t0 = x.state.t if t0 is None else t0
        if last is not None and x.feedback.drive_count == last:
            since = x.state.t if since is None else since
            if x.state.t - since >= 0.3:
                break
        else:
            since = None
        last = x.feedback.drive_count
        if x.state.t - t0 > STOP_TIMEOUT_S:
            break
    f.s.stop()


def _check_speeds(cfg: RobotConfig, speeds: Sequence[float], duty: float) -> None:
    """Refused before anything moves: a speed the duty cap cannot reach by the motor model (no load)."""
    drive = drive_actuator(cfg.motors)
    top = drive.top_rate(cfg.runtime.actuation.nominal_battery_v) * duty / drive.motor.max_duty
    for v in speeds:
        if not 0.0 < v <= 0.85 * top:
            raise CalibrationError(f"speed {v:g} m/s: more than 85 % of what --duty {duty:g} reaches by the "
                                   f"motor model ({top:.2f} m/s at no load): lower it or raise --duty")


def _stopped_within(s: Session, start_ns: int) -> list[str]:
    return [reason for t, reason in s.stops if t >= start_ns]


# -- the procedures -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class StraightRun:
    """What ``--distance`` drove: the track, the sample at rest before it, the cruise's MCU times."""

    track: Track
    rest: int  # the track's index of the last sample before the drive started
    cruise: tuple[float, float]  # the speed's hold at the cruise speed, MCU s
    stops: tuple[str, ...] = ()  # the session's stops while driving (supervisor reasons)


def drive_straight(port: str, cfg: RobotConfig, op: Operator, *, distance: float, speed: float, duty: float,
                   log=print) -> StraightRun:
    """Stand (the gyro's bias, the pot's zero), centre the steering, drive ``distance`` by the encoder at
    ``speed`` with the steering held at 0, come to rest."""
    _check_speeds(cfg, [speed], duty)
    if distance < 4 * speed * speed / (2 * ACCEL) + MIN_WINDOW_M:
        raise CalibrationError(f"--distance {distance:g} m is too short for {speed:g} m/s (ramps of "
                               f"{ACCEL:g} m/s^2 and a cruise to measure on)")
    brake_m = speed * speed / (2 * ACCEL)
    with Session(port, cfg, max_duty=duty, log=log) as s:
        s.arm()
        start, begun = s.mark(), s.samples[-1].host_ns
        op.watch(f"the robot drives {distance:g} m straight ahead at {speed:g} m/s and stops: mark where its "
                 "rear axle's centre is now, and keep the path clear")
        stand(s, cfg.runtime.imu.standstill_s + STILL_MARGIN_S)
        f = Follower(s, cfg)
        steer_to(f, 0.0)
        s.stop()
        rest = s.mark() - 1
        f.travel = 0.0
        t_cruise, t_end = ramp_to(f, speed, until_m=distance - brake_m, what="driving straight")
        come_to_rest(f, "stopping")
        s.collect(0.2)
        stops = tuple(_stopped_within(s, begun))
        samples = s.samples[start:]
    return StraightRun(track(samples, cfg), max(rest - start, 0), (t_cruise, t_end), stops)


def distance_report(run: StraightRun, cfg: RobotConfig, op: Operator, distance: float, log=print) -> Report:
    """``--distance``'s results from its run and the operator's tape: the rolling radius, the trim."""
    report = Report("odometry-distance")
    tr, i0 = run.track, run.rest
    counted = tr.travel[-1] - tr.travel[i0]
    turned = heading_change(tr, i0)
    enc = drive_encoder(cfg.motors, cfg.encoders)
    log(f"odometry: counted {counted:.4f} m by the config's wheel radius {cfg.motors.wheel_radius_m:g} m "
        f"(drive encoder {enc.counts_per_unit:.1f} counts/m); the gyro turned "
        f"{math.degrees(turned):+.2f} deg on the way"
        + ("" if tr.bias_known else " (no IMU reading with a bias: no heading)"))
    if run.stops:
        log(f"odometry: the session stopped while driving ({', '.join(run.stops)}) and re-armed: the counts "
            "are whole, the curvature is the path's (the angle weighted by the distance)")
    chord = op.number("true_distance_m", "true distance the rear axle travelled (m, taped from the mark "
                      "to where it stands)?", 0.05 * distance, 20.0 * distance)
    arc = arc_length(chord, turned)
    radius = rolling_radius(cfg.motors.wheel_radius_m, counted, arc)
    scale = radius / cfg.motors.wheel_radius_m
    report.findings.update(counted_m=counted, true_chord_m=chord, true_arc_m=arc, heading_change_rad=turned,
                           wheel_radius_m=radius, scale=scale, counts_per_m=enc.counts_per_unit / scale,
                           bias_rad_s=tr.bias, stops=run.stops)
    report.say(
        f"rolling radius: {radius * 1e3:.3f} mm (config {cfg.motors.wheel_radius_m * 1e3:g} mm, "
        f"{100 * (scale - 1):+.2f} %): {counted:.4f} m counted, {arc:.4f} m travelled"
        + (f" (the tape's {chord:.4f} m chord of an arc turning {math.degrees(turned):+.2f} deg)"
           if abs(turned) > 1e-3 else "")
        + f"; the drive encoder's {enc.counts_per_unit / scale:.2f} counts/m (config "
          f"{enc.counts_per_unit:.2f})"
    )
    report.set("motors.wheel_radius_m", round(radius, 6))
    if not tr.bias_known:
        report.say("steering trim: not measured: no IMU reading (Capabilities.IMU, [imu] present) or no "
                   "standstill for its bias")
        return report
    w = window(tr, run.cruise[0] + SETTLE_S, run.cruise[1], scale)
    report.findings["window"] = w
    log(f"odometry: cruise {w.ds:.3f} m at {w.v:.3f} m/s, turned {math.degrees(w.dtheta):+.3f} deg, the "
        f"steering estimate {math.degrees(w.delta):+.3f} deg (gyro bias {math.degrees(tr.bias):+.4f} deg/s)")
    if w.ds < MIN_WINDOW_M or w.imu_share < 0.5:
        report.say(f"steering trim: not measured: a cruise of {w.ds:.3f} m, IMU readings in "
                   f"{100 * w.imu_share:.0f} % of it (a longer --distance)")
        return report
    offset = steering_offset(cfg.robot.L, w.dtheta, w.ds, w.delta)
    report.findings["steer_offset_rad"] = offset
    side = "left" if offset > 0 else "right"
    text = (f"steering trim: the wheels point {abs(math.degrees(offset)):.3f} deg {side} of the estimate's "
            f"angle (atan(L dtheta/ds) - delta, Eq. 3, L = {cfg.robot.L:g} m): zero yaw rate is at "
            f"{math.degrees(-offset):+.3f} deg of the estimate")
    sensor = cfg.encoders.steer_sensor
    if sensor.present:
        centre = pot_centre(sensor.center_adc, sensor.counts_per_rad, offset)
        report.findings["center_adc"] = centre
        report.say(f"{text}; the pot's centre {centre:.2f} (config {sensor.center_adc:g}) makes it 0")
        report.set("encoders.steer_sensor.center_adc", round(centre, 2))
    else:
        report.say(f"{text}; no pot: the steering's zero is where the wheels point at the Mega's reset "
                   f"and no key holds a trim: centre them {abs(math.degrees(offset)):.2f} deg to the "
                   f"{'right' if offset > 0 else 'left'} of where they were, before each start")
        report.comments.append(f"steering trim {math.degrees(offset):+.3f} deg (the wheels {side} of the "
                               "zero; no pot: no key, centre the wheels by it before each start)")
    return report


def calibrate_distance(port: str, cfg: RobotConfig, op: Operator, *, distance: float, speed: float = 0.3,
                       duty: float = 0.5, log=print) -> Report:
    """``--distance``: the rolling radius and the steering trim (see the module's text)."""
    run = drive_straight(port, cfg, op, distance=distance, speed=speed, duty=duty, log=log)
    return distance_report(run, cfg, op, distance, log)


def drive_circles(port: str, cfg: RobotConfig, op: Operator, *, steer_deg: float, speeds: Sequence[float],
                  duty: float, log=print) -> tuple[list[Window], bool, tuple[str, ...]]:
    """Stand, steer to ``steer_deg``, hold each speed of ``speeds`` in turn (again after a stop in it, up
    to CIRCLE_TRIES times): each one's window (printed as it is measured), whether the gyro had a
    bias, the stops in the windows that had one every time."""
    _check_speeds(cfg, speeds, duty)
    if not speeds:
        raise CalibrationError("no speed to drive the circle at")
    if not 0.0 < abs(steer_deg) < cfg.robot.delta_max_deg:
        raise CalibrationError(f"--steer-deg {steer_deg:g}: not 0, and inside robot.delta_max_deg "
                               f"{cfg.robot.delta_max_deg:g}")
    delta = math.radians(steer_deg)
    radius = cfg.robot.L / math.tan(abs(delta))
    windows: list[Window] = []
    with Session(port, cfg, max_duty=duty, log=log) as s:
        s.arm()
        start = s.mark()
        op.watch(f"the robot drives a circle of about {radius:.2f} m radius to the "
                 f"{'left' if delta > 0 else 'right'} at {', '.join(f'{v:g}' for v in speeds)} m/s: clear "
                 f"{2 * radius + 0.5:.1f} m around it")
        stand(s, cfg.runtime.imu.standstill_s + STILL_MARGIN_S)
        f = Follower(s, cfg)
        steer_to(f, delta)
        tr = track(s.samples[start:], cfg)
        unsteady: list[str] = []
        for v in speeds:
            for attempt in range(CIRCLE_TRIES):
                stopped = len(s.stops)
                t0, _ = ramp_to(f, v, hold_s=SETTLE_S, what=f"the circle at {v:g} m/s")
                _, t1 = ramp_to(f, v, hold_s=MEASURE_S, what=f"the circle at {v:g} m/s")
                reasons = [r for _, r in s.stops[stopped:]]
                if not reasons:
                    break
                log(f"odometry: the session stopped during the circle at {v:g} m/s ({', '.join(reasons)}) "
                    "and re-armed: " + ("again" if attempt < CIRCLE_TRIES - 1 else "no steady window"))
            else:
                unsteady += reasons
            tr = track(s.samples[start:], cfg)
            w = window(tr, t0 + SETTLE_S, t1)
            windows.append(w)
            log(f"odometry: circle at {w.v:.3f} m/s: {w.ds:.3f} m, turned {math.degrees(w.dtheta):+.2f} deg "
                f"(curvature {w.curvature:.4f} 1/m, a_y {w.a_y:+.3f} m/s^2), steering estimate "
                f"{math.degrees(w.delta):+.3f} deg, IMU readings in {100 * w.imu_share:.0f} % of it")
        come_to_rest(f, "stopping")
    return windows, tr.bias_known, tuple(unsteady)


def circle_report(windows: Sequence[Window], bias_known: bool, stops: Sequence[str],
                  cfg: RobotConfig) -> Report:
    """``--circle``'s results from its windows: the effective wheelbase, the understeer gradient."""
    report = Report("odometry-circle")
    if not bias_known or any(w.imu_share < 0.5 for w in windows):
        raise CalibrationError("no IMU reading (Capabilities.IMU, [imu] present) or no standstill for its "
                               "bias: the circle needs the gyro")
    if stops:
        raise CalibrationError(f"the session stopped during the circles ({', '.join(stops)}): run again")
    fit = circle_fit([(w.curvature, w.a_y, math.tan(w.delta)) for w in windows])
    report.findings.update(L=fit.L, K=fit.K, residual=fit.residual_rad, windows=list(windows))
    report.say(f"wheelbase: L_eff = {fit.L * 1e3:.2f} mm (config {cfg.robot.L * 1e3:g} mm, "
               f"{100 * (fit.L / cfg.robot.L - 1):+.2f} %): tan(delta) = L kappa + K a_y over "
               f"{len(windows)} circle(s) at {math.degrees(windows[0].delta):+.1f} deg (Eq. 3 with an "
               "understeer term)")
    report.set("robot.L", round(fit.L, 5))
    if fit.K is None:
        report.say("understeer gradient: not measured (one lateral acceleration: give two --speeds)")
    else:
        deg_per_g = math.degrees(fit.K) * G
        report.say(f"understeer gradient: K = {fit.K:+.5f} rad/(m/s^2) ({deg_per_g:+.3f} deg/g; positive: "
                   "understeer); robot.toml has no key for it (nothing reads it): written as a comment")
        report.comments.append(f"understeer gradient K = {fit.K:+.6f} rad/(m/s^2) ({deg_per_g:+.3f} deg/g): "
                               "tan(delta) = L kappa + K a_y; no robot.toml key reads it")
    return report


def calibrate_circle(port: str, cfg: RobotConfig, op: Operator, *, steer_deg: float = 25.0,
                     speeds: Sequence[float] = (0.25, 0.5), duty: float = 0.5, log=print) -> Report:
    """``--circle``: the effective wheelbase and the understeer gradient (see the module's text)."""
    windows, bias_known, stops = drive_circles(port, cfg, op, steer_deg=steer_deg, speeds=speeds, duty=duty,
                                               log=log)
    return circle_report(windows, bias_known, stops, cfg)
