"""``clmr run`` and robot.toml: validated at load, errors that name the key and the allowed range."""

from __future__ import annotations

import os
import socket
import time

import pytest

from jetson.cli import main
from jetson.config import ConfigError
from jetson.motor import EncodersConfig, MotorsConfig
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML, read_robot_toml, risky_settings


@pytest.fixture
def pty_port():
    """A port that opens and has no Mega behind it (a pty nobody answers on)."""
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_packaged_robot_toml_covers_every_section_and_loads():
    doc = read_robot_toml()
    for section in ("robot", "controller", "tracking", "motors", "encoders", "link", "loop", "supervisor",
                    "estimator", "reference", "actuation"):
        assert section in doc, section
    cfg = load_robot_config()
    assert cfg.controller == "adaptive-nftsmc" and cfg.gains.k1 == 50.0  # Table 3
    assert cfg.tracking.L == cfg.robot.L  # one definition of the wheelbase
    assert cfg.runtime.loop.rate_hz == 100.0
    # jetson/motor.py is the one definition of the motor and encoder defaults: the template shows
    # its keys (generated from it, tests/runtime/test_config_doc.py) and loads to exactly them
    assert set(doc["motors"]) == {"wheel_radius_m", "drive", "steer"}
    assert set(doc["encoders"]) == {"drive", "steer", "steer_sensor"}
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
def test_clmr_run_on_a_port_that_does_not_exist_says_why_at_once_exit_1_and_no_run_folder(tmp_path, capsys):
    """No device at start: one line within 2 s (after waiting for a USB device to appear), exit 1,
    and no run folder left behind; nothing started."""
    started = time.monotonic()
    code = main(["run", "--port", str(tmp_path / "ttyNONE"), "--duration", "0.5", "--trajectory", "circle",
                 "--arm", "--quiet", "--no-plots", "--out", str(tmp_path / "run"), "--json"])
    took = time.monotonic() - started
    err = capsys.readouterr().err
    assert code == 1 and took < 2.0, (code, took)
    assert "no such port" in err and str(tmp_path / "ttyNONE") in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


@pytest.mark.timeout(30)
def test_clmr_run_without_a_reference_only_reports_the_link(tmp_path, capsys, pty_port):
    code = main(["run", "--port", pty_port, "--duration", "0.3", "--quiet", "--no-plots",
                 "--out", str(tmp_path / "run")])
    captured = capsys.readouterr()
    assert code == 1 and "the link never came up" in captured.err  # the link is what it reports
    assert "reference: none" in captured.out


def _err_of(capsys, argv: list[str]) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def test_two_config_keys_at_odds_are_one_line(tmp_path, capsys, pty_port):
    bad = tmp_path / "robot.toml"
    bad.write_text("[supervisor]\nfeedback_stale_ms = 5000\n")
    code, err = _err_of(capsys, ["run", "--port", pty_port, "--config", str(bad), "--trajectory",
                                 "circle", "--arm", "--out", str(tmp_path / "run")])
    assert code == 2 and "link.dead_after_ms" in err and "supervisor.feedback_stale_ms" in err
    assert len(err.strip().splitlines()) == 1


def test_a_udp_port_in_use_is_one_line(tmp_path, capsys, pty_port):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        port = taken.getsockname()[1]
        code, err = _err_of(capsys, ["run", "--port", pty_port, "--udp", str(port), "--quiet",
                                     "--out", str(tmp_path / "run")])
    finally:
        taken.close()
    assert code == 1 and f"127.0.0.1:{port}" in err and "in use" in err


def test_an_unwritable_run_folder_is_one_line(tmp_path, capsys, pty_port):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, err = _err_of(capsys, ["run", "--port", pty_port, "--trajectory", "circle", "--arm",
                                 "--out", str(blocker / "run")])
    assert code == 1 and "cannot write the run folder" in err


def test_clmr_paper_out_unwritable_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, err = _err_of(capsys, ["paper", "--out", str(blocker / "out"), "--no-progress"])
    assert code == 1 and str(blocker / "out") in err and len(err.strip().splitlines()) == 1


