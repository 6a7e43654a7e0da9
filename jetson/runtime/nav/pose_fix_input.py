"""External pose fixes in: UDP JSON and the ROS node's ``/clmr/pose_fix``, as host-stamped fixes.

A fix is a measurement of the robot's pose (the rear axle's centre) in the runtime's frame (the
trajectory's, where the odometry starts: ``odom``) by an outside system: motion capture, GPS-RTK,
UWB, a localiser on a map. UDP: one JSON object per datagram to ``[pose_filter] fix_udp_bind:
fix_udp_port`` (0: off)::

    {"pose": {"x": 1.20, "y": -0.35, "theta": 0.52, "t": 1765900000.123, "cov": [2.5e-5, 2.5e-5, 1e-4]}}

``x``, ``y`` in m, ``theta`` in rad (optional: a fix of the position alone), ``t`` the time of the
measurement on the Unix clock in s (optional: the arrival time; mocap and ROS stamp their
measurements: give it, the filter applies the fix where the robot was then), ``cov`` the
covariance (optional; ``[pose_filter] fix_sigma_m`` / ``fix_sigma_deg`` otherwise): its diagonal
(2 or 3 variances) or the full matrix row-major (4 or 9 numbers), x, y[, theta]. The clocks must
agree (NTP/PTP on both hosts; a ROS header's stamp is the same Unix time).

Every rejection (not JSON, not such an object, a non-finite number, a covariance that is not
symmetric positive definite, a datagram longer than :data:`MAX_DATAGRAM_BYTES`) is counted per
reason and logged at a bounded rate; one poll reads at most :data:`MAX_DATAGRAMS_PER_POLL`.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from jetson.estimation.pose_filter import PoseFilterConfig
from jetson.runtime.nav.nav_input import RejectionLog
from jetson.runtime.nav.nav_mapping import Rejected
from jetson.runtime.nav.nav_stamps import unix_offset_ns

MAX_DATAGRAM_BYTES = 512
MAX_DATAGRAMS_PER_POLL = 16
POSE_FIX_TOPIC = "/clmr/pose_fix"  # geometry_msgs/PoseWithCovarianceStamped
DEFAULT_SIGMA_M = PoseFilterConfig.fix_sigma_m  # a ROS fix without a covariance: the defaults'
DEFAULT_SIGMA_RAD = math.radians(PoseFilterConfig.fix_sigma_deg)


class HostFix(NamedTuple):
    """A pose fix stamped on the host's monotonic clock (ns)."""

    stamp_ns: int
    x: float
    y: float
    theta: float | None
    cov: tuple[tuple[float, ...], ...]
    source: str


def _number(obj: Mapping[str, Any], key: str) -> float:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Rejected("not_number", f"{key} = {v!r} is not a number")
    v = float(v)
    if not math.isfinite(v):
        raise Rejected("nonfinite", f"{key} is not finite")
    return v


def covariance(values: Sequence[Any] | None, n: int, sigma_m: float, sigma_rad: float
               ) -> tuple[tuple[float, ...], ...]:
    """The ``n``x``n`` covariance of a fix from its ``cov`` (diagonal or full, row-major; None: the
    defaults); Rejected unless symmetric positive definite and finite."""
    if values is None:
        d = [sigma_m ** 2, sigma_m ** 2, sigma_rad ** 2][:n]
        return tuple(tuple(d[i] if i == j else 0.0 for j in range(n)) for i in range(n))
    if not isinstance(values, (list, tuple)) or len(values) not in (n, n * n):
        raise Rejected("bad_cov", f"cov needs {n} variances or {n * n} numbers (x, y{', theta' * (n == 3)})")
    nums = [_number({"cov": v}, "cov") for v in values]
    m = ([[nums[i] if i == j else 0.0 for j in range(n)] for i in range(n)] if len(nums) == n
         else [nums[i * n:(i + 1) * n] for i in range(n)])
    if any(abs(m[i][j] - m[j][i]) > 1e-12 * max(1.0, abs(m[i][j])) for i in range(n) for j in range(i)):
        raise Rejected("bad_cov", "cov is not symmetric")
    try:
        np.linalg.cholesky(np.array(m))  # positive definite, or rejected
    except np.linalg.LinAlgError:
        raise Rejected("bad_cov", "cov is not positive definite") from None
    return tuple(tuple(row) for row in m)


