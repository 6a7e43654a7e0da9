"""The fused pose: an extended Kalman filter over the odometry's travel, the gyro's yaw rate and
external pose fixes (mocap, GPS-RTK, UWB), with the gyro's bias and the wheel's scale as states.

State ``X = [x, y, theta, b, k]`` (the rear axle's centre in the odometry's frame; the gyro's
bias, rad/s; the true travel per measured travel). One prediction per Feedback interval ``dt``:

* travel ``ds = k ds_w`` with ``ds_w`` the encoder's travel in the interval (exact counts);
* heading: ``dtheta = (r - b) dt`` with ``r`` the gyro's mean rate over the interval (the
  Feedback's ``gyro_z``); while the bias is not yet known to ``gyro_trust_dps`` (or with no IMU
  reading) the kinematic ``dtheta = k ds_w tan(delta) / L`` (Eq. 3, the odometry's own increment);
* ``x += ds cos(theta + dtheta / 2)``, ``y += ds sin(...)`` (Eq. 1 at the interval's mid heading,
  as the odometry integrates), ``theta += dtheta``; ``b``, ``k`` random walks.

The speed is not a state (a departure from a textbook x, y, theta, v filter): the encoder's travel
is an input, exact to a count, where a speed state fused from the windowed speed would lag it by
half the window (3 mm at 0.6 m/s). The fused speed is ``k v_wheel``.

Updates:

* **standing** (the encoders still for ``[imu] standstill_s``): the gyro reads its bias, ``z = r``
  with ``h = b`` (a zero-rate update): the bias is calibrated at start and whenever the robot stands;
* **pose fixes** ``z = (x, y[, theta])`` with the source's covariance, at the fix's own time:
  the filter keeps ``history_s`` of its steps (posterior, input, the updates applied) and applies a
  fix where it was measured, between two steps by a fraction of the later step's input, then
  replays the steps after it (latency compensated: a 30 ms old mocap fix corrects the pose of 30
  ms ago, and the correction carries to now). An innovation beyond the gate (Mahalanobis distance
  squared above ``fix_gate``, chi-square) is rejected and counted, as are fixes older than the
  history, in the future, or without a finite value.

The heading's innovation is wrapped to +-pi. With ``[imu] present = false`` and no pose-fix source
the filter never engages and the runtime's pose is the odometry's (today's behaviour).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from jetson.config import bounded
from jetson.reference.tracking import wrap_angle

N = 5  # x, y, theta, b, k
IX, IY, ITH, IB, IK = range(N)
DEG = math.pi / 180.0
FIXING_S = 1.0  # a fix accepted within this long: the fixes observe the gyro's bias


@dataclass(frozen=True)
class PoseFilterConfig:
    """``[pose_filter]``: the fused pose (the gyro, the pose fixes) over the odometry."""

    enabled: bool = bounded(True, doc="fuse the IMU's yaw rate and the pose fixes with the odometry "
                                      "(false: the odometry alone, as without an IMU)")
    travel_noise: float = bounded(0.01, 0.0, 1.0, doc="sigma of the travel per metre travelled "
                                                      "(creep, slip, the radius's error)")
    lateral_noise: float = bounded(0.005, 0.0, 1.0, doc="sigma of the sideways travel per metre travelled "
                                                        "(side slip)")
    kinematic_heading_noise: float = bounded(0.02, 0.0, 1.0, unit="rad/m",
                                             doc="sigma of the steering-angle heading per metre travelled "
                                                 "(before the gyro's bias is known, or with no IMU)")
    gyro_noise_dps: float = bounded(0.01, 0.0, 10.0, unit="deg/s/sqrt(Hz)",
                                    doc="the gyro's rate noise density (MPU-6050: 0.005)")
    bias_sigma0_dps: float = bounded(5.0, 0.001, 100.0, unit="deg/s",
                                     doc="the gyro bias's sigma before any standing (power-up: +-20)")
    bias_walk_dps: float = bounded(0.002, 0.0, 10.0, unit="deg/s/sqrt(s)",
                                   doc="the bias's random walk")
    gyro_trust_dps: float = bounded(0.2, 0.001, 100.0, unit="deg/s",
                                    doc="the gyro steers the heading once its bias is known to this sigma")
    start_bias_dps: float = bounded(0.01, 0.0001, 10.0, unit="deg/s",
                                    doc="a start's arm (clmr run --arm, clmr sil) waits, standing, until the "
                                        "bias is known to this sigma (0.01: 0.25 deg in 25 s)")
    standing_noise_dps: float = bounded(0.05, 0.001, 10.0, unit="deg/s",
                                        doc="sigma of one standing Feedback's rate as a reading of the bias")
    scale_sigma0: float = bounded(0.02, 0.0, 0.5, doc="the wheel scale's sigma at start (1 = the config's "
                                                      "counts per metre)")
    scale_walk: float = bounded(1e-4, 0.0, 0.1, unit="1/sqrt(s)", doc="the wheel scale's random walk")
    fix_gate: float = bounded(16.3, 1.0, 1e6,
                              doc="a pose fix whose innovation's squared Mahalanobis distance exceeds this "
                                  "is rejected (16.3: chi-square, 3 dof, 0.999)")
    lockout_fixes: int = bounded(10, 1, 10000,
                                 doc="this many fixes gated in a row: the filter is wrong, not the fixes (a "
                                     "moved bias, a slide); the next is applied with the pose's covariance "
                                     "widened to its innovation, the bias's to bias_sigma0_dps (re-anchored)")
    history_s: float = bounded(0.5, 0.05, 5.0, unit="s",
                               doc="fixes up to this old are applied where they were measured")
    future_s: float = bounded(0.02, 0.0, 1.0, unit="s",
                              doc="a fix stamped up to this far past the newest sample is applied to it "
                                  "(the clocks' offset); later ones are rejected")
    fix_udp_port: int = bounded(0, 0, 65535, doc="the UDP port pose fixes arrive on "
                                                 '({"pose": {"x", "y", "theta", "t", "cov"}}; 0: none)')
    fix_udp_bind: str = bounded("127.0.0.1", doc="the address the pose-fix port listens on")
    fix_sigma_m: float = bounded(0.01, 1e-6, 100.0, unit="m",
                                 doc="a fix's position sigma when it gives no cov")
    fix_sigma_deg: float = bounded(1.0, 1e-4, 180.0, unit="deg",
                                   doc="a fix's heading sigma when it gives no cov")


def propagate(p: np.ndarray, g: tuple[float, ...], q: tuple[float, ...]) -> np.ndarray:
    """``F P F^T + Q`` for the filter's Jacobian ``F = I + G``, whose only entries off the identity
    are ``g = (F[x,theta], F[x,b], F[x,k], F[y,theta], F[y,b], F[y,k], F[theta,b], F[theta,k])``, and
    ``q = (Q[x,x], Q[y,y], Q[x,y], Q[theta,theta], Q[b,b], Q[k,k])`` (the rest zero): in floats, row by
    row (a 5x5 covariance: numpy's per-call cost is most of a dense ``f @ p @ f.T``)."""
    xt, xb, xk, yt, yb, yk, tb, tk = g
    r0, r1, r2, r3, r4 = p.tolist()
    # F P: rows x, y, theta gain the multiples of rows theta, b, k
    a0 = [u + xt * t_ + xb * b_ + xk * k_ for u, t_, b_, k_ in zip(r0, r2, r3, r4)]
    a1 = [u + yt * t_ + yb * b_ + yk * k_ for u, t_, b_, k_ in zip(r1, r2, r3, r4)]
    a2 = [u + tb * b_ + tk * k_ for u, b_, k_ in zip(r2, r3, r4)]
    out = []
    for r in (a0, a1, a2, r3, r4):  # (F P) F^T: the same on the columns
        c0, c1, c2, c3, c4 = r
        out.append([c0 + xt * c2 + xb * c3 + xk * c4, c1 + yt * c2 + yb * c3 + yk * c4,
                    c2 + tb * c3 + tk * c4, c3, c4])
    out[0][0] += q[0]
    out[1][1] += q[1]
    out[0][1] += q[2]
    out[1][0] += q[2]
    out[2][2] += q[3]
    out[3][3] += q[4]
    out[4][4] += q[5]
    return np.array(out)


class Step(NamedTuple):
    """One Feedback interval's input: its length, the encoder's travel, the odometry's heading
    change, the gyro's mean rate (None: no reading) and whether the robot stood."""

    dt: float
    ds: float
    dtheta_kin: float
    rate: float | None
    standing: bool


class Fix(NamedTuple):
    """A pose fix: where and when (the Feedback clock, s), with its covariance (3x3, or 2x2 without
    a heading)."""

    t: float
    x: float
    y: float
    theta: float | None
    cov: tuple[tuple[float, ...], ...]
    source: str = "udp"


@dataclass
class _Entry:
    t: float
    x: np.ndarray
    p: np.ndarray
    step: Step | None
    fixes: list[tuple[float, Fix]] = field(default_factory=list)  # (fraction of ``step``, fix)


class PoseFilter:
    """The EKF. :meth:`engage` at the first IMU reading or fix, :meth:`step` per Feedback,
    :meth:`fix` per pose fix; :attr:`x` the state, :attr:`p` its covariance."""

    def __init__(self, cfg: PoseFilterConfig, wheelbase: float):
        self.cfg = cfg
        self.L = wheelbase
        self.engaged = False
        self._hist: deque[_Entry] = deque()
        self.x = np.zeros(N)
        self.p = np.zeros((N, N))
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.last_rejection = ""
        self.gated_in_row = 0
        self.reanchored = 0
        self._last_fix_t: float | None = None  # the newest accepted fix's time
        self.gyro_steps = 0  # steps whose heading came from the gyro
        self.kinematic_steps = 0
        self._last_step: Step | None = None  # what rehearse() predicts again

    # -- life cycle --------------------------------------------------------------------------------

    def engage(self, t: float, x: float, y: float, theta: float, bias: float | None = None) -> None:
        """Start at the odometry's pose (its covariance zero: the start is the frame's origin),
        the bias at ``bias`` if one is known (else 0, sigma ``bias_sigma0_dps``)."""
        c = self.cfg
        self.x = np.array([x, y, theta, bias or 0.0, 1.0])
        sb = (c.gyro_trust_dps if bias is not None else c.bias_sigma0_dps) * DEG
        self.p = np.diag([0.0, 0.0, 0.0, sb * sb, c.scale_sigma0 ** 2])
        self._hist = deque([_Entry(t, self.x.copy(), self.p.copy(), None)])
        self._last_fix_t = None
        self.engaged = True

    def restart(self, t: float) -> None:
        """The MCU restarted (its clock starts again): the pose and its covariance are kept, the
        history (on the old clock) is dropped."""
        if self.engaged:
            self._hist = deque([_Entry(t, self.x.copy(), self.p.copy(), None)])
            self._last_fix_t = None

    def bias_sigma(self) -> float:
        """The gyro bias's standard deviation (rad/s)."""
        return math.sqrt(max(self.p[IB, IB], 0.0))

    @property
    def gyro_trusted(self) -> bool:
        """The gyro steers the heading: its bias is known, or fixes arrive (they observe the bias)."""
        fixing = self._last_fix_t is not None and self.t - self._last_fix_t <= FIXING_S
        return fixing or self.bias_sigma() <= self.cfg.gyro_trust_dps * DEG

    @property
    def t(self) -> float:
        return self._hist[-1].t if self._hist else math.nan

    # -- the model ---------------------------------------------------------------------------------

    def _predict(self, x: np.ndarray, p: np.ndarray, s: Step, frac: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The state ``frac`` of the way through step ``s`` (Eq. 1, 3), and its covariance
        ``F P F^T + Q`` (:func:`propagate`: F is the identity but for eight entries)."""
        c = self.cfg
        dt, ds_w, dk = s.dt * frac, s.ds * frac, s.dtheta_kin * frac
        th, b, k = float(x[ITH]), float(x[IB]), float(x[IK])
        if s.rate is not None and self.gyro_trusted:
            dth = (s.rate - b) * dt
            d_dth_db, d_dth_dk = -dt, 0.0
            q_th = (c.gyro_noise_dps * DEG) ** 2 * dt
        else:  # Eq. 3 through the odometry's increment, scaled like the travel
            dth = k * dk
            d_dth_db, d_dth_dk = 0.0, dk
            q_th = (c.kinematic_heading_noise * abs(ds_w)) ** 2
        ds = k * ds_w
        m = th + 0.5 * dth
        cm, sm = math.cos(m), math.sin(m)
        out = x.copy()
        out[IX] += ds * cm  # Eq. 1 at the interval's mid heading
        out[IY] += ds * sm
        out[ITH] += dth
        along, across = (c.travel_noise * ds_w) ** 2, (c.lateral_noise * ds_w) ** 2
        g = (-ds * sm, -ds * sm * 0.5 * d_dth_db, ds_w * cm - ds * sm * 0.5 * d_dth_dk,  # row x: theta, b, k
             ds * cm, ds * cm * 0.5 * d_dth_db, ds_w * sm + ds * cm * 0.5 * d_dth_dk,  # row y
             d_dth_db, d_dth_dk)  # row theta: b, k
        q = (along * cm * cm + across * sm * sm, along * sm * sm + across * cm * cm,
             (along - across) * cm * sm, q_th, (c.bias_walk_dps * DEG) ** 2 * dt, c.scale_walk ** 2 * dt)
        return out, propagate(p, g, q)

    def _standing(self, x: np.ndarray, p: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
        """The zero-rate update: a standing robot's gyro reads its bias."""
        r = (self.cfg.standing_noise_dps * DEG) ** 2
        s = p[IB, IB] + r
        k = p[:, IB] / s
        out = x + k * (rate - x[IB])
        return out, p - np.outer(k, p[IB, :])

    def _gate(self, x: np.ndarray, p: np.ndarray, fix: Fix) -> tuple[np.ndarray, np.ndarray, float]:
        """(innovation, its covariance, its squared Mahalanobis distance) of ``fix`` at ``x``."""
        idx = [IX, IY] if fix.theta is None else [IX, IY, ITH]
        nu = np.array([fix.x - x[IX], fix.y - x[IY]] + ([] if fix.theta is None
                                                         else [wrap_angle(fix.theta - x[ITH])]))
        s = p[np.ix_(idx, idx)] + np.array(fix.cov)
        return nu, s, float(nu @ np.linalg.solve(s, nu))

    def _apply_fix(self, x: np.ndarray, p: np.ndarray, fix: Fix) -> tuple[np.ndarray, np.ndarray]:
        idx = [IX, IY] if fix.theta is None else [IX, IY, ITH]
        nu, s, _ = self._gate(x, p, fix)
        ph = p[:, idx]
        k = np.linalg.solve(s, ph.T).T  # P H^T S^-1 (S symmetric)
        i_kh = np.eye(N)
        i_kh[:, idx] -= k
        cov = np.array(fix.cov)
        return x + k @ nu, i_kh @ p @ i_kh.T + k @ cov @ k.T  # Joseph form: stays symmetric, positive

    def _gated(self, x: np.ndarray, p: np.ndarray, f: Fix) -> tuple[bool, np.ndarray]:
        """Whether fix ``f`` is gated at ``(x, p)``, and the covariance to apply it with: ``p``, or
        after ``lockout_fixes`` gated in a row ``p`` widened to the innovation (a re-anchoring)."""
        nu, _, d2 = self._gate(x, p, f)
        if d2 <= self.cfg.fix_gate:
            self.gated_in_row = 0
            return False, p
        self.gated_in_row += 1
        if self.gated_in_row < self.cfg.lockout_fixes:
            return True, p
        self.gated_in_row = 0
        self.reanchored += 1
        wide = p.copy()
        for i, n in enumerate(nu):  # the error as large as the innovation says; the bias unknown again
            wide[i, i] += n * n
        wide[IB, IB] = max(wide[IB, IB], (self.cfg.bias_sigma0_dps * DEG) ** 2)
        return False, wide

    def _run(self, x: np.ndarray, p: np.ndarray, e: _Entry) -> tuple[np.ndarray, np.ndarray]:
        """Entry ``e``'s step from ``(x, p)``, with the fixes applied within it and its standing update."""
        s = e.step
        assert s is not None
        done = 0.0
        for frac, fix in sorted(e.fixes, key=lambda f: f[0]):
            if frac > done:
                x, p = self._predict(x, p, s, frac - done)
                done = frac
            x, p = self._apply_fix(x, p, fix)
        if done < 1.0:
            x, p = self._predict(x, p, s, 1.0 - done)
        if s.standing and s.rate is not None:
            x, p = self._standing(x, p, s.rate)
        return x, p

    # -- the interface -----------------------------------------------------------------------------

    def rehearse(self) -> None:
        """The last step's prediction again, nothing kept: the cycle's code warm in the caches before
        its deadline (the runtime's warm-up, FixedRateClock.wait)."""
        if self.engaged and self._last_step is not None:
            self._predict(self.x, self.p, self._last_step)

    def step(self, t: float, s: Step) -> None:
        """One Feedback interval ending at ``t`` (s, the Feedback clock)."""
        if not self.engaged or s.dt <= 0.0:
            return
        e = _Entry(t, self.x, self.p, s)
        self._last_step = s
        self.x, self.p = self._run(self.x, self.p, e)
        e.x, e.p = self.x, self.p
        if s.rate is not None and self.gyro_trusted:
            self.gyro_steps += 1
        else:
            self.kinematic_steps += 1
        self._hist.append(e)
        while len(self._hist) > 2 and t - self._hist[1].t >= self.cfg.history_s:
            self._hist.popleft()

    def reject(self, reason: str, detail: str) -> bool:
        """Count a fix not applied (``reason`` the summary's key); False."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_rejection = f"{reason}: {detail}"
        return False

    def fix(self, f: Fix) -> bool:
        """Apply pose fix ``f`` at its time (replaying the steps after it); False if rejected (counted)."""
        values = (f.t, f.x, f.y) + (() if f.theta is None else (f.theta,))
        if not all(math.isfinite(v) for v in values) or not all(math.isfinite(v) for r in f.cov for v in r):
            return self.reject("nonfinite", "a value is not a finite number")
        if not self.engaged or not self._hist:
            return self.reject("no_pose", "no odometry yet")
        hist = self._hist
        if f.t > hist[-1].t + self.cfg.future_s:
            return self.reject("future", f"stamped {(f.t - hist[-1].t) * 1e3:.0f} ms after the newest sample")
        if f.t < hist[0].t:
            return self.reject("too_old", f"{(hist[-1].t - f.t) * 1e3:.0f} ms old (history "
                                           f"{self.cfg.history_s * 1e3:.0f} ms)")
        j = next((i for i in range(1, len(hist)) if hist[i].t > f.t), len(hist))
        if j == len(hist):  # at (or just after) the newest sample: applied to it
            x, p = hist[-1].x, hist[-1].p
            gated, p = self._gated(x, p, f)
            if gated:
                return self.reject("gated", f"innovation beyond the gate {self.cfg.fix_gate:g}")
            hist[-1].x, hist[-1].p = self._apply_fix(x, p, f)
            hist[-1].fixes.append((1.0, f))  # a replay through this step applies it again
            self.x, self.p = hist[-1].x, hist[-1].p
            self._accepted(f)
            return True
        prev, e = hist[j - 1], hist[j]
        frac = (f.t - prev.t) / (e.t - prev.t)
        xg, pg = self._at(prev, e, frac)
        gated, wide = self._gated(xg, pg, f)
        if gated:
            return self.reject("gated", f"innovation beyond the gate {self.cfg.fix_gate:g}")
        e.fixes.append((frac, f))
        x, p = prev.x, prev.p
        if wide is not pg:  # re-anchored: the widening is applied at the step before the fix
            p = prev.p + (wide - pg)
            prev.p = p
        for i in range(j, len(hist)):  # replay from the fix's step to now
            x, p = self._run(x, p, hist[i])
            hist[i].x, hist[i].p = x, p
        self.x, self.p = x, p
        self._accepted(f)
        return True

    def _accepted(self, f: Fix) -> None:
        self.accepted += 1
        self._last_fix_t = f.t if self._last_fix_t is None else max(self._last_fix_t, f.t)

    def _at(self, prev: _Entry, e: _Entry, frac: float) -> tuple[np.ndarray, np.ndarray]:
        """The state ``frac`` of the way through ``e``'s step, with the fixes before it applied."""
        if frac <= 0.0 or e.step is None:
            return prev.x, prev.p
        s = e.step
        part = _Entry(e.t, prev.x, prev.p, s._replace(dt=s.dt * frac, ds=s.ds * frac,
                                                      dtheta_kin=s.dtheta_kin * frac, standing=False),
                      [(fr / frac, fx) for fr, fx in e.fixes if fr <= frac])
        return self._run(prev.x, prev.p, part)

    def sigmas(self) -> tuple[float, float, float]:
        """The pose's standard deviations: x, y (m), theta (rad)."""
        d = np.sqrt(np.maximum(np.diag(self.p)[:3], 0.0))
        return float(d[0]), float(d[1]), float(d[2])

    def as_dict(self) -> dict[str, object]:
        """The summary's ``pose_filter`` block."""
        sx, sy, sth = self.sigmas()
        return {"engaged": self.engaged, "fixes_accepted": self.accepted, "reanchored": self.reanchored,
                "fixes_rejected": dict(self.rejected),
                "gyro_steps": self.gyro_steps, "kinematic_steps": self.kinematic_steps,
                "gyro_bias_dps": math.degrees(float(self.x[IB])) if self.engaged else None,
                "wheel_scale": float(self.x[IK]) if self.engaged else None,
                "sigma_x_m": sx, "sigma_y_m": sy, "sigma_theta_deg": math.degrees(sth)}
