"""``clmr sim --physics mujoco``: one sampled closed-loop run against the MuJoCo car (skipped without
``mujoco``), the options it takes and the ones it refuses (one line, exit 2)."""

from __future__ import annotations

import json
import math

import pytest

from jetson.cli import main as clmr
from sim.metrics import CONTROL_KEYS, KEYS
from sim.scenario import ScenarioConfig

pytest.importorskip("mujoco")

from sim.physics.closed_loop import car_config, sampled, simulate_mujoco  # noqa: E402  (after the skip)


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = clmr(["sim", "--physics", "mujoco", *argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.timeout(60)
def test_the_circle_is_tracked_on_the_mujoco_car(capsys):
    rc, out, err = run(capsys, "--duration", "4", "--speed", "0.5", "--radius", "1.2", "--json")
    assert rc == 0, err
    m = json.loads(out)
    assert m["physics"] == "mujoco" and not m["diverged"]
    assert set(KEYS + CONTROL_KEYS) <= set(m)
    assert m["config"]["mode"] == "tracking" and m["config"]["rate_hz"] == 100.0
    assert m["config"]["actuator"] == "motor" and m["config"]["radius"] == 1.2
    assert math.hypot(m["rmse_x"], m["rmse_y"]) < 0.01  # measured 4-6 mm over 3-5 s (the 1 m/s start)
    assert not m["limit_cycle"]


def test_the_model_engine_on_the_same_loop_tracks_alike():
    """The same scenario on both plants (the model engine with --actuator motor, tracking, 100 Hz): the
    car's friction and spinning wheels differ from the model, so a few mm apart, both tracking."""
    from sim.engine import simulate

    cfg = sampled(ScenarioConfig(controller="adaptive-nftsmc", trajectory="lemniscate", duration=3.0))
    car = simulate_mujoco(cfg).metrics
    model = simulate(cfg).metrics
    for m in (car, model):
        assert not m["diverged"] and math.hypot(m["rmse_x"], m["rmse_y"]) < 0.015
    assert abs(car["rmse_x"] - model["rmse_x"]) < 0.01 and abs(car["rmse_y"] - model["rmse_y"]) < 0.01


def test_the_car_starts_on_the_reference_and_takes_the_disturbance():
    cfg = ScenarioConfig(trajectory="circle", scenario="disturbed", channels="both", seed=7, v0=0.5)
    from sim.scenario import scenario_trajectory

    ref0 = scenario_trajectory(cfg).sample(0.0)
    dcfg = car_config(sampled(cfg), ref0)
    assert dcfg.device.physics.engine == "mujoco" and dcfg.device.initial.v == 0.5
    assert dcfg.device.initial.delta == pytest.approx(float(ref0.delta))
    d = dcfg.device.disturbance
    assert d.enabled and d.channels == "both" and dcfg.device.plant.seed == 7
    m = simulate_mujoco(ScenarioConfig(scenario="disturbed", duration=1.0)).metrics
    assert not m["diverged"]


def test_the_plant_scales_make_the_cars_body():
    """``--plant``: the car is the controller's nominal robot and motors times the scales."""
    from sim.actuator import PlantScale

    cfg = ScenarioConfig(plant=PlantScale(m_c=1.3, L=1.1, resistance=1.2))
    dcfg = car_config(sampled(cfg), _start())
    assert dcfg.robot.m_c == pytest.approx(1.3 * cfg.robot.m_c)
    assert dcfg.robot.L == pytest.approx(1.1 * cfg.robot.L)
    assert dcfg.motors.drive.resistance_ohm == pytest.approx(1.2 * cfg.motors.drive.resistance_ohm)
    assert dcfg.robot.b == cfg.robot.b and dcfg.motors.steer.gear_ratio == cfg.motors.steer.gear_ratio
    m = simulate_mujoco(ScenarioConfig(plant=cfg.plant, duration=1.0)).metrics
    assert not m["diverged"]


def _start():
    from sim.scenario import scenario_trajectory

    return scenario_trajectory(ScenarioConfig()).sample(0.0)


@pytest.mark.parametrize("argv, named", [
    (["--seeds", "4"], "--seeds"),
    (["--dt", "0.0005"], "--dt"),
    (["--noise", "1", "--delay-ms", "10"], "--noise, --delay-ms"),
    (["--rate", "continuous", "--mode", "paper"], "--mode paper, --rate continuous"),
    (["--encoder-cpr", "192", "--battery-v", "11"], "--battery-v, --encoder-cpr"),
    (["--rate", "continuous"], "--rate continuous"),
    (["--mode", "paper"], "--mode paper"),
    (["--actuator", "ideal"], "--actuator ideal"),
])
def test_options_that_cannot_apply_are_refused_in_one_line(capsys, argv, named):
    rc, out, err = run(capsys, *argv)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and f"--physics mujoco: {named} cannot apply" in err


def test_a_scenario_file_key_that_cannot_apply_is_refused(capsys, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[scenario]\nnoise = 1.0\nmode = "paper"\n[gains]\nk1 = 40.0\n')
    rc, _, err = run(capsys, "--config", str(f))
    assert rc == 2 and "[scenario] noise, [scenario] mode = 'paper' cannot apply" in err
    f.write_text('[scenario]\ntrajectory = "lemniscate"\nduration = 0.5\n[gains]\nk1 = 40.0\n')
    rc, out, err = run(capsys, "--config", str(f))
    assert rc == 0, err
    assert "the MuJoCo car" in out and "rmse_x" in out


# -- a robustness study on the MuJoCo car ([study] physics) ------------------------------------------

SPEC = """[study]
seed = 3
chunk = 2
physics = "mujoco"

[scenario]
trajectory = "lemniscate"
duration = 0.5

[vary."plant.m_c"]
dist = "uniform"
low = 0.9
high = 1.3

[vary.rate_hz]
dist = "choice"
values = [50.0, 100.0]
"""


@pytest.mark.timeout(120)
def test_a_robustness_study_on_the_mujoco_car(tmp_path, capsys):
    """Draws one at a time against the car, chunked: serially, on Dask (an in-process cluster: the
    physics reaches each task) and alone (run_one) the same numbers; the report says the plant."""
    from distributed import Client, LocalCluster

    from sim.robustness import execution
    from sim.robustness.sampling import draw
    from sim.robustness.spec import load_spec

    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    spec = load_spec(str(path))
    assert spec.study.physics == "mujoco"
    d = draw(spec, 3)
    plan = execution.chunks(d, spec.study.chunk)
    serial = execution.merge(execution.run_serial(spec.scenario, spec.gains, plan, physics="mujoco"), d.n)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as lc, \
            Client(lc) as client:
        dist = execution.merge(execution.run_distributed(client, spec.scenario, spec.gains, plan,
                                                         physics="mujoco"), d.n)
    assert dist == serial and not any(serial["diverged"])
    alone = execution.run_one(spec.scenario, spec.gains, d, 2, physics="mujoco")
    assert alone["rmse_x"] == serial["rmse_x"][2]
    model = execution.merge(execution.run_serial(spec.scenario, spec.gains, plan), d.n)
    assert model["rmse_x"] != serial["rmse_x"]  # the model engine's batches: another plant
    rc = clmr(["robustness", "--spec", str(path), "--draws", "3", "--out", str(tmp_path / "out"), "--serial",
               "--json", "--no-progress"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["engine"] == "serial, the MuJoCo plant" and out["draws"] == 3


@pytest.mark.parametrize("extra, named", [
    ("[vary.delay_ms]\ndist = 'uniform'\nlow = 0.0\nhigh = 10.0\n", "vary.delay_ms"),
    ("[vary.rate_hz]\ndist = 'choice'\nvalues = [0.0, 100.0]\n", "vary.rate_hz = 0.0"),
])
def test_a_mujoco_study_refuses_what_cannot_apply_in_one_line(tmp_path, capsys, extra, named):
    spec = SPEC.split("[vary.rate_hz]")[0].replace("duration = 0.5\n", "duration = 0.5\nnoise = 1.0\n")
    spec += extra
    path = tmp_path / "spec.toml"
    path.write_text(spec)
    rc = clmr(["robustness", "--spec", str(path), "--draws", "2", "--out", str(tmp_path / "out"), "--serial"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert f"study.physics = 'mujoco': [scenario] noise, {named} cannot apply" in err