def parse_pose_fix(obj: Any, arrival_ns: int, sigma_m: float, sigma_rad: float, source: str = "udp"
                   ) -> HostFix:
    """A decoded ``{"pose": {...}}`` -> HostFix (stamped at ``arrival_ns`` without ``t``); Rejected."""
    if not isinstance(obj, dict) or not isinstance(obj.get("pose"), dict):
        raise Rejected("not_pose", 'expected {"pose": {"x": .., "y": .., "theta": .., "t": .., "cov": [..]}}')
    p = obj["pose"]
    for key in ("x", "y"):
        if key not in p:
            raise Rejected("missing", f"pose.{key} missing")
    x, y = _number(p, "x"), _number(p, "y")
    theta = _number(p, "theta") if p.get("theta") is not None else None
    stamp_ns = arrival_ns
    if p.get("t") is not None:
        stamp_ns = int(round(_number(p, "t") * 1e9)) - unix_offset_ns()
    cov = covariance(p.get("cov"), 2 if theta is None else 3, sigma_m, sigma_rad)
    return HostFix(stamp_ns, x, y, theta, cov, source)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The yaw (rad, about z) of a unit quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def pose_fix_from_ros(msg: Any, sigma_m: float = DEFAULT_SIGMA_M, sigma_rad: float = DEFAULT_SIGMA_RAD
                      ) -> HostFix:
    """A geometry_msgs/PoseWithCovarianceStamped -> HostFix: the stamp (Unix time) on the host's
    monotonic clock, x, y, the yaw, the x, y, yaw block of the 6x6 covariance (all zeros, as many
    publishers leave it: the default sigmas); Rejected if not finite or not positive definite."""
    pose, c = msg.pose.pose, list(msg.pose.covariance)
    q = pose.orientation
    values = [pose.position.x, pose.position.y, q.x, q.y, q.z, q.w]
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise Rejected("nonfinite", "a pose value is not finite")
    block = [c[0], c[1], c[5], c[6], c[7], c[11], c[30], c[31], c[35]] if len(c) == 36 else None
    if block is not None and not any(block):
        block = None
    stamp_ns = int(msg.header.stamp.to_nsec()) - unix_offset_ns() if msg.header.stamp.to_nsec() else \
        time.monotonic_ns()
    return HostFix(stamp_ns, float(pose.position.x), float(pose.position.y), yaw_of(q.x, q.y, q.z, q.w),
                   covariance(block, 3, sigma_m, sigma_rad), "ros")


def pose_fix_datagram(x: float, y: float, theta: float | None, t_unix: float | None,
                      cov: Sequence[float] | None = None) -> bytes:
    """The datagram of one fix (what a mocap bridge sends; :func:`parse_pose_fix`'s inverse)."""
    pose: dict[str, Any] = {"x": x, "y": y}
    if theta is not None:
        pose["theta"] = theta
    if t_unix is not None:
        pose["t"] = t_unix
    if cov is not None:
        pose["cov"] = list(cov)
    return json.dumps({"pose": pose}, separators=(",", ":")).encode()


class PoseFixQueue:
    """Fixes from other threads (the ROS node's callbacks) to the loop: :meth:`put`, :meth:`take`
    (a deque's append and popleft are atomic: no lock)."""

    def __init__(self, maxlen: int = 64):
        self._q: deque[HostFix] = deque(maxlen=maxlen)

    def put(self, fix: HostFix) -> None:
        self._q.append(fix)

    def take(self) -> list[HostFix]:
        out = []
        while self._q:
            out.append(self._q.popleft())
        return out


class PoseFixUdp:
    """The UDP pose-fix input: non-blocking, :meth:`poll` once per cycle."""

    def __init__(self, bind: str, port: int, sigma_m: float, sigma_rad: float,
                 log: Callable[[str], None] = print):
        self.sigma_m, self.sigma_rad = sigma_m, sigma_rad
        self.rejections = RejectionLog(log, "pose-fix")
        self.received = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind((bind, port))
        except OSError:
            self.sock.close()
            raise
        self.address = self.sock.getsockname()

    def poll(self, now_ns: int) -> list[HostFix]:
        """The fixes that arrived since the last poll (rejections counted and logged)."""
        out: list[HostFix] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data = self.sock.recv(MAX_DATAGRAM_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self.rejections.add("recv_error", str(exc), now_ns)
                break
            self.received += 1
            if len(data) > MAX_DATAGRAM_BYTES:
                self.rejections.add("too_long", f"{len(data)} bytes", now_ns)
                continue
            try:
                obj = json.loads(data.decode("utf-8"))
                out.append(parse_pose_fix(obj, time.monotonic_ns(), self.sigma_m, self.sigma_rad))
            except Rejected as exc:
                self.rejections.add(exc.reason, str(exc), now_ns)
            except (UnicodeDecodeError, ValueError, RecursionError) as exc:
                self.rejections.add("not_json", f"not JSON: {exc}", now_ns)
        return out

    def close(self) -> None:
        self.sock.close()
