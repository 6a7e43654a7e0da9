"""The simulator's actuator, sensor, delay and plant options, their metrics, and the controller's
anti-windup, K̂1 bound and leakage (units and short closed loops; the targets: test_targets.py)."""

import dataclasses
import json
import math

import numpy as np
import pytest

from jetson.cli import main as clmr
from jetson.control import make_controller
from jetson.control.controllers import ControlResult
from jetson.control.gains import AdaptiveNftsmcGains, Limits
from jetson.control.laws import terminal_gain_bound, with_terminal_gain_bound
from jetson.motor import MotorsConfig, drive_actuator
from jetson.ops import ARRAY
from jetson.runtime.control_loop.actuation import Actuation
from sim.actuator import MotorLoop, PlantScale, parse_plant, scales_of, stall_limits, top_speed
from sim.engine import DelayLine, simulate
from sim.metrics import ControlMonitor
from sim.scenario import ScenarioConfig, scenario_trajectory
from sim.sensors import NoiseStd, Sensors

pytestmark = pytest.mark.unit

TRACK = ScenarioConfig(mode="tracking", rate_hz=100.0)
MOTORS = MotorsConfig()


# -- actuator ------------------------------------------------------------------------------------

def test_motor_loop_is_the_runtimes_actuation_for_floats_and_arrays():
    rng = np.random.default_rng(4)
    n = 400
    lim = math.radians(45)
    T1, T2 = rng.uniform(-60, 60, n), rng.uniform(-1.5, 1.5, n)
    v, om = rng.uniform(-1.6, 1.6, n), rng.uniform(-25, 25, n)
    delta, vb = rng.uniform(-0.9, 0.9, n), rng.uniform(9.0, 12.6, n)
    act = Actuation(MOTORS, lim, 12.0)
    want = [act.duties(*x) for x in zip(T1, T2, v, om, delta, vb, strict=True)]
    arr = MotorLoop(MOTORS, scales_of(PlantScale()), vb, lim, ARRAY).command(T1, T2, v, om, delta)
    for i, d in enumerate(want):
        one = MotorLoop(MOTORS, scales_of(PlantScale()), float(vb[i]), lim).command(
            T1[i], T2[i], v[i], om[i], delta[i])
        got = (d.drive, d.steer, *d.saturated_channels)
        assert one == pytest.approx(got, abs=0.0), i
        assert tuple(x[i] for x in arr) == pytest.approx(got, abs=0.0), i
    assert any(d.saturated_channels[0] for d in want) and not all(d.saturated for d in want)


def test_plant_motor_scales_change_the_plant_not_the_controller():
    loop = MotorLoop(MOTORS, scales_of(PlantScale(resistance=2.0, current_limit=0.5)), 12.0, 0.8)
    a0, b0, l0, *_ = MotorLoop(MOTORS, scales_of(PlantScale()), 12.0, 0.8).plant_linear(0.5, 0.0)
    a1, b1, l1, *_ = loop.plant_linear(0.5, 0.0)
    assert a1 == pytest.approx(a0 / 2) and b1 == pytest.approx(b0 / 2) and l1 == pytest.approx(l0 / 2)
    assert loop.drive.motor == MOTORS.drive  # the inverse model keeps the nominal constants


def test_motor_actuator_clamps_the_controller_at_the_motors_and_caps_the_reference():
    fd, fs = stall_limits(MOTORS)
    assert fd == pytest.approx(35.74, abs=0.01) and fs == pytest.approx(0.84, abs=0.01)
    cfg = dataclasses.replace(TRACK, actuator="motor", battery_v=11.1, duration=2.0, speed=5.0)
    traj = scenario_trajectory(cfg)
    assert traj.radius * traj.rate == pytest.approx(0.9 * top_speed(MOTORS, 11.1))
    assert top_speed(MOTORS, 11.1) == pytest.approx(drive_actuator(MOTORS).top_rate(11.1))
    # ideal: the start asks for more than the motor has; motor: never beyond the stall force
    ideal = simulate(dataclasses.replace(cfg, actuator="ideal", speed=0.0), record=True)
    motor = simulate(dataclasses.replace(cfg, speed=0.0), record=True)
    assert np.abs(ideal.series["torque_drive"]).max() > 1.5 * fd
    assert np.abs(motor.series["torque_drive"]).max() <= fd + 1e-9
    assert 0.0 < motor.metrics["saturated_fraction"] < 0.2
    assert ideal.metrics["saturated_fraction"] == 0.0


