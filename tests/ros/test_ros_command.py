"""``clmr ros``'s refusals (no rospy, no master, bad arguments and parameters), finding rospy without
shadowing the project's packages, and the README's parameter table against the code."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
from ros_master import free_port

from jetson.config import ConfigError
from jetson.config_doc import HEADER, key_table
from jetson.ros import ros_command, ros_node
from jetson.ros.ros_settings import RosConfig, ros_config
from jetson.ros.rospy_import import INSTALL_HINT
from tests.support.repo_paths import REPO, repo_env

pytestmark = pytest.mark.timeout(60)


def clmr_ros(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "jetson.cli", "ros", *args], env=env or repo_env(),
                          capture_output=True, text=True, timeout=40)


def parse(*args: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    ros_command.configure(p)
    return p.parse_args(args)


def test_the_readme_lists_every_parameter_with_its_code_default():
    text = (REPO / "jetson" / "runtime" / "README.md").read_text()
    block = text.split("<!-- ROS PARAMETERS", 1)[1].split("-->", 1)[1].split("<!-- END ROS PARAMETERS -->")[0]
    assert block.strip() == "\n".join([*HEADER, *key_table(RosConfig(), "ros")])


@pytest.mark.parametrize("args, words", [
    (("--port", "x", "--trajectory", "circle"), "the reference comes from /cmd_vel"),
    (("--port", "x", "--udp", "47800"), "the reference comes from /cmd_vel"),
    (("--port", "x", "publish_hz=3"), "not a ROS argument (name:=value): publish_hz=3"),
])
def test_options_of_another_reference_and_stray_arguments_are_refused(args, words, capsys):
    assert ros_command.main(parse(*args)) == 2
    assert words in capsys.readouterr().err


def test_no_master_is_one_line_and_exit_1(tmp_path):
    env = repo_env(ROS_MASTER_URI=f"http://127.0.0.1:{free_port()}", ROS_HOME=str(tmp_path))
    r = clmr_ros("--port", "x", env=env)
    assert r.returncode == 1 and "no ROS master answers at http://127.0.0.1:" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_without_rospy_it_says_what_to_install(monkeypatch, capsys):
    monkeypatch.setattr(ros_node, "import_rospy", lambda: None)
    assert ros_command.main(parse("--port", "x")) == 1
    err = capsys.readouterr().err
    assert INSTALL_HINT in err and "python3-rospy" in err and "setup.bash" in err


def test_rospy_is_found_in_an_appended_folder_and_the_projects_numpy_still_wins():
    script = ("import sys\n"
              "from jetson.ros.rospy_import import import_rospy\n"
              "assert import_rospy(['/nonexistent']) is None\n"
              "m = import_rospy(['/usr/lib/python3/dist-packages'])\n"
              "import numpy\n"
              "print(m is not None, sys.path[-1], numpy.__file__.startswith('/usr/lib'), m.__file__)")
    r = subprocess.run([sys.executable, "-c", script], env=repo_env(), capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "/usr/lib/python3/dist-packages", "False",
                                "/usr/lib/python3/dist-packages/rospy/__init__.py"]


@pytest.mark.parametrize("arg, words", [
    ("_publish_hz:=0", "ROS parameter ~publish_hz = 0.0 is out of range"),
    ("_publish_hz:=1" + "0" * 400, "~publish_hz = 100000000000... (401 digits): an integer beyond"),
])
def test_a_bad_parameter_is_one_line_naming_it(roscore, arg, words):
    r = clmr_ros("--port", "x", arg, env=roscore.env(repo_env()))
    assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("params, words", [
    ({"odom_frame": ""}, "~odom_frame = '': expected a name"),
    ({"base_frame": "/base_link"}, "no leading '/' (use 'base_link')"),
    ({"odom_frame": "base_link"}, "~odom_frame and ~base_frame are both 'base_link'"),
    ({"steering_joint": " steer"}, "~steering_joint = ' steer'"),
    ({"queue": 10**400}, "~queue: an integer too large for a float is out of range (allowed: 2 <= value"),
])
def test_frame_names_and_huge_numbers_are_config_errors(params, words):
    with pytest.raises(ConfigError, match="ROS parameter") as exc:
        ros_config(lambda name, default: params.get(name[1:], default))
    assert words in str(exc.value)
    assert ros_config(lambda name, default: default) == RosConfig()
