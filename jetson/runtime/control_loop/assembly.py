"""Building the runtime's parts from a :class:`~jetson.runtime.configuration.robot_config.RobotConfig`.

The loop (:mod:`jetson.runtime.control_loop.runner`) runs the parts; this module alone knows which config
section feeds which part, so a part's construction is read (and changed) in one place.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from jetson.control import make_controller
from jetson.control.controllers import Controller
from jetson.control.predictor import StatePredictor
from jetson.control.tuning import ChannelBounds, rate_aware
from jetson.estimation.traction import TractionMonitor, static_force_limit
from jetson.motor import drive_encoder, steer_encoder
from jetson.reference import ReferencePath, make_trajectory
from jetson.reference.launch import along_start, from_rest
from jetson.runtime.configuration.robot_config import RobotConfig
from jetson.runtime.configuration.settings import ReferenceConfig
from jetson.runtime.control_loop.actuation import Actuation
from jetson.runtime.control_loop.arming import Arming, Permissions
from jetson.runtime.control_loop.clock import now_ns
from jetson.runtime.control_loop.estimator import Estimator, McuClock
from jetson.runtime.control_loop.rates import RateTable, runtime_rates
from jetson.runtime.control_loop.reference_clock import ReferenceClock
from jetson.runtime.control_loop.supervisor import Supervisor
from jetson.runtime.mcu_link.control_socket import ControlSocket, control_socket_path
from jetson.runtime.mcu_link.link import Link, McuLink
from jetson.runtime.mcu_link.link_health import LinkHealth
from jetson.runtime.nav.nav_input import NavSource, make_input
from jetson.runtime.nav.udp_reference import UdpReference
from protocol import CommandFlags


@dataclass
class Parts:
    """The runtime's parts, configured and not yet running."""

    rates: RateTable
    link: McuLink
    estimator: Estimator
    mcu_clock: McuClock
    supervisor: Supervisor
    controller: Controller  # a jetson.control.controllers.SampledController
    actuation: Actuation
    trajectory: ReferencePath | None  # a jetson.reference path, or None (no trajectory source)
    udp: UdpReference | None
    nav: NavSource | None  # the navigation input the loop polls: the UDP input, the ROS node's, or None
    ref_clock: ReferenceClock
    stop_flags: int  # Command flags of a stop: BRAKE or coast (0)
    arming: Arming  # the stop contract's host half: requests by source, Command flags, lag supervision
    traction: TractionMonitor  # the drive-force limit and the wheelspin detector ([traction])
    # the commands in flight and the state they lead to ([controller] predictor; pushed either way, read
    # only with "auto")
    predictor: StatePredictor
    control: ControlSocket | None = None  # clmr reset's local socket (opened by open_control)


def assemble(cfg: RobotConfig, port: str, log: Callable[[str], None] = print,
             clock: Callable[[], int] = now_ns) -> Parts:
    """Every part of the runtime for ``cfg``, the link on ``port`` (opened on first use; its stamps on
    ``clock``, host ns)."""
    rt, robot = cfg.runtime, cfg.robot
    rates = runtime_rates(rt)
    ref = rt.reference
    steer_trip = robot.delta_max + math.radians(rt.supervisor.steer_trip_margin_deg)
    udp = UdpReference(ref, robot.L, robot.delta_max, log) if ref.source == "udp" else None
    nav = udp if ref.source in ("udp", "trajectory", "none") else make_input(ref.source, cfg, log)
    supervisor = Supervisor(rt.supervisor, rates.stale_us, steer_trip, has_reference=ref.source != "none",
                            log=log)
    stop_flags = int(CommandFlags.BRAKE) if rt.supervisor.stop_mode == "brake" else 0
    arming = Arming(supervisor, stop_flags, LinkHealth(rt.supervisor, 1.0 / rates.rate_hz),
                    Permissions(ref.remote_arm, ref.remote_reset), log=log)
    controller = make_controller(cfg.controller, cfg.gains, robot=robot)
    bound_loop_gains(controller, cfg, rates.rate_hz)
    period = 1.0 / rates.rate_hz
    return Parts(
        rates=rates,
        link=Link(port, rt.link, rates, cfg.encoders.drive.cpr, cfg.encoders.steer.cpr, log=log, clock=clock),
        estimator=estimator_for(cfg),
        mcu_clock=McuClock(rt.estimator.clock_drift_ppm),
        supervisor=supervisor,
        controller=controller,
        actuation=Actuation(cfg.motors, robot.delta_max, rt.actuation.nominal_battery_v),
        trajectory=(launched(make_trajectory(ref.trajectory, L=robot.L, speed=ref.speed or None), ref)
                    if ref.source == "trajectory" else None),
        udp=udp,
        nav=nav,
        ref_clock=ReferenceClock(ref.pause_after_s),
        stop_flags=stop_flags,
        arming=arming,
        traction=TractionMonitor(rt.traction, static_force_limit(rt.traction, robot.mass, robot.L, robot.b)),
        predictor=StatePredictor(robot, period, lag=velocity_lag(cfg, period)),
    )


