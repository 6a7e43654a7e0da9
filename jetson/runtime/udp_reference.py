"""External velocity reference over UDP/JSON, for a navigation stack (TEB, Nav2, a joystick...).

One JSON object per datagram, UTF-8, to ``reference.udp_bind:udp_port`` (default 127.0.0.1:47800).
Any one of these forms (SI units)::

    {"v": 0.5, "delta": 0.1}                          speed and steering angle (the TEB output)
    {"v": 0.5, "omega": 0.2}                          speed and steering rate (the paper's w_r)
    {"v": 0.5, "yaw_rate": 0.3}                       speed and yaw rate: delta = atan(L r / v) (Eq. 3)
    {"linear": {"x": 0.5}, "angular": {"z": 0.3}}     ROS Twist as JSON (angular.z is the yaw rate)
    {"stop": true}                                    stop now

The newest valid datagram wins. A datagram that is not such an object, or carries a non-finite
number, is rejected and counted (nothing already accepted is lost). With no valid datagram for
``udp_timeout_s`` the reference becomes a stop (v = 0, steering held). Speeds are clamped to
``reference.max_speed`` and steering angles to the robot's limit. A steering-angle target is
tracked by a steering-rate reference ``omega_r = (delta_target - delta) / tau`` (clamped).
"""

from __future__ import annotations

import json
import math
import socket
import time
from dataclasses import dataclass

STEER_TAU_S = 0.1  # steering-angle target -> steering-rate reference time constant
MAX_DATAGRAMS_PER_POLL = 64


@dataclass(frozen=True)
class VelocityCommand:
    """An accepted command: speed and either a steering angle or a steering rate."""

    v: float
    delta: float | None
    omega: float | None
    stop: bool = False


def _finite(*xs: object) -> bool:
    """True if every x is a JSON number that is a finite float (a huge integer is not)."""
    for x in xs:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return False
        try:
            if not math.isfinite(x):
                return False
        except OverflowError:  # an integer beyond the float range
            return False
    return True


def parse_command(data: bytes, wheelbase: float) -> VelocityCommand:
    """One datagram -> VelocityCommand; ValueError says what is wrong."""
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not JSON: {exc}") from exc
    except RecursionError as exc:  # nesting deeper than the parser's stack
        raise ValueError("JSON nested too deeply") from exc
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    if obj.get("stop") is True:
        return VelocityCommand(0.0, None, None, stop=True)
    if isinstance(obj.get("linear"), dict) and isinstance(obj.get("angular"), dict):
        obj = {"v": obj["linear"].get("x"), "yaw_rate": obj["angular"].get("z")}
    v = obj.get("v")
    if not _finite(v):
        raise ValueError("'v' missing or not a finite number")
    for key in ("delta", "omega", "yaw_rate"):
        if key in obj:
            x = obj[key]
            if not _finite(x):
                raise ValueError(f"{key!r} is not a finite number")
            if key == "delta":
                return VelocityCommand(float(v), float(x), None)
            if key == "omega":
                return VelocityCommand(float(v), None, float(x))
            # Eq. 3: yaw rate = v tan(delta) / L
            delta = math.atan(wheelbase * x / v) if abs(v) > 1e-3 else 0.0
            return VelocityCommand(float(v), delta, None)
    raise ValueError("needs one of 'delta', 'omega', 'yaw_rate' (or a Twist)")


class UdpReference:
    """Non-blocking UDP listener: :meth:`poll` once per cycle, then :meth:`reference`."""

    def __init__(self, bind: str, port: int, timeout_s: float, max_speed: float, wheelbase: float,
                 steer_limit: float, max_steer_rate: float):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind((bind, port))
        self.address = self.sock.getsockname()
        self.timeout_ns = int(timeout_s * 1e9)
        self.max_speed = max_speed
        self.L = wheelbase
        self.limit = steer_limit
        self.max_rate = max_steer_rate
        self.latest: VelocityCommand | None = None
        self.latest_ns = 0
        self.accepted = 0
        self.rejected = 0
        self.timeouts = 0
        self.last_error = ""
        self._timed_out = True

    def close(self) -> None:
        self.sock.close()

    def poll(self, now_ns: int | None = None) -> None:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.last_error = str(exc)
                break
            try:
                self.latest = parse_command(data, self.L)
            except ValueError as exc:
                self.rejected += 1
                self.last_error = str(exc)
                continue
            self.accepted += 1
            self.latest_ns = now_ns
            self._timed_out = False

    def stale(self, now_ns: int) -> bool:
        fresh = self.latest is not None and now_ns - self.latest_ns <= self.timeout_ns
        if not fresh and not self._timed_out:
            self._timed_out = True
            self.timeouts += 1
        return not fresh

    def reference(self, now_ns: int, delta: float) -> tuple[float, float, str]:
        """(v_r, omega_r, why-stopped) for the measured steering angle ``delta``; why is '' when live."""
        cmd = self.latest
        if self.stale(now_ns) or cmd is None:
            return 0.0, 0.0, "udp_timeout"
        if cmd.stop:
            return 0.0, 0.0, "udp_stop"
        v = max(-self.max_speed, min(self.max_speed, cmd.v))
        if cmd.delta is not None:
            target = max(-self.limit, min(self.limit, cmd.delta))
            omega = (target - delta) / STEER_TAU_S
        else:
            omega = cmd.omega or 0.0
        omega = max(-self.max_rate, min(self.max_rate, omega))
        return v, omega, ""
