"""A roscore of a test's own on a free port: its address, the environment that points at it, and
stopping it (shared by the ROS tests' fixture and modules; not collected as tests)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path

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
