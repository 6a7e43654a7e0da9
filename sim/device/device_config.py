"""The SIL device's configuration: robot.toml's ``[robot]``, ``[motors]``, ``[encoders]`` (shared with
the runtime: one definition of the parameters) plus the device-only ``[device]`` table.

``[device]`` has sub-tables ``battery``, ``plant``, ``initial``, ``disturbance``, ``faults``,
``wire``, ``firmware``, ``scheduling``, ``physics``, ``imu`` and ``hardware`` (the robot as built:
wiring faults, end stops; what ``clmr calibrate`` must find without reading it); every key is
validated at load (ConfigError names the key and range).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, bounded, from_mapping, load_toml
from jetson.dynamics import RobotParams
from jetson.motor import (
    EncodersConfig,
    MotorParams,
    MotorsConfig,
    SteerMotorParams,
    load_encoders,
    load_motors,
)
from sim.disturbance import CHANNELS, DisturbanceConfig

from .fw_headers import (
    BATTERY_ADC_STEP_MV,
    FW_VERSION,
    LOW_BATTERY_MV,
    MCU_TX_RING_BYTES,
    RELAY_BAUD,
    UNDERVOLTAGE_MV,
)


@dataclass(frozen=True)
class BatteryParams:
    """``[device.battery]``: a pack with a linear open-circuit curve and an internal resistance."""

    full_v: float = bounded(12.6, 1.0, 60.0, unit="V", doc="open-circuit voltage when full (3S LiPo)")
    empty_v: float = bounded(10.5, 0.0, 60.0, unit="V", doc="open-circuit voltage when empty")
    soc: float = bounded(0.8, 0.0, 1.0, doc="state of charge at boot")
    capacity_ah: float = bounded(2.2, 0.0, 1000.0, lo_open=True, unit="Ah", doc="pack capacity")
    internal_ohm: float = bounded(0.06, 0.0, 10.0, unit="ohm", doc="internal resistance (sag under load)")
    quiescent_a: float = bounded(0.25, 0.0, 20.0, unit="A", doc="electronics' draw")
    sense_noise_mv: float = bounded(15.0, 0.0, 1000.0, unit="mV", doc="battery-sense noise (std dev)")
    sense_lsb_mv: float = bounded(BATTERY_ADC_STEP_MV, 0.0, 1000.0, unit="mV",
                                  doc="battery-sense ADC step (pins.h: 10 bits of 5 V, 1:3 divider); "
                                      "0 = exact")


@dataclass(frozen=True)
class PlantParams:
    """``[device.plant]``: how the plant is integrated and sensed."""

    dt_s: float = bounded(0.001, 1e-5, 0.01, unit="s", doc="largest RK4 step (real time is caught up in "
                          "steps of at most this; the last step lands exactly on the event time)")
    steer_stop: bool = bounded(True, doc="mechanical end stops at +-delta_max of [robot] (inelastic)")
    steer_sensor_noise: float = bounded(0.5, 0.0, 100.0, unit="count", doc="pot ADC noise (std dev)")
    seed: int = bounded(1, 0, 2**31 - 1, doc="seed of the device's random numbers (noise, faults)")
    clock_ppm: float = bounded(0.0, -1000.0, 1000.0, unit="ppm", doc="MCU crystal error (mcu_time_us rate)")
    # the defaults: the template robot's [motors] friction, so that the default device is the robot
    # robot.toml describes (its bench speed check passes before any calibration)
    drive_coulomb_n: float = bounded(MotorParams().friction_coulomb, 0.0, 1000.0, unit="N",
                                     doc="rolling resistance + gearbox friction at the wheel (0 = ideal)")
    drive_viscous: float = bounded(MotorParams().friction_viscous, 0.0, 1000.0, unit="N s/m",
                                   doc="viscous friction of the drive")
    steer_coulomb_nm: float = bounded(SteerMotorParams().friction_coulomb, 0.0, 100.0, unit="N m",
                                      doc="steering linkage friction")
    steer_viscous: float = bounded(SteerMotorParams().friction_viscous, 0.0, 100.0, unit="N m s/rad",
                                   doc="viscous steering friction")
    friction_eps: float = bounded(0.005, 1e-6, 1.0, unit="m/s | rad/s",
                                  doc="Coulomb friction is smoothed as tanh(w / eps) (no stick-slip)")


@dataclass(frozen=True)
class InitialState:
    """``[device.initial]``: the plant's state at boot (the paper's Section 4 uses v = 1, omega = 1)."""

    x: float = bounded(0.0, -1e6, 1e6, unit="m")
    y: float = bounded(0.0, -1e6, 1e6, unit="m")
    theta: float = bounded(0.0, -100.0, 100.0, unit="rad")
    delta: float = bounded(0.0, -1.5, 1.5, unit="rad", doc="steering angle (the encoder's zero is 0)")
    v: float = bounded(0.0, -50.0, 50.0, unit="m/s")
    omega: float = bounded(0.0, -100.0, 100.0, unit="rad/s", doc="steering rate")


@dataclass(frozen=True)
class DisturbanceParams(DisturbanceConfig):
    """``[device.disturbance]``: the simulation core's Section 4.2 disturbance (amplitude, proportional,
    hold), applied to the actuator output of the channels of errata.md, when enabled."""

    enabled: bool = bounded(False, doc="apply the Section 4.2 disturbance")
    channels: str = bounded("drive", choices=CHANNELS,
                            doc="errata.md: drive only, or both (the literal reading)")


@dataclass(frozen=True)
class FaultParams:
    """``[device.faults]``: link faults, applied to the bytes in each direction."""

    drop_rate: float = bounded(0.0, 0.0, 1.0, doc="probability that a byte is lost")
    corrupt_rate: float = bounded(0.0, 0.0, 1.0, doc="probability that a byte gets one bit flipped")
    direction: str = bounded("both", choices=("both", "rx", "tx"),
                             doc="rx: host->device only, tx: device->host only")
    latency_ms: float = bounded(0.0, 0.0, 5000.0, unit="ms", doc="added one-way latency")
    jitter_ms: float = bounded(0.0, 0.0, 5000.0, unit="ms",
                               doc="uniform extra latency 0..jitter (order kept)")
    outage_at_s: float = bounded(-1.0, -1.0, 1e7, unit="s",
                                 doc="device time of a silent outage (bytes lost both ways); -1 = none")
    outage_s: float = bounded(0.0, 0.0, 1e7, unit="s", doc="length of that outage")
    vanish_at_s: float = bounded(-1.0, -1.0, 1e7, unit="s", doc="device time the port vanishes; -1 = never")
    vanish_s: float = bounded(0.0, 0.0, 1e7, unit="s", doc="how long the port stays away")
    vanish_reboot: bool = bounded(False, doc="the MCU reboots when the port returns (USB power cycle)")
    garbage_bytes_per_s: float = bounded(0.0, 0.0, 1e7, unit="B/s",
                                         doc="random bytes offered into the MCU's receive path ahead of "
                                             "the host's (a flood: sim/device/mcu_rx.py); 0 = none")


@dataclass(frozen=True)
class WireParams:
    """``[device.wire]``: optional wire-time emulation of the USB-serial and Serial1 links."""

    baud: int = bounded(0, 0, 4_000_000, unit="baud", doc="host link bit rate (0 = no wire time, like a pty; "
                        "the board runs 1 000 000): with it, the MCU's "
                        f"{MCU_TX_RING_BYTES}-byte transmit ring can overflow")
    bits_per_byte: int = bounded(10, 8, 12, doc="start + 8 data + stop (+ parity)")
    usb_frame_us: float = bounded(0.0, 0.0, 100_000.0, unit="us",
                                  doc="USB-serial bridge: bytes move only at these frame boundaries, both "
                                      "ways (full speed: 1000; 0 = off)")
    relay_baud: int = bounded(RELAY_BAUD, 0, 4_000_000, unit="baud",
                              doc="Serial1 to the ESP32 (the firmware's rate, hal.h): a frame that does not "
                                  f"fit the {MCU_TX_RING_BYTES}-byte transmit ring is dropped "
                                  "(0 = unlimited)")


# The firmware's loop took 36-37 bytes a millisecond of a garbage flood that saturated its 1 Mbaud
# UART on the simavr rig (90.9 B/ms into the interrupt, 54 B/ms of them lost at the full ring; the
# flood at 100 and 200 kB/s of tests/firmware/test_firmware_pil_reset.py): about 250 cycles a byte
# in the loop plus 74 in the interrupt. Below saturation it keeps up with up to about 49 B/ms;
# Commands cost about twice a garbage byte.
RX_BUDGET_BYTES_PER_MS = 37.0


@dataclass(frozen=True)
class FirmwareParams:
    """``[device.firmware]``: what the emulated firmware reports and its limits."""

    fw_major: int = bounded(FW_VERSION[0], 0, 255, doc="the firmware's version (fw_config.h)")
    fw_minor: int = bounded(FW_VERSION[1], 0, 255)
    fw_patch: int = bounded(FW_VERSION[2], 0, 255)
    build_id: int = bounded(0x51D0_0001, 0, 0xFFFFFFFF, doc="reported in Hello (SIL builds: 0x51D0....)")
    boot_hello: bool = bounded(True, doc="send an unsolicited Hello at boot, as the firmware does")
    reset_on_open: bool = bounded(False, doc="reset the MCU when a host opens the port, as a real Mega "
                                  "does through DTR (seen as the opener's input flush)")
    boot_s: float = bounded(0.1, 0.0, 5.0, unit="s", doc="after such a reset: silent, input ignored, "
                            "motors off for this long (the bootloader), then the boot Hello")
    low_battery_v: float = bounded(LOW_BATTERY_MV / 1000, 0.0, 60.0, unit="V",
                                   doc="Status.LOW_BATTERY below this (the firmware's: fw_config.h)")
    undervoltage_v: float = bounded(UNDERVOLTAGE_MV / 1000, 0.0, 60.0, unit="V",
                                    doc="Faults.UNDERVOLTAGE: outputs off below this (fw_config.h)")
    rx_bytes_per_ms: float = bounded(RX_BUDGET_BYTES_PER_MS, 0.0, 1000.0, unit="B/ms",
                                     doc="the firmware loop's receive budget: bytes beyond it fill the "
                                         "255-byte ring, then overrun (sim/device/mcu_rx.py; measured on "
                                         "the simavr rig under a flood, sim/device/README.md); 0 = no "
                                         "receive-path model")


@dataclass(frozen=True)
class SchedulingParams:
    """``[device.scheduling]``: how the device's loop thread is scheduled (Linux)."""

    realtime_priority: int = bounded(0, 0, 99, doc="SCHED_FIFO priority if > 0 (needs CAP_SYS_NICE; "
                                     "falls back to normal scheduling with a warning)")
    cpu: int = bounded(-1, -1, 1023, doc="pin the device's loop to this CPU (-1 = no pinning)")