def test_nothing_that_could_arm_is_an_error_before_anything_moves(tmp_path, capsys, pty_port):
    code, err = _err_of(capsys, ["run", "--port", pty_port, "--trajectory", "circle",
                                 "--out", str(tmp_path / "run")])
    assert code == 2 and "--arm" in err


@pytest.mark.parametrize("text, needle", [
    ("[link]\nwatchdog_ms = 300\n", "link.watchdog_ms = 300"),
    ("[link]\ndead_after_ms = 1500\n", "link.dead_after_ms = 1500"),
    ("[reference]\nsource = 'udp'\nudp_bind = '0.0.0.0'\nudp_port = 0\n", "not loopback"),
])
def test_risky_settings_warn_at_start(tmp_path, capsys, text, needle, pty_port):
    cfg = tmp_path / "robot.toml"
    cfg.write_text(text + "[loop]\ngive_up_s = 0.0\n")
    main(["run", "--port", pty_port, "--config", str(cfg), "--duration", "0.2", "--quiet",
          "--no-plots", "--out", str(tmp_path / "run")])
    warnings = [line for line in capsys.readouterr().err.splitlines() if "WARNING" in line]
    assert any(needle in line for line in warnings), warnings
    assert not risky_settings(load_robot_config().runtime)  # the defaults warn of nothing


def test_the_reference_is_followed_only_when_chosen(tmp_path):
    import argparse

    from jetson.runtime.run_command import configure, reference_chosen

    p = argparse.ArgumentParser()
    configure(p)
    chosen = tmp_path / "chosen.toml"
    chosen.write_text("[reference]\nsource = 'trajectory'\n")
    copied = tmp_path / "copied.toml"
    copied.write_text(DEFAULT_ROBOT_TOML.read_text())  # the template, copied as the README says
    assert not reference_chosen(p.parse_args([]))
    assert not reference_chosen(p.parse_args(["--config", str(copied)]))
    assert reference_chosen(p.parse_args(["--config", str(chosen)]))
    assert reference_chosen(p.parse_args(["--trajectory", "circle"]))
    assert reference_chosen(p.parse_args(["--udp", "0"]))


@pytest.mark.timeout(30)
def test_a_port_held_by_another_process_is_named_as_such(tmp_path, capsys):
    from jetson.runtime.mcu_link.link import open_port
    from tests.support.pty import Pty

    pty = Pty()
    path = pty.path
    held = open_port(path, 115200)  # the other holder (its lock is what counts, not its process)
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[loop]\ngive_up_s = 0.5\n")
    try:
        code, err = _err_of(capsys, ["run", "--port", path, "--config", str(cfg), "--trajectory", "circle",
                                     "--arm", "--duration", "0.2", "--quiet", "--no-plots",
                                     "--out", str(tmp_path / "run")])
    finally:
        held.close()
        pty.close()
    assert code == 1 and f"{path} is in use by another process" in err  # at once: nothing started
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_clmr_run_takes_several_config_files_the_later_winning(tmp_path, capsys, pty_port):
    """robot.toml, then an overlay: the overlay's [reference] source is the run's (a circle to follow,
    said in the plan before the link), and its value beats the first file's."""
    base, overlay = tmp_path / "robot.toml", tmp_path / "overlay.toml"
    base.write_text("[reference]\nmax_speed = 0.9\n[loop]\ngive_up_s = 0.5\n")  # no link: end soon
    overlay.write_text('[reference]\nsource = "trajectory"\ntrajectory = "circle"\nmax_speed = 0.7\n')
    code = main(["run", "--port", pty_port, "--config", str(base), "--config", str(overlay),
                 "--arm", "--duration", "0.1", "--quiet", "--no-plots", "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code != 0  # no link: but the plan, said before it, is the overlay's
    assert "reference: circle" in out and "(clamp 0.7 m/s)" in out, out
