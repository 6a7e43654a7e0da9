"""The runtime's config sections of ``robot.toml``: link, loop, supervisor, estimator, reference.

Each section is a frozen dataclass validated at load by :mod:`jetson.config` (a bad value raises
ConfigError naming the key and its allowed range). :func:`load_robot_config` reads a whole
robot.toml: these sections plus the robot, controller, motor and encoder sections owned by
:mod:`jetson.dynamics`, :mod:`jetson.control` and :mod:`jetson.motor`, and keeps the device-only
``[device]`` table for the SIL device.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, bounded, from_mapping
from jetson.estimation.imu import ImuConfig
from jetson.estimation.pose_filter import PoseFilterConfig
from jetson.estimation.traction import TractionConfig
from jetson.motor import MotorsConfig, steer_actuator
from jetson.reference import TRAJECTORIES
from jetson.runtime.configuration.config_files import ConfigPaths, read_merged

DEFAULT_ROBOT_TOML = Path(__file__).resolve().parents[2] / "robot.toml"
SOURCES = ("trajectory", "udp", "ros", "none")
RISKY_WATCHDOG_MS = 250  # the motors run on this long after the host dies
RISKY_DEAD_AFTER_MS = 1000  # a dead link is noticed only after this long
# The steering-rate trip sits this far above the fastest slew the steering can make: its no-load
# speed at full duty on a full pack (21 rad/s for the default motors on 12.6 V, a charged 3S LiPo).
# A saturated slew must never trip; a rate well beyond it is a sensor, wiring or model fault.
TRIP_MARGIN = 1.5
FULL_PACK_V = 12.6
STEER_TOP_RATE = steer_actuator(MotorsConfig()).top_rate(FULL_PACK_V)  # rad/s


@dataclass(frozen=True)
class LinkConfig:
    """``[link]``: the serial link to the Mega and what the host asks of it."""

    port: str = bounded("", doc="pyserial URL or device path (e.g. /dev/ttyACM0); --port overrides")
    baud: int = bounded(1_000_000, 1200, 4_000_000, unit="baud", doc="serial baud rate (ignored by a pty)")
    handshake_timeout_s: float = bounded(0.2, 0.01, 30.0, unit="s",
                                         doc="wait this long for each Hello / ConfigAck")
    handshake_retries: int = bounded(15, 1, 1000, doc="Hello / Config attempts per opening of the port (the "
                                     "attempts span a Mega's boot after the reset that opening it causes)")
    dead_after_ms: float = bounded(200.0, 5.0, 10000.0, unit="ms",
                                   doc="no valid frame for this long: the link is dead, reconnect")
    backoff_initial_s: float = bounded(0.02, 0.001, 10.0, unit="s", doc="first reconnect delay")
    backoff_max_s: float = bounded(0.5, 0.001, 60.0, unit="s", doc="largest reconnect delay (doubling)")
    give_up_after_s: float = bounded(10.0, 0.0, 1e6, unit="s",
                                     doc="a link that was up and has been lost this long ends the run (exit "
                                         "1, the outage and the attempts in the summary; 0: retry for ever)")
    watchdog_ms: int = bounded(100, 5, 5000, unit="ms", doc="the MCU's command watchdog timeout")
    pwm_hz: int = bounded(20000, 100, 100000, unit="Hz", doc="H-bridge PWM frequency")
    telemetry_relay: bool = bounded(True, doc="ask the Mega to relay telemetry to the ESP32")


@dataclass(frozen=True)
class LoopConfig:
    """``[loop]``: the fixed-rate control loop."""

    rate_hz: float = bounded(100.0, 1.0, 1000.0, unit="Hz", doc="control rate (also the feedback rate)")
    duration_s: float = bounded(0.0, 0.0, 1e7, unit="s", doc="stop after this long (0 = until Ctrl-C)")
    spin_us: float = bounded(300.0, 0.0, 5000.0, unit="us",
                             doc="busy-wait this long before each deadline (sleep before that)")
    realtime_priority: int = bounded(0, 0, 99, doc="SCHED_FIFO priority if > 0 (needs CAP_SYS_NICE)")
    cpu: int = bounded(-1, -1, 1023, doc="pin the loop to this CPU (-1 = no pinning)")
    telemetry_hz: float = bounded(25.0, 0.0, 200.0, unit="Hz", doc="telemetry frames to the Mega (0 = off)")
    phase_lock: bool = bounded(True, doc="slew the deadlines to just after the MCU's feedback arrivals")
    phase_margin_us: float = bounded(200.0, 0.0, 100000.0, unit="us",
                                     doc="phase lock: the deadline this long after a feedback's arrival")
    gain_bound: str = bounded("auto", choices=("auto", "off"),
                              doc="auto: K̂1 of Eq. 33 bounded for rate_hz and expected_delay_ms (plus half "
                                  "the estimator's velocity window), jetson/control/README.md; off: the "
                                  "paper's law (limit-cycles below ~40 Hz or with ~20 ms of delay)")
    expected_delay_ms: float = bounded(3.0, 0.0, 1000.0, unit="ms",
                                       doc="measurement -> applied duty (feedback transfer, compute, command "
                                           "transfer; clmr bench measures the command -> feedback latency)")
    mcap_log: bool = bounded(True, doc="write run.mcap beside cycles.csv (by a writer process: the loop "
                             "hands each record over; should the writer fall behind, its backlog is capped)")
    min_free_mb: float = bounded(50.0, 0.0, 1e6, unit="MB",
                                 doc="clmr run refuses to start when the run folder's file system has less "
                                     "free space (0 = unchecked; a disk that fills during a run stops the "
                                     "logs, never the control)")
    give_up_s: float = bounded(10.0, 0.0, 1e6, unit="s",
                               doc="a run with a duration ends anyway 1.5 x duration + this after the "
                                   "first arm request (or after its start, if none came)")
    control_socket: str = bounded("auto", doc="the local control socket of clmr reset (a Unix socket; its "
                                              "file permissions decide who is an operator): auto = "
                                              "<port>.sock in /run/clmr as root, else in "
                                              "$XDG_RUNTIME_DIR/clmr; a path; empty = none")


@dataclass(frozen=True)
class SupervisorConfig:
    """``[supervisor]``: the safety limits. Any violation commands zero duty and says why."""

    feedback_stale_ms: float = bounded(100.0, 1.0, 5000.0, unit="ms", doc="largest feedback age while armed")
    max_speed: float = bounded(2.5, 0.0, 50.0, lo_open=True, unit="m/s", doc="|v| above this trips")
    max_steer_rate: float = bounded(round(TRIP_MARGIN * STEER_TOP_RATE, 1), 0.0, 1000.0, lo_open=True,
                                    unit="rad/s", doc=f"|omega| above this trips ({TRIP_MARGIN:g} x the "
                                    f"steering's no-load slew, {STEER_TOP_RATE:.3g} rad/s on a full "
                                    f"{FULL_PACK_V:g} V pack: a saturated slew never trips)")
    steer_trip_margin_deg: float = bounded(5.0, 0.0, 45.0, unit="deg",
                                           doc="|delta| past robot.delta_max_deg + this trips")
    min_battery_v: float = bounded(0.0, 0.0, 100.0, unit="V",
                                   doc="battery below this trips and refuses arming (0 = unchecked)")
    battery_sense_wired: bool = bounded(False, doc="the Mega's battery divider is wired: a reading of 0 "
                                        "(no sense) is an error (battery_sense) instead of 'not measured'")
    arm_zero_cycles: int = bounded(5, 1, 10000, doc="zero commands with fresh feedback before arming")
    stop_mode: str = bounded("brake", choices=("brake", "coast"),
                             doc="how a stop holds the motors: brake (terminals shorted) or coast (open)")
    arm_request_timeout_s: float = bounded(1.0, 0.05, 10.0, unit="s",
                                           doc="an arm request not granted within this is dropped (any "
                                               "stop, link loss or reset drops it at once)")
    resume_window_s: float = bounded(0.5, 0.0, 10.0, unit="s",
                                     doc="after a protective stop (link lost, stale feedback, the Mega's "
                                         "watchdog, a frozen host) the robot re-arms by itself only if the "
                                         "stop lasted at most this long; longer, or a Mega restart, needs "
                                         "a new arm request")
    max_command_lag_ms: float = bounded(0.0, 0.0, 5000.0, unit="ms",
                                        doc="command -> applied lag (the Mega's echo) above this for "
                                            "command_lag_cycles trips command_lag (0 = auto: 3 control "
                                            "periods, at least 30 ms)")
    command_lag_cycles: int = bounded(3, 1, 1000, doc="cycles in a row over max_command_lag_ms to trip")
    link_fault_windows: int = bounded(3, 1, 1000,
                                      doc="this many faulty windows in a row trip link_faults: windows in "
                                          "which the Mega lost bytes (rx_overruns rose) or rejected "
                                          "link_fault_errors_per_s frames or more (rx_errors)")
    link_fault_window_ms: float = bounded(100.0, 10.0, 10000.0, unit="ms", doc="one such window")
    link_fault_errors_per_s: float = bounded(100.0, 1.0, 1e6, unit="1/s",
                                             doc="rejected frames per second that make a window faulty (a "
                                                 "link with 1 % of its bytes corrupted rejects ~35/s and "
                                                 "drives on; a garbage flood rejects hundreds)")


@dataclass(frozen=True)
class ActuationConfig:
    """``[actuation]``: torque -> PWM duty through the inverse motor model of jetson.motor."""

    nominal_battery_v: float = bounded(12.0, 1.0, 60.0, unit="V",
                                       doc="battery voltage used when the MCU reports none (battery_mv = 0)")


@dataclass(frozen=True)
class EstimatorConfig:
    """``[estimator]``: state estimation from FEEDBACK (MCU timestamps)."""

    velocity_window_ms: float = bounded(10.0, 0.0, 500.0, unit="ms",
                                        doc="encoder differences over at least this long (quantisation)")
    steer_source: str = bounded("encoder", choices=("encoder", "sensor"),
                                doc="steering angle from the steering encoder or the potentiometer")
    predict: bool = bounded(True, doc="extrapolate the pose by the feedback's age before control")
    clock_drift_ppm: float = bounded(200.0, 0.0, 10000.0, unit="ppm",
                                     doc="largest MCU-vs-host clock drift followed by the time sync")
    bridge_gap_s: float = bounded(0.5, 0.0, 2.0, unit="s",
                                  doc="a reconnect within this of the last feedback, the MCU not restarted "
                                      "(its clock and counts ran on), keeps the odometry across the gap; "
                                      "longer, or a restart, resets it (0 = always reset)")


@dataclass(frozen=True)
class ReferenceConfig:
    """``[reference]``: where (v_r, omega_r) come from."""

    source: str = bounded("trajectory", choices=SOURCES,
                          doc="what to follow: a trajectory, the external UDP input, the ROS node's "
                              "/cmd_vel (clmr ros), or none (stay disarmed); clmr run follows nothing "
                              "unless --trajectory, --udp or the file sets it")
    trajectory: str = bounded("circle", choices=TRAJECTORIES, doc="a trajectory of jetson.reference")
    speed: float = bounded(0.0, 0.0, 20.0, unit="m/s",
                           doc="the trajectory's top speed, same shape at a higher rate (0: the path's own: "
                               "circle 0.6, lemniscate 0.53, line-turn 0.6)")
    max_accel: float = bounded(1.0, 0.0, 50.0, unit="m/s^2",
                               doc="the trajectory starts from rest, its speed rising smoothly within "
                                   "this, and a navigation input's speed rises within it too "
                                   "(jetson/reference/launch.py; 0: full speed at once, the paper's)")
    mode: str = bounded("tracking", choices=("tracking", "velocity"),
                        doc="tracking: correct (v_r, omega_r) from the measured pose; velocity: open loop")
    udp_bind: str = bounded("127.0.0.1", doc="address the UDP reference input listens on")
    udp_port: int = bounded(47800, 0, 65535, doc="UDP port of the reference input (0 = any free port)")
    udp_timeout_s: float = bounded(0.3, 0.01, 10.0, unit="s", doc="no UDP reference for this long: stop")
    udp_reply_hz: float = bounded(10.0, 0.0, 200.0, unit="Hz",
                                  doc="the UDP input answers with odometry and status this often (0 = never)")
    udp_reply_to: str = bounded("", doc="host:port the UDP replies go to (empty: the sender of the latest "
                                        "valid datagram)")
    max_speed: float = bounded(1.5, 0.0, 50.0, lo_open=True, unit="m/s",
                               doc="|v_r| handed to the controller is clamped to this")
    max_steer_rate: float = bounded(5.0, 0.0, 1000.0, lo_open=True, unit="rad/s",
                                    doc="|omega_r| handed to the controller is clamped to this")
    align_start: bool = bounded(True, doc="a packaged path is turned about its start to start along the "
                                          "robot's heading where it stands (a car cannot turn on the spot)")
    pause_after_s: float = bounded(0.3, 0.0, 60.0, unit="s",
                                   doc="motors stopped longer than this: the reference pauses, then "
                                       "resumes from the path's point nearest the robot, from rest "
                                       "within max_accel")
    remote_arm: bool = bounded(False, doc="the navigation inputs (UDP, ROS) may arm; they may always stop "
                                          "and disarm, and never clear a stop the terminal, the control "
                                          "socket or the Mega issued")
    remote_reset: bool = bounded(False, doc="the navigation inputs may reset an e-stop that a navigation "
                                            "input issued (never one from the terminal or the Mega)")


@dataclass(frozen=True)
class RuntimeSections:
    """The runtime's own sections of robot.toml."""

    link: LinkConfig = field(default_factory=LinkConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    actuation: ActuationConfig = field(default_factory=ActuationConfig)
    traction: TractionConfig = field(default_factory=TractionConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    pose_filter: PoseFilterConfig = field(default_factory=PoseFilterConfig)


RUNTIME_SECTIONS = tuple(f.name for f in fields(RuntimeSections))
OTHER_SECTIONS = ("robot", "controller", "tracking", "motors", "encoders", "device")


def runtime_sections(doc: Mapping[str, Any]) -> RuntimeSections:
    """The runtime's sections of a parsed robot.toml (other sections are ignored here)."""
    return from_mapping(RuntimeSections, {k: doc[k] for k in RUNTIME_SECTIONS if k in doc})


def check_sections(doc: Mapping[str, Any]) -> None:
    """Unknown top-level tables are a ConfigError naming them."""
    unknown = sorted(set(doc) - set(RUNTIME_SECTIONS) - set(OTHER_SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(unknown)} "
                          f"(known: {', '.join(RUNTIME_SECTIONS + OTHER_SECTIONS)})")


def read_robot_toml(path: ConfigPaths | None = None) -> dict:
    """The parsed robot.toml (the packaged default when ``path`` is None); several files: merged in
    order, the later winning (:func:`jetson.runtime.configuration.config_files.read_merged`)."""
    doc = read_merged(DEFAULT_ROBOT_TOML if path is None else path)
    check_sections(doc)
    return doc


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def risky_settings(rt: RuntimeSections) -> list[str]:
    """Valid settings that weaken a safety margin: one warning line each (printed at start)."""
    out = []
    if rt.link.watchdog_ms > RISKY_WATCHDOG_MS:
        out.append(f"link.watchdog_ms = {rt.link.watchdog_ms}: if the host dies the motors run on that long "
                   f"(above {RISKY_WATCHDOG_MS} ms)")
    if rt.link.dead_after_ms > RISKY_DEAD_AFTER_MS:
        out.append(f"link.dead_after_ms = {rt.link.dead_after_ms:g}: a dead link is noticed only that late "
                   f"(above {RISKY_DEAD_AFTER_MS} ms)")
    if rt.reference.source == "udp" and not _loopback(rt.reference.udp_bind):
        out.append(f"reference.udp_bind = {rt.reference.udp_bind!r} is not loopback: any host that reaches "
                   "it can steer, arm and disarm the robot (plain, unauthenticated UDP)")
    if rt.supervisor.min_battery_v > 0 and not rt.supervisor.battery_sense_wired:
        out.append(f"supervisor.min_battery_v = {rt.supervisor.min_battery_v:g} V while battery_sense_wired "
                   "is false: a missing reading (0 V) is not checked")
    return out