# -- sensors ---------------------------------------------------------------------------------------

def test_encoders_quantise_speed_and_angle_and_noise_has_the_documented_std():
    period = 0.01
    sens = Sensors(MOTORS, 192, 0.0, NoiseStd(), [0], 10, period)
    cpu_d = 192 * drive_actuator(MOTORS).ratio / (2 * math.pi)
    m0 = sens.measure(0, [0, 0, 0, 0.1234, 0.6, 0.0], 0.0)
    m1 = sens.measure(1, [0, 0, 0, 0.1234, 0.6, 0.0], 0.006)
    assert m0[4] == 0.6  # no difference yet
    assert m1[4] == pytest.approx(math.floor(0.006 * cpu_d) / cpu_d / period)
    assert m1[4] != 0.6 and abs(m1[4] - 0.6) <= 1 / (cpu_d * period)
    assert m1[3] != 0.1234 and abs(m1[3] - 0.1234) < 1e-3
    std = NoiseStd()
    noisy = Sensors(MOTORS, 0, 2.0, std, [7], 4000, period)
    draws = np.array([noisy.measure(k, [0.0] * 6, 0.0) for k in range(4000)])
    want = 2.0 * np.array([std.xy, std.xy, std.theta, std.delta, std.v, std.omega])
    assert draws.std(axis=0) == pytest.approx(want, rel=0.06)


def test_a_runs_noise_does_not_depend_on_its_batch():
    cfg = dataclasses.replace(TRACK, noise=1.0, encoder_cpr=192, duration=1.0)
    run = simulate(dataclasses.replace(cfg, seed=5), record=True)
    one = run.metrics
    batch = simulate(cfg, seeds=[4, 5]).metrics
    for key in ("rmse_x", "rmse_v", "rms_torque_drive"):
        assert batch[key][1] == pytest.approx(one[key], rel=1e-9), key
    assert batch["rmse_v"][0] != pytest.approx(batch["rmse_v"][1], rel=1e-6)
    clean = simulate(dataclasses.replace(cfg, noise=0.0, encoder_cpr=0), record=True)
    tv = [np.abs(np.diff(r.series["torque_drive"][200:])).sum() for r in (run, clean)]  # after the start
    assert tv[0] > 5 * tv[1]  # measurement noise and counts reach the torque: "chattering"


# -- delay -----------------------------------------------------------------------------------------

def test_delay_applies_each_command_d_steps_later_per_run():
    one = DelayLine(3.0, 1e-3, 1, True)
    got = [one.push(i, (float(i), -float(i))) for i in range(6)]
    assert got == [(0.0, 0.0)] * 3 + [(0.0, -0.0), (1.0, -1.0), (2.0, -2.0)]
    runs = DelayLine(np.array([0.0, 2.0, 4.0]), 1e-3, 3, False)
    out = [runs.push(i, (np.full(3, i + 1.0), np.full(3, -(i + 1.0))))[0] for i in range(6)]
    assert [o[0] for o in out] == [1, 2, 3, 4, 5, 6]
    assert [o[1] for o in out] == [0, 0, 1, 2, 3, 4]
    assert [o[2] for o in out] == [0, 0, 0, 0, 1, 2]


def test_a_delay_in_the_batch_equals_the_single_run_with_it():
    cfg = dataclasses.replace(TRACK, actuator="motor", duration=1.5)
    batch = simulate(cfg, seeds=[0, 0], per_run={"delay_ms": np.array([0.0, 30.0])}).metrics
    late = simulate(dataclasses.replace(cfg, delay_ms=30.0))  # its own prediction horizon and gains
    assert batch["rmse_v"][1] == pytest.approx(late.metrics["rmse_v"], rel=1e-9)
    assert batch["rmse_v"][1] > batch["rmse_v"][0]


