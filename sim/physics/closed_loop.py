"""``clmr sim --physics mujoco``: one closed-loop scenario against the MuJoCo car instead of the model.

The simulator's sampled loop as on the robot, with the SIL device's MuJoCo plant in place of the RK4
model: at every control sample (``--rate HZ``, 100 Hz unless given) the plant's true state (the rear
axle centre's pose, ``delta``, ``v``, ``omega``) goes to the pose-tracking law and the controller; its
torques become PWM duties through the runtime's inverse motor model (:class:`sim.actuator.MotorLoop`:
the nominal motors, the steering-limit rule, the saturation flags for the anti-windup, the battery
voltage the plant has now), held until the next sample; the plant
(:class:`sim.physics.mujoco_plant.MujocoPlant`) applies them through the forward motor models, its
friction and its battery, in steps of ``dt`` (1 ms; MuJoCo steps of ``[device.physics] timestep_s``
within). The metrics are the engine's (:mod:`sim.metrics`), sampled at every step.

What the scenario gives the car: its body and motors, ``[scenario.robot]`` and ``[scenario.motors]``
(the controller's nominal model) times ``[scenario.plant]``'s scales (``--plant``); the reference
(trajectory, speed, radius, waypoints; capped at ``top_speed_fraction`` of the nominal motors' top
speed at 12 V, as with ``--actuator motor``); the start on the reference's pose with ``v0``,
``omega0`` and ``delta_r(0)``; and the Section 4.2 disturbance (``scenario = "disturbed"``,
``channels``, ``[scenario.disturbance]``, seeded by ``seed``), applied by the plant as in the SIL
device. Everything else of the car is ``[device]``'s defaults: the friction of ``[device.plant]``,
the pack of ``[device.battery]``, the contacts of ``[device.physics]``. :data:`NOT_APPLICABLE` lists
the scenario keys that have no meaning here and :data:`CONTRADICTED` the values that contradict
the loop (``clmr sim`` and a robustness spec refuse both).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from jetson.control import gains_from_mapping, make_controller
from jetson.control.controllers import ControlResult
from jetson.control.laws import with_terminal_gain_bound
from jetson.ops import SCALAR
from jetson.reference import track_velocities
from jetson.reference.sample import RefSample

DEFAULT_RATE_HZ = 100.0  # the robot's loop rate: the controller is sampled (no continuous mode here)
# scenario keys that do not apply to the MuJoCo car (its step, its battery; the sensor and delay models of
# the model engine's loop), and the values that contradict its sampled, tracking, motor-driven loop
NOT_APPLICABLE = {
    "dt": "the car steps at [device.plant] dt_s in MuJoCo steps of [device.physics] timestep_s",
    "battery_v": "the car's pack is [device.battery]",
    "encoder_cpr": "the controller reads the car's true state",
    "noise": "the controller reads the car's true state",
    "noise_std": "the controller reads the car's true state",
    "delay_ms": "the duties act at the sample",
}
CONTRADICTED = {"mode": "paper", "actuator": "ideal", "rate_hz": 0.0}
REF_FIELDS = ("t", "x", "y", "theta", "v", "delta", "omega", "theta_dot", "v_dot", "omega_dot")  # RefSample's


def car_config(cfg, ref0: RefSample):
    """The SIL device's config of the car for scenario ``cfg``: its robot and motors, the MuJoCo
    engine, the start on the reference (``v0``, ``omega0``), the disturbance of ``scenario``."""
    from sim.actuator import plant_motor, plant_robot, scales_of
    from sim.device.device_config import DeviceConfig, DisturbanceParams, InitialState

    scales = scales_of(cfg.plant)
    motors = dataclasses.replace(cfg.motors, drive=plant_motor(cfg.motors.drive, scales),
                                 steer=plant_motor(cfg.motors.steer, scales))
    base = DeviceConfig(robot=plant_robot(cfg.robot, scales), motors=motors)
    d = cfg.disturbance
    dist = DisturbanceParams(amplitude=d.amplitude, proportional=d.proportional, hold=d.hold,
                             enabled=cfg.scenario == "disturbed", channels=cfg.channels)
    return base.with_device(
        physics=dataclasses.replace(base.device.physics, engine="mujoco"),
        initial=InitialState(x=float(ref0.x), y=float(ref0.y), theta=float(ref0.theta),
                             delta=float(ref0.delta), v=cfg.v0, omega=cfg.omega0),
        disturbance=dist,
        plant=dataclasses.replace(base.device.plant, seed=int(cfg.seed) % 2**31, dt_s=cfg.dt))


def refused_in_table(table: dict, where: str = "[scenario]") -> list[str]:
    """The keys of a ``[scenario]`` table (a ``clmr sim --config`` file, a robustness spec) that cannot
    apply to the MuJoCo car, as ``"[scenario] key"`` (or ``key = value`` for a contradicted value)."""
    bad = [f"{where} {key}" for key in NOT_APPLICABLE if key in table]
    return bad + [f"{where} {key} = {table[key]!r}" for key, value in CONTRADICTED.items()
                  if key in table and table[key] == value]


def sampled(cfg):
    """``cfg`` as the MuJoCo run takes it: tracking mode, the motor actuator, a sampled controller."""
    return dataclasses.replace(cfg, mode="tracking", actuator="motor", rate_hz=cfg.rate_hz or DEFAULT_RATE_HZ)


def simulate_mujoco(cfg, gains=None, record: bool = False):
    """One run of ``cfg`` (see :func:`sampled`) against the MuJoCo car: a :class:`sim.engine.SimResult`
    with the engine's metrics (a diverged run reports ``diverged``, never raises)."""
    from sim.actuator import MotorLoop, scales_of, stall_limits
    from sim.device.firmware_model import Outputs
    from sim.engine import RECORD_FIELDS, SimResult
    from sim.metrics import ControlMonitor, MetricAccumulator
    from sim.scenario import scenario_trajectory

    from .mujoco_plant import MujocoPlant

    t_wall = time.perf_counter()
    cfg = sampled(cfg)
    robot = cfg.robot
    if gains is None or isinstance(gains, dict):
        gains = gains_from_mapping(cfg.controller, gains or {})
    fd, fs = stall_limits(cfg.motors)  # the controller's torque clamps from the motors, as --actuator motor
    lim = gains.limits
    gains = dataclasses.replace(gains, limits=dataclasses.replace(
        lim, torque_drive_max=min(lim.torque_drive_max, fd), torque_steer_max=min(lim.torque_steer_max, fs)))
    h, n, every = cfg.dt, cfg.steps, cfg.hold_steps
    if cfg.gain_bound == "auto":
        gains = with_terminal_gain_bound(gains, every * h, 0.0)
    ctrl = make_controller(cfg.controller, gains=gains, robot=robot, xp=SCALAR)
    s = scenario_trajectory(cfg).sample_many(np.arange(n + 1) * h)
    cols = [getattr(s, k).tolist() for k in REF_FIELDS]
    points = [RefSample(*row) for row in zip(*cols, strict=True)]
    plant = MujocoPlant(car_config(cfg, points[0]))
    loop = MotorLoop(cfg.motors, scales_of(cfg.plant), plant.battery_v, robot.delta_max, SCALAR)
    tg = dataclasses.replace(cfg.tracking, L=robot.L, delta_max_deg=robot.delta_max_deg)
    limits = ctrl.gains.limits
    acc = MetricAccumulator(cfg.band_v, cfg.band_omega, SCALAR)
    mon = ControlMonitor(every * h, (limits.torque_drive_max, limits.torque_steer_max), 1, True)
    out, rows = Outputs(coast=True), []
    held: ControlResult | None = None
    diverged, diverged_at = False, math.nan
    for i in range(n + 1):
        t, r = i * h, points[i]
        x, y, th, de, v, om = plant.x, plant.y, plant.theta, plant.delta, plant.v, plant.omega
        vr, omr = track_velocities(r, x, y, th, de, tg, SCALAR)
        if i % every == 0:
            loop.battery_v = plant.battery_v  # the runtime's inverse model uses the battery it measures
            held = ctrl.update(t, v, om, de, vr, omr, r.v_dot, r.omega_dot, True)
            dd, ds, sd, ss = loop.command(held.torque_drive, held.torque_steer, v, om, de)
            ctrl.saturation(sd, ss)
            mon.sample(held, sd | ss)
            out = Outputs(max(-1.0, min(1.0, dd)), max(-1.0, min(1.0, ds)), coast=False)
        assert held is not None  # the first step is a sample
        ex, ey, ev, eo = x - r.x, y - r.y, v - vr, om - omr
        acc.update(t, ex, ey, ev, eo, held.torque_drive, held.torque_steer)
        if record:
            rows.append((t, x, y, th, de, v, om, r.x, r.y, r.theta, vr, omr, held.torque_drive,
                         held.torque_steer, math.nan, math.nan, held.s_v, held.s_omega, held.k1_v,
                         held.k1_omega, held.k2_v, held.k2_omega, held.eps_hat))
        if not (abs(ex) < cfg.error_bound and abs(ey) < cfg.error_bound and abs(v) < cfg.speed_bound
                and abs(om) < cfg.speed_bound and abs(ev) < cfg.v_error_bound
                and abs(eo) < cfg.omega_error_bound and math.isfinite(th) and math.isfinite(de)):
            diverged, diverged_at = True, t
            break
        if i == n:
            break
        try:
            plant.advance(t + h, out)
        except FloatingPointError:  # MuJoCo reset its state (or the state is not finite)
            diverged, diverged_at = True, t + h
            break
    metrics = acc.result(diverged, h, diverged_at)
    metrics.update(mon.result(diverged))
    series = {}
    if record and rows:
        arr = np.asarray(rows, dtype=float)
        series = {name: arr[:, c] for c, name in enumerate(RECORD_FIELDS)}
    return SimResult(cfg, metrics, [cfg.seed], series, time.perf_counter() - t_wall)
