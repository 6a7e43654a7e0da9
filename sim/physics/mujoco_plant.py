"""The SIL plant on MuJoCo: the car of :mod:`sim.physics.mjcf` driven by the project's motor models.

It is the device's :class:`sim.device.actuated_robot.Plant` with another body: the battery and its
sense, the encoders' counting and wiring (``[device.hardware]``), the potentiometer, ``reboot()``,
``snapshot()`` and the ``advance()`` loop are the model plant's own (inherited, not copied); only
:meth:`MujocoPlant.step` differs. Each step ``dt`` (at most ``[device.plant] dt_s``) is split into
MuJoCo steps of at most ``[device.physics] timestep_s``; before each one:

* the H-bridge + DC motor models of :mod:`jetson.motor` (``drive_actuator``, ``steer_actuator``: the
  duty held over the step, the battery voltage, the back-EMF from the joint speeds: the carrier's,
  i.e. the rear wheels' mean, times the wheel radius for the drive, the column's for the steering),
  the Section 4.2 disturbance and the friction ``f(t)`` of ``[device.plant]`` give the model plant's
  ``(T1, T2)`` (the same function, :meth:`Plant._inputs`);
* the share of the drive's Coulomb friction that MuJoCo's rolling friction already applies at the
  contacts (``rolling_m m g / r``) is given back, so that the total resistance is the model plant's;
* ``T1 r`` goes to the differential (half to each rear wheel) and ``T2`` to the steering column;
* the knuckles' equality constraints get the Ackermann polynomial about the column's angle.

What the sensors read comes from the MuJoCo state: the drive encoder counts the carrier's angle
(``travel = r x`` the rear wheels' mean angle: a motor-shaft encoder before an open differential),
the steering encoder and the potentiometer the column's angle. The snapshot's pose is the rear
axle centre's (the chassis frame's origin), ``theta`` its heading (unwrapped), ``delta`` the
column's angle (the mean steering angle of the bicycle model), ``v`` the rear axle centre's speed
along the heading, ``omega`` the column's rate.

MuJoCo is imported when a plant is made (the ``physics`` extra), never at import.
"""

from __future__ import annotations

import math

from sim.device.actuated_robot import Plant
from sim.device.device_config import DeviceConfig
from sim.device.firmware_model import Outputs
from sim.device.imu_model import ImuTruth

from .mjcf import (
    COLUMN,
    DIFFERENTIAL,
    FRONT,
    IMU_ACCEL,
    IMU_GYRO,
    KNUCKLES,
    REAR,
    CarBuild,
    ackermann,
    ackermann_poly,
    ackermann_rate,
    car_build,
    car_mjcf,
)


def import_mujoco():
    """The ``mujoco`` module, or an ImportError that says how to get it."""
    try:
        import mujoco
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("the MuJoCo plant needs the mujoco package: pip install -e '.[physics]'") from e
    return mujoco