# -- plant -----------------------------------------------------------------------------------------

def test_plant_scales_per_run_equal_the_configured_plant():
    cfg = dataclasses.replace(TRACK, duration=1.5, trajectory="lemniscate")
    per_run = {"m_c": np.array([1.0, 1.6]), "L": np.array([1.0, 1.1])}
    batch = simulate(cfg, seeds=[0, 0], per_run=per_run).metrics
    heavy = simulate(dataclasses.replace(cfg, plant=PlantScale(m_c=1.6, L=1.1))).metrics
    nominal = simulate(cfg).metrics
    for key in ("rmse_x", "rmse_y", "rmse_v", "rms_torque_drive"):
        assert batch[key][0] == pytest.approx(nominal[key], rel=1e-9), key
        assert batch[key][1] == pytest.approx(heavy[key], rel=1e-9), key
    assert heavy["rms_torque_drive"] > 1.1 * nominal["rms_torque_drive"]
    assert parse_plant("m_c=1.3, I_bzz=1.5,L=1.1") == {"m_c": 1.3, "I_bzz": 1.5, "L": 1.1}
    with pytest.raises(ValueError, match="per_run"):
        simulate(cfg, seeds=[0, 1], per_run={"m_c": np.array([1.0, 1.0, 1.0])})
    with pytest.raises(ValueError, match="unknown"):
        simulate(cfg, seeds=[0], per_run={"mass": 1.0})


def test_speed_and_radius_set_the_circle():
    cfg = ScenarioConfig(speed=0.9, radius=2.0, duration=0.5)
    traj = scenario_trajectory(cfg)
    assert traj.radius == 2.0 and traj.sample(1.0).v == pytest.approx(0.9)
    lem = scenario_trajectory(dataclasses.replace(cfg, trajectory="lemniscate"))
    assert max(abs(lem.sample(t).v) for t in np.linspace(0, 30, 301)) == pytest.approx(0.9, rel=1e-6)
    assert scenario_trajectory(ScenarioConfig()) == scenario_trajectory(ScenarioConfig(speed=0.6))


# -- metrics ---------------------------------------------------------------------------------------

def _monitor(torques, lim=10.0, period=0.01):
    mon = ControlMonitor(period, (lim, 1.0), 1, scalar=True)
    for T in torques:
        mon.sample(ControlResult(T, 0.0))
    return mon.result(False)