ENCODER_WIRING = ("ok", "reversed", "ab_swapped", "dead", "one_channel")


@dataclass(frozen=True)
class HardwareParams:
    """``[device.hardware]``: the robot as built, hidden from the tools that calibrate it (the true motor
    constants and CPRs are the device's own ``[motors]``/``[encoders]``; their ``invert`` keys are the
    runtime's and the device ignores them)."""

    drive_motor: str = bounded("ok", choices=("ok", "reversed"),
                               doc="reversed: positive duty drives backward")
    steer_motor: str = bounded("ok", choices=("ok", "reversed"), doc="reversed: positive duty steers right")
    drive_encoder: str = bounded("ok", choices=ENCODER_WIRING,
                                 doc="reversed / ab_swapped: counts run against the motion (the same in 4x "
                                     "decoding); dead: never counts; one_channel: A only, the count toggles "
                                     "between two neighbouring values")
    steer_encoder: str = bounded("ok", choices=ENCODER_WIRING, doc="as drive_encoder")
    steer_stop_deg: float = bounded(0.0, 0.0, 80.0, unit="deg",
                                    doc="the steering end stops at +-this (0: [robot] delta_max_deg)")
    steer_zero: str = bounded("centre", choices=("centre", "boot"),
                              doc="where the steering count is 0 at first boot: at delta = 0 (as if "
                                  "homed) or at the angle the wheels have at boot (an incremental encoder)")


