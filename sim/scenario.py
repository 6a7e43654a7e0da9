"""Scenario configuration: what to simulate (controller, reference, mode, disturbance, rate, step).

Initial conditions of Section 4: the robot starts on the reference pose (``x = y = θ = 0`` for
the circle of Eq. 58) with ``δ(0) = δ_r(0)``, ``v(0) = 1 m/s`` and ``ω(0) = 1 rad/s``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from jetson.config import ConfigError, bounded, from_mapping, load_toml
from jetson.control import NAMES
from jetson.dynamics import RobotParams
from jetson.motor import MotorsConfig
from jetson.reference import TRAJECTORIES, TrackingGains, make_trajectory
from jetson.reference.paths import Circle, Lemniscate, Waypoints
from sim.actuator import PlantScale, top_speed
from sim.disturbance import CHANNELS, DisturbanceConfig
from sim.sensors import NoiseStd

MODES = ("paper", "tracking")
SCENARIOS = ("ideal", "disturbed")
ACTUATORS = ("ideal", "motor")


@dataclass(frozen=True)
class ScenarioConfig:
    """One closed-loop scenario. ``rate_hz = 0`` runs the controller at every RK4 stage
    (continuous, like Simulink); ``rate_hz > 0`` samples it at that rate with zero-order hold."""

    controller: str = bounded("adaptive-nftsmc", choices=NAMES)
    trajectory: str = bounded("circle", choices=TRAJECTORIES + ("waypoints",))
    mode: str = bounded("paper", choices=MODES)
    scenario: str = bounded("ideal", choices=SCENARIOS)
    channels: str = bounded("drive", choices=CHANNELS)
    rate_hz: float = bounded(0.0, 0.0, 1e5, unit="Hz", doc="0: continuous (per RK4 stage)")
    dt: float = bounded(1e-3, 0.0, 0.1, lo_open=True, unit="s", doc="RK4 step")
    duration: float = bounded(25.0, 0.0, 1e5, lo_open=True, unit="s")
    seed: int = bounded(0, 0, 2**63 - 1)
    v0: float = bounded(1.0, -10.0, 10.0, unit="m/s", doc="initial speed (Sec. 4)")
    omega0: float = bounded(1.0, -100.0, 100.0, unit="rad/s", doc="initial steering rate (Sec. 4)")
    error_bound: float = bounded(
        20.0, 0.0, 1e6, lo_open=True, unit="m", doc="a position error beyond this ends the run as diverged"
    )
    speed_bound: float = bounded(100.0, 0.0, 1e6, lo_open=True, doc="|v|, |ω| beyond this: diverged")
    band_v: float = bounded(0.02, 0.0, 10.0, lo_open=True, unit="m/s", doc="convergence band of e_v")
    band_omega: float = bounded(0.02, 0.0, 10.0, lo_open=True, unit="rad/s", doc="convergence band of e_ω")
    waypoints: tuple = ()  # ((x, y), ...) for trajectory = "waypoints"
    path_speed: float = bounded(0.6, 0.0, 10.0, lo_open=True, unit="m/s", doc="waypoint path speed")
    path_blend: float = bounded(1.0, 0.0, 100.0, lo_open=True, unit="s", doc="waypoint corner blend time")
    speed: float = bounded(0.0, 0.0, 10.0, unit="m/s", doc="reference speed (0: the trajectory's own; "
                           "circle v = R c, lemniscate peak speed, waypoint path speed)")
    radius: float = bounded(0.0, 0.0, 1e4, unit="m", doc="circle radius, lemniscate half width (0: default)")
    actuator: str = bounded("ideal", choices=ACTUATORS, doc="ideal: torques applied as computed; motor: "
                            "H-bridge + DC motor models (jetson/motor.py) between controller and plant")
    battery_v: float = bounded(12.0, 0.0, 100.0, lo_open=True, unit="V", doc="battery of the motor models")
    top_speed_fraction: float = bounded(0.9, 0.0, 1.0, doc="actuator motor: reference speed capped at this "
                                        "x the drive's no-load top speed at battery_v (0: no cap)")
    encoder_cpr: int = bounded(0, 0, 65535, doc="quantised encoders feeding the controller, counts per "
                               "motor revolution (0: exact measurements)")
    noise: float = bounded(0.0, 0.0, 1e3, doc="measurement noise, x the std of [scenario.noise]")
    delay_ms: float = bounded(0.0, 0.0, 1000.0, unit="ms", doc="transport delay measurement -> applied "
                              "input (a whole number of steps dt)")
    gain_bound: str = bounded("auto", choices=("auto", "off"), doc="auto: with a sampled controller "
                              "(rate_hz > 0), K̂1 of Eq. 33 bounded for the rate, delay_ms and the encoders' "
                              "velocity window (jetson/control/README.md); off: the paper's law")
    predictor: str = bounded("auto", choices=("auto", "off"), doc="auto: with delay_ms > 0, the controller "
                             "acts on the state predicted over the commands in flight for delay_ms (and the "
                             "encoders' velocity lag), with the reference of that moment "
                             "(jetson/control/predictor.py); off: on the measured state")
    v_error_bound: float = bounded(5.0, 0.0, 1e6, lo_open=True, unit="m/s",
                                   doc="|e_v| beyond this: diverged (unbounded in practice)")
    omega_error_bound: float = bounded(50.0, 0.0, 1e6, lo_open=True, unit="rad/s",
                                       doc="|e_ω| beyond this: diverged")
    robot: RobotParams = RobotParams()
    tracking: TrackingGains = TrackingGains()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    plant: PlantScale = PlantScale()
    noise_std: NoiseStd = NoiseStd()
    motors: MotorsConfig = field(default_factory=MotorsConfig)

    @property
    def realistic(self) -> bool:
        """An actuator, sensor or delay option is on (they need a sampled controller)."""
        return self.actuator != "ideal" or self.encoder_cpr > 0 or self.noise > 0.0 or self.delay_ms > 0.0

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def hold_steps(self) -> int:
        """RK4 steps per control sample (0: continuous). The rate must divide the step."""
        if self.rate_hz <= 0.0:
            return 0
        k = 1.0 / (self.rate_hz * self.dt)
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise ValueError(
                f"control period 1/{self.rate_hz} Hz is not a whole number of steps dt={self.dt}"
            )
        return int(round(k))


def load_scenario(path: str, **overrides) -> tuple:
    """``(ScenarioConfig, gains table or None)`` from a TOML file with ``[scenario]`` and ``[gains]``."""
    data = load_toml(path)
    table = dict(data.get("scenario", {}))
    for key in ("L", "delta_max_deg"):
        if key in dict(table.get("tracking", {})):
            raise ConfigError(f"scenario.tracking.{key}: set it once, in [scenario.robot]")
    for key, val in overrides.items():  # a sub-table (plant) from the command line: key by key
        if isinstance(val, dict) and isinstance(table.get(key), dict):
            val = {**table[key], **val}
        table[key] = val
    return from_mapping(ScenarioConfig, table, "scenario"), data.get("gains")


def scenario_trajectory(cfg: ScenarioConfig):
    """The reference of ``cfg``: its trajectory with ``speed`` and ``radius`` applied, and, with the
    motor actuator, slowed (time-scaled) so that its peak speed is at most ``top_speed_fraction``
    of the drive's no-load top speed at ``battery_v`` (what the motors can do)."""
    traj = make_trajectory(cfg.trajectory, L=cfg.robot.L, waypoints=cfg.waypoints, speed=cfg.path_speed,
                           blend=cfg.path_blend)
    peak = reference_speed(traj)
    want = cfg.speed or peak
    if cfg.actuator == "motor" and cfg.top_speed_fraction > 0.0:
        want = min(want, cfg.top_speed_fraction * top_speed(cfg.motors, cfg.battery_v))
    if abs(want - peak) <= 1e-12 * peak and not cfg.radius:
        return traj  # unchanged (bit for bit)
    if isinstance(traj, Circle):
        r = cfg.radius or traj.radius
        return dataclasses.replace(traj, radius=r, rate=want / r)
    if isinstance(traj, Lemniscate):
        a = cfg.radius or traj.size
        return dataclasses.replace(traj, size=a, rate=want / (a * math.sqrt(2.0)))
    if isinstance(traj, Waypoints):
        return dataclasses.replace(traj, speed=want)
    return traj


def reference_speed(traj) -> float:
    """Peak reference speed: circle ``R c``, lemniscate of Gerono ``√2 A c`` (at t = 0), waypoints
    their path speed (corners only slow it down)."""
    if isinstance(traj, Circle):
        return traj.radius * traj.rate
    if isinstance(traj, Lemniscate):
        return math.sqrt(2.0) * traj.size * traj.rate
    return traj.speed
