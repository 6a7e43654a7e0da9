"""The agreed layout of the telemetry database, shared by the runtime's tools, the ESP32 forwarder,
the local database (``clmr rtdb``) and the page: one robot writes under ``/robots/{robot}/``
(``status``, ``runs/{run}/samples/...``).

:data:`DEFAULT_ROBOT_ID` is the robot id every component uses when none is given. ``python -m
protocol.gen`` writes it into the ESP32's ``fwd_config.py`` and the page's ``js/protocol_flags.js``
(neither can import this package).
"""

from __future__ import annotations

DEFAULT_ROBOT_ID = "clmr-01"
ROBOTS_PATH = "robots"  # /robots/{robot}