class MujocoPlant(Plant):
    """The SIL plant integrated by MuJoCo (same interface and sensors as :class:`Plant`)."""

    def __init__(self, cfg: DeviceConfig, seed: int | None = None) -> None:
        super().__init__(cfg, seed)
        mj = self._mj = import_mujoco()
        self.build: CarBuild = car_build(cfg)
        self.mjcf = car_mjcf(cfg, self.build)
        self.model = mj.MjModel.from_xml_string(self.mjcf)
        self.data = mj.MjData(self.model)
        m = self.model

        def jid(name: str) -> int:
            return mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)

        self._qadr = {n: int(m.jnt_qposadr[jid(n)]) for n in (*REAR, *FRONT, *KNUCKLES, COLUMN, "chassis")}
        self._vadr = {n: int(m.jnt_dofadr[jid(n)]) for n in self._qadr}
        self._eq = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_EQUALITY, f"ackermann_{s}") for s in ("left", "right")]
        self._act = (mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, "drive"),
                     mj.mj_name2id(m, mj.mjtObj.mjOBJ_ACTUATOR, "steer"))
        assert mj.mj_name2id(m, mj.mjtObj.mjOBJ_TENDON, DIFFERENTIAL) >= 0
        self._imu_adr = tuple(int(m.sensor_adr[mj.mj_name2id(m, mj.mjtObj.mjOBJ_SENSOR, n)])
                              for n in (IMU_GYRO, IMU_ACCEL))
        p = cfg.device.plant
        # the gearbox's share of the drive's Coulomb friction: the contacts' rolling friction is the rest
        self._rolling_back = min(self.build.rolling_resistance_n, p.drive_coulomb_n)
        self._h_max = cfg.device.physics.timestep_s
        self._theta_wrapped = 0.0
        self._place(self.x, self.y, self.theta, self.delta, self.v, self.omega)

    # -- state -------------------------------------------------------------------------------------

    def _place(self, x: float, y: float, theta: float, delta: float, v: float, omega: float) -> None:
        """The car at a pose and speed, rolling without slip (the wheels' spins and the knuckles' angles
        and rates consistent with ``delta``, ``v``, ``omega``)."""
        mj, m, d, k = self._mj, self.model, self.data, self.build
        mj.mj_resetData(m, d)
        qa, va = self._qadr, self._vadr
        c = qa["chassis"]
        d.qpos[c:c + 3] = (x, y, k.radius)
        d.qpos[c + 3:c + 7] = (math.cos(0.5 * theta), 0.0, 0.0, math.sin(0.5 * theta))
        yaw_rate = v * math.tan(delta) / k.L
        cv = va["chassis"]
        d.qvel[cv:cv + 6] = (v * math.cos(theta), v * math.sin(theta), 0.0, 0.0, 0.0, yaw_rate)
        d.qpos[qa[COLUMN]], d.qvel[va[COLUMN]] = delta, omega
        angles, rates = ackermann(delta, k.L, k.l), ackermann_rate(delta, k.L, k.l)
        for side, (kn, front, rear) in enumerate(zip(KNUCKLES, FRONT, REAR, strict=True)):
            y_side = k.l if side == 0 else -k.l
            d.qpos[qa[kn]], d.qvel[va[kn]] = angles[side], rates[side] * omega
            d.qvel[va[rear]] = (v - yaw_rate * y_side) / k.radius
            along = v - yaw_rate * y_side  # the front wheel's centre: (along, yaw_rate L) in the body frame
            speed = math.copysign(math.hypot(along, yaw_rate * k.L), v) if v != 0.0 else 0.0
            d.qvel[va[front]] = speed / k.radius
        self._set_ackermann(delta)
        mj.mj_forward(m, d)
        self._theta_wrapped = theta
        self._read()

    def _set_ackermann(self, delta: float) -> None:
        for eq, (a0, a1, a2) in zip(self._eq, ackermann_poly(delta, self.build.L, self.build.l), strict=True):
            self.model.eq_data[eq, 0:3] = (a0, a1, a2)

    def _read(self) -> None:
        """The plant's state (the model plant's attributes) from MuJoCo's."""
        d, qa, va, k = self.data, self._qadr, self._vadr, self.build
        c, cv = qa["chassis"], va["chassis"]
        qw, qx, qy, qz = d.qpos[c + 3:c + 7]
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        turn = (yaw - self._theta_wrapped + math.pi) % (2.0 * math.pi) - math.pi
        self.theta += turn  # unwrapped, as the model's
        self._theta_wrapped = yaw
        self.x, self.y = float(d.qpos[c]), float(d.qpos[c + 1])
        self.v = float(d.qvel[cv] * math.cos(self.theta) + d.qvel[cv + 1] * math.sin(self.theta))
        self.delta, self.omega = float(d.qpos[qa[COLUMN]]), float(d.qvel[va[COLUMN]])
        self.travel = k.radius * 0.5 * float(d.qpos[qa[REAR[0]]] + d.qpos[qa[REAR[1]]])
        self.at_stop = k.steer_stop and abs(self.delta) >= k.delta_max

    def imu_truth(self, h: float, v0: float, r0: float) -> ImuTruth:
        """MuJoCo's own gyro and accelerometer at the IMU's site (the chassis's axes: a rolled or pitched
        chassis tilts gravity into x and y, as on the real part), of the last step's forward pass."""
        g, a = self._imu_adr
        s = self.data.sensordata
        return ImuTruth(yaw_rate=float(s[g + 2]), accel_x=float(s[a]), accel_y=float(s[a + 1]))

    def drive_rate(self) -> float:
        """The carrier's speed as a travel rate (m/s): what the drive motor's back-EMF sees."""
        d, va = self.data, self._vadr
        return self.build.radius * 0.5 * float(d.qvel[va[REAR[0]]] + d.qvel[va[REAR[1]]])

    # -- integration -------------------------------------------------------------------------------

    def step(self, dt: float, out: Outputs) -> None:
        """``dt`` of MuJoCo in equal steps of at most ``timestep_s``, the bridges held at ``out``."""
        out, lin, dist = self._held(out)
        mj, m, d = self._mj, self.model, self.data
        n = max(1, math.ceil(dt / self._h_max - 1e-9))
        m.opt.timestep = dt / n
        eps = self.cfg.device.plant.friction_eps
        ctrl, (ad, as_) = d.ctrl, self._act
        rl, rr, col = self._vadr[REAR[0]], self._vadr[REAR[1]], self._vadr[COLUMN]
        r = self.build.radius
        qvel = d.qvel
        # the knuckles' polynomial about the column's angle now: over one plant step the column turns
        # by at most its top rate x dt (21 rad/s x 1 ms), where the expansion's error is below 1e-6 rad
        self._set_ackermann(self.delta)
        t_start = d.time
        for _ in range(n):
            rate = r * 0.5 * (qvel[rl] + qvel[rr])
            omega = qvel[col]
            t1, t2 = self._inputs(rate, omega, lin, dist)
            t1 += self._rolling_back * math.tanh(rate / eps)  # MuJoCo's rolling friction applies it
            ctrl[ad], ctrl[as_] = t1 * r, t2
            mj.mj_step(m, d)
        if d.time < t_start + dt - 0.5 * m.opt.timestep:  # MuJoCo's automatic reset set its time to 0
            raise FloatingPointError(f"the MuJoCo plant diverged at t = {self.t:.6f} s (MuJoCo reset its "
                                     "state; its warning is in MUJOCO_LOG.TXT)")
        self._read()
        rate = self.drive_rate()
        self.drive_current = self.drive.current(out.drive_duty, rate, self.battery_v, coast=out.coast)
        self.steer_current = self.steer.current(out.steer_duty, self.omega, self.battery_v, coast=out.coast)
        self.drive_force = self.drive.force_per_amp * self.drive_current
        self.steer_torque = self.steer.force_per_amp * self.steer_current
        self._battery_step(dt, out)
        self.t += dt
