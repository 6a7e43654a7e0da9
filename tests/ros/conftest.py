"""Fixtures of the ROS tests: a roscore of their own on a free port (ROS_MASTER_URI, ROS_HOME set for
every process they start), stopped after the test."""

from __future__ import annotations

import subprocess

import pytest
from ros_master import ROSCORE_START_S, Roscore, free_port, stop_group

from tests.support.waiting import wait_for


@pytest.fixture
def roscore(tmp_path):
    home = tmp_path / "ros_home"
    home.mkdir()
    core = Roscore(f"http://127.0.0.1:{free_port()}", home)
    port = core.uri.rsplit(":", 1)[1]
    proc = subprocess.Popen(["roscore", "-p", port], env=core.env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: core.online() or proc.poll() is not None, ROSCORE_START_S, f"roscore on {core.uri}",
                 period_s=0.1)
        assert proc.poll() is None, f"roscore exited with {proc.returncode}"
        yield core
    finally:
        stop_group(proc)
