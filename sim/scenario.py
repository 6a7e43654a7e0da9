"""Scenario configuration: what to simulate (controller, reference, mode, disturbance, rate, step).

Initial conditions of Section 4: the robot starts on the reference pose (``x = y = θ = 0`` for
the circle of Eq. 58) with ``δ(0) = δ_r(0)``, ``v(0) = 1 m/s`` and ``ω(0) = 1 rad/s``.
"""

from __future__ import annotations

from dataclasses import dataclass

from jetson.config import ConfigError, bounded, from_mapping, load_toml
from jetson.control import NAMES
from jetson.dynamics import RobotParams
from jetson.reference import TRAJECTORIES, TrackingGains
from sim.disturbance import CHANNELS, DisturbanceConfig

MODES = ("paper", "tracking")
SCENARIOS = ("ideal", "disturbed")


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
    robot: RobotParams = RobotParams()
    tracking: TrackingGains = TrackingGains()
    disturbance: DisturbanceConfig = DisturbanceConfig()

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
    table.update(overrides)
    return from_mapping(ScenarioConfig, table, "scenario"), data.get("gains")
