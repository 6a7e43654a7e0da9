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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jetson.control import gains_from_mapping, kernels, make_controller
from jetson.control.predictor import StatePredictor
from jetson.control.tuning import effective_delay, rate_aware, steering_angle_gain
from jetson.dynamics import ModelConstants
from jetson.ops import ARRAY, SCALAR, FloatOrArray
from jetson.reference import track_velocities
from sim.actuator import PLANT_KEYS, MotorLoop, is_nominal, plant_robot, scales_of, stall_limits
from sim.disturbance import Disturbance
from sim.metrics import ControlMonitor, MetricAccumulator
from sim.rigid_body import rk4_step, steering_stop
from sim.scenario import ScenarioConfig, scenario_trajectory
from sim.sensors import Sensors, velocity_window

# per-run values a batch accepts (``per_run``): plant scales, and the realism options
REALISM_KEYS = ("battery_v", "delay_ms", "noise", "encoder_cpr")
PER_RUN_KEYS = PLANT_KEYS + REALISM_KEYS

# The compiled closed loop (jetson.control.kernels, numba) for one run without the actuator, sensor
# and delay options; None: the Python loop below. Tests set it to ``kernels.interpreted()`` (the same
# kernel as plain Python) or None (the Python loop) to compare the three.
KERNEL: Any = kernels if kernels.COMPILED else None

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

    NAMES = ("x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot")

    def __init__(self, traj, h: float, n: int):
        # rows in NAMES order (what the compiled loop reads); ``fields``: the same as lists of floats
        self.grid = _reference_grid(traj, h, n)
        self._fields: dict | None = None
        self._points: list[Any] | None = None  # _Point: read as a RefSample (the same fields)

    @property
    def fields(self) -> dict:
        if self._fields is None:  # built on first use (the Python loop)
            self._fields = {k: row.tolist() for k, row in zip(self.NAMES, self.grid, strict=True)}
        return self._fields

    def at(self, j: int):
        if self._points is None:  # built once, on first use (tracking mode)
            cols = list(self.fields.values())
            self._points = [
                _Point(dict(zip(self.fields, row, strict=True))) for row in zip(*cols, strict=True)
            ]
        return self._points[j]


_GRIDS: dict = {}  # (trajectory, h, n) -> its grid: the last few (clmr paper runs one reference 13 times)


def _reference_grid(traj, h: float, n: int) -> np.ndarray:
    """The reference's fields (rows in ``_Ref.NAMES`` order) at ``t = j h / 2``, ``j = 0 .. 2 n + 2``
    (read-only: shared by the runs of the same trajectory, step and length)."""
    try:
        key: Any = (traj, h, n)
        hash(key)
    except TypeError:  # a trajectory that is not hashable: not kept
        key = None
    grid = _GRIDS.get(key) if key is not None else None
    if grid is None:
        m = 2 * n + 3
        s = traj.sample_many(np.arange(m) * (0.5 * h))
        grid = np.array([np.broadcast_to(np.asarray(getattr(s, k), dtype=float), (m,)) for k in _Ref.NAMES])
        grid.setflags(write=False)
        if key is not None:
            if len(_GRIDS) >= 4:
                _GRIDS.pop(next(iter(_GRIDS)))
            _GRIDS[key] = grid
    return grid


class _Point:
    __slots__ = ("x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot")

    def __init__(self, d):
        for k, v in d.items():
            setattr(self, k, v)


