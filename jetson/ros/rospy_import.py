"""Finding rospy: a ROS install's PYTHONPATH, else the dist-packages folders ROS installs into.

On a robot with ROS Noetic, ``source /opt/ros/noetic/setup.bash`` puts rospy on PYTHONPATH. Debian's
ROS 1 packages install it for the system Python (/usr/lib/python3/dist-packages), which another
interpreter of the same minor version can import. The folders are *appended* to ``sys.path``: the
project's own packages (its numpy) keep precedence over the system's.
"""

from __future__ import annotations

import glob
import importlib
import sys
from types import ModuleType

INSTALL_HINT = ("rospy not found: on the robot install ROS Noetic and 'source /opt/ros/noetic/setup.bash'; "
                "on Debian: apt-get install ros-core python3-rospy python3-geometry-msgs python3-nav-msgs "
                "python3-sensor-msgs python3-diagnostic-msgs python3-tf2-ros")


def candidate_folders() -> list[str]:
    """The ROS dist-packages folders that exist here, ROS installs first."""
    ros = sorted(glob.glob("/opt/ros/*/lib/python3/dist-packages"))
    return ros + glob.glob("/usr/lib/python3/dist-packages")


def import_rospy(folders: list[str] | None = None) -> ModuleType | None:
    """rospy, importing it after appending the known folders if needed; None if it is not there."""
    try:
        return importlib.import_module("rospy")
    except ImportError:
        pass
    for folder in candidate_folders() if folders is None else folders:
        if folder not in sys.path:
            sys.path.append(folder)
    importlib.invalidate_caches()
    try:
        return importlib.import_module("rospy")
    except ImportError:
        return None
