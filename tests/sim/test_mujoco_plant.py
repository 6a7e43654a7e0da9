"""The SIL plant on MuJoCo against the model plant: the interface, the MJCF's masses and inertias, the
Ackermann knuckles and the differential, and sanity checks of steady speed, coast-down, spin-up,
a steering step and a held-steering circle (each a few seconds of plant time).

Where the two differ by physics the model leaves out, the comparison is with the model plant given
the same physics: the MuJoCo wheels spin (``[device.physics] wheel_spin_inertia``, a disc by
default) and Eq. 9 counts only their mass, so the drive's transients are compared with a model
plant whose ``[robot] m`` is the MuJoCo car's drive inertia as a mass (``CarBuild.drive_mass``).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from jetson.config import ConfigError
from sim.device.actuated_robot import Plant, PlantState
from sim.device.device_config import PHYSICS_ENGINES, DeviceConfig, InitialState, PhysicsParams, device_config
from sim.device.firmware_model import Outputs
from sim.physics.factory import ENGINES, make_plant
from sim.physics.mjcf import ackermann, ackermann_poly, car_build
from sim.physics.plant_protocol import BoardPlant, SilPlant

mujoco = pytest.importorskip("mujoco")

from sim.physics.mujoco_plant import MujocoPlant  # noqa: E402  (after the skip)

DT = 1e-3
CFG = DeviceConfig()


def qpos_adr(mp: MujocoPlant, joint: str) -> int:
    """The joint's first address in ``qpos``, by MuJoCo's named access to the plant's model."""
    return int(mp.model.joint(joint).qposadr[0])


def dof_adr(mp: MujocoPlant, joint: str) -> int:
    """The joint's first degree of freedom (its address in ``qvel``), by MuJoCo's named access."""
    return int(mp.model.joint(joint).dofadr[0])


def physics(**changes) -> DeviceConfig:
    return CFG.with_device(physics=dataclasses.replace(CFG.device.physics, **changes))


def as_heavy(cfg: DeviceConfig, mp: MujocoPlant) -> DeviceConfig:
    """The model plant's config with the MuJoCo car's drive inertia (wheels' spin, rotor) as its mass."""
    return dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, m=mp.build.drive_mass))


def run(plant, seconds: float, out, t0: float | None = None, record=None) -> list:
    """Advance in 1 ms steps (as the device does at 1 kHz); ``record(plant)`` per step."""
    t0 = plant.t if t0 is None else t0
    rows = []
    for i in range(1, int(round(seconds / DT)) + 1):
        plant.advance(t0 + i * DT, out(plant) if callable(out) else out)
        if record is not None:
            rows.append(record(plant))
    return rows


def first_time(values, level: float) -> float:
    """Time (s) of the first sample at or above ``level`` (1 ms samples, the first at 1 ms)."""
    return (int(np.argmax(np.asarray(values) >= level)) + 1) * DT


# -- interface --------------------------------------------------------------------------------------

def test_both_plants_satisfy_the_devices_plant_protocol():
    model, mj = Plant(CFG), MujocoPlant(CFG)
    for p in (model, mj):
        assert isinstance(p, SilPlant) and isinstance(p, BoardPlant)
    names = [f.name for f in dataclasses.fields(PlantState)]
    assert [f.name for f in dataclasses.fields(mj.snapshot())] == names
    assert isinstance(make_plant(CFG), Plant) and not isinstance(make_plant(CFG), MujocoPlant)
    assert isinstance(make_plant(physics(engine="mujoco")), MujocoPlant)


def test_both_plants_satisfy_the_protocol_statically(tmp_path):
    """mypy, where installed (not a project dependency): both plants as SilPlant and BoardPlant, and a
    class without reboot/sensors/snapshot rejected."""
    pytest.importorskip("mypy")
    checked = tmp_path / "plants_typed.py"
    checked.write_text(
        "from sim.device.actuated_robot import Plant\n"
        "from sim.device.device_config import DeviceConfig\n"
        "from sim.physics.mujoco_plant import MujocoPlant\n"
        "from sim.physics.plant_protocol import BoardPlant, SilPlant\n"
        "a: SilPlant = Plant(DeviceConfig())\nb: BoardPlant = Plant(DeviceConfig())\n"
        "c: SilPlant = MujocoPlant(DeviceConfig())\nd: BoardPlant = MujocoPlant(DeviceConfig())\n"
        "class Half:\n    t: float = 0.0\n    battery_v: float = 0.0\n"
        "    def advance(self, t: float, out: object) -> None: ...\n"
        "e: SilPlant = Half()  # the one error expected\n")
    run = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--follow-imports=silent",
                          "--no-incremental", str(checked)], capture_output=True, text=True, timeout=300)
    errors = [line for line in run.stdout.splitlines() if ": error:" in line]
    assert len(errors) == 1 and ":13: error:" in errors[0] and "SilPlant" in errors[0], run.stdout