PHYSICS_ENGINES = ("model", "mujoco")


@dataclass(frozen=True)
class PhysicsParams:
    """``[device.physics]``: the engine that integrates the plant, and what the MuJoCo car is built of
    (``sim/physics/``; the ``physics`` extra). The masses, inertias, geometry and motors are ``[robot]``
    and ``[motors]``; the friction of ``[device.plant]`` is the total the two engines share."""

    engine: str = bounded("model", choices=PHYSICS_ENGINES,
                          doc="model: the CLMR model (RK4 of Eq. 5 + 19, sim/device/actuated_robot.py); "
                              "mujoco: a free chassis on four wheels on contact friction (sim/physics/)")
    timestep_s: float = bounded(0.0005, 1e-5, 0.005, unit="s",
                                doc="MuJoCo step: each plant step ([device.plant] dt_s) in steps of at "
                                    "most this")
    tyre_width_m: float = bounded(0.025, 0.001, 0.5, unit="m",
                                  doc="tyre width (radius: [motors] wheel_radius_m, front and rear)")
    sliding: float = bounded(1.0, 0.0, 5.0, doc="tyre-floor sliding friction coefficient (reference floor)")
    floor_friction: float = bounded(1.0, 0.0, 5.0,
                                    doc="the floor's grip, multiplies sliding (1: the reference floor)")
    torsional_m: float = bounded(1e-4, 0.0, 0.1, unit="m",
                                 doc="tyre spin friction: torque = this x normal force")
    rolling_m: float = bounded(0.0, 0.0, 0.1, unit="m",
                               doc="contact rolling friction: torque = this x normal force, taken off "
                                   "[device.plant] drive_coulomb_n at the gearbox (0: all of it there; "
                                   "MuJoCo's makes a stiff contact jitter, sim/README.md)")
    contact_timeconst_s: float = bounded(0.004, 1e-4, 1.0, unit="s",
                                         doc="contact softness, solref[0] (at least 2 timestep_s)")
    contact_dampratio: float = bounded(1.0, 0.1, 10.0, doc="contact damping ratio, solref[1]")
    solimp_dmin: float = bounded(0.95, 0.0, 1.0, lo_open=True, hi_open=True, doc="solimp[0] (<= solimp_dmax)")
    solimp_dmax: float = bounded(0.99, 0.0, 1.0, lo_open=True, hi_open=True, doc="solimp[1]")
    solimp_width_m: float = bounded(0.001, 0.0, 0.1, lo_open=True, unit="m", doc="solimp[2]")
    com_height_m: float = bounded(0.05, 0.0, 1.0, lo_open=True, unit="m", doc="chassis centre of mass height")
    wheel_spin_inertia: float = bounded(0.0, 0.0, 1.0, unit="kg m^2",
                                        doc="each wheel about its axle (0: a disc, m_w r^2 / 2)")
    drive_rotor_inertia: float = bounded(0.0, 0.0, 0.01, unit="kg m^2", doc="drive motor rotor, reflected "
                                         "x gear_ratio^2 onto the differential (0: none, as jetson/motor.py)")
    steer_rotor_inertia: float = bounded(0.0, 0.0, 0.01, unit="kg m^2",
                                         doc="steering motor rotor, reflected x gear_ratio^2 onto the column")


