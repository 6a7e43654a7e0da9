"""External velocity reference over UDP/JSON, both ways, for a navigation stack (TEB, Nav2, a joystick...).

In: one JSON object per datagram, UTF-8, to ``reference.udp_bind:udp_port`` (default
127.0.0.1:47800). Any one of these forms (SI units)::

    {"v": 0.5, "delta": 0.1}                          speed and steering angle (the TEB output)
    {"v": 0.5, "omega": 0.2}                          speed and steering rate (the paper's w_r)
    {"v": 0.5, "yaw_rate": 0.3}                       speed and yaw rate: delta = atan(L r / v) (Eq. 3)
    {"linear": {"x": 0.5}, "angular": {"z": 0.3}}     ROS Twist as JSON (angular.z is the yaw rate)
    {"speed": 0.5, "steering_angle": 0.1}             AckermannDrive field names; with
        "steering_angle_velocity": 0.5                  the slew limit of the angle (0: none), or
    {"speed": 0.5, "steering_angle_velocity": 0.2}    alone: a steering rate
    {"stop": true}                                    stop now (v = 0, steering held)

and the operator's requests (acted on by the supervisor, never a motion by themselves)::

    {"arm": true}                                     arm (after an e-stop: reset it first)
    {"disarm": true}                                  disarm: zero commands until the next arm
    {"estop": true}                                   e-stop: the MCU latches it; only an arm resets it

The newest valid datagram wins. A datagram that is not such an object, or carries a non-finite
number, is rejected, counted per reason (the summary's ``udp.rejections``) and logged with its
reason at a bounded rate (nothing already accepted is lost). With no valid datagram for
``udp_timeout_s`` the reference becomes a stop (v = 0, steering held). The mapping to
``(v_r, omega_r)`` is :mod:`jetson.runtime.nav_mapping`'s, shared with the ROS node.

Out: every ``1 / udp_reply_hz`` the input answers the sender of the latest valid datagram (or
``udp_reply_to``) with one datagram::

    {"odom": {"t": 12.34, "x": .., "y": .., "theta": .., "v": .., "yaw_rate": .., "delta": .., "omega": ..,
              "travel": ..},
     "status": {"mode": "armed", "reason": "none", "latched": false, "link_up": true, "reference": "",
                "period_error_us": .., "compute_us": .., "feedback_age_us": .., "missed": 0, "cycles": ..,
                "accepted": .., "rejected": ..}}

(``odom`` is null while the link is down.) Sending never blocks the loop: a full socket buffer
drops the reply (counted as ``replies_dropped``).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from typing import Any

from jetson.config import ConfigError
from jetson.runtime.cycle import CycleRecord
from jetson.runtime.nav_input import NavInput
from jetson.runtime.nav_mapping import (
    OPERATOR_KEYS,
    STEER_TAU_S,
    Rejected,
    VelocityCommand,
    command_from_fields,
)
from jetson.runtime.nav_odometry import OdometryTrack
from jetson.runtime.nav_status import NavStatus, status_fields
from jetson.runtime.settings import ReferenceConfig

__all__ = ["OPERATOR_KEYS", "STEER_TAU_S", "UdpReference", "VelocityCommand", "parse_command",
           "reply_address"]
MAX_DATAGRAMS_PER_POLL = 64


def parse_command(data: bytes, wheelbase: float) -> VelocityCommand:
    """One datagram -> VelocityCommand; :class:`Rejected` (a ValueError) says what is wrong."""
    try:
        obj = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise Rejected("not_json", f"not UTF-8: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise Rejected("not_json", f"not JSON: {exc}") from exc
    except RecursionError as exc:  # nesting deeper than the parser's stack
        raise Rejected("not_json", "JSON nested too deeply") from exc
    except ValueError as exc:  # an integer literal beyond the interpreter's digit limit
        raise Rejected("not_json", f"not JSON: {exc}") from exc
    return command_from_fields(obj, wheelbase)


def reply_address(text: str) -> tuple[str, int] | None:
    """``reference.udp_reply_to`` ("host:port") -> address; None when empty; ConfigError if malformed."""
    if not text:
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"reference.udp_reply_to = {text!r}: expected host:port (e.g. 127.0.0.1:47801)")
    return host, int(port)


def _round(x: float, digits: int = 5) -> float | None:
    return round(x, digits) if x == x else None  # NaN -> null


class UdpReference(NavInput):
    """Non-blocking UDP listener and replier: :meth:`poll` once per cycle, then :meth:`reference`."""

    name = "udp"

    def __init__(self, cfg: ReferenceConfig, wheelbase: float, steer_limit: float,
                 log: Callable[[str], None] = print):
        super().__init__(cfg.udp_timeout_s, steer_limit, log)
        self.reply_to = reply_address(cfg.udp_reply_to)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind((cfg.udp_bind, cfg.udp_port))
        except OSError:
            self.sock.close()
            raise
        self.address = self.sock.getsockname()
        self.L = wheelbase
        self.sender: tuple[str, int] | None = None  # of the latest valid datagram
        self.reply_every_s = 1.0 / cfg.udp_reply_hz if cfg.udp_reply_hz > 0 else 0.0
        self._next_reply_t = 0.0
        self._odometry = OdometryTrack(wheelbase)
        self.replies = 0
        self.replies_dropped = 0

    def close(self) -> None:
        self.sock.close()

    def poll(self, now_ns: int | None = None) -> None:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, sender = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.reject(Rejected("socket", str(exc)), now_ns)
                break
            try:
                cmd = parse_command(data, self.L)
            except Rejected as exc:
                self.reject(exc, now_ns)
                continue
            self.sender = sender
            self.submit(cmd, now_ns)

    def offer(self, rec: CycleRecord, status: Callable[[], NavStatus]) -> None:
        """Every ``1 / udp_reply_hz`` of run time: one reply to ``udp_reply_to`` or the last sender."""
        if not self.reply_every_s or rec.t < self._next_reply_t:
            return
        to = self.reply_to or self.sender
        if to is None:
            return
        self._next_reply_t = rec.t + self.reply_every_s
        st = status()
        try:
            self.sock.sendto(json.dumps(self.reply(rec, st), separators=(",", ":")).encode(), to)
            self.replies += 1
        except (BlockingIOError, InterruptedError):
            self.replies_dropped += 1
        except OSError as exc:  # no route, a bad reply_to host: counted, logged at a bounded rate
            self.replies_dropped += 1
            self.reject(Rejected("reply", f"reply to {to[0]}:{to[1]} not sent: {exc}"))

    def reply(self, rec: CycleRecord, st: NavStatus) -> dict[str, Any]:
        """The reply datagram's object (see the module doc)."""
        odo = self._odometry.sample(st.stamp_ns, rec.x, rec.y, rec.theta, rec.v, rec.delta, rec.omega)
        odom = None if odo is None else {
            "t": _round(rec.t, 4), "x": _round(odo.x), "y": _round(odo.y), "theta": _round(odo.yaw),
            "v": _round(odo.v), "yaw_rate": _round(odo.yaw_rate), "delta": _round(odo.delta),
            "omega": _round(odo.omega), "travel": _round(odo.travel, 4)}
        return {"odom": odom, "status": status_fields(st)}

    def describe(self) -> str:
        host, port = self.address[:2]
        to = f"{self.reply_to[0]}:{self.reply_to[1]}" if self.reply_to else "the sender"
        back = f"; odometry and status to {to} at {1 / self.reply_every_s:g} Hz" if self.reply_every_s else ""
        return f"UDP input on {host}:{port}{back}"

    def arm_hint(self) -> str:
        return '{"arm": true} on the UDP input'

    def counters(self) -> dict[str, Any]:
        out = super().counters()
        out.update(replies=self.replies, replies_dropped=self.replies_dropped)
        return out
