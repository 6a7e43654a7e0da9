"""The reference's time: when the trajectory advances, pauses and resumes.

The reference is a function of time from the first arm. A short interruption (the supervisor
stopping the motors for up to ``pause_after_s``: a stall, a reconnect) does not stop it: the robot
coasts on and the tracking law takes up the small lag. A longer one pauses it; at the next arm
it resumes from the point of the path nearest the robot (:func:`nearest_time`), so the robot never
reverses to a point it passed while stopped, and from rest: the path's clock rises to its rate on
the launch's time warp within ``[reference] max_accel`` (:meth:`ReferenceClock.resume_from`,
:class:`jetson.reference.launch.Resume`).

:func:`clamped` is the one place where a reference (trajectory, tracking law or UDP input)
is held within ``[reference] max_speed`` and ``max_steer_rate`` before the controller sees it.
"""

from __future__ import annotations

import math
from dataclasses import replace

from jetson.reference import ReferencePath, RefSample
from jetson.reference.launch import Resume, warped
from jetson.runtime.configuration.settings import ReferenceConfig

COARSE_STEP_S = 0.05
FINE_STEP_S = 0.002


def clamped(r: RefSample, cfg: ReferenceConfig) -> RefSample:
    """``r`` with ``|v_r| <= cfg.max_speed`` and ``|omega_r| <= cfg.max_steer_rate`` (every source)."""
    v = min(max(r.v, -cfg.max_speed), cfg.max_speed)
    omega = min(max(r.omega, -cfg.max_steer_rate), cfg.max_steer_rate)
    return r if (v, omega) == (r.v, r.omega) else replace(r, v=v, omega=omega)


class ReferenceClock:
    def __init__(self, pause_after_s: float):
        self.pause_after_s = pause_after_s
        self.t = 0.0
        self.started = False
        self.paused = False
        self.resyncs = 0
        self._disarmed_s = 0.0
        self.resume: Resume | None = None  # the warp after a pause's resume, while it ramps

    def advance(self, dt: float, armed: bool) -> None:
        """Account ``dt`` seconds that passed with the motors ``armed`` (or not)."""
        if not self.started:
            return
        if armed:
            self._disarmed_s = 0.0
        else:
            self._disarmed_s += dt
            if self._disarmed_s > self.pause_after_s:
                self.paused = True
        if self.paused:
            return
        if self.resume is None:
            self.t += dt
            return
        self.resume.elapsed += dt
        self.t = self.resume.at()[0]
        if self.resume.done:
            self.resume = None

    def arm(self) -> bool:
        """The motors are armed again; True when the controller should start afresh (first arm or a pause)."""
        fresh = not self.started or self.paused
        if self.started and self.paused:
            self.resyncs += 1
        self.started = True
        self.paused = False
        self._disarmed_s = 0.0
        return fresh

    def resume_from(self, t: float, ramp_s: float) -> None:
        """Go on from the path's time ``t``, its clock rising from rest over ``ramp_s`` (0: at once)."""
        self.t = t
        self.resume = Resume(t, ramp_s) if ramp_s > 0.0 else None

    def sample(self, path: ReferencePath, offset: float = 0.0) -> RefSample:
        """``path`` at this clock's time (``offset`` s later), its rates scaled while a resume ramps."""
        if self.resume is None:
            return path.sample(self.t + offset)
        tau, rho, slope = self.resume.at(offset)
        return warped(tau, path.sample(tau), rho, slope)


def nearest_time(traj: ReferencePath, x: float, y: float, t0: float, back_s: float = 1.0,
                 ahead_s: float = 3.0) -> float:
    """The time in ``[t0 - back_s, t0 + ahead_s]`` (never below 0) at which ``traj`` is nearest (x, y).

    The window is short on purpose: a closed path (the circle) passes every point once per lap,
    and the robot, stopped, cannot have gone far past the point where the reference paused.
    """
    def dist2(t: float) -> float:
        r = traj.sample(t)
        return (r.x - x) ** 2 + (r.y - y) ** 2

    lo = max(0.0, t0 - back_s)
    n = max(1, math.ceil((t0 + ahead_s - lo) / COARSE_STEP_S))
    best = min((lo + k * COARSE_STEP_S for k in range(n + 1)), key=dist2)
    m = math.ceil(COARSE_STEP_S / FINE_STEP_S)
    return min((max(0.0, best + k * FINE_STEP_S) for k in range(-m, m + 1)), key=dist2)


def rewind(ref: RefSample, a: float) -> RefSample:
    """The reference ``a`` seconds earlier, by Taylor expansion (second order in position, first in
    the rest): ``p(t - a) = p - a p' + a^2/2 p''`` with ``p' = v (cos, sin) theta`` (Eq. 1). Cheaper
    than sampling the trajectory again; for a feedback age of 10 ms on the paper's circle the
    error is below a micrometre."""
    if a <= 0.0:
        return ref
    c, s = math.cos(ref.theta), math.sin(ref.theta)
    ax = ref.v_dot * c - ref.v * ref.theta_dot * s  # d2x/dt2
    ay = ref.v_dot * s + ref.v * ref.theta_dot * c
    x = ref.x - a * ref.v * c + 0.5 * a * a * ax
    y = ref.y - a * ref.v * s + 0.5 * a * a * ay
    return RefSample(ref.t - a, x, y, ref.theta - a * ref.theta_dot, ref.v - a * ref.v_dot,
                     ref.delta - a * ref.omega, ref.omega - a * ref.omega_dot, ref.theta_dot, ref.v_dot,
                     ref.omega_dot)