@dataclass(frozen=True)
class ImuParams:
    """``[device.imu]``: the IMU the firmware reads (sim/device/imu_model.py), an MPU-6050 by default.

    Defaults from its datasheet (PS-MPU-6000A rev. 3.4) where it gives a typical value: noise densities,
    the 42 Hz low-pass the firmware sets. Its tolerances are bounds, not typical values (initial gyro
    bias +-20 deg/s, accelerometer +-50 mg, scale factors +-3 %): the defaults are a good part's."""

    fitted: bool = bounded(True, doc="an IMU answers on the I2C bus (Capabilities.IMU)")
    position_x_m: float = bounded(0.0, -2.0, 2.0, unit="m",
                                  doc="its site, forward of the rear axle's centre")
    position_y_m: float = bounded(0.0, -2.0, 2.0, unit="m", doc="its site, left of the centre line")
    mounting_yaw_deg: float = bounded(0.0, -180.0, 180.0, unit="deg",
                                      doc="the part's x axis from the robot's forward one, counter-clockwise")
    gyro_bias_dps: float = bounded(0.5, -20.0, 20.0, unit="deg/s", doc="gyro z bias at boot (datasheet: "
                                   "+-20 deg/s initial tolerance)")
    gyro_bias_walk_dps_rt_s: float = bounded(0.002, 0.0, 1.0, unit="deg/s/sqrt(s)",
                                             doc="gyro bias random walk (0: a constant bias)")
    gyro_noise_dps_rt_hz: float = bounded(0.005, 0.0, 1.0, unit="deg/s/sqrt(Hz)",
                                          doc="gyro rate noise density (datasheet: 0.005)")
    gyro_scale_error: float = bounded(0.0, -0.2, 0.2, doc="gyro sensitivity error, a fraction (datasheet: "
                                      "+-0.03)")
    accel_bias_x_mg: float = bounded(20.0, -500.0, 500.0, unit="mg", doc="accelerometer x bias (datasheet: "
                                     "+-50 mg)")
    accel_bias_y_mg: float = bounded(-15.0, -500.0, 500.0, unit="mg", doc="accelerometer y bias")
    accel_noise_ug_rt_hz: float = bounded(400.0, 0.0, 10000.0, unit="ug/sqrt(Hz)",
                                          doc="accelerometer noise density (datasheet: 400)")
    accel_scale_error: float = bounded(0.0, -0.2, 0.2, doc="accelerometer sensitivity error (datasheet: "
                                       "+-0.03)")
    dlpf_hz: float = bounded(42.0, 5.0, 260.0, unit="Hz", doc="the part's low-pass (the firmware's DLPF_CFG "
                             "3: 42 Hz); the noise is taken over its bandwidth")