def estimator_for(cfg: RobotConfig) -> Estimator:
    """The estimator of ``cfg``: its encoders, wheelbase, velocity window and steering source."""
    est = cfg.runtime.estimator
    return Estimator(drive_encoder(cfg.motors, cfg.encoders), steer_encoder(cfg.motors, cfg.encoders),
                     cfg.robot.L, window_s=est.velocity_window_ms * 1e-3,
                     steer_sensor=cfg.encoders.steer_sensor, use_sensor=est.steer_source == "sensor")


def launched(path: ReferencePath, ref: ReferenceConfig) -> ReferencePath:
    """The path as the runtime follows it: along the robot's heading (``[reference] align_start``),
    started from rest within ``max_accel``, its steering first within ``max_steer_rate``."""
    return from_rest(along_start(path) if ref.align_start else path, ref.max_accel, ref.max_steer_rate)


def open_control(parts: Parts, cfg: RobotConfig, port: str, log: Callable[[str], None] = print) -> Parts:
    """The local control socket of ``clmr reset`` for a runtime that holds the port (``[loop]
    control_socket``; empty: none). A socket that cannot be made is logged, not fatal: the terminal
    and the reset button still reset."""
    path = control_socket_path(cfg.runtime.loop.control_socket, port)
    if path is None:
        return parts
    try:
        parts.control = ControlSocket(path, log=log)
    except OSError as exc:
        log(f"runtime: no control socket at {path}: {exc.strerror or exc} (clmr reset --port, the terminal's "
            "[r] and the reset button still reset)")
    return parts


def velocity_lag(cfg: RobotConfig, period: float) -> float:
    """The lag of the estimator's velocities: half their window, ``[estimator] velocity_window_ms`` in
    whole control periods and at least one (a count difference over ``W`` lags by ``W/2``)."""
    window = cfg.runtime.estimator.velocity_window_ms * 1e-3
    return 0.5 * max(1, math.ceil(window / period - 1e-9)) * period


def bound_loop_gains(controller: Controller, cfg: RobotConfig, rate_hz: float) -> ChannelBounds | None:
    """Bound the controller's gains for this loop, per channel, as ``clmr sim`` bounds a sampled one
    (:func:`jetson.control.tuning.rate_aware`): Eq. 33's K̂1 and the slope of Eq. 47's soft sign, for
    the sample period, ``[loop] expected_delay_ms`` and the velocities' lag (:func:`velocity_lag`), at
    each channel's inertia floor. ``[loop] gain_bound = "off"``: the paper's law unchanged (None, as for
    the baselines). Departure from the paper: jetson/control/README.md derives the bounds.

    Departure from ``clmr sim``: the simulator's controller reads the predicted velocities too, and its
    gains are bounded for the share of the delay the prediction leaves (``predicted=True``). The
    runtime's predictor predicts the pose the tracking law reads; the controller's velocity loops still
    see the whole delay, so their bounds are derived for it, with the predictor on as off (bounded for
    the residual instead, the steering limit-cycled on the lemniscate at 30 ms of command delay)."""
    if cfg.runtime.loop.gain_bound == "off":
        return None
    period = 1.0 / rate_hz
    delay = cfg.runtime.loop.expected_delay_ms * 1e-3
    return rate_aware(controller, period, delay, velocity_lag(cfg, period))