def simulate(cfg: ScenarioConfig, seeds=None, gains=None, record: bool = False, per_run=None) -> SimResult:
    """Run ``cfg`` for one seed (``seeds=None``: ``cfg.seed``, float path) or a list of seeds
    (array path, one run per seed). ``gains``: a gains dataclass or TOML table for the controller.
    ``record``: time series in ``series`` (shape (samples,), or (samples, runs) for a batch).
    ``per_run``: values that differ per run, ``{name: float or array (N,)}`` with names in
    :data:`PER_RUN_KEYS` (plant scales, battery, delay, noise scale, encoder CPR); missing: ``cfg``'s.
    A diverging run stops (or, in a batch, is frozen) and is reported, never raised."""
    import time

    t_wall = time.perf_counter()
    scalar = seeds is None
    seeds = [cfg.seed] if scalar else [int(s) for s in seeds]
    xp = SCALAR if scalar else ARRAY
    N = len(seeds)
    per_run = _per_run(per_run, scalar, N)
    if not scalar and KERNEL is not None and not (cfg.realistic or any(k in per_run for k in REALISM_KEYS)):
        # a batch without the realism options: its runs one by one through the compiled closed loop
        # (the single runs' numbers exactly; the numpy batch only if recorded runs diverged unequally)
        out = _single_runs(cfg, seeds, gains, record, per_run, t_wall)
        if out is not None:
            return out
    robot = cfg.robot
    k = ModelConstants.of(robot)
    scales = scales_of(cfg.plant, per_run)
    plant_k = k if is_nominal(scales) else ModelConstants.of(plant_robot(robot, scales))
    if isinstance(gains, dict):
        gains = gains_from_mapping(cfg.controller, gains)
    motor = cfg.actuator == "motor"
    if motor:  # the controller's torque clamps follow from the motor models
        gains = gains if gains is not None else gains_from_mapping(cfg.controller, {})
        fd, fs = stall_limits(cfg.motors)
        lim = gains.limits
        gains = dataclasses.replace(gains, limits=dataclasses.replace(
            lim, torque_drive_max=min(lim.torque_drive_max, fd),
            torque_steer_max=min(lim.torque_steer_max, fs)))
    h, n = cfg.dt, cfg.steps
    every = cfg.hold_steps
    ctrl = make_controller(cfg.controller, gains=gains, robot=robot, xp=xp)
    traj = scenario_trajectory(cfg)
    real = cfg.realistic or any(key in per_run for key in REALISM_KEYS)
    if real and every == 0:
        raise ValueError("the actuator, encoder, noise and delay options need a sampled controller "
                         "(rate_hz > 0)")
    # the loop's delay (whole steps, per run) and the velocity estimate's lag (half its window)
    delay_steps = np.rint(np.asarray(per_run.get("delay_ms", cfg.delay_ms) if real else 0.0, dtype=float)
                          * 1e-3 / h).astype(int)
    cpr_any = np.any(np.asarray(per_run.get("encoder_cpr", cfg.encoder_cpr)) > 0)
    lag = 0.5 * velocity_window(every * h) if every and real and cpr_any else 0.0
    pred = None
    if real and cfg.predictor == "auto" and (delay_steps.max() > 0 or lag > 0.0):  # Smith predictor
        pred = Prediction(robot, every * h, delay_steps, h, lag, scalar)
    if every and cfg.gain_bound == "auto":  # gains for the rate and the delay, per channel (and run)
        delay = delay_steps * h if delay_steps.ndim and not scalar else float(delay_steps) * h
        rate_aware(ctrl, every * h, delay, lag, predicted=pred is not None)
    ref = _Ref(traj, h, n + (int(delay_steps.max()) if pred is not None else 0))
    G = ref.grid
    dist = Disturbance(
        cfg.disturbance, cfg.channels, seeds, cfg.duration + 2 * h, enabled=cfg.scenario == "disturbed"
    )
    g1, g2 = dist.gains()
    tracking = cfg.mode == "tracking"
    # one wheelbase and steering limit: the tracking law's are the robot's
    tg = dataclasses.replace(cfg.tracking, L=robot.L, delta_max_deg=robot.delta_max_deg)
    if tracking and every and cfg.gain_bound == "auto":  # the steering angle's loop slower than its channel
        kd = steering_angle_gain(tg.k_delta, every * h, effective_delay(delay, lag, pred is not None))
        tg = dataclasses.replace(tg, k_delta=kd)
    dmax = robot.delta_max
    acc = MetricAccumulator(cfg.band_v, cfg.band_omega, xp)

    def init(val):
        return float(val) if scalar else np.full(N, float(val))

    st = [init(G[0, 0]), init(G[1, 0]), init(G[2, 0]), init(G[4, 0]), init(cfg.v0),
          init(cfg.omega0)]
    diverged = False if scalar else np.zeros(N, dtype=bool)
    diverged_at = math.nan if scalar else np.full(N, math.nan)
    lim = ctrl.gains.limits
    mon = ControlMonitor(every * h if every else h, (lim.torque_drive_max, lim.torque_steer_max), N,
                         scalar)
    mon_buf, mon_cap = mon.buf, mon.cap  # appended to directly (hot path), flushed every mon_cap
    mon_add = mon_buf.append
    ebound, sbound = cfg.error_bound, cfg.speed_bound
    vbound, obound = cfg.v_error_bound, cfg.omega_error_bound
    # the actuator, sensors and delay between controller and plant (sampled controller only)
    loop = MotorLoop(cfg.motors, scales, per_run.get("battery_v", cfg.battery_v), dmax, xp) if motor else None
    cpr, noise = per_run.get("encoder_cpr", cfg.encoder_cpr), per_run.get("noise", cfg.noise)
    sensors = None
    if real and (np.any(np.asarray(cpr) > 0) or np.any(np.asarray(noise) > 0)):
        sensors = Sensors(cfg.motors, cpr, noise, cfg.noise_std, seeds, n // every + 2, every * h, xp)
    delay = DelayLine(per_run.get("delay_ms", cfg.delay_ms), h, N, scalar) if real else None
    travel = init(0.0)
    counting = sensors is not None and sensors.quantised
    sample_k = 0
    lin = lin_of = None

    if scalar and not real and KERNEL is not None:  # the compiled closed loop: the same numbers
        return _simulate_kernel(KERNEL, cfg, ctrl, G, n, h, every, tracking, tg, dist, (g1, g2), st,
                                (ebound, sbound, vbound, obound), acc, mon, dmax, plant_k, record, t_wall)
    # a batch with held inputs (a sampled controller): the plant's RK4 step compiled, per run
    batch_step = not scalar and KERNEL is not None and every > 0
    pk = u_arr = u_of = None
    if batch_step:
        pk = np.array([np.broadcast_to(np.asarray(a, dtype=float), (N,)) for a in
                       (plant_k.m, plant_k.I_b_L2, plant_k.I_w, plant_k.I_w_L, plant_k.inv_L)])
    R = ref.fields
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

    def command_at(j, meas):
        """A control sample at half-step ``j`` of measurement ``meas``: the controller's result (through
        the predictor where there is one) and the command it gives (the motors' duties, or the
        torques), the saturation fed back and both sampled by the monitor."""
        if pred is not None:  # departure: the state when this command takes effect
            held, meas = pred.control(ctrl, ref, j, meas, tracking, tg, xp)
        else:
            held = control(j, meas, True)
        if motor:
            assert loop is not None  # made for the motor actuator
            dd, ds, sd, ss = loop.command(held.torque_drive, held.torque_steer, meas[4], meas[5], meas[3])
            ctrl.saturation(sd, ss)
            cmd, sat = (dd, ds), (sd, ss)
        else:
            cmd, sat = (held.torque_drive, held.torque_steer), None
        mon.sample(held, sat)
        return held, cmd

    if real and not scalar and not record and KERNEL is not None:
        # a realistic batch: the control samples here (sensors, predictor, controller, the motors'
        # inverse model: numpy over the runs), the steps between two samples compiled (the delay line,
        # the motors' forward model, the metric sums, the divergence check, RK4, the hard stop)
        K = KERNEL
        d_run = np.rint(np.asarray(per_run.get("delay_ms", cfg.delay_ms), dtype=float) * 1e-3 / h).astype(int)
        d_run = np.ascontiguousarray(np.broadcast_to(d_run, (N,)), dtype=np.int64)
        ring = np.zeros((2, int(d_run.max()) + 1, N))
        pk = np.array([np.broadcast_to(np.asarray(a, dtype=float), (N,)) for a in
                       (plant_k.m, plant_k.I_b_L2, plant_k.I_w, plant_k.I_w_L, plant_k.inv_L)])
        mot = np.zeros((2, 5, N))
        vb = np.zeros(N)
        if motor:
            assert loop is not None
            vb[:] = loop.battery_v
            for c, act in enumerate((loop.plant_drive, loop.plant_steer)):
                _, b_c, lim_c = act.linear(0.0, loop.battery_v, xp=ARRAY)  # b, lim: of the motor alone
                g_c = act.force_per_amp / act.motor.resistance_ohm
                mot[c] = [np.broadcast_to(a, (N,)) for a in (g_c, b_c, lim_c, act.motor.max_duty,
                                                            act.motor.dead_band)]
        st_arr = np.array([np.broadcast_to(a, (N,)) for a in st], dtype=float)
        travel_arr = np.zeros(N)
        acc9 = np.zeros((9, N))
        acc9[8] = -1.0
        tgv = _tracking_gains(tg)
        kbounds = tuple(float(x) for x in (ebound, sbound, vbound, obound))
        bands = (float(acc.band_v), float(acc.band_omega))
        cmd2, held2 = np.zeros((2, N)), np.zeros((2, N))
        i = last = 0
        with np.errstate(all="ignore"):  # as the Python loop: diverged runs carry NaN
            while True:
                st = [a.copy() for a in st_arr]
                meas = sensors.measure(sample_k, st, travel_arr.copy()) if sensors is not None else st
                sample_k += 1
                held, cmd = command_at(2 * i, meas)
                cmd2[0], cmd2[1] = cmd
                held2[0], held2[1] = held.torque_drive, held.torque_steer
                steps, stop = K.advance_batch(
                    i, n, every, h, st_arr, travel_arr, counting, pk, motor, cmd2, ring, d_run, mot, vb,
                    held2, G, tracking, tgv, dist._r_drive, dist._r_steer, dist.hold, float(g1), float(g2),
                    acc9, diverged, diverged_at, kbounds, bands, dmax)
                acc.n += steps
                last, i = i + steps - 1, i + steps
                if stop:
                    break
        sums = ("sx", "sy", "sv", "so", "st1", "st2", "mx", "my", "last_out")
        for name, sums_of in zip(sums, acc9, strict=True):
            setattr(acc, name, sums_of)
        acc.t_last = last * h
        metrics = acc.result(diverged, h, diverged_at)
        metrics.update(mon.result(diverged))
        return SimResult(cfg, metrics, seeds, {}, time.perf_counter() - t_wall)
    rows = []
    held = None
    with np.errstate(all="ignore") if not scalar else contextlib.nullcontext():
        for i in range(n + 1):
            t = i * h
            j = 2 * i
            if real:
                if i % every == 0:
                    meas = sensors.measure(sample_k, st, travel) if sensors is not None else st
                    sample_k += 1
                    held, cmd = command_at(j, meas)
                assert delay is not None  # made for a realistic run
                applied = delay.push(i, cmd)
                if motor and applied is not lin_of:  # the forward model at the held duties
                    assert loop is not None
                    lin, lin_of = loop.plant_linear(*applied), applied
            elif every == 0 or i % every == 0 or held is None:
                held = control(j, st, True)
                mon_add(held)
                if len(mon_buf) >= mon_cap:
                    mon.flush()
            assert held is not None  # the first step controls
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
            bad = _bad(xp, ex, ey, ev, eo, st, ebound, sbound, vbound, obound)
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

            inputs: Callable[..., tuple]  # the inputs at an RK4 stage: one of the variants below
            if real:
                if loop is not None:  # the motor model (actuator = "motor")
                    def inputs(stage, s, lin=lin, rd=rd, rs=rs, loop=loop):
                        F, tau = loop.forces(lin, s[4], s[5])
                        return F * g1 + rd, tau * g2 + rs
                else:
                    def inputs(stage, s, a=applied, rd=rd, rs=rs):
                        return a[0] * g1 + rd, a[1] * g2 + rs
            elif every:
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

            v_before = st[4]
            if batch_step:  # the compiled step per run (held or motor inputs), the hard stop included
                u = lin if motor else (applied if real else first)
                assert u is not None  # the held inputs or the motors' forward model of this step
                if u is not u_of:
                    u_arr, u_of = np.empty((len(u), N)), u
                    for row, a in enumerate(u):
                        u_arr[row] = a
                st_arr = np.empty((6, N))
                for row, a in enumerate(st):
                    st_arr[row] = a
                st = list(KERNEL.rk4_batch(pk, st_arr, h, motor, u_arr, g1, g2, rd, rs, dmax))
            else:
                st = rk4_step(plant_k, st, h, inputs, xp)
                st[3], st[5] = steering_stop(st[3], st[5], dmax, xp)
            if counting:  # the drive wheel's travel, counted by the drive encoder (trapezoidal)
                travel = travel + 0.5 * h * (v_before + st[4])
    metrics = acc.result(diverged, h, diverged_at)
    metrics.update(mon.result(diverged))
    series = {}
    if record:
        if scalar:
            arr = np.asarray(rows, dtype=float)  # (samples, fields)
        else:  # (samples, fields, runs): scalars (t, the reference) broadcast over the runs
            arr = np.asarray([[np.broadcast_to(x, (N,)) for x in row] for row in rows], dtype=float)
        series = {name: arr[:, c] for c, name in enumerate(RECORD_FIELDS)}
    return SimResult(cfg, metrics, seeds, series, time.perf_counter() - t_wall)


def _tracking_gains(tg) -> tuple:
    """The tracking law's gains as the kernels read them: ``k_x, k_y, k_θ, k_δ, v_min, L, δ_max``."""
    return tuple(float(x) for x in (tg.k_x, tg.k_y, tg.k_theta, tg.k_delta, tg.v_min, tg.L,
                                    math.radians(tg.delta_max_deg)))


def _single_runs(cfg, seeds, gains, record, per_run, t_wall) -> SimResult | None:
    """A batch as single runs (compiled): metrics as lists, series (samples, runs); None when recorded
    runs have unequal lengths (a run diverged: the batch records every run to the end)."""
    import time

    runs = []
    for n, seed in enumerate(seeds):
        one = {k: float(v[n]) if isinstance(v, np.ndarray) else v for k, v in per_run.items()}
        runs.append(simulate(dataclasses.replace(cfg, seed=seed), gains=gains, record=record,
                             per_run=one or None))
    series = {}
    if record:
        if len({len(r.series["t"]) for r in runs}) != 1:
            return None
        series = {name: np.stack([r.series[name] for r in runs], axis=1) for name in RECORD_FIELDS}
    metrics = {key: [r.metrics[key] for r in runs] for key in runs[0].metrics}
    return SimResult(cfg, metrics, list(seeds), series, time.perf_counter() - t_wall)


def _simulate_kernel(K, cfg, ctrl, ref, n, h, every, tracking, tg, dist, g, st, bounds, acc, mon, dmax,
                     plant_k, record, t_wall) -> SimResult:
    """One run through ``K.closed_loop`` (the loop of :func:`simulate` without the realism options, for
    one run): the same metrics, monitor and series as the Python loop."""
    import time

    kind, c, b, mk, cs = K.pack(ctrl)
    tgv = _tracking_gains(tg)
    rd, rs = (np.ascontiguousarray(dist._r_drive[:, 0]), np.ascontiguousarray(dist._r_steer[:, 0]))
    state = np.array([float(x) for x in st])
    rows, samples, a, diverged_at = K.closed_loop(
        kind, c, b, mk, K.model_of(plant_k), cs, ref, n, h, every, tracking, tgv, rd, rs, dist.hold,
        float(g[0]), float(g[1]), state, tuple(float(x) for x in bounds),
        (float(acc.band_v), float(acc.band_omega)), dmax, record)
    acc.n = int(a[0])
    acc.sx, acc.sy, acc.sv, acc.so, acc.st1, acc.st2, acc.mx, acc.my, acc.last_out, acc.t_last = (
        float(x) for x in a[1:11])
    diverged = bool(a[11])
    # the monitor's samples, flushed at the Python loop's boundaries (whole windows)
    full = np.zeros((len(samples), 14))
    full[:, [0, 1, 8, 12, 13]] = samples  # ControlResult's columns: torques, eps_hat, ie_v, ie_omega
    for k in range(0, len(full), mon.cap):
        mon.buf = _Rows(full[k:k + mon.cap])
        if len(mon.buf) >= mon.cap:
            mon.flush()
    metrics = acc.result(diverged, h, float(diverged_at))
    metrics.update(mon.result(diverged))
    series = {name: rows[:, col] for col, name in enumerate(RECORD_FIELDS)} if record else {}
    return SimResult(cfg, metrics, [cfg.seed], series, time.perf_counter() - t_wall)


class _Rows:
    """A block of control samples (rows of ``ControlResult`` fields) as :class:`ControlMonitor`'s
    buffer: what ``flush`` reads of a list (``len``, ``clear``, ``np.array``) without the list."""

    def __init__(self, rows: np.ndarray):
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def clear(self) -> None:
        self.rows = self.rows[:0]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.rows if dtype is None else self.rows.astype(dtype, copy=False)


class Prediction:
    """The engine's side of :class:`~jetson.control.predictor.StatePredictor`: the controller reads the
    state predicted ``delay`` ahead (per run) and the reference of that moment (Smith predictor)."""

    def __init__(self, robot, period: float, delay_steps, h: float, lag: float, scalar: bool):
        self.scalar = scalar
        first = int(delay_steps.flat[0])
        self.per_run = delay_steps.ndim == 1 and not scalar and bool(np.any(delay_steps != first))
        self.shift = 2 * delay_steps if self.per_run else 2 * first  # half-steps
        self.horizon = delay_steps * h if self.per_run else first * h
        self.lag = lag
        self.h2 = 0.5 * h
        xp = SCALAR if scalar else ARRAY
        self.predictor = StatePredictor(robot, period, max(float(np.max(self.horizon)), period), xp,
                                        kernel=None if scalar else KERNEL)
        self.arrays: dict | None = None

    def control(self, ctrl, ref: _Ref, j: int, meas, tracking: bool, tg, xp):
        """The committed control sample at half-step ``j`` from the measurement ``meas``, and the
        predicted state it was computed for (what the motor model's inverse reads, as the runtime's)."""
        s = self.predictor.predict(meas, self.horizon, self.lag)
        jj = j + self.shift
        pt: Any  # the reference point (a RefSample's fields; arrays of runs with per-run horizons)
        if self.per_run:
            if self.arrays is None:
                self.arrays = {k: np.asarray(v) for k, v in ref.fields.items()}
            A = self.arrays
            pt = _Point({k: A[k][jj] for k in _Point.__slots__})
            vd, od = pt.v_dot, pt.omega_dot
        else:
            pt = ref.at(jj) if tracking else None
            vd, od = ref.fields["v_dot"][jj], ref.fields["omega_dot"][jj]
        if tracking:
            vr, omr = track_velocities(pt, s[0], s[1], s[2], s[3], tg, xp)
        elif self.per_run:
            vr, omr = pt.v, pt.omega
        else:
            vr, omr = ref.fields["v"][jj], ref.fields["omega"][jj]
        r = ctrl.update(self.h2 * j, s[4], s[5], s[3], vr, omr, vd, od, True)
        self.predictor.push(r.torque_drive, r.torque_steer)
        return r, s


def _bad(xp, ex, ey, ev, eo, st, ebound, sbound, vbound, obound):
    """Diverged: a non-finite state, a position error, a speed or a velocity error beyond its bound."""
    if xp is SCALAR:
        return not (
            abs(ex) < ebound
            and abs(ey) < ebound
            and abs(st[4]) < sbound
            and abs(st[5]) < sbound
            and abs(ev) < vbound
            and abs(eo) < obound
            and math.isfinite(st[2])
            and math.isfinite(st[3])
        )
    return ~(
        (np.abs(ex) < ebound)
        & (np.abs(ey) < ebound)
        & (np.abs(st[4]) < sbound)
        & (np.abs(st[5]) < sbound)
        & (np.abs(ev) < vbound)
        & (np.abs(eo) < obound)
        & np.isfinite(st[2])
        & np.isfinite(st[3])
    )


def _per_run(per_run, scalar: bool, N: int) -> dict:
    """Check the per-run values: known names, floats for one run, arrays (N,) for a batch."""
    out: dict[str, FloatOrArray] = {}
    for key, val in (per_run or {}).items():
        if key not in PER_RUN_KEYS:
            raise ValueError(f"per_run: unknown {key!r} (known: {', '.join(PER_RUN_KEYS)})")
        arr = np.asarray(val, dtype=float)
        if arr.ndim == 0:
            out[key] = float(arr)
        elif scalar or arr.shape != (N,):
            raise ValueError(f"per_run[{key!r}]: expected a float or an array of shape ({N},), "
                             f"got {arr.shape}")
        else:
            out[key] = arr
        if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (key in PLANT_KEYS and np.any(arr <= 0)):
            raise ValueError(f"per_run[{key!r}]: values must be finite and positive")
    return out


class DelayLine:
    """Transport delay of the commanded input (torques or duties), in whole RK4 steps: the command
    of step ``i`` is applied from step ``i + d``; before the first command arrives, zero."""

    def __init__(self, delay_ms, h: float, N: int, scalar: bool):
        d = np.rint(np.asarray(delay_ms, dtype=float) * 1e-3 / h).astype(int)
        self.per_run = d.ndim == 1 and not scalar
        self.zero = (0.0, 0.0) if scalar else (np.zeros(N), np.zeros(N))
        if self.per_run:
            self.size = size = int(d.max()) + 1
            self.N = N
            # one flat ring per channel (slot k of run n at k N + n) and, per slot i % size, the flat
            # indices each run reads from: a flat take per step instead of a 2-D fancy index
            self.ring = (np.zeros(size * N), np.zeros(size * N))
            self.reads = list(((np.arange(size)[:, None] - d[None, :]) % size) * N + np.arange(N))
            self.d = d
        else:
            self.d = int(d)
            self.hist: list = []

    def push(self, i: int, cmd: tuple) -> tuple:
        """Record step ``i``'s command; return the one applied at step ``i``."""
        if self.per_run:
            k, N, (r0, r1) = i % self.size, self.N, self.ring
            r0[k * N:(k + 1) * N], r1[k * N:(k + 1) * N] = cmd
            idx = self.reads[k]  # a slot not written yet holds zeros
            return r0.take(idx), r1.take(idx)
        if self.d == 0:
            return cmd
        self.hist.append(cmd)
        if len(self.hist) > self.d:
            return self.hist.pop(0)
        return self.zero

