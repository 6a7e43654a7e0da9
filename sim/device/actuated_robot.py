"""The SIL plant: the CLMR model of the simulation core driven by the actuator models of jetson.motor.

State ``(x, y, θ, δ, v, ω)`` plus the drive wheel's travel ``s`` (what the drive encoder counts).
Each step is the simulation core's RK4 step (:func:`sim.rigid_body.rk4_step` of Eq. 5 kinematics and
Eq. 19 dynamics); the inputs ``T = (F_drive, τ_steer)`` come from the H-bridge + DC
motor forward model evaluated at every RK4 stage (the back-EMF depends on the stage's speed), minus
friction (the ``f(t)`` of Eq. 18: Coulomb smoothed by tanh, plus viscous; ``[device.plant]``), plus
the Section 4.2 disturbance when enabled. The battery voltage is held over a step (its sag uses the
previous step's current: a one-step lag, far faster than the pack's dynamics).

Wiring (``[device.hardware]``, the robot as built): a reversed motor turns the other way for the
same duty; an encoder reversed or with A/B swapped counts against the motion, a dead one never
counts, one with a single channel toggles between two neighbouring counts (4x decoding of A alone);
the end stops may sit elsewhere than ``[robot]``'s limit, and the steering count may be zero at the
angle of the first boot instead of the centre.

Departures: the steering end stops at ``±delta_max`` are inelastic (:func:`sim.rigid_body.steering_stop`:
δ clamped, ω zeroed when pushing outward), a mechanical limit the paper does not model.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from jetson.dynamics import ModelConstants
from jetson.motor import (
    drive_actuator,
    drive_encoder,
    effective_duty,
    steer_actuator,
    steer_encoder,
    steer_sensor_adc,
    wrap_int32,
)
from sim.disturbance import Disturbance
from sim.rigid_body import rk4_step, steering_stop

from .device_config import DeviceConfig, steer_stop_rad
from .firmware_model import Outputs, Sensors
from .fw_headers import BATTERY_FILTER_SAMPLES
from .imu_model import SAMPLE_PERIOD_S, ImuModel, ImuTruth


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the plant (SI units; ``t`` in seconds since boot)."""

    t: float
    x: float
    y: float
    theta: float
    delta: float
    v: float
    omega: float
    travel: float
    battery_v: float
    drive_current: float
    steer_current: float
    drive_force: float
    steer_torque: float
    at_stop: bool


DISTURBANCE_SPAN_S = 3600.0  # the random sequence is drawn for an hour and repeats after that
ONE_CHANNEL = (0, 1, 1, 0)  # channel A over the Gray cycle (A, B) = 00, 10, 11, 01: what A alone counts


def wired_count(count: int, wiring: str) -> int:
    """What the MCU counts from an encoder at true ``count`` wired as ``wiring`` ([device.hardware])."""
    if wiring in ("reversed", "ab_swapped"):  # the same in 4x decoding: every step the other way
        return -count
    if wiring == "dead":
        return 0
    if wiring == "one_channel":  # B stuck: A's edges count +1 then -1
        return ONE_CHANNEL[count % 4]
    return count


