"""Fixed-step RK4 closed loop: plant (Eq. 5, 19), disturbance (Sec. 4.2), controller, optional
pose-tracking loop. One code path runs a single run (floats) or a batch of seeds (arrays (N,)).

Per step of length ``h``: RK4 stages at ``t, t+h/2, t+h/2, t+h``. Continuous mode evaluates the
controller at every stage (stage 1 commits the sample, stages 2-4 do not: see
:mod:`jetson.control.controllers`); zero-order-hold mode evaluates it every ``1/rate`` seconds and
holds ``T`` in between. The steering hard stop ``|δ| <= δ_max`` is applied after each step (δ
clamped, an outward steering rate set to 0: an inelastic stop).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from jetson.control import gains_from_mapping, make_controller
from jetson.dynamics import ModelConstants
from jetson.ops import ARRAY, SCALAR
from jetson.reference import make_trajectory, track_velocities
from sim.disturbance import Disturbance
from sim.metrics import MetricAccumulator
from sim.rigid_body import rk4_step, steering_stop
from sim.scenario import ScenarioConfig

RECORD_FIELDS = (
    "t",
    "x",
    "y",
    "theta",
    "delta",
    "v",
    "omega",
    "x_r",
    "y_r",
    "theta_r",
    "v_ref",
    "omega_ref",
    "torque_drive",
    "torque_steer",
    "dist_drive",
    "dist_steer",
    "s_v",
    "s_omega",
    "k1_v",
    "k1_omega",
    "k2_v",
    "k2_omega",
    "eps_hat",
)


@dataclass
class SimResult:
    """Metrics (floats for one run, lists for a batch), and the time series if recorded."""

    config: ScenarioConfig
    metrics: dict
    seeds: list
    series: dict = field(default_factory=dict)
    wall_s: float = 0.0


class _Ref:
    """Reference on the half-step grid: ``ref.field[j]`` is the value at ``t = j h / 2``."""

    def __init__(self, traj, h: float, n: int):
        s = traj.sample_many(np.arange(2 * n + 3) * (0.5 * h))
        self.fields = {
            k: getattr(s, k).tolist()
            for k in ("x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot")
        }

        self._points = None

    def at(self, j: int):
        if self._points is None:  # built once, on first use (tracking mode)
            cols = list(self.fields.values())
            self._points = [
                _Point(dict(zip(self.fields, row, strict=True))) for row in zip(*cols, strict=True)
            ]
        return self._points[j]


class _Point:
    __slots__ = ("x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot")

    def __init__(self, d):
        for k, v in d.items():
            setattr(self, k, v)


def simulate(cfg: ScenarioConfig, seeds=None, gains=None, record: bool = False) -> SimResult:
    """Run ``cfg`` for one seed (``seeds=None``: ``cfg.seed``, float path) or a list of seeds
    (array path, one run per seed). ``gains``: a gains dataclass or TOML table for the controller.
    ``record``: time series in ``series`` (shape (samples,), or (samples, runs) for a batch).
    A diverging run stops (or, in a batch, is frozen) and is reported, never raised."""
    import time

    t_wall = time.perf_counter()
    scalar = seeds is None
    seeds = [cfg.seed] if scalar else [int(s) for s in seeds]
    xp = SCALAR if scalar else ARRAY
    N = len(seeds)
    robot = cfg.robot
    k = ModelConstants.of(robot)
    if isinstance(gains, dict):
        gains = gains_from_mapping(cfg.controller, gains)
    ctrl = make_controller(cfg.controller, gains=gains, robot=robot, xp=xp)
    traj = make_trajectory(
        cfg.trajectory, L=robot.L, waypoints=cfg.waypoints, speed=cfg.path_speed, blend=cfg.path_blend
    )
    h, n = cfg.dt, cfg.steps
    every = cfg.hold_steps
    ref = _Ref(traj, h, n)
    R = ref.fields
    dist = Disturbance(
        cfg.disturbance, cfg.channels, seeds, cfg.duration + 2 * h, enabled=cfg.scenario == "disturbed"
    )
    g1, g2 = dist.gains()
    tracking = cfg.mode == "tracking"
    # one wheelbase and steering limit: the tracking law's are the robot's
    tg = dataclasses.replace(cfg.tracking, L=robot.L, delta_max_deg=robot.delta_max_deg)
    dmax = robot.delta_max
    acc = MetricAccumulator(cfg.band_v, cfg.band_omega, xp)

    def init(val):
        return float(val) if scalar else np.full(N, float(val))

    st = [init(R["x"][0]), init(R["y"][0]), init(R["theta"][0]), init(R["delta"][0]), init(cfg.v0),
          init(cfg.omega0)]
    diverged = False if scalar else np.zeros(N, dtype=bool)
    diverged_at = math.nan if scalar else np.full(N, math.nan)

    Rx, Ry, Rv, Rom, Rvd, Rod = R["x"], R["y"], R["v"], R["omega"], R["v_dot"], R["omega_dot"]
    update, h2 = ctrl.update, 0.5 * h

    def wref(j, s):
        """Reference velocities the controller tracks at half-step ``j`` for state ``s``."""
        if tracking:
            return track_velocities(ref.at(j), s[0], s[1], s[2], s[3], tg, xp)
        return Rv[j], Rom[j]

    def control(j, s, advance):
        if tracking:
            vr, omr = track_velocities(ref.at(j), s[0], s[1], s[2], s[3], tg, xp)
        else:
            vr, omr = Rv[j], Rom[j]
        return update(h2 * j, s[4], s[5], s[3], vr, omr, Rvd[j], Rod[j], advance)

    rows = []
    held = None
    with np.errstate(all="ignore") if not scalar else contextlib.nullcontext():
        for i in range(n + 1):
            t = i * h
            j = 2 * i
            if every == 0 or i % every == 0 or held is None:
                held = control(j, st, True)
            T1, T2 = held.torque_drive, held.torque_steer
            # record / metrics at the step boundary
            vr, omr = wref(j, st) if tracking else (Rv[j], Rom[j])
            ex, ey = st[0] - Rx[j], st[1] - Ry[j]
            ev, eo = st[4] - vr, st[5] - omr
            acc.update(t, ex, ey, ev, eo, T1, T2)
            rd, rs = dist.random_part(t, scalar)
            if record:
                rows.append(
                    (
                        t,
                        *st,
                        R["x"][j],
                        R["y"][j],
                        R["theta"][j],
                        vr,
                        omr,
                        T1,
                        T2,
                        (g1 - 1.0) * T1 + rd,
                        (g2 - 1.0) * T2 + rs,
                        held.s_v,
                        held.s_omega,
                        held.k1_v,
                        held.k1_omega,
                        held.k2_v,
                        held.k2_omega,
                        held.eps_hat,
                    )
                )
            # divergence
            bad = _bad(xp, ex, ey, st, cfg.error_bound, cfg.speed_bound)
            if scalar:
                if bad:
                    diverged, diverged_at = True, t
                    break
            else:
                diverged_at = np.where(bad & ~diverged, t, diverged_at)
                diverged = diverged | bad
                if diverged.all():
                    break
            if i == n:
                break
            # RK4: stage 0 uses the committed sample's torque, stages 1-3 re-evaluate (continuous)
            first = (T1, T2)

            if every:
                def inputs(stage, s, first=first, rd=rd, rs=rs):
                    return first[0] * g1 + rd, first[1] * g2 + rs
            else:
                def inputs(stage, s, j=j, first=first, rd=rd, rs=rs):
                    if stage == 0:
                        T1, T2 = first
                    elif tracking:
                        r = control(j + (1 if stage < 3 else 2), s, False)
                        T1, T2 = r.torque_drive, r.torque_steer
                    else:  # paper mode: control() without its call layer (hot path)
                        jj = j + (1 if stage < 3 else 2)
                        r = update(h2 * jj, s[4], s[5], s[3], Rv[jj], Rom[jj], Rvd[jj], Rod[jj], False)
                        T1, T2 = r.torque_drive, r.torque_steer
                    return T1 * g1 + rd, T2 * g2 + rs

            st = rk4_step(k, st, h, inputs, xp)
            st[3], st[5] = steering_stop(st[3], st[5], dmax, xp)
    metrics = acc.result(diverged, h, diverged_at)
    series = {}
    if record:
        if scalar:
            arr = np.asarray(rows, dtype=float)  # (samples, fields)
        else:  # (samples, fields, runs): scalars (t, the reference) broadcast over the runs
            arr = np.asarray([[np.broadcast_to(x, (N,)) for x in row] for row in rows], dtype=float)
        series = {name: arr[:, c] for c, name in enumerate(RECORD_FIELDS)}
    return SimResult(cfg, metrics, seeds, series, time.perf_counter() - t_wall)


def _bad(xp, ex, ey, st, ebound, sbound):
    if xp is SCALAR:
        return not (
            abs(ex) < ebound
            and abs(ey) < ebound
            and abs(st[4]) < sbound
            and abs(st[5]) < sbound
            and math.isfinite(st[2])
            and math.isfinite(st[3])
        )
    return ~(
        (np.abs(ex) < ebound)
        & (np.abs(ey) < ebound)
        & (np.abs(st[4]) < sbound)
        & (np.abs(st[5]) < sbound)
        & np.isfinite(st[2])
        & np.isfinite(st[3])
    )