@dataclass(frozen=True)
class DeviceSection:
    """``[device]``: everything only the SIL device reads."""

    battery: BatteryParams = field(default_factory=BatteryParams)
    plant: PlantParams = field(default_factory=PlantParams)
    initial: InitialState = field(default_factory=InitialState)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    faults: FaultParams = field(default_factory=FaultParams)
    wire: WireParams = field(default_factory=WireParams)
    firmware: FirmwareParams = field(default_factory=FirmwareParams)
    scheduling: SchedulingParams = field(default_factory=SchedulingParams)
    hardware: HardwareParams = field(default_factory=HardwareParams)
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    imu: ImuParams = field(default_factory=ImuParams)


@dataclass(frozen=True)
class DeviceConfig:
    """All the SIL device needs: the shared robot sections and its own."""

    robot: RobotParams = field(default_factory=RobotParams)
    motors: MotorsConfig = field(default_factory=MotorsConfig)
    encoders: EncodersConfig = field(default_factory=EncodersConfig)
    device: DeviceSection = field(default_factory=DeviceSection)

    def with_device(self, **sections: Any) -> DeviceConfig:
        """A copy with some ``[device]`` sub-sections replaced, e.g. ``faults=FaultParams(...)``."""
        return replace(self, device=replace(self.device, **sections))


