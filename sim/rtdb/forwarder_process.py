"""Start the ESP32 telemetry forwarder in host mode (``esp32/fwd_host.py``) as its own process.

This is how the SIL stack runs the forwarder "for real": the same MicroPython-compatible code
as on the ESP32, on CPython with pyserial on the SIL device's telemetry pty and HTTP to the
local database. Usage::

    from sim.rtdb import start
    from sim.rtdb.forwarder_process import start_forwarder

    db = start(robots=["clmr-01"])
    fwd = start_forwarder(device.telemetry_port, db.url, db.device_token("clmr-01"))
    ...
    counters = fwd.stop()          # SIGTERM, short drain, final counters (dict)
    db.stop()

The token goes to the child through the environment (never on its command line or in a file);
the other settings through a temporary JSON file, removed once the child has read it.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from protocol.database import DEFAULT_ROBOT_ID

FORWARDER_DIR = Path(__file__).resolve().parents[2] / "esp32"
HOST_SCRIPT = FORWARDER_DIR / "fwd_host.py"
TOKEN_ENV = "CLMR_FORWARDER_TOKEN"
HOST_CAPACITY = 30000   # samples (10 min at 50 Hz); a host has the RAM that the ESP32 lacks
HOST_BATCH_MAX = 25  # samples per PATCH: RAM sizes the ESP32's default (5), not a host's


class ForwarderProcess:
    """A running ``esp32/fwd_host.py``; :meth:`stop` returns its final counters."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.stderr_lines: collections.deque[str] = collections.deque(maxlen=200)   # its log, newest
        self._stderr = threading.Thread(target=self._collect, daemon=True)
        self._stderr.start()

    def _collect(self) -> None:
        assert self.proc.stderr is not None  # started with stderr=PIPE
        for line in self.proc.stderr:
            self.stderr_lines.append(line.rstrip("\n"))

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 15.0) -> dict:
        """SIGTERM, wait for the drain and exit; the counters it printed last ({} if none)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        assert self.proc.stdout is not None  # started with stdout=PIPE
        out = self.proc.stdout.read()           # a line or two: the child has exited
        self.proc.stdout.close()
        self._stderr.join(timeout=2)            # the stderr reader ends at the child's EOF
        for line in reversed((out or "").splitlines()):
            try:
                return json.loads(line)
            except ValueError:
                continue
        return {}


def start_forwarder(serial_port: str, database_url: str, token: str, robot: str = DEFAULT_ROBOT_ID,
                    ready_timeout_s: float = 10.0, **settings: Any) -> ForwarderProcess:
    """Start the forwarder on ``serial_port`` and return once it has opened the port.

    ``settings`` are further config.json keys (``batch_period_ms``, ``capacity`` — default
    :data:`HOST_CAPACITY` here —, ``backoff_max_ms``, ...; see ``esp32/README.md``).
    Raises RuntimeError if it does not start.
    """
    cfg: dict[str, Any] = dict({"capacity": HOST_CAPACITY, "batch_max": HOST_BATCH_MAX}, **settings)
    cfg.update(database_url=database_url, robot=robot)
    cfg["serial"] = dict(cfg.get("serial", {}), port=serial_port)
    fd, path = tempfile.mkstemp(prefix="clmr-forwarder-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(cfg, fh)
        env = dict(os.environ, **{TOKEN_ENV: token})
        proc = subprocess.Popen([sys.executable, str(HOST_SCRIPT), "--config", path,
                                 "--parent", str(os.getpid())],       # it stops if this process dies
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        handle = ForwarderProcess(proc)
        ready = _wait_line(proc, "ready", ready_timeout_s)
    finally:
        os.unlink(path)
    if not ready:
        handle.stop(timeout_s=2)
        raise RuntimeError("the forwarder did not start: " + " | ".join(list(handle.stderr_lines)[-5:]))
    return handle


def _wait_line(proc: subprocess.Popen, wanted: str, timeout_s: float) -> bool:
    result: list[bool] = []

    def read() -> None:
        assert proc.stdout is not None  # started with stdout=PIPE
        line = proc.stdout.readline()
        result.append(line.strip() == wanted)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(timeout_s)
    return bool(result and result[0])
