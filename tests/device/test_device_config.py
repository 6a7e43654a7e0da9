"""The device's config: robot.toml sections shared with the runtime, [device] validated at load."""

from __future__ import annotations

import pytest

from jetson.config import ConfigError
from jetson.dynamics import RobotParams
from jetson.motor import MotorsConfig
from sim.device import DeviceConfig, device_config, fault_params, load_device_config, paper_initial_state
from sim.device.device_config import FaultParams, parse_assignments

pytestmark = pytest.mark.unit


def test_defaults_and_shared_sections():
    cfg = device_config({"robot": {"L": 0.25}, "motors": {"drive": {"gear_ratio": 20}},
                         "loop": {"rate_hz": 200}, "link": {}})  # runtime sections are ignored here
    assert cfg.robot.L == 0.25 and cfg.motors.drive.gear_ratio == 20
    assert cfg.motors.steer == MotorsConfig().steer and cfg.device == DeviceConfig().device


def test_toml_file(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text("[device.faults]\ncorrupt_rate = 0.01\n[device.disturbance]\nenabled = true\n"
                    "channels = \"both\"\n[device.plant]\nseed = 7\n")
    cfg = load_device_config(path)
    assert cfg.device.faults.corrupt_rate == 0.01 and cfg.device.disturbance.channels == "both"
    assert cfg.device.disturbance.amplitude == 0.4 and cfg.device.plant.seed == 7


@pytest.mark.parametrize("doc, key", [
    ({"device": {"faults": {"drop_rate": 2.0}}}, "device.faults.drop_rate"),
    ({"device": {"faults": {"direction": "up"}}}, "device.faults.direction"),
    ({"device": {"plant": {"dt_s": 0.0}}}, "device.plant.dt_s"),
    ({"device": {"battery": {"full_v": 10.0, "empty_v": 11.0}}}, "device.battery.empty_v"),
    ({"device": {"initial": {"delta": 1.0}}}, "device.initial.delta"),
    ({"device": {"wire": {"baud": -1}}}, "device.wire.baud"),
    ({"device": {"disturbance": {"channels": "steer"}}}, "device.disturbance.channels"),
    ({"device": {"bogus": {}}}, "device.bogus"),
    ({"device": {"plant": {"seed": 1.5}}}, "device.plant.seed"),
    ({"device": {"scheduling": {"realtime_priority": 100}}}, "device.scheduling.realtime_priority"),
])
def test_errors_name_the_key(doc, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        device_config(doc)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_device_config(tmp_path / "absent.toml")


def test_fault_overrides_are_validated():
    f = fault_params(FaultParams(), parse_assignments("corrupt_rate=0.01,latency_ms=2"))
    assert f.corrupt_rate == 0.01 and f.latency_ms == 2.0
    with pytest.raises(ConfigError, match="device.faults.latency_ms"):
        fault_params(FaultParams(), {"latency_ms": -1})
    with pytest.raises(ConfigError, match="unknown key"):
        fault_params(FaultParams(), {"latency": 1})
    with pytest.raises(ConfigError, match="key=value"):
        parse_assignments("corrupt_rate")


def test_paper_initial_state_is_section_4():
    s = paper_initial_state(RobotParams())
    assert (s.x, s.y, s.theta, s.v, s.omega) == (0.0, 0.0, 0.0, 1.0, 1.0)
    assert s.delta == pytest.approx(0.1326, abs=1e-4)  # atan(L * 0.4 / 0.6), errata.md


@pytest.mark.parametrize("argv, key", [
    (["--faults", "drop_rate=5"], "device.faults.drop_rate"),
    (["--realtime", "500"], "device.scheduling.realtime_priority"),
    (["--faults", "nonsense"], "key=value"),
])
def test_clmr_device_rejects_bad_options_naming_the_key(argv, key, capsys):
    from jetson.cli import main

    assert main(["device", *argv]) == 2
    assert key in capsys.readouterr().err
