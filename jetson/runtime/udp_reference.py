"""External velocity reference over UDP/JSON, for a navigation stack (TEB, Nav2, a joystick...).

One JSON object per datagram, UTF-8, to ``reference.udp_bind:udp_port`` (default 127.0.0.1:47800).
Any one of these forms (SI units)::

    {"v": 0.5, "delta": 0.1}                          speed and steering angle (the TEB output)
    {"v": 0.5, "omega": 0.2}                          speed and steering rate (the paper's w_r)
    {"v": 0.5, "yaw_rate": 0.3}                       speed and yaw rate: delta = atan(L r / v) (Eq. 3)
    {"linear": {"x": 0.5}, "angular": {"z": 0.3}}     ROS Twist as JSON (angular.z is the yaw rate)
    {"stop": true}                                    stop now (v = 0, steering held)

and the operator's requests (acted on by the supervisor, never a motion by themselves)::

    {"arm": true}                                     arm (after an e-stop: reset it first)
    {"disarm": true}                                  disarm: zero commands until the next arm
    {"estop": true}                                   e-stop: the MCU latches it; only an arm resets it

The newest valid datagram wins. A datagram that is not such an object, or carries a non-finite
number, is rejected and counted (nothing already accepted is lost). With no valid datagram for
``udp_timeout_s`` the reference becomes a stop (v = 0, steering held). Steering-angle targets
are clamped to the robot's limit; a target is tracked by a steering-rate reference
``omega_r = (delta_target - delta) / tau``. The speed and steering-rate clamps of ``[reference]``
are applied by the runtime to every reference source alike (:func:`reference_clock.clamped`).
"""

from __future__ import annotations

import json
import math
import socket
import time
from dataclasses import dataclass

from jetson.runtime.settings import ReferenceConfig

STEER_TAU_S = 0.1  # steering-angle target -> steering-rate reference time constant
MAX_DATAGRAMS_PER_POLL = 64
OPERATOR_KEYS = ("arm", "disarm", "estop")  # {"arm": true} etc.: the operator's requests


@dataclass(frozen=True)
class VelocityCommand:
    """An accepted command: speed and either a steering angle or a steering rate."""

    v: float
    delta: float | None
    omega: float | None
    stop: bool = False
    request: str = ""  # an operator's request (one of OPERATOR_KEYS) instead of a motion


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
    for key in OPERATOR_KEYS:
        if obj.get(key) is True:
            return VelocityCommand(0.0, None, None, stop=True, request=key)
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

    def __init__(self, cfg: ReferenceConfig, wheelbase: float, steer_limit: float):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind((cfg.udp_bind, cfg.udp_port))
        except OSError:
            self.sock.close()
            raise
        self.address = self.sock.getsockname()
        self.timeout_ns = int(cfg.udp_timeout_s * 1e9)
        self.L = wheelbase
        self.limit = steer_limit
        self.requests: list[str] = []  # operator's requests received, for the runtime to take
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
                cmd = parse_command(data, self.L)
            except ValueError as exc:
                self.rejected += 1
                self.last_error = str(exc)
                continue
            self.accepted += 1
            if cmd.request:
                self.requests.append(cmd.request)
                if cmd.request == "arm":
                    continue  # an arm request is not a motion: the last motion command stands
            self.latest = cmd
            self.latest_ns = now_ns
            self._timed_out = False

    def take_requests(self) -> list[str]:
        """The operator's requests received since the last call, oldest first."""
        out, self.requests = self.requests, []
        return out

    def stale(self, now_ns: int) -> bool:
        fresh = self.latest is not None and now_ns - self.latest_ns <= self.timeout_ns
        if not fresh and not self._timed_out:
            self._timed_out = True
            self.timeouts += 1
        return not fresh

    def reference(self, now_ns: int, delta: float) -> tuple[float, float, str]:
        """(v_r, omega_r, why-stopped) for the measured steering angle ``delta``; why is '' when live.

        Not clamped here: the runtime clamps every reference source in one place."""
        cmd = self.latest
        if self.stale(now_ns) or cmd is None:
            return 0.0, 0.0, "udp_timeout"
        if cmd.stop:
            return 0.0, 0.0, "udp_stop"
        if cmd.delta is not None:
            target = max(-self.limit, min(self.limit, cmd.delta))
            return cmd.v, (target - delta) / STEER_TAU_S, ""
        return cmd.v, cmd.omega or 0.0, ""
