"""Traction: what the floor lets the rear wheels push, wheelspin seen in the wheel speed, and the trip.

The drive's force is limited to what the rear tyres hold, ``F_max = mu N_rear`` with the static
rear load ``N_rear = m g (L - b) / L`` (the bicycle model's mass and centre of mass, Table 2),
times ``[traction] force_margin``. A force beyond it spins the wheels: the encoder then measures
the spin, not the motion, and the odometry drifts with it.

Wheelspin is seen without extra sensors: the floor can accelerate the car by at most
``mu_max g`` (all of its weight on the driven axle at the floor's ``mu``); a wheel speed
rising faster than ``slip_accel_factor`` times that over ``accel_window_s`` is a wheel that has
left the floor's grip (a spinning wheel carries only its own and the rotor's inertia: ~15x the
acceleration of the car). With an IMU, its longitudinal acceleration (the mean over the same
window) is the floor's: the wheel's acceleration above it by ``slip_accel_margin`` is spin too.

Each wheelspin cuts the force limit to ``cut_factor`` times the force that spun the wheels,
and the limit recovers at ``recover_n_per_s`` up to ``F_max``: the limit settles just below what
this floor holds, which identifies ``mu N_rear`` on the way (a traction control in the style of a
car's TCS). Wheelspin for more than ``trip_after_s`` in total within ``trip_window_s`` is a
``traction`` trip (latched: a floor the robot cannot drive on, or a wheel off the ground).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from jetson.config import bounded

G = 9.80665  # m/s^2


@dataclass(frozen=True)
class TractionConfig:
    """``[traction]``: the drive-force limit and the wheelspin detector."""

    enabled: bool = bounded(True, doc="limit the drive force to the floor's grip and watch for wheelspin "
                                      "(false: today's unlimited drive; the detector also off)")
    mu: float = bounded(0.9, 0.05, 3.0, doc="the tyre-floor friction the drive force is limited to")
    force_margin: float = bounded(1.0, 0.1, 3.0,
                                  doc="the limit is this times mu x the rear axle's static load")
    mu_max: float = bounded(1.2, 0.1, 5.0, doc="the highest friction of any floor the robot drives on: "
                                               "faster wheel acceleration than mu_max g is wheelspin")
    slip_accel_factor: float = bounded(1.5, 1.0, 10.0,
                                       doc="wheel acceleration above this times mu_max g is wheelspin")
    use_imu: bool = bounded(False, doc="compare the wheel's acceleration with the IMU's (off by default: a "
                                       "SIL plant preempted for 60 ms reads as wheelspin against it)")
    slip_accel_margin: float = bounded(2.0, 0.1, 50.0, unit="m/s^2",
                                       doc="with an IMU: the wheel's acceleration above the IMU's by this "
                                           "is wheelspin")
    accel_window_s: float = bounded(0.03, 0.005, 1.0, unit="s",
                                    doc="the wheel's acceleration is its speed's change over this long")
    cut_factor: float = bounded(0.6, 0.05, 1.0,
                                doc="a wheelspin cuts the force limit to this times the force that spun")
    recover_n_per_s: float = bounded(2.0, 0.0, 1000.0, unit="N/s",
                                     doc="the force limit grows back at this rate up to the static limit")
    min_force_n: float = bounded(1.0, 0.0, 1000.0, unit="N", doc="the limit never falls below this")
    hold_s: float = bounded(0.1, 0.0, 10.0, unit="s",
                            doc="a wheelspin lasts at least this long once seen (the cut's settling)")
    trip_after_s: float = bounded(1.0, 0.05, 60.0, unit="s",
                                  doc="wheelspin this long in total within trip_window_s: a traction trip")
    trip_window_s: float = bounded(5.0, 0.1, 600.0, unit="s", doc="the window of trip_after_s")
    slide_rate_dps: float = bounded(10.0, 0.1, 1000.0, unit="deg/s",
                                    doc="with an IMU: the gyro's yaw rate off the kinematic v tan(delta) / L "
                                        "by more than this (and slide_fraction of it) is a slide")
    slide_fraction: float = bounded(0.3, 0.0, 10.0,
                                    doc="... and by more than this fraction of the kinematic rate")
    slide_s: float = bounded(0.2, 0.0, 10.0, unit="s", doc="a slide lasts this long before it is one")


class SlideWatch:
    """The yaw-rate check: the car turning at a rate the steering does not explain (Eq. 3's
    ``v tan(delta) / L`` against the gyro) for ``slide_s`` is a slide (the front or the rear washing
    out, the car pushed): the supervisor's ``slide`` event."""

    def __init__(self, cfg: TractionConfig, wheelbase: float):
        self.cfg, self.L = cfg, wheelbase
        self.slides = 0
        self._since: float | None = None
        self._counted = False

    def update(self, t: float, yaw_rate: float | None, v: float, delta: float) -> bool:
        """True at a slide's onset. ``yaw_rate``: the gyro's, bias-corrected (None: no IMU reading)."""
        if yaw_rate is None or not self.cfg.enabled or not all(map(math.isfinite, (yaw_rate, v, delta))):
            self._since, self._counted = None, False
            return False
        kinematic = v * math.tan(delta) / self.L  # Eq. 3
        off = abs(yaw_rate - kinematic)
        if off <= max(math.radians(self.cfg.slide_rate_dps), self.cfg.slide_fraction * abs(kinematic)):
            self._since, self._counted = None, False
            return False
        if self._since is None:
            self._since = t
        if self._counted or t - self._since < self.cfg.slide_s:
            return False
        self._counted = True
        self.slides += 1
        return True


