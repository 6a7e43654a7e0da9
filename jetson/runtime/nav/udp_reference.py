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

and the operator's requests (acted on by the supervisor through :mod:`jetson.runtime.control_loop.arming`,
never a motion by themselves; ``true`` or ``1``, anything else is a counted rejection)::

    {"estop": true}                                   e-stop: the MCU latches it until a reset
    {"disarm": true}                                  disarm: zero commands until the next arm
    {"reset": true, "t": 1765900000.12}               reset an e-stop this input issued (remote_reset)
    {"arm": true, "t": 1765900000.12}                 arm (remote_arm; never over a latched e-stop)

A navigation input may always stop and disarm. It may reset or arm only where ``[reference]
remote_reset`` / ``remote_arm`` allow it (both false by default), and never clears a stop that the
terminal, the control socket or the Mega issued. Of several requests in one datagram the stop wins
(estop > disarm > reset > arm). **Replays**: an arm or reset must carry ``"t"``, the sender's Unix
time in s, within :data:`REQUEST_STAMP_WINDOW_S` of this host's clock and later than the last such
request accepted from anyone: the same bytes sent again (or after a disarm) are rejected
(``unstamped``, ``stale_stamp``, ``replayed``). Stops need no stamp.

The newest valid datagram wins. A datagram longer than :data:`MAX_DATAGRAM_BYTES` is rejected
unread (``too_long``); one that is not such an object, or carries a non-finite number, is
rejected; each rejection is counted per reason (the summary's ``udp.rejections``) and logged with
its reason at a bounded rate (nothing already accepted is lost). With no valid datagram for
``udp_timeout_s`` the reference becomes a stop (v = 0, steering held). One poll reads for at most
:data:`POLL_BUDGET_NS` (and :data:`MAX_DATAGRAMS_PER_POLL` datagrams): under a flood the rest waits
for the next cycle, and the fixed-rate loop keeps its deadlines. A JSON Twist's ``angular.z`` is
always a yaw rate (TEB's steering-angle convention is the ROS node's parameter). The mapping to
``(v_r, omega_r)`` is :mod:`jetson.runtime.nav.nav_mapping`'s, shared with the ROS node.

Out: every ``1 / udp_reply_hz`` the input answers the sender of the latest valid datagram (or
``udp_reply_to``, resolved once at start to an IPv4 address) with one datagram::

    {"odom": {"t": 12.34, "stamp": 1765900000.123456, "x": .., "y": .., "theta": .., "v": .., "yaw_rate": ..,
              "delta": .., "omega": .., "travel": ..},
     "status": {"mode": "armed", "reason": "none", "latched": false, "link_up": true, "reference": "",
                "period_error_us": .., "compute_us": .., "period_error_max_us": .., "compute_max_us": ..,
                "feedback_age_us": .., "missed": 0, "cycles": .., "accepted": .., "rejected": ..}}

(``odom`` is null while the link is down; ``t`` is the run time of the cycle, ``stamp`` the
measurement's time on the Unix clock in s, as /odom's header; the ``*_max_us`` are the largest
since the previous reply.) Sending never blocks the loop: a full socket buffer drops the reply
(``replies_dropped``); a send error is counted as ``replies_failed`` (logged at a bounded rate).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from typing import Any, cast

from jetson.config import ConfigError
from jetson.runtime.configuration.settings import ReferenceConfig
from jetson.runtime.control_loop.cycle import CycleRecord
from jetson.runtime.nav.nav_input import NavInput
from jetson.runtime.nav.nav_mapping import (
    OPERATOR_KEYS,
    STEER_TAU_S,
    Rejected,
    VelocityCommand,
    command_from_fields,
)
from jetson.runtime.nav.nav_odometry import OdometryTrack
from jetson.runtime.nav.nav_stamps import rounded, wall_ns
from jetson.runtime.nav.nav_status import LoopWindow, NavStatus, status_fields

__all__ = ["OPERATOR_KEYS", "STEER_TAU_S", "UDP_ARM_HINT", "UdpReference", "VelocityCommand", "parse_command",
           "reply_address"]
MAX_DATAGRAMS_PER_POLL = 64
MAX_DATAGRAM_BYTES = 512  # a longer datagram is rejected before decoding (the largest command is ~120 B)
POLL_BUDGET_NS = 200_000  # one poll reads for at most this long; the rest waits for the next cycle
UDP_ARM_HINT = '{"arm": true, "t": <Unix time>} on the UDP input, where [reference] remote_arm = true'
REQUEST_STAMP_WINDOW_S = 1.0  # an arm or reset stamped further from this host's clock is rejected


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
    """``reference.udp_reply_to`` ("host:port") -> an IPv4 socket address, resolved once (never in
    the loop); None when empty; ConfigError naming the key if malformed or not resolvable to IPv4."""
    if not text:
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"reference.udp_reply_to = {text!r}: expected host:port (e.g. 127.0.0.1:47801)")
    try:
        info = socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"reference.udp_reply_to = {text!r}: no IPv4 address for {host!r} ({exc})"
                          ) from None
    addr = cast("tuple[str, int]", info[0][4])  # AF_INET's (address, port)
    return addr[0], addr[1]


