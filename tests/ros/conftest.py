"""Fixtures of the ROS tests: a roscore of their own on a free port (ROS_MASTER_URI, ROS_HOME set for
every process they start), stopped after the test."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support.waiting import wait_for

SYSTEM_PYTHON = "/usr/bin/python3"  # Debian's rospy is installed for it
ROSCORE_START_S = 30.0


@dataclass
class Roscore:
    uri: str
    home: Path

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """``base`` (default: this process's environment) pointing at this master."""
        env = dict(base if base is not None else os.environ)
        return dict(env, ROS_MASTER_URI=self.uri, ROS_HOME=str(self.home))

    def online(self) -> bool:
        try:
            code, _, _ = xmlrpc.client.ServerProxy(self.uri).getSystemState("/test")
            return code == 1
        except OSError:
            return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def stop_group(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT to a process started in its own session (and its children), then SIGKILL if it lingers."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # a child left behind (rosmaster, rosout)
    except ProcessLookupError:
        pass