class Plant:
    """Real-time-agnostic plant: :meth:`advance` integrates up to a given time with the given outputs."""

    def __init__(self, cfg: DeviceConfig, seed: int | None = None) -> None:
        self.cfg = cfg
        self.k = ModelConstants.of(cfg.robot)
        self.drive = drive_actuator(cfg.motors)
        self.steer = steer_actuator(cfg.motors)
        self.drive_enc = drive_encoder(cfg.motors, cfg.encoders)
        self.steer_enc = steer_encoder(cfg.motors, cfg.encoders)
        self.dt = cfg.device.plant.dt_s
        self.delta_max = steer_stop_rad(cfg)
        hw = cfg.device.hardware
        self._motor_signs = (-1.0 if hw.drive_motor == "reversed" else 1.0,
                             -1.0 if hw.steer_motor == "reversed" else 1.0)
        self._rng = random.Random(cfg.device.plant.seed if seed is None else seed)
        self.soc = cfg.device.battery.soc
        self.battery_v = self.open_circuit_v()
        d = cfg.device.disturbance
        self._dist = (Disturbance(d, d.channels, [cfg.device.plant.seed], DISTURBANCE_SPAN_S)
                      if d.enabled else None)
        self._dist_gain = self._dist.gains() if self._dist is not None else (1.0, 1.0)
        i = cfg.device.initial
        self.t = 0.0
        self.x, self.y, self.theta, self.delta, self.v, self.omega = i.x, i.y, i.theta, i.delta, i.v, i.omega
        self.travel = 0.0
        self.drive_current = self.steer_current = 0.0
        self.drive_force = self.steer_torque = 0.0
        self.at_stop = False
        self.encoder_offsets = (0, self.steer_enc.counts(self.delta) if hw.steer_zero == "boot" else 0)
        self.imu = ImuModel(cfg.device.imu, cfg.device.plant.seed if seed is None else seed)
        self._imu_next_t = SAMPLE_PERIOD_S  # the firmware's grid (imu.h), from boot

    def reboot(self) -> None:
        """The MCU restarts: both counters restart at zero where the robot stands (the steering encoder
        is incremental: after a reboot its zero is the angle at reboot, not the centre)."""
        self.encoder_offsets = (self.drive_enc.counts(self.travel), self.steer_enc.counts(self.delta))
        self.imu.take()  # the firmware's sums restart with it

    # -- battery ---------------------------------------------------------------------------------

    def open_circuit_v(self) -> float:
        b = self.cfg.device.battery
        return b.empty_v + (b.full_v - b.empty_v) * self.soc

    def _battery_step(self, dt: float, out: Outputs) -> None:
        b = self.cfg.device.battery
        current = b.quiescent_a
        if not out.coast:
            current += effective_duty(out.drive_duty, self.drive.motor) * self.drive_current
            current += effective_duty(out.steer_duty, self.steer.motor) * self.steer_current
        self.soc = min(1.0, max(0.0, self.soc - current * dt / (3600.0 * b.capacity_ah)))
        self.battery_v = max(0.0, self.open_circuit_v() - b.internal_ohm * current)

    # -- integration -----------------------------------------------------------------------------

    def _disturbance(self, t: float) -> tuple[float, float]:
        """The random part ``(m_1 r_1, m_2 r_2)`` of the simulation core's disturbance at ``t``."""
        if self._dist is None:
            return (0.0, 0.0)
        return self._dist.random_part(t % DISTURBANCE_SPAN_S, scalar=True)

    def _inputs(self, v: float, omega: float, lin: tuple, dist: tuple[float, float]) -> tuple[float, float]:
        """``(T1, T2)`` at a stage: motor forces (``Actuator.linear``, held duty and battery), the
        Section 4.2 disturbance ``T + m (r + p T) = (1 + m p) T + m r`` (sim.disturbance), minus
        friction, the ``f(t)`` of Eq. 18 unknown to the controller (smoothed Coulomb + viscous)."""
        ad, bd, ld, as_, bs, ls = lin
        f = ad - bd * v
        f = ld if f > ld else (-ld if f < -ld else f)
        tau = as_ - bs * omega
        tau = ls if tau > ls else (-ls if tau < -ls else tau)
        p = self.cfg.device.plant
        eps = p.friction_eps
        f_fric = p.drive_coulomb_n * math.tanh(v / eps) + p.drive_viscous * v
        t_fric = p.steer_coulomb_nm * math.tanh(omega / eps) + p.steer_viscous * omega
        return (self._dist_gain[0] * f + dist[0] - f_fric, self._dist_gain[1] * tau + dist[1] - t_fric)

    def _held(self, out: Outputs) -> tuple[Outputs, tuple, tuple[float, float]]:
        """A step's inputs held over it: the bridges' outputs as the motors see them (a motor wired
        reversed turns the other way), ``Actuator.linear``'s force lines at this battery voltage, and
        the disturbance now (both plants' ``step``)."""
        sd, ss = self._motor_signs
        if sd < 0.0 or ss < 0.0:  # a motor wired reversed: the bridge's duty turns it the other way
            out = Outputs(sd * out.drive_duty, ss * out.steer_duty, out.coast, out.brake)
        lin = (*self.drive.linear(out.drive_duty, self.battery_v, out.coast),
               *self.steer.linear(out.steer_duty, self.battery_v, out.coast))
        return out, lin, self._disturbance(self.t)

    def step(self, dt: float, out: Outputs) -> None:
        """One RK4 step (``sim.rigid_body.rk4_step``, Eq. 5 and 19) of ``dt``, the bridges held at ``out``."""
        out, lin, dist = self._held(out)
        stage_v = [0.0, 0.0, 0.0, 0.0]

        def inputs(stage: int, s: list) -> tuple[float, float]:
            stage_v[stage] = s[4]
            return self._inputs(s[4], s[5], lin, dist)

        st = rk4_step(self.k, [self.x, self.y, self.theta, self.delta, self.v, self.omega], dt, inputs)
        self.x, self.y, self.theta, self.delta, self.v, self.omega = st
        # the encoder's travel: the same RK4 weights on s' = v
        self.travel += dt / 6.0 * (stage_v[0] + 2.0 * stage_v[1] + 2.0 * stage_v[2] + stage_v[3])
        self.at_stop = False
        if self.cfg.device.plant.steer_stop and abs(self.delta) >= self.delta_max:
            # the simulation core's inelastic end stop (a departure: the paper models no limit dynamics)
            self.delta, self.omega = steering_stop(self.delta, self.omega, self.delta_max)
            self.at_stop = True
        self.drive_current = self.drive.current(out.drive_duty, self.v, self.battery_v, coast=out.coast)
        self.steer_current = self.steer.current(out.steer_duty, self.omega, self.battery_v, coast=out.coast)
        self.drive_force = self.drive.force_per_amp * self.drive_current  # the actuators' T (no friction)
        self.steer_torque = self.steer.force_per_amp * self.steer_current
        self._battery_step(dt, out)
        self.t += dt

    def advance(self, t: float, out: Outputs) -> None:
        """Integrate to time ``t`` in steps of at most ``dt`` (the last one lands exactly on ``t``)."""
        sample = self.cfg.device.imu.fitted
        while t - self.t > 1e-9:
            h = min(self.dt, t - self.t)
            before = (self.v, self.yaw_rate()) if sample else (0.0, 0.0)
            self.step(h, out)
            while sample and self._imu_next_t <= self.t + 1e-12:  # the firmware's samples in this step
                self.imu.sample(self.imu_truth(h, *before))
                self._imu_next_t += SAMPLE_PERIOD_S
        if not all(math.isfinite(v) for v in (self.x, self.y, self.theta, self.delta, self.v, self.omega)):
            raise FloatingPointError(f"the plant diverged at t = {self.t:.6f} s")

    # -- sensing ---------------------------------------------------------------------------------

    def yaw_rate(self) -> float:
        """The body's yaw rate (rad/s): the kinematic one of the rigid-body model (Eq. 5)."""
        return self.v * math.tan(self.delta) * self.k.inv_L

    def imu_truth(self, h: float, v0: float, r0: float) -> ImuTruth:
        """The truth at the IMU's site at the end of a step of ``h`` that started at speed ``v0`` and yaw
        rate ``r0``: the rear axle's centre moves along the body's x (no lateral slip in the model), so
        the specific force is ``(dv/dt, v r)`` there, plus the lever arm ``r' x p - r^2 p`` to the site."""
        p = self.cfg.device.imu
        r = self.yaw_rate()
        dv, dr = (self.v - v0) / h, (r - r0) / h
        px, py = p.position_x_m, p.position_y_m
        return ImuTruth(yaw_rate=r, accel_x=dv - r * r * px - dr * py,
                        accel_y=self.v * r + dr * px - r * r * py)

    def sensors(self) -> Sensors:
        """What the MCU reads now: encoder counts (quantised), battery sense, steering pot."""
        p = self.cfg.device
        drive = self.drive_enc.counts(self.travel) - self.encoder_offsets[0]
        steer = self.steer_enc.counts(self.delta) - self.encoder_offsets[1]
        mv = self._battery_sense_mv(self.battery_v * 1000.0)
        pot = steer_sensor_adc(self.delta + self._rng.gauss(0.0, p.plant.steer_sensor_noise)
                               / max(abs(self.cfg.encoders.steer_sensor.counts_per_rad), 1e-9),
                               self.cfg.encoders.steer_sensor)
        hw = p.hardware
        drive, steer = wired_count(drive, hw.drive_encoder), wired_count(steer, hw.steer_encoder)
        imu = self.imu.take() if self.cfg.device.imu.fitted else None
        return Sensors(drive_count=wrap_int32(drive), steer_count=wrap_int32(steer),
                       battery_mv=int(round(mv)), steer_sensor=pot, steer_at_stop=self.at_stop, imu=imu)

    def _battery_sense_mv(self, true_mv: float) -> float:
        """The firmware's reading: ADC samples (noise, LSB steps) through its first-order filter of
        weight 1/BATTERY_FILTER_SAMPLES (fw_config.h), sampled every ~0.2 ms and settled by the time
        of a feedback: the mean of the last BATTERY_FILTER_SAMPLES samples stands for it."""
        b = self.cfg.device.battery
        total = 0.0
        for _ in range(BATTERY_FILTER_SAMPLES):
            mv = true_mv + self._rng.gauss(0.0, b.sense_noise_mv)
            total += round(mv / b.sense_lsb_mv) * b.sense_lsb_mv if b.sense_lsb_mv > 0.0 else mv
        return total / BATTERY_FILTER_SAMPLES

    def snapshot(self) -> PlantState:
        return PlantState(self.t, self.x, self.y, self.theta, self.delta, self.v, self.omega, self.travel,
                          self.battery_v, self.drive_current, self.steer_current, self.drive_force,
                          self.steer_torque, self.at_stop)
