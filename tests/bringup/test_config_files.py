"""``--config`` given several times: robot.toml and the calibration's overlays on it, the later file
winning (tables merged key by key, as robot_config.merge_tables does), for every command that reads a
robot.toml (the bring-up tools define the option themselves, the dispatcher gives it to sil, ros and
reset)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from jetson.bringup import bench_command, jog_command
from jetson.cli import OneLineParser, several_configs
from jetson.config import ConfigError
from jetson.runtime.configuration.config_files import label, read_merged
from jetson.runtime.configuration.robot_config import load_robot_config
from sim.device import device_command
from tests.bringup.conftest import calibrate_args

pytestmark = pytest.mark.unit


def files(tmp_path: Path) -> tuple[Path, Path, Path]:
    base = tmp_path / "robot.toml"
    base.write_text("[robot]\nL = 0.3\ndelta_max_deg = 30.0\n\n[encoders.drive]\ncpr = 192\ninvert = false\n")
    enc = tmp_path / "calibrate-encoders.toml"
    enc.write_text("[motors.drive]\ninvert = true\n\n[encoders.drive]\ncpr = 256\n")
    steer = tmp_path / "calibrate-steering.toml"
    steer.write_text("[robot]\ndelta_max_deg = 37.0\n")
    return base, enc, steer


def test_the_later_file_wins_key_by_key(tmp_path):
    base, enc, steer = files(tmp_path)
    cfg = load_robot_config((base, enc, steer))
    assert (cfg.robot.L, cfg.robot.delta_max_deg) == (0.3, 37.0)  # L from the first, the limit from the last
    assert (cfg.encoders.drive.cpr, cfg.encoders.drive.invert, cfg.motors.drive.invert) == (256, False, True)
    assert read_merged([steer, base])["robot"]["delta_max_deg"] == 30.0  # the order decides
    assert load_robot_config(base).encoders.drive.cpr == 192  # one file as before
    assert label((base, enc)) == f"{base} + {enc}" and label(None) == "packaged"


def test_a_bad_file_among_them_is_named(tmp_path):
    base, enc, _ = files(tmp_path)
    (tmp_path / "bad.toml").write_text("[robot\n")
    with pytest.raises(ConfigError, match="bad.toml"):
        load_robot_config((base, tmp_path / "bad.toml", enc))
    with pytest.raises(ConfigError, match="missing.toml: no such config file"):
        load_robot_config((base, tmp_path / "missing.toml"))


def parsed(configure, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure(parser)
    return parser.parse_args(list(argv))


def test_the_bring_up_tools_and_the_device_take_several(tmp_path):
    base, enc, steer = files(tmp_path)
    several = ("--config", str(base), "--config", str(enc), "--config", str(steer))
    assert calibrate_args("steering", "--port", "x", *several).config == (base, enc, steer)
    assert calibrate_args("steering", "--port", "x").config is None
    assert parsed(bench_command.configure, "--port", "x", *several).config == (base, enc, steer)
    assert parsed(jog_command.configure, "--port", "x", *several[:4]).config == (base, enc)
    args = parsed(device_command.configure, *several)
    assert device_command.build_config(args).encoders.drive.cpr == 256
    assert device_command.build_config(args).robot.delta_max_deg == 37.0


def test_the_dispatcher_makes_sil_ros_and_reset_take_several(tmp_path):
    from jetson.runtime import reset_command
    from sim import sil

    base, enc, _ = files(tmp_path)
    for configure in (sil.configure, reset_command.configure):
        parser = OneLineParser(prog="clmr x", conflict_handler="resolve")
        configure(parser)
        several_configs(parser)
        assert parser.parse_args(["--config", str(base), "--config", str(enc)]).config == (base, enc)
        assert parser.parse_args([]).config is None
        assert "the later file winning" in " ".join(parser.format_help().split())