def test_the_engine_key_is_validated_at_load():
    assert device_config({"device": {"physics": {"engine": "mujoco"}}}).device.physics.engine == "mujoco"
    with pytest.raises(ConfigError, match="device.physics.engine"):
        device_config({"device": {"physics": {"engine": "bullet"}}})
    with pytest.raises(ConfigError, match="contact_timeconst_s"):
        car_build(physics(contact_timeconst_s=0.0005, timestep_s=0.0005))
    # massless wheels would spin up against the explicit back-EMF damping unstably (measured: backwards)
    massless = dataclasses.replace(CFG, robot=dataclasses.replace(CFG.robot, m_w=0.0))
    with pytest.raises(ConfigError, match="spin inertia .* too small"):
        car_build(massless)
    car_build(massless.with_device(physics=dataclasses.replace(CFG.device.physics, wheel_spin_inertia=1e-5)))


def test_the_physics_section_reaches_a_device_process():
    """The device process gets its config as JSON (sim/device/process.py): [device.physics] survives it."""
    import json

    from jetson.config import to_mapping

    cfg = physics(engine="mujoco", sliding=0.7, tyre_width_m=0.03)
    assert device_config(json.loads(json.dumps(to_mapping(cfg)))) == cfg


def test_importing_the_physics_package_never_imports_mujoco():
    code = ("import sys, sim.physics.mujoco_plant, sim.physics.factory, sim.physics.plant_protocol; "
            "assert 'mujoco' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    # the device's server can import the factory at its top: the factory imports no sim.device module
    code = ("import sys, sim.physics.factory; "
            "assert not [m for m in sys.modules if m.startswith('sim.device')]")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert ENGINES == PHYSICS_ENGINES
    with pytest.raises(ConfigError, match="device.physics.engine"):  # a config built around the loader
        make_plant(physics(engine="bullet"))


# -- the MJCF ---------------------------------------------------------------------------------------

def test_the_mjcf_has_the_models_mass_and_inertias():
    mp = MujocoPlant(CFG)
    m, d = mp.model, mp.data
    assert float(np.sum(m.body_mass)) == pytest.approx(CFG.robot.mass, rel=1e-9)
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    if hasattr(d, "qM"):  # MuJoCo 3: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(m, full, d.qM)
    else:  # MuJoCo 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(m, d, full)
    yaw = dof_adr(mp, "chassis") + 5  # the free joint's rotation about the body z axis through its origin
    assert full[yaw, yaw] == pytest.approx(CFG.robot.inertia_b, rel=1e-9)  # I_b about the rear axle
    steer = sum(full[dof_adr(mp, n), dof_adr(mp, n)] for n in ("column", "knuckle_left", "knuckle_right"))
    assert steer == pytest.approx(CFG.robot.inertia_w, rel=1e-3)  # I_w (Ackermann ratios 1 at delta = 0)
    com = d.subtree_com[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")]
    assert com[0] == pytest.approx(CFG.robot.b, abs=1e-9)  # the centre of mass b ahead of the rear axle


def test_the_mjcf_prints_for_a_viewer(tmp_path, capsys):
    from sim.physics import mjcf

    (tmp_path / "robot.toml").write_text("[device.physics]\ntyre_width_m = 0.03\n")
    assert mjcf.main(["--config", str(tmp_path / "robot.toml")]) == 0
    model = mujoco.MjModel.from_xml_string(capsys.readouterr().out)
    tyre = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "tyre_rear_left")
    assert model.geom_size[tyre][1] == pytest.approx(0.015)
    (tmp_path / "bad.toml").write_text("[device.physics]\ntyre_width_m = -1\n")
    assert mjcf.main(["--config", str(tmp_path / "bad.toml")]) == 2
    assert "tyre_width_m" in capsys.readouterr().err


@pytest.mark.parametrize("delta", [-0.7, -0.3, 0.0, 0.2, 0.5, 0.78])
def test_the_knuckles_follow_the_exact_ackermann_angles(delta):
    L, l = CFG.robot.L, CFG.robot.l
    (a_l, b_l, c_l), (a_r, b_r, c_r) = ackermann_poly(delta, L, l)
    exact = ackermann(delta, L, l)
    assert a_l + b_l * delta + c_l * delta ** 2 == pytest.approx(exact[0], abs=1e-12)
    assert a_r + b_r * delta + c_r * delta ** 2 == pytest.approx(exact[1], abs=1e-12)
    # both front axles through the instantaneous centre on the rear axle's line
    if delta != 0.0:
        r = L / math.tan(delta)
        assert L / math.tan(exact[0]) == pytest.approx(r - l)
        assert L / math.tan(exact[1]) == pytest.approx(r + l)
    mp = MujocoPlant(CFG.with_device(initial=InitialState(delta=delta)))
    run(mp, 0.2, Outputs(0.3, 0.0, coast=False))
    q = mp.data.qpos
    now = ackermann(mp.delta, L, l)
    assert q[qpos_adr(mp, "knuckle_left")] == pytest.approx(now[0], abs=2e-5)
    assert q[qpos_adr(mp, "knuckle_right")] == pytest.approx(now[1], abs=2e-5)


def test_the_open_differential_lets_the_rear_wheels_turn_at_their_radii():
    mp = MujocoPlant(CFG)
    run(mp, 2.0, lambda p: Outputs(0.3, 2.0 * (0.5 - p.delta), coast=False))
    r, L, l = mp.build.radius, CFG.robot.L, CFG.robot.l
    w_left, w_right = (mp.data.qvel[dof_adr(mp, n)] for n in ("rear_left", "rear_right"))
    radius = L / math.tan(mp.delta)
    # the inner wheel turns at (R - l) / R of the axle centre's speed, the outer at (R + l) / R
    assert w_left * r == pytest.approx(mp.v * (radius - l) / radius, rel=5e-3)
    assert w_right * r == pytest.approx(mp.v * (radius + l) / radius, rel=5e-3)
    assert mp.drive_rate() == pytest.approx(mp.v, rel=2e-3)  # the carrier: their mean


# -- sanity against the model plant -----------------------------------------------------------------

@pytest.mark.parametrize("duty", [0.2, 0.5, 0.9])
def test_steady_speed_matches_the_model_plant(duty):
    mp, model = MujocoPlant(CFG), Plant(CFG)
    for p in (mp, model):
        run(p, 3.0, Outputs(duty, 0.0, coast=False))
    assert mp.v == pytest.approx(model.v, rel=0.01)
    assert mp.v == pytest.approx(model.v, rel=5e-4)  # measured: 7e-5 (the tyres' creep)
    assert mp.y == pytest.approx(0.0, abs=1e-6) and mp.theta == pytest.approx(0.0, abs=1e-6)


def test_spin_up_time_constant_is_the_models_with_the_wheels_spin():
    mp = MujocoPlant(CFG)
    heavy, light = Plant(as_heavy(CFG, mp)), Plant(CFG)
    out = Outputs(0.5, 0.0, coast=False)
    speeds = [run(p, 1.5, out, record=lambda p: p.v) for p in (mp, heavy, light)]
    t63 = [first_time(v, 0.632 * v[-1]) for v in speeds]
    assert t63[0] == pytest.approx(t63[1], rel=0.02)  # measured: the same millisecond (145 ms)
    # the wheels' spin inertia (4 x 1.25e-4 kg m^2 / r^2 = 0.46 kg on 3.22 kg) is 14 % of the drive's
    assert t63[0] / t63[2] == pytest.approx(mp.build.drive_mass / CFG.robot.mass, rel=0.03)


def test_a_rotor_inertia_is_reflected_through_the_gear_ratio():
    cfg = physics(drive_rotor_inertia=1e-6)
    mp = MujocoPlant(cfg)
    g, r = cfg.motors.drive.gear_ratio, cfg.motors.wheel_radius_m
    assert mp.build.drive_mass == pytest.approx(CFG.robot.mass + (4 * mp.build.spin + 1e-6 * g * g) / r ** 2)
    heavy = Plant(as_heavy(cfg, mp))
    out = Outputs(0.5, 0.0, coast=False)
    speeds = [run(p, 1.5, out, record=lambda p: p.v) for p in (mp, heavy)]
    assert first_time(speeds[0], 0.632 * speeds[0][-1]) == pytest.approx(
        first_time(speeds[1], 0.632 * speeds[1][-1]), rel=0.02)


def test_coast_down_time_and_distance():
    mp = MujocoPlant(CFG)
    heavy, light = Plant(as_heavy(CFG, mp)), Plant(CFG)
    result = []
    for p in (mp, heavy, light):
        run(p, 2.0, Outputs(0.46, 0.0, coast=False))  # about 0.6 m/s
        v0, s0 = p.v, p.travel
        speeds = run(p, 4.0, Outputs(coast=True), record=lambda p: p.v)
        i = int(np.argmax(np.asarray(speeds) < 0.01))
        result.append((v0, (i + 1) * DT, p.travel - s0))
    (v_mj, t_mj, s_mj), (v_h, t_h, s_h), (_, t_l, s_l) = result
    assert v_mj == pytest.approx(v_h, rel=1e-3)
    # measured: 2.911 s and 0.827 m on both; the model plant of Eq. 9's mass stops in 2.55 s, 0.72 m
    assert t_mj == pytest.approx(t_h, rel=0.02) and s_mj == pytest.approx(s_h, rel=0.02)
    # the friction of [device.plant] alone: m dv/dt = -(F + c v), to rest in (m / c) ln(1 + c v0 / F)
    pp = CFG.device.plant
    m = mp.build.drive_mass
    t_formula = m / pp.drive_viscous * math.log(1.0 + pp.drive_viscous * v_mj / pp.drive_coulomb_n)
    assert t_mj == pytest.approx(t_formula, rel=0.03)  # the tanh smoothing and the 1 cm/s threshold
    assert t_mj / t_l == pytest.approx(m / CFG.robot.mass, rel=0.03)


@pytest.mark.parametrize("drive", [0.0, 0.3])
def test_steering_step_rise_and_final_angle(drive):
    """A 0.5 duty step on the steering, standing or driving: the same rise to the end stop.

    The MuJoCo stop is a soft joint limit: the column rests a little past it under the motor's torque.
    The tyres' spin friction (torsional_m x N) adds 1.6 mN m to the model's 2 mN m at standstill."""
    mp, model = MujocoPlant(CFG), Plant(CFG)
    out = Outputs(drive, 0.5, coast=False)
    angles = [run(p, 0.4, out, record=lambda p: p.delta) for p in (mp, model)]
    stop = mp.build.delta_max
    for level in (0.1, 0.5, 0.9):
        assert first_time(angles[0], level * stop) == pytest.approx(first_time(angles[1], level * stop),
                                                                    rel=0.03, abs=1.5e-3)
    assert angles[0][-1] == pytest.approx(stop, abs=1e-3) and angles[1][-1] == pytest.approx(stop, abs=1e-12)
    assert mp.at_stop and mp.sensors().steer_at_stop


def test_steering_pushed_into_its_stop_leaves_the_drive_alone():
    """The stop is a constraint force: the steering motor's torque on it does not reach the drive (the
    model plant's clamp-after-step stop does: 0.68 against 0.80 m/s here, sim/README.md)."""
    speeds = []
    for steer in (0.3, 1.0):
        mp = MujocoPlant(CFG.with_device(initial=InitialState(delta=0.7853)))
        run(mp, 4.0, Outputs(0.6, steer, coast=False))
        assert mp.at_stop
        speeds.append(mp.v)
    assert speeds[1] == pytest.approx(speeds[0], rel=0.02)  # measured: 0.9 % (the tyres at 0.32 g)


def fit_radius(x, y) -> float:
    """Least-squares circle through the points (algebraic fit)."""
    x, y = np.asarray(x), np.asarray(y)
    a = np.c_[2 * x, 2 * y, np.ones_like(x)]
    cx, cy, c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    return math.sqrt(c + cx * cx + cy * cy)


@pytest.mark.parametrize("delta", [0.3, 0.6])
def test_held_steering_circle_radius_at_low_speed(delta):
    """Steering held by a proportional loop on the true angle, 0.14 m/s: the rear axle's centre on a
    circle of radius L / tan(delta) (Ackermann knuckles, open differential), as the model's."""
    def hold(p):
        return Outputs(0.15, max(-1.0, min(1.0, 4.0 * (delta - p.delta))), coast=False)

    radii = []
    for p in (MujocoPlant(CFG), Plant(CFG)):
        run(p, 2.0, hold)
        rows = run(p, 3.0, hold, record=lambda p: (p.x, p.y, p.delta, p.v))
        x, y, d, v = np.asarray(rows).T
        radius, kinematic = fit_radius(x, y), CFG.robot.L / math.tan(float(np.mean(d)))
        assert radius == pytest.approx(kinematic, rel=0.02)
        assert radius == pytest.approx(kinematic, rel=1e-3)  # measured: 2e-6 (MuJoCo), exact (model)
        assert float(np.mean(v)) == pytest.approx(0.139, rel=0.02)
        radii.append(radius)
    assert radii[0] == pytest.approx(radii[1], rel=0.02)


# -- sensing, battery, state ------------------------------------------------------------------------

def test_sensors_count_the_rear_wheels_mean_angle_and_the_column():
    mp = MujocoPlant(CFG)
    run(mp, 1.5, lambda p: Outputs(0.4, 2.0 * (0.3 - p.delta), coast=False))
    q, qa = mp.data.qpos, {n: qpos_adr(mp, n) for n in ("rear_left", "rear_right", "column")}
    carrier = 0.5 * (q[qa["rear_left"]] + q[qa["rear_right"]])
    s = mp.sensors()
    assert s.drive_count == mp.drive_enc.counts(mp.build.radius * carrier)
    assert s.steer_count == mp.steer_enc.counts(q[qa["column"]])
    assert mp.travel == pytest.approx(math.hypot(mp.x, mp.y), rel=0.5)  # on an arc: more than the chord
    mp.reboot()
    s = mp.sensors()
    assert s.drive_count == 0 and s.steer_count == 0
    model = Plant(CFG)
    run(model, 1.5, lambda p: Outputs(0.4, 2.0 * (0.3 - p.delta), coast=False))
    assert mp.battery_v == pytest.approx(model.battery_v, abs=0.01)  # the same pack, the same currents


def test_initial_state_and_reversed_drive():
    paper = InitialState(delta=0.1326, v=1.0, omega=1.0)
    mp = MujocoPlant(CFG.with_device(initial=paper))
    snap = mp.snapshot()
    assert (snap.t, snap.x, snap.y, snap.theta) == (0.0, 0.0, 0.0, 0.0)
    assert (snap.delta, snap.v, snap.omega) == pytest.approx((0.1326, 1.0, 1.0))
    model = Plant(CFG.with_device(initial=paper))
    for p in (mp, model):
        p.advance(0.0123, Outputs(coast=True))
    assert mp.t == pytest.approx(0.0123, abs=1e-12)
    assert mp.delta == pytest.approx(model.delta, abs=1e-3) and mp.v == pytest.approx(model.v, rel=0.02)
    hw = dataclasses.replace(CFG.device.hardware, drive_motor="reversed")
    back = MujocoPlant(CFG.with_device(hardware=hw))
    run(back, 0.5, Outputs(0.5, 0.0, coast=False))
    assert back.v < -0.3 and back.x < 0.0


def test_a_diverged_state_is_an_error_not_a_silent_reset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT here
    mp = MujocoPlant(CFG)
    mp.advance(0.01, Outputs(0.5, 0.0, coast=False))
    mp.data.qvel[dof_adr(mp, "rear_left")] = float("nan")
    with pytest.raises(FloatingPointError, match="diverged"):
        mp.advance(0.02, Outputs(0.5, 0.0, coast=False))
    assert (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_default_physics_params_are_valid():
    p = PhysicsParams()
    assert p.engine == "model" and p.contact_timeconst_s >= 2 * p.timestep_s


# -- inside the SIL device --------------------------------------------------------------------------

@pytest.mark.sil
def test_the_sil_device_drives_the_mujoco_plant_over_its_pty():
    """The device on ``[device.physics] engine = "mujoco"`` (its plant from ``make_plant``): handshake,
    arm, 0.4 duty for half a second; the counts follow the true travel."""
    from protocol import Command, CommandFlags, Feedback, Status
    from sim.device import Device
    from tests.device.device_host import Host

    cfg = physics(engine="mujoco")
    dev = Device(cfg)
    dev.start()
    host = Host(dev.port)
    try:
        host.handshake(feedback_period_us=2000)
        host.arm()
        seq = 0
        for _ in range(100):
            seq = host.send(Command(drive_duty=4000, steer_duty=0, flags=int(CommandFlags.ENABLE)))
            host.pump(0.005)
        fb = host.until(lambda m: isinstance(m, Feedback) and m.last_cmd_seq == seq)
        assert fb.status & Status.ARMED and fb.drive_count > 0
        snap = dev.snapshot()
        assert snap["plant"]["v"] > 0.2 and snap["outputs"]["drive_duty"] == pytest.approx(0.4)
        assert isinstance(dev.plant, MujocoPlant) and dev.error is None and snap["physics"] == "mujoco"
        travel = fb.drive_count / dev.plant.drive_enc.counts_per_unit
        # the snapshot's travel taken back to the Feedback's sampling time (the car rolls on between them)
        plant = snap["plant"]
        at_feedback = plant["travel"] - plant["v"] * (plant["t"] - fb.mcu_time_us * 1e-6)
        assert travel == pytest.approx(at_feedback, abs=0.005)
    finally:
        host.close()
        dev.stop()