def test_limit_cycle_is_sustained_bang_bang_or_sample_rate_chatter():
    k = np.arange(300)  # 3 s at 100 Hz
    bang = np.where((k // 5) % 2 == 0, 10.0, -10.0)  # at the limits, reversing every 50 ms
    assert _monitor(bang)["limit_cycle"] and _monitor(bang)["saturated_fraction"] == 1.0
    chatter = 3.0 + 0.5 * (-1.0) ** k  # |ΔT| = 10 % of the limit, sign flip every sample
    assert _monitor(chatter)["limit_cycle"] and _monitor(chatter)["saturated_fraction"] == 0.0
    assert not _monitor(3.0 + 0.05 * (-1.0) ** k)["limit_cycle"]  # 1 %: below the threshold
    start = np.where(k < 80, 10.0, 2.0 * np.exp(-k / 50.0))  # a saturated start, then smooth
    m = _monitor(start)
    assert not m["limit_cycle"] and m["saturated_fraction"] == pytest.approx(80 / 300)
    short = np.where((k >= 100) & (k < 150), bang, 0.0)  # one window only: not sustained
    assert not _monitor(short)["limit_cycle"]


def test_diverged_catches_an_unbounded_velocity_error():
    cfg = dataclasses.replace(TRACK, rate_hz=10.0, duration=3.0, gain_bound="off")  # the paper's law at 10 Hz
    m = simulate(cfg).metrics
    assert m["diverged"] and m["diverged_at"] < 1.5
    loose = simulate(dataclasses.replace(cfg, v_error_bound=1e6, omega_error_bound=1e6)).metrics
    assert not loose["diverged"] or loose["diverged_at"] > m["diverged_at"]


# -- controller ------------------------------------------------------------------------------------

def _saturating(aw: bool):
    """One channel held saturated with a negative velocity error: ∫e_v and ε̂ after 50 samples."""
    c = make_controller("adaptive-nftsmc", gains=AdaptiveNftsmcGains(limits=Limits(anti_windup=aw)))
    for i in range(50):
        r = c.update(0.01 * i, 0.2, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0)  # v < v_r: positive drive torque
        c.saturation(True, False)
    return c.integrals, r


def test_anti_windup_freezes_the_integral_and_eps_while_saturated_and_lets_it_unwind():
    (ie_off, _), r_off = _saturating(False)
    (ie_on, _), r_on = _saturating(True)
    assert r_on.torque_drive > 0 and ie_off < -0.25 and ie_on == pytest.approx(-0.003, abs=0.003)
    assert r_on.eps_hat < 0.01 * r_off.eps_hat
    c = make_controller("adaptive-nftsmc")
    c.update(0.0, 0.2, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    c.saturation(True, False)
    c.update(0.01, 1.0, 0.0, 0.0, 0.8, 0.0, 0.0, 0.0)  # the error's sign unwinds: integrates
    assert c.integrals[0] > -0.003 + 0.001 and c.integrals[1] == 0.0


def test_the_k1_bound_and_leakage():
    g = AdaptiveNftsmcGains()
    assert terminal_gain_bound(g.surface, 0.04) == pytest.approx(1 / (1.0 * 9 / 7 * 0.04))
    assert terminal_gain_bound(g.surface, 0.01, 0.01) == pytest.approx(math.sin(math.pi / 6) / (9 / 7 * 0.01))
    assert with_terminal_gain_bound(g, 0.01).k1_max == pytest.approx(100 / (9 / 7))
    assert with_terminal_gain_bound(dataclasses.replace(g, k1_max=5.0), 0.01).k1_max == 5.0
    c = make_controller("adaptive-nftsmc", gains=dataclasses.replace(g, k1_max=40.0))
    assert c.update(0.0, 0.6 + 1e-6, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0).k1_v == 40.0
    eps = {}
    for leak in (0.0, 2.0):
        c = make_controller("adaptive-nftsmc", gains=dataclasses.replace(g, eta3=1.0, leakage=leak))
        for i in range(400):  # an error for 0.5 s, then none for 1.5 s
            r = c.update(0.005 * i, 0.7 if i < 100 else 0.6, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0)
            if i == 99:
                peak = r.eps_hat
        eps[leak] = (peak, r.eps_hat)
    assert eps[0.0][1] >= eps[0.0][0] > 0
    assert eps[2.0][1] < 0.3 * eps[2.0][0]


# -- command line ----------------------------------------------------------------------------------

def _sim(capsys, *args):
    rc = clmr(["sim", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_options_and_json_keys(capsys):
    rc, out, err = _sim(capsys, "--mode", "tracking", "--rate", "100", "--duration", "1",
                        "--actuator", "motor", "--battery-v", "11.1", "--encoder-cpr", "192", "--noise", "1",
                        "--delay-ms", "10", "--plant", "m_c=1.3,L=1.1", "--speed", "0.8", "--radius", "2",
                        "--json")
    assert rc == 0, err
    out = json.loads(out)
    assert isinstance(out["limit_cycle"], bool) and 0.0 <= out["saturated_fraction"] <= 1.0
    c = out["config"]
    got = (c["actuator"], c["battery_v"], c["encoder_cpr"], c["noise"], c["delay_ms"])
    assert got == ("motor", 11.1, 192, 1.0, 10.0)
    assert c["plant"]["m_c"] == 1.3 and c["plant"]["L"] == 1.1 and c["speed"] == 0.8 and c["radius"] == 2.0
    for bad, word in ((("--noise", "1"), "--rate"), (("--rate", "100", "--plant", "mass=2"), "--plant"),
                      (("--rate", "100", "--delay-ms", "0.5"), "whole number"),
                      (("--rate", "100", "--actuator", "motor", "--battery-v", "-3"), "battery_v")):
        rc, _, err = _sim(capsys, *bad)
        assert rc == 2 and word in err, (bad, err)