def static_force_limit(cfg: TractionConfig, mass_kg: float, wheelbase_m: float,
                       com_to_rear_m: float) -> float:
    """``margin mu m g (L - b) / L``: the drive force the rear tyres hold at rest (N)."""
    share = min(1.0, max(0.0, (wheelbase_m - com_to_rear_m) / wheelbase_m))
    return cfg.force_margin * cfg.mu * mass_kg * G * share


@dataclass(frozen=True)
class TractionState:
    """One cycle's verdict: the drive-force limit to apply now and what the wheels do."""

    force_limit: float  # N, |T_drive| <= this (inf: no limit)
    slipping: bool  # wheelspin now
    onset: bool  # a wheelspin began this cycle (the supervisor's ``wheelspin`` event)
    wheel_accel: float  # m/s^2, the wheel's acceleration over the window (nan until known)
    slip_s: float  # s of wheelspin within the trip window
    trip: bool  # slip_s reached trip_after_s


class TractionMonitor:
    """The force limit and the wheelspin detector over the estimator's wheel speed (MCU time)."""

    def __init__(self, cfg: TractionConfig, static_limit_n: float):
        self.cfg = cfg
        self.static_limit = static_limit_n if cfg.enabled else math.inf
        self._accel_limit = cfg.slip_accel_factor * cfg.mu_max * G
        self.wheelspins = 0  # onsets over the whole run (the summary's), across arms
        self.lowest_limit = self.static_limit
        self.reset()

    def reset(self) -> None:
        """A new start (each arm): no history, the static limit; the run's counts stay."""
        self.limit = self.static_limit
        self._speeds: deque[tuple[float, float]] = deque()
        self._accels: deque[tuple[float, float]] = deque()
        self._spans: deque[tuple[float, float]] = deque()  # (start, end) of each wheelspin
        self._slip_until = -math.inf
        self._last_t: float | None = None

    def update(self, t: float, v_wheel: float, force: float, accel_imu: float | None = None,
               driving: bool = True) -> TractionState:
        """Cycle at MCU time ``t`` (s): the wheel speed ``v_wheel`` (m/s), the drive force asked last
        cycle (N), the IMU's longitudinal acceleration if there is one (m/s^2; read only with
        ``use_imu``). ``driving`` false (disarmed, stopped): no detection, the limit recovers."""
        cfg = self.cfg
        if not cfg.enabled:
            return TractionState(math.inf, False, False, math.nan, 0.0, False)
        last = self._last_t
        if last is not None and t <= last:  # the same feedback again: nothing new
            return self._state(False, self._accel())
        dt = 0.0 if last is None else t - last
        self._last_t = t
        if math.isfinite(v_wheel):
            self._speeds.append((t, v_wheel))
        while len(self._speeds) > 2 and t - self._speeds[1][0] >= cfg.accel_window_s:
            self._speeds.popleft()
        if cfg.use_imu and accel_imu is not None and math.isfinite(accel_imu):
            self._accels.append((t, accel_imu))
        while self._accels and t - self._accels[0][0] > cfg.accel_window_s:
            self._accels.popleft()
        a_w = self._accel()
        spin = driving and math.isfinite(a_w) and self._spinning(a_w)
        onset = spin and t >= self._slip_until
        if spin:
            if onset:
                self.wheelspins += 1
                self._spans.append((t, t))
                self.limit = max(cfg.min_force_n, min(self.limit, cfg.cut_factor * abs(force)))
                self.lowest_limit = min(self.lowest_limit, self.limit)
            self._slip_until = t + cfg.hold_s
        slipping = t < self._slip_until
        if slipping and self._spans:
            start, _ = self._spans[-1]
            self._spans[-1] = (start, t)
        elif math.isfinite(self.limit):
            self.limit = min(self.static_limit, self.limit + cfg.recover_n_per_s * dt)
        return self._state(onset, a_w)

    def as_dict(self) -> dict[str, float | int | None]:
        """The summary's ``traction`` block (limits in N; None: no limit)."""
        def n(f: float) -> float | None:
            return round(f, 3) if math.isfinite(f) else None
        return {"wheelspins": self.wheelspins, "static_force_limit_n": n(self.static_limit),
                "lowest_force_limit_n": n(self.lowest_limit), "force_limit_n": n(self.limit)}

    def _accel(self) -> float:
        if len(self._speeds) < 2:
            return math.nan
        (t0, v0), (t1, v1) = self._speeds[0], self._speeds[-1]
        return (v1 - v0) / (t1 - t0) if t1 > t0 else math.nan

    def _spinning(self, a_w: float) -> bool:
        if abs(a_w) > self._accel_limit:
            return True
        if self._accels:
            a_imu = sum(a for _, a in self._accels) / len(self._accels)
            return abs(a_w - a_imu) > self.cfg.slip_accel_margin
        return False

    def _state(self, onset: bool, a_w: float) -> TractionState:
        t = self._last_t if self._last_t is not None else 0.0
        horizon = t - self.cfg.trip_window_s
        while self._spans and self._spans[0][1] < horizon:
            self._spans.popleft()
        slip_s = sum(end - max(start, horizon) for start, end in self._spans)
        return TractionState(self.limit, t < self._slip_until, onset, a_w, slip_s,
                             slip_s >= self.cfg.trip_after_s)
