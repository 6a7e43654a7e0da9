"""The agreed layout of the telemetry database, one table shared by the runtime's tools, the ESP32
forwarder, the local database (``clmr rtdb``) and the page: one robot writes under
``/robots/{robot}/``: ``status`` (the newest sample), ``forwarder`` (its health), ``runs/{run}/meta``
and ``runs/{run}/samples/{key}``, where a sample's key is its index zero-padded to
:data:`SAMPLE_KEY_DIGITS` digits (keys then sort as the samples do).

The paths under a robot are ``%s`` templates (MicroPython has ``%`` formatting, not every
``str.format``): :data:`ROBOT_PATHS`. ``python -m protocol.gen`` renders this table into the
ESP32's ``db_layout.py`` and the page's ``js/protocol_flags.js`` (neither can import this
package); Python callers use :func:`robot_path`, :func:`under_robot` and :func:`sample_key`.
"""

from __future__ import annotations

DEFAULT_ROBOT_ID = "clmr-01"
ROBOTS_PATH = "robots"  # /robots/{robot}
SAMPLE_KEY_DIGITS = 10
# name -> template under /robots/{robot}/ (its %s in order: the run id, then the sample key)
ROBOT_PATHS = {
    "status": "status",
    "forwarder": "forwarder",
    "runs": "runs",
    "run": "runs/%s",
    "meta": "runs/%s/meta",
    "samples": "runs/%s/samples",
    "sample": "runs/%s/samples/%s",
}


def sample_key(index: int) -> str:
    """A sample's key: its index, zero-padded (``0000000042``)."""
    return f"{index:0{SAMPLE_KEY_DIGITS}d}"


def under_robot(name: str, *parts: str) -> str:
    """The path of ``name`` under a robot, e.g. ``under_robot("meta", run)`` -> ``runs/<run>/meta``."""
    return ROBOT_PATHS[name] % parts


def robot_path(robot: str, name: str = "", *parts: str) -> str:
    """The absolute path (no leading ``/``) of ``name`` for ``robot``; '' = the robot's root."""
    root = f"{ROBOTS_PATH}/{robot}"
    return f"{root}/{under_robot(name, *parts)}" if name else root
