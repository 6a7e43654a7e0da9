"""The MuJoCo car's MJCF, generated from ``[robot]``, ``[motors]`` and ``[device.physics]``.

What it is built of (body frame: x forward, y left, z up; the chassis frame's origin is the rear
axle's centre at axle height, the point whose pose the CLMR model tracks):

* a free chassis of the model's total mass ``m`` (less the wheels) with the total centre of mass
  at ``b`` ahead of the rear axle and ``com_height_m`` up, and a yaw inertia such that the whole
  car's yaw inertia about the rear axle's centre is the model's ``I_b`` (Eq. 9, errata.md reading:
  the chassis takes what the wheels' masses and yaw inertias leave);
* four wheels of mass ``m_w``, radius ``[motors] wheel_radius_m`` and width ``tyre_width_m``
  (ellipsoids: one contact each, under the axle), each on a hinge about its axle, with a yaw inertia
  of ``I_wzz`` at the rear and a quarter of the model's steering inertia ``I_w = 2 I_wzz`` at the
  front (the column has the other half), and a spin inertia of ``wheel_spin_inertia`` (the model
  has none: Eq. 9 counts the wheels' mass, not their spin);
* the rear axle through an open differential: the fixed tendon ``differential`` is the carrier's
  angle, the mean of the two rear wheels' angles, and the drive motor's torque acts on it (half to
  each wheel, whatever their speeds); the drive rotor's inertia ``x gear_ratio^2``, half on each rear
  wheel's joint (as armature: see :func:`car_mjcf`);
* the steering: a column hinge ``column`` (the bicycle model's ``delta``, with the end stops of
  ``[device.hardware]``/``[robot]`` as its joint range) driven by the steering motor, and two
  knuckle hinges held to the Ackermann angles of the column by joint equality constraints (the
  plant updates their polynomial to the exact geometry about the column's angle at every plant step,
  :func:`ackermann_poly`); the steering rotor's inertia ``x gear_ratio^2`` is the column's armature;
* tyre-floor contacts as explicit pairs (sliding ``sliding x floor_friction``, torsional
  ``torsional_m``, rolling ``rolling_m``: 3, 4 or 6 friction dimensions as those are zero or not),
  an elliptic friction cone, and the softness ``solref``/``solimp`` of ``[device.physics]``. The
  chassis never touches the floor (no pair for it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jetson.config import ConfigError
from jetson.motor import drive_actuator, steer_actuator
from sim.device.device_config import DeviceConfig, steer_stop_rad

GRAVITY = 9.81
TINY_MASS = 1e-4  # kg: the column and knuckle bodies (a body with a joint needs some mass)
TINY_INERTIA = 1e-7  # kg m^2
CHASSIS_ROLL_PITCH = 0.6  # the chassis's roll and pitch inertias as a fraction of its yaw inertia
COLUMN_SHARE = 0.5  # of the model's steering inertia I_w on the column, the rest on the front wheels

REAR = ("rear_left", "rear_right")
FRONT = ("front_left", "front_right")
KNUCKLES = ("knuckle_left", "knuckle_right")
COLUMN = "column"
DIFFERENTIAL = "differential"
IMU_SITE, IMU_GYRO, IMU_ACCEL = "imu", "imu_gyro", "imu_accel"  # [device.imu]'s site, MuJoCo's own sensors


@dataclass(frozen=True)
class CarBuild:
    """The numbers the MJCF is made of (SI units), derived once from the configuration."""

    radius: float
    width: float
    L: float
    l: float
    com_x: float  # the chassis's own centre of mass, ahead of the rear axle
    com_z: float  # above the axle
    chassis_mass: float
    chassis_izz: float
    wheel_mass: float
    rear_yaw: float  # each rear wheel's yaw (and roll) inertia
    front_yaw: float  # each front wheel's, about its knuckle
    column_yaw: float  # the column's (with the steering linkage)
    spin: float  # each wheel about its axle
    drive_armature: float  # the drive rotor's as seen by the carrier (kg m^2)
    steer_armature: float  # on the column
    delta_max: float
    steer_stop: bool
    mass: float  # the whole car
    rolling_resistance_n: float  # what the contacts' rolling friction resists with on a flat floor

    @property
    def drive_mass(self) -> float:
        """The drive's inertia as a mass along the body axis: the car, the wheels' spin, the rotor."""
        return self.mass + (4.0 * self.spin + self.drive_armature) / self.radius ** 2


def car_build(cfg: DeviceConfig) -> CarBuild:
    """The car of ``cfg``; ConfigError when the [robot] and [device.physics] numbers cannot make one."""
    rb, ph = cfg.robot, cfg.device.physics
    r = cfg.motors.wheel_radius_m
    L, l, b = rb.L, rb.l, rb.b
    m_w = rb.m_w
    # the model's steering inertia I_w: half on the column (the linkage), a quarter on each front wheel
    # (a column of next to no inertia would make the soft Ackermann constraints soft in N m/rad too)
    column_yaw = COLUMN_SHARE * rb.inertia_w
    front_yaw = 0.5 * (1.0 - COLUMN_SHARE) * rb.inertia_w
    rear_yaw = rb.I_wzz
    if m_w == 0.0:  # a wheel with a joint needs a mass
        m_w = TINY_MASS
    spin = ph.wheel_spin_inertia or max(0.5 * m_w * r * r, TINY_INERTIA)
    small = 3.0 * TINY_MASS  # the column and the two knuckles
    chassis_mass = rb.mass - 4.0 * m_w - small
    if chassis_mass <= 0.0:
        raise ConfigError(f"robot: the total mass {rb.mass} kg leaves the MuJoCo chassis none after four "
                          f"wheels of {m_w} kg")
    # the total centre of mass at b: the chassis's own at com_x (the wheels sit at 0 and L)
    com_x = (rb.mass * b - 2.0 * m_w * L - 2.0 * TINY_MASS * L - TINY_MASS * L) / chassis_mass
    com_z = ph.com_height_m - r
    wheels_about_axle = 2.0 * m_w * (L * L + 2.0 * l * l) + 2.0 * rear_yaw + 2.0 * front_yaw + column_yaw
    small_about_axle = TINY_MASS * (L * L + 2.0 * (L * L + l * l)) + 2.0 * TINY_INERTIA  # column, knuckles
    izz = rb.inertia_b - chassis_mass * com_x * com_x - wheels_about_axle - small_about_axle
    if izz <= 0.0:
        raise ConfigError(f"robot: the yaw inertia I_b = {rb.inertia_b:.6g} kg m^2 is less than the wheels' "
                          "and the chassis mass's share of it: the MuJoCo chassis would have none")
    if spin > 2.0 * min(rear_yaw, front_yaw):
        raise ConfigError(f"device.physics.wheel_spin_inertia = {spin:.6g} kg m^2 breaks the wheels' inertia "
                          f"triangle with their yaw inertia (at most {2.0 * min(rear_yaw, front_yaw):.6g})")
    delta_max = steer_stop_rad(cfg)
    if l * math.tan(min(delta_max, 1.5)) >= L:
        raise ConfigError(f"robot: with l = {l} and L = {L} the inner front wheel would pass 90 deg before "
                          f"the steering stop of {math.degrees(delta_max):.1f} deg")
    if ph.solimp_dmin > ph.solimp_dmax:
        raise ConfigError(f"device.physics.solimp_dmin = {ph.solimp_dmin} must not exceed solimp_dmax = "
                          f"{ph.solimp_dmax}")
    if ph.contact_timeconst_s < 2.0 * ph.timestep_s:
        raise ConfigError(f"device.physics.contact_timeconst_s = {ph.contact_timeconst_s} must be at least "
                          f"2 timestep_s = {2.0 * ph.timestep_s} (MuJoCo would stiffen it silently)")
    gd, gs = cfg.motors.drive.gear_ratio, cfg.motors.steer.gear_ratio
    drive_armature, steer_armature = ph.drive_rotor_inertia * gd * gd, ph.steer_rotor_inertia * gs * gs
    # the motors' back-EMF damping is applied explicitly (a torque from the step's start speed): stable
    # while timestep x damping / inertia stays under 2; this asks for at most 1, per wheel and column
    h = ph.timestep_s
    wheel_damping = drive_actuator(cfg.motors).linear(1.0, 1.0)[1] * r * r / 4.0  # b r^2 / 4 a wheel
    wheel_inertia = spin + 0.5 * drive_armature
    if h * wheel_damping > wheel_inertia:
        raise ConfigError(f"device.physics: a wheel's spin inertia {wheel_inertia:.3g} kg m^2 is too small "
                          f"for timestep_s = {h} with the drive motor's back-EMF damping (explicit): at "
                          f"least {h * wheel_damping:.3g} (set wheel_spin_inertia, or a smaller timestep_s)")
    column_damping = steer_actuator(cfg.motors).linear(1.0, 1.0)[1]
    if h * column_damping > column_yaw + steer_armature:
        raise ConfigError(f"device.physics: the steering column's inertia {column_yaw + steer_armature:.3g} "
                          f"kg m^2 is too small for timestep_s = {h} with the steering motor's back-EMF "
                          f"damping (explicit): at least {h * column_damping:.3g}")
    return CarBuild(
        radius=r, width=ph.tyre_width_m, L=L, l=l, com_x=com_x, com_z=com_z, chassis_mass=chassis_mass,
        chassis_izz=izz, wheel_mass=m_w, rear_yaw=rear_yaw, front_yaw=front_yaw, column_yaw=column_yaw,
        spin=spin,
        drive_armature=drive_armature, steer_armature=steer_armature,
        delta_max=delta_max, steer_stop=cfg.device.plant.steer_stop, mass=rb.mass,
        rolling_resistance_n=ph.rolling_m * rb.mass * GRAVITY / r)


def ackermann(delta: float, L: float, l: float) -> tuple[float, float]:
    """The left and right knuckle angles for a bicycle steering angle ``delta`` (both wheels' axles
    through the rear axle's instantaneous centre: ``tan d_lr = L tan d / (L -+ l tan d)``)."""
    s, c = math.sin(delta), math.cos(delta)
    return math.atan2(L * s, L * c - l * s), math.atan2(L * s, L * c + l * s)


def ackermann_rate(delta: float, L: float, l: float) -> tuple[float, float]:
    """``d(knuckle)/d(delta)`` of :func:`ackermann`: ``L^2 sec^2 d / ((L -+ l t)^2 + L^2 t^2)``."""
    t = math.tan(delta)
    sec2, lt2 = 1.0 + t * t, (L * t) ** 2
    return L * L * sec2 / ((L - l * t) ** 2 + lt2), L * L * sec2 / ((L + l * t) ** 2 + lt2)


def ackermann_poly(delta: float, L: float, l: float, h: float = 1e-4) -> tuple[tuple[float, ...], ...]:
    """Per knuckle, ``(a0, a1, a2)`` with ``knuckle = a0 + a1 q + a2 q^2`` the second-order expansion of
    the exact Ackermann angle about the column angle ``delta`` (MuJoCo's joint-equality polynomial)."""
    f = ackermann(delta, L, l)
    d1 = ackermann_rate(delta, L, l)
    hi, lo = ackermann_rate(delta + h, L, l), ackermann_rate(delta - h, L, l)
    out = []
    for side in range(2):
        d2 = (hi[side] - lo[side]) / (2.0 * h)
        a2 = 0.5 * d2
        a1 = d1[side] - d2 * delta
        a0 = f[side] - d1[side] * delta + a2 * delta * delta
        out.append((a0, a1, a2))
    return tuple(out)


def _n(x: float) -> str:
    return f"{x:.12g}"


def _v(*xs: float) -> str:
    return " ".join(_n(x) for x in xs)


def car_mjcf(cfg: DeviceConfig, build: CarBuild | None = None) -> str:
    """The MJCF text of the car of ``cfg`` (its initial pose is the plant's business: qpos at rest)."""
    k = build or car_build(cfg)
    ph = cfg.device.physics
    imu = cfg.device.imu  # its site on the chassis, at the axles' height, axes the chassis's
    r, w, L, l = k.radius, k.width, k.L, k.l
    mu = ph.sliding * ph.floor_friction
    # condim 6 only with rolling friction (MuJoCo's rolling friction with a stiff contact jitters)
    condim = 6 if ph.rolling_m > 0.0 else (4 if ph.torsional_m > 0.0 else 3)
    contact = (f'condim="{condim}" friction="{_v(mu, mu, ph.torsional_m, ph.rolling_m, ph.rolling_m)}" '
               f'solref="{_v(ph.contact_timeconst_s, ph.contact_dampratio)}" '
               f'solimp="{_v(ph.solimp_dmin, ph.solimp_dmax, ph.solimp_width_m, 0.5, 2.0)}"')
    stiff = _v(max(0.002, 2.0 * ph.timestep_s), 1.0)  # the Ackermann constraints and the end stops
    tiny = _v(TINY_INERTIA, TINY_INERTIA, TINY_INERTIA)
    rz = k.chassis_izz * CHASSIS_ROLL_PITCH
    cy = k.column_yaw

    def wheel(name: str, yaw: float, armature: float = 0.0) -> str:
        # an ellipsoid tyre: one contact under the axle; a cylinder's two rim edges, w/2 off the kingpin,
        # would scrub the floor when steering (mu N w / 2: 0.1 N m a wheel, 50x the model's friction)
        return (f'<joint name="{name}" type="hinge" axis="0 1 0" armature="{_n(armature)}"/>'
                f'<inertial pos="0 0 0" mass="{_n(k.wheel_mass)}" diaginertia="{_v(yaw, k.spin, yaw)}"/>'
                f'<geom name="tyre_{name}" type="ellipsoid" size="{_v(r, w / 2, r)}" '
                'contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>')

    if k.steer_stop:
        limit = f'range="{_v(-k.delta_max, k.delta_max)}" solreflimit="{stiff}"'
    else:
        limit = 'limited="false"'
    # the drive rotor's inertia J, half on each rear wheel: MuJoCo's tendon armature leaves out the
    # coupling of two branches, and a carrier joint held to the wheels by a soft constraint would need an
    # inertia of its own to be stiff. What this adds to an open differential: the rotor also resists the
    # wheels' difference motion in a turn, (J/8) (w_l - w_r)^2 of energy, (l/R)^2 of its own (0.6 % at
    # R = 0.65 m)
    arm = 0.5 * k.drive_armature
    rear = "".join(f'<body name="{n}" pos="{_v(0.0, y, 0.0)}">{wheel(n, k.rear_yaw, arm)}</body>'
                   for n, y in zip(REAR, (l, -l), strict=True))
    front = "".join(
        f'<body name="{kn}" pos="{_v(L, y, 0.0)}"><joint name="{kn}" type="hinge" axis="0 0 1"/>'
        f'<inertial pos="0 0 0" mass="{_n(TINY_MASS)}" diaginertia="{tiny}"/>'
        f'<body name="{wn}" pos="0 0 0">{wheel(wn, k.front_yaw)}</body></body>'
        for kn, wn, y in zip(KNUCKLES, FRONT, (l, -l), strict=True))
    pairs = "\n    ".join(f'<pair name="contact_{n}" geom1="tyre_{n}" geom2="floor" {contact}/>'
                          for n in (*REAR, *FRONT))
    equality = "\n    ".join(
        f'<joint name="ackermann_{side}" joint1="{kn}" joint2="{COLUMN}" polycoef="0 1 0 0 0" '
        f'solref="{stiff}" solimp="0.99 0.999 0.001 0.5 2"/>'
        for side, kn in zip(("left", "right"), KNUCKLES, strict=True))
    box = _v(0.5 * L + r, max(l - w, 0.5 * l), 0.2 * r)
    return f"""<mujoco model="clmr">
  <compiler angle="radian" autolimits="true" boundmass="0" boundinertia="0"/>
  <option timestep="{_n(ph.timestep_s)}" integrator="implicitfast" cone="elliptic"
          gravity="0 0 {_n(-GRAVITY)}"/>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
    <body name="chassis" pos="{_v(0.0, 0.0, r)}">
      <freejoint name="chassis"/>
      <inertial pos="{_v(k.com_x, 0.0, k.com_z)}" mass="{_n(k.chassis_mass)}"
                diaginertia="{_v(rz, rz, k.chassis_izz)}"/>
      <geom name="body" type="box" size="{box}" pos="{_v(0.5 * L, 0.0, 0.5 * r)}" contype="0" conaffinity="0"
            mass="0" rgba="0.2 0.4 0.8 1"/>
      <site name="{IMU_SITE}" pos="{_v(imu.position_x_m, imu.position_y_m, 0.0)}" size="0.005"/>
      {rear}
      <body name="{COLUMN}" pos="{_v(L, 0.0, 0.0)}">
        <joint name="{COLUMN}" type="hinge" axis="0 0 1" armature="{_n(k.steer_armature)}" {limit}/>
        <inertial pos="0 0 0" mass="{_n(TINY_MASS)}" diaginertia="{_v(0.5 * cy, 0.5 * cy, cy)}"/>
      </body>
      {front}
    </body>
  </worldbody>
  <contact>
    {pairs}
  </contact>
  <tendon>
    <fixed name="{DIFFERENTIAL}">
      <joint joint="{REAR[0]}" coef="0.5"/><joint joint="{REAR[1]}" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    {equality}
  </equality>
  <actuator>
    <motor name="drive" tendon="{DIFFERENTIAL}" gear="1"/>
    <motor name="steer" joint="{COLUMN}" gear="1"/>
  </actuator>
  <sensor>
    <gyro name="{IMU_GYRO}" site="{IMU_SITE}"/>
    <accelerometer name="{IMU_ACCEL}" site="{IMU_SITE}"/>
  </sensor>
</mujoco>
"""


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.physics.mjcf [--config robot.toml]``: print the car's MJCF (e.g. for MuJoCo's
    viewer: ``python -m sim.physics.mjcf > car.xml && python -m mujoco.viewer --mjcf=car.xml``)."""
    import argparse
    import sys

    from sim.device.device_config import load_device_config

    assert main.__doc__ is not None
    ap = argparse.ArgumentParser(prog="python -m sim.physics.mjcf", description=main.__doc__.split("\n")[0])
    ap.add_argument("--config", help="robot.toml ([robot], [motors], [device.physics]); default: defaults")
    args = ap.parse_args(argv)
    try:
        text = car_mjcf(load_device_config(args.config))
    except (ConfigError, OSError) as e:
        print(f"sim.physics.mjcf: {e}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
