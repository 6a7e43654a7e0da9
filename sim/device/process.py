"""The SIL device in its own process, driven through JSON lines on its stdin/stdout.

The child is ``python -m jetson.cli device --control --config-json JSON``. Its first stdout line
is ``{"port": ..., "telemetry_port": ..., "pty": ..., "pid": ...}``; then each stdin line
``{"op": NAME, "args": {...}}`` gets one reply line ``{"ok": true, "result": ...}`` or
``{"ok": false, "error": "..."}``. The ops are the :class:`~sim.device.device_server.Device` control
methods: ``snapshot``, ``set_faults``, ``outage``, ``vanish``, ``appear``, ``estop_input``,
``press_reset_button``, ``flood``, ``reboot``, ``stop``.
End of stdin
(the parent died) stops the device: no orphaned plants.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from jetson.config import to_mapping

from .device_config import DeviceConfig

REPO_ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 20.0
OPS = ("snapshot", "set_faults", "outage", "vanish", "appear", "estop_input", "press_reset_button", "flood",
       "reboot", "stop")


class DeviceProcessError(RuntimeError):
    """The device process failed to start, died, or answered a request with an error."""


class DeviceProcess:
    """A handle on a SIL device running in a child process (same methods as :class:`Device`)."""

    def __init__(self, cfg: DeviceConfig | None = None, *, name: str = "ttyCLMR0",
                 start_timeout_s: float = START_TIMEOUT_S) -> None:
        cfg = cfg or DeviceConfig()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
        cmd = [sys.executable, "-m", "jetson.cli", "device", "--control", "--name", name,
               "--config-json", json.dumps(to_mapping(cfg))]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                      text=True, bufsize=1)
        self._lock = threading.Lock()
        first = self._readline(start_timeout_s)
        if first is None:
            self._proc.kill()
            raise DeviceProcessError(f"the SIL device did not start within {start_timeout_s:g} s "
                                     f"(exit code {self._proc.poll()})")
        info = json.loads(first)
        self.port: str = info["port"]
        self.telemetry_port: str = info["telemetry_port"]
        self.pty: str = info["pty"]
        self.pid: int = info["pid"]

    def _readline(self, timeout: float) -> str | None:
        out = self._proc.stdout
        assert out is not None
        ready, _, _ = select.select([out], [], [], timeout)
        if not ready:
            return None
        line = out.readline()
        return line or None

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def request(self, op: str, timeout: float = 10.0, **args: Any) -> Any:
        """Send one control request and return its result (DeviceProcessError on failure)."""
        if op not in OPS:
            raise ValueError(f"unknown op {op!r} (known: {', '.join(OPS)})")
        with self._lock:
            if not self.alive:
                raise DeviceProcessError(f"the SIL device process has exited (code {self._proc.poll()})")
            assert self._proc.stdin is not None
            try:
                self._proc.stdin.write(json.dumps({"op": op, "args": args}) + "\n")
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                raise DeviceProcessError(f"the SIL device process is gone: {exc}") from exc
            line = self._readline(timeout)
        if line is None:
            raise DeviceProcessError(f"no answer to {op!r} within {timeout:g} s")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise DeviceProcessError(reply.get("error", "unknown error"))
        return reply.get("result")

    def snapshot(self) -> dict:
        return self.request("snapshot")

    def set_faults(self, **changes: Any) -> dict:
        return self.request("set_faults", **changes)

    def outage(self, seconds: float) -> None:
        self.request("outage", seconds=seconds)

    def vanish(self, seconds: float | None = None, *, reboot: bool = False) -> None:
        self.request("vanish", seconds=seconds, reboot=reboot)

    def appear(self) -> None:
        self.request("appear")

    def estop_input(self, pressed: bool) -> None:
        self.request("estop_input", pressed=pressed)

    def press_reset_button(self, hold_s: float = 0.05) -> None:
        self.request("press_reset_button", hold_s=hold_s)

    def flood(self, bytes_per_s: float, seconds: float | None = None) -> None:
        self.request("flood", bytes_per_s=bytes_per_s, seconds=seconds)

    def reboot(self) -> None:
        self.request("reboot")

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the device and wait for the process (killed if it does not exit in time)."""
        if self.alive:
            try:
                self.request("stop", timeout=timeout)
            except DeviceProcessError:
                pass
            wait_or_kill(self._proc, timeout)
        close_quietly(self._proc.stdin, self._proc.stdout)

    def __enter__(self) -> DeviceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_or_kill(proc: subprocess.Popen, timeout: float) -> None:
    """Wait for a child that was asked to exit; kill it if it has not within ``timeout``."""
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout)


def close_quietly(*files: Any) -> None:
    """Close a child's pipes (None and already-broken ones are fine)."""
    for f in files:
        if f is not None:
            try:
                f.close()
            except OSError:
                pass


def serve_control(device: Any, stdin: Any = None, stdout: Any = None) -> int:
    """The child's side: announce the ports, then answer requests until ``stop`` or end of stdin."""
    stdin = stdin or sys.stdin
    stdout = stdout or sys.stdout
    device.start()
    print(json.dumps({"port": device.port, "telemetry_port": device.telemetry_port,
                      "pty": device.host.pty_path, "pid": os.getpid()}), file=stdout, flush=True)
    try:
        for line in stdin:
            line = line.strip()
            if not line:
                continue
            try:
                req = json.loads(line)
                op, args = req["op"], dict(req.get("args") or {})
                if op not in OPS:
                    raise ValueError(f"unknown op {op!r}")
                if op == "stop":
                    print(json.dumps({"ok": True, "result": None}), file=stdout, flush=True)
                    break
                result = getattr(device, op)(**args)
                if hasattr(result, "__dataclass_fields__"):
                    result = to_mapping(result)
                reply = {"ok": True, "result": result}
            except Exception as exc:  # a bad request is answered, never fatal
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            print(json.dumps(reply), file=stdout, flush=True)
    finally:
        device.stop()
    return 0 if device.error is None else 1