def device_config(doc: Mapping[str, Any] | None = None) -> DeviceConfig:
    """DeviceConfig from a parsed robot.toml (or a dict of the same shape); other sections are ignored."""
    doc = dict(doc or {})
    robot = RobotParams.from_mapping(doc.get("robot"), "robot")
    motors = load_motors(doc.get("motors"))
    encoders = load_encoders(doc.get("encoders"))
    device = from_mapping(DeviceSection, doc.get("device"), "device")
    cfg = DeviceConfig(robot=robot, motors=motors, encoders=encoders, device=device)
    check(cfg)
    return cfg


def load_device_config(path: str | Path | None = None) -> DeviceConfig:
    """DeviceConfig from a robot.toml file (None: all defaults)."""
    return device_config(load_toml(path) if path is not None else None)


def check(cfg: DeviceConfig) -> None:
    """Cross-field checks that single ranges cannot express."""
    b = cfg.device.battery
    if b.empty_v >= b.full_v:
        raise ConfigError(f"device.battery.empty_v = {b.empty_v} must be below full_v = {b.full_v}")
    stop = steer_stop_rad(cfg)
    if abs(cfg.device.initial.delta) > stop + 1e-12:
        raise ConfigError(f"device.initial.delta = {cfg.device.initial.delta} is beyond the steering limit "
                          f"(allowed: |value| <= {stop:.4f} rad, robot.delta_max_deg or "
                          "device.hardware.steer_stop_deg)")
    if not math.isfinite(cfg.device.plant.dt_s):
        raise ConfigError("device.plant.dt_s must be finite")


def steer_stop_rad(cfg: DeviceConfig) -> float:
    """The plant's steering end stops (rad): ``[device.hardware] steer_stop_deg``, else ``[robot]``'s."""
    deg = cfg.device.hardware.steer_stop_deg
    return math.radians(deg) if deg > 0.0 else cfg.robot.delta_max


def fault_params(base: FaultParams, changes: Mapping[str, Any]) -> FaultParams:
    """``base`` with some fields changed, validated like a TOML table (ConfigError on a bad value)."""
    merged = {**{k: getattr(base, k) for k in base.__dataclass_fields__}, **dict(changes)}
    return from_mapping(FaultParams, merged, "device.faults")


def parse_assignments(text: str) -> dict[str, Any]:
    """``"drop_rate=0.01,corrupt_rate=0.001,direction=rx"`` -> a dict (numbers, true/false, strings).

    The syntax of ``--faults`` (``clmr device``, ``clmr sil``); validate with :func:`fault_params`.
    """
    out: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"expected key=value, got {item!r}")
        raw = raw.strip()
        value: Any
        if raw.lower() in ("true", "false"):
            value = raw.lower() == "true"
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        out[key.strip()] = value
    return out


def paper_initial_state(robot: RobotParams | None = None, trajectory: str = "circle") -> InitialState:
    """Section 4's initial state (errata.md): x = y = theta = 0, delta(0) = delta_r(0) of the
    trajectory, v(0) and omega(0) of the simulation core's scenario (1 m/s, 1 rad/s)."""
    from jetson.reference import make_trajectory
    from sim.scenario import ScenarioConfig

    robot = robot or RobotParams()
    sc = ScenarioConfig()
    ref = make_trajectory(trajectory, L=robot.L).sample(0.0)
    return InitialState(x=0.0, y=0.0, theta=0.0, delta=float(ref.delta), v=sc.v0, omega=sc.omega0)
