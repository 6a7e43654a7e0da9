"""``clmr run`` and robot.toml: validated at load, errors that name the key and the allowed range."""

from __future__ import annotations

import pytest

from jetson.cli import main
from jetson.config import ConfigError
from jetson.motor import EncodersConfig, MotorsConfig
from jetson.runtime.robot_config import load_robot_config
from jetson.runtime.settings import DEFAULT_ROBOT_TOML, read_robot_toml


def test_packaged_robot_toml_covers_every_section_and_loads():
    doc = read_robot_toml()
    for section in ("robot", "controller", "tracking", "motors", "encoders", "link", "loop", "supervisor",
                    "estimator", "reference", "actuation"):
        assert section in doc, section
    cfg = load_robot_config()
    assert cfg.controller == "adaptive-nftsmc" and cfg.gains.k1 == 50.0  # Table 3
    assert cfg.tracking.L == cfg.robot.L  # one definition of the wheelbase
    assert cfg.runtime.loop.rate_hz == 100.0
    # jetson/motor.py is the one definition of the motor and encoder defaults: the file restates none
    assert doc["motors"] == {} and doc["encoders"] == {}
    assert cfg.motors == MotorsConfig() and cfg.encoders == EncodersConfig()


@pytest.mark.parametrize("text, needle", [
    ("[loop]\nrate_hz = 5000\n", "loop.rate_hz = 5000"),
    ("[supervisor]\nmax_speed = -1\n", "supervisor.max_speed"),
    ("[link]\nwatchdog_ms = 1\n", "link.watchdog_ms"),
    ("[link]\nbogus = 1\n", "link.bogus"),
    ("[reference]\nsource = 'joystick'\n", "reference.source"),
    ("[controller]\nname = 'pid'\n", "controller.name"),
    ("[controller.adaptive-nftsmc]\nk1 = -5\n", "controller.adaptive-nftsmc.k1"),
    ("[tracking]\nL = 0.3\n", "tracking.L"),
    ("[nonsense]\n", "nonsense"),
    ("[loop\n", "robot.toml"),
])
def test_bad_config_is_an_error_naming_the_key(tmp_path, text, needle):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.").replace("[", r"\[")):
        load_robot_config(path)


def test_clmr_run_reports_config_errors_and_a_missing_port(tmp_path, capsys):
    bad = tmp_path / "robot.toml"
    bad.write_text("[loop]\nrate_hz = 0\n")
    assert main(["run", "--port", "/dev/null", "--config", str(bad)]) == 2
    assert "loop.rate_hz" in capsys.readouterr().err
    assert main(["run", "--config", str(DEFAULT_ROBOT_TOML)]) == 2
    assert "no port" in capsys.readouterr().err


@pytest.mark.timeout(30)
def test_clmr_run_on_a_port_that_does_not_exist_stops_without_motion(tmp_path, capsys):
    """No device: the link retries with backoff, nothing is ever armed, the run gives up cleanly."""
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[loop]\ngive_up_s = 1.0\n")
    code = main(["run", "--port", str(tmp_path / "ttyNONE"), "--config", str(cfg), "--duration", "0.5",
                 "--quiet", "--no-plots", "--out", str(tmp_path / "run"), "--json"])
    out = capsys.readouterr().out
    assert code == 4  # nothing was armed
    import json
    s = json.loads(out)
    assert s["armed_cycles"] == 0 and s["link"]["open_failures"] >= 3 and s["link"]["opens"] == 0