def _round(x: float, digits: int = 5) -> float | None:
    return rounded(x, digits)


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
        self.replies_failed = 0
        self.clock = time.monotonic_ns  # the poll's time budget is measured on it
        self.wall = time.time  # the requests' stamps are compared with it
        self._last_stamp = -float("inf")  # of the last arm or reset accepted
        self._window = LoopWindow()  # the worst cycle between two replies

    def close(self) -> None:
        self.sock.close()

    def poll(self, now_ns: int | None = None) -> None:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        end = self.clock() + POLL_BUDGET_NS
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, sender = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)  # a longer one arrives cut
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.reject(Rejected("socket", str(exc)), now_ns)
                break
            self._take(data, sender, now_ns)
            if self.clock() >= end:
                break  # the budget is spent: what waits is read in the next cycle

    def _take(self, data: bytes, sender: tuple[str, int], now_ns: int) -> None:
        """One datagram: accepted, or rejected (one too long is never decoded)."""
        if len(data) > MAX_DATAGRAM_BYTES:
            self.reject(Rejected("too_long", f"datagram longer than {MAX_DATAGRAM_BYTES} bytes"), now_ns)
            return
        try:
            cmd = parse_command(data, self.L)
            if cmd.request in ("arm", "reset"):
                self._check_stamp(cmd.stamp)
        except Rejected as exc:
            self.reject(exc, now_ns)
            return
        self.sender = sender
        self.submit(cmd, now_ns)

    def _check_stamp(self, stamp: float | None) -> None:
        """An arm or reset must be stamped near now and after the last one accepted (replay guard)."""
        if stamp is None:
            raise Rejected("unstamped", "an arm or reset needs \"t\": the sender's Unix time in s")
        off = stamp - self.wall()
        if abs(off) > REQUEST_STAMP_WINDOW_S:
            raise Rejected("stale_stamp", f"'t' is {off:+.3f} s from this host's clock (allowed: "
                                          f"+-{REQUEST_STAMP_WINDOW_S:g} s)")
        if stamp <= self._last_stamp:
            raise Rejected("replayed", f"'t' {stamp:.6f} is not after the last accepted request's")
        self._last_stamp = stamp

    def offer(self, rec: CycleRecord, status: Callable[[], NavStatus]) -> None:
        """Every ``1 / udp_reply_hz`` of run time: one reply to ``udp_reply_to`` or the last sender."""
        self._window.add(rec.period_error_us, rec.compute_us)
        if not self.reply_every_s or rec.t < self._next_reply_t:
            return
        to = self.reply_to or self.sender
        if to is None:
            return
        self._next_reply_t = rec.t + self.reply_every_s
        st = self._window.into(status())
        try:
            self.sock.sendto(json.dumps(self.reply(rec, st), separators=(",", ":")).encode(), to)
            self.replies += 1
        except (BlockingIOError, InterruptedError):
            self.replies_dropped += 1
        except OSError as exc:  # no route, unreachable: counted, logged at a bounded rate (not a rejection)
            self.replies_failed += 1
            self.output_failed("reply", f"reply to {to[0]}:{to[1]} not sent: {exc}")

    def reply(self, rec: CycleRecord, st: NavStatus) -> dict[str, Any]:
        """The reply datagram's object (see the module doc)."""
        odo = self._odometry.sample(st.stamp_ns, rec.x, rec.y, rec.theta, rec.v, rec.delta, rec.omega,
                                     (rec.var_x, rec.var_y, rec.var_theta))
        odom = None if odo is None else {
            "t": _round(rec.t, 4), "stamp": _round(wall_ns(odo.stamp_ns) * 1e-9, 6) if odo.stamp_ns else None,
            "x": _round(odo.x), "y": _round(odo.y), "theta": _round(odo.yaw),
            "v": _round(odo.v), "yaw_rate": _round(odo.yaw_rate), "delta": _round(odo.delta),
            "omega": _round(odo.omega), "travel": _round(odo.travel, 4)}
        return {"odom": odom, "status": status_fields(st)}

    def describe(self) -> str:
        host, port = self.address[:2]
        to = f"{self.reply_to[0]}:{self.reply_to[1]}" if self.reply_to else "the sender"
        back = f"; odometry and status to {to} at {1 / self.reply_every_s:g} Hz" if self.reply_every_s else ""
        return f"UDP input on {host}:{port}{back}"

    def arm_hint(self) -> str:
        return UDP_ARM_HINT

    def counters(self) -> dict[str, Any]:
        out = super().counters()
        out.update(replies=self.replies, replies_dropped=self.replies_dropped,
                   replies_failed=self.replies_failed)
        return out
