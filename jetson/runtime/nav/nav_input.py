"""The navigation input the runtime polls: the newest command, its timeout, the operator's requests.

:class:`NavInput` is what the loop sees of a navigation stack, whatever carries it (the UDP/JSON
input of :mod:`jetson.runtime.nav.udp_reference`, the ROS node's ``/cmd_vel`` subscriber of
:mod:`jetson.ros`). Once per cycle the runtime calls :meth:`~NavInput.poll`, takes the operator's
requests (:meth:`~NavInput.take_requests`: ``arm``, ``disarm``, ``estop``), asks for the reference
(:meth:`~NavInput.reference`) and hands the cycle's record out (:meth:`~NavInput.offer`, which must
never block: an input that sends does so at its own rate or through its own thread).

:meth:`~NavInput.submit` and :meth:`~NavInput.reject` may be called from any thread (rospy runs its
callbacks on threads of its own): the shared state is guarded by one lock, held for a few
assignments. With no command for ``timeout_s`` the reference is a stop (v = 0, steering held): the
robot brakes to rest and stays armed. A rejected command is counted per reason (the run's summary)
and logged with its reason at most once per :data:`LOG_EVERY_S` per reason.

A source other than ``udp`` (the ROS node's ``ros``) registers a factory with :func:`register`
before the runtime is built; :func:`make_input` then builds it from the config.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

from jetson.config import ConfigError
from jetson.runtime.control_loop.cycle import CycleRecord
from jetson.runtime.nav.nav_mapping import Rejected, VelocityCommand, steer_reference
from jetson.runtime.nav.nav_status import NavStatus

if TYPE_CHECKING:
    from jetson.runtime.nav.pose_fix_input import HostFix

LOG_EVERY_S = 5.0  # at most one log line per rejection reason per this long
_FACTORIES: dict[str, Callable[..., NavInput]] = {}


class BoundedLog:
    """Lines by key: each key's first line at once, then at most one every ``every_s`` (with the
    count of those left out since)."""

    def __init__(self, every_s: float = LOG_EVERY_S):
        self.every_ns = int(every_s * 1e9)
        self._next_ns: dict[str, int] = {}
        self._unlogged: dict[str, int] = {}

    def line(self, key: str, text: str, now_ns: int) -> str:
        """The line to log now for ``key`` ('' while its interval runs)."""
        if now_ns < self._next_ns.get(key, -(1 << 62)):
            self._unlogged[key] = self._unlogged.get(key, 0) + 1
            return ""
        more = self._unlogged.pop(key, 0)
        self._next_ns[key] = now_ns + self.every_ns
        return f"{text} (+{more} more since the last line)" if more else text


class RejectionLog:
    """Rejections counted per reason; each reason logged at once, then at most every ``every_s``.

    ``what`` names the kind of event in the line: ``rejected`` for commands, ``output failed``
    for what an input could not send out (its own counters, never counted as rejections)."""

    def __init__(self, log: Callable[[str], None], name: str, every_s: float = LOG_EVERY_S,
                 what: str = "rejected"):
        self.log, self.name, self.what = log, name, what
        self._lines = BoundedLog(every_s)
        self.counts: dict[str, int] = {}
        self.last_error = ""

    def add(self, reason: str, detail: str, now_ns: int) -> None:
        line = self.count(reason, detail, now_ns)
        if line:
            self.log(line)

    def count(self, reason: str, detail: str, now_ns: int) -> str:
        """Count one rejection; the line to log now ('' while its reason's interval runs)."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.last_error = detail
        text = f"runtime: {self.name} input: {self.what} ({reason}): {detail}"
        return self._lines.line(reason, text, now_ns)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def batch_requests(requests: list[str]) -> list[str]:
    """The operator's requests of one batch, consecutive duplicates dropped (a flood of
    ``{"arm": true}`` is one request); which of them acts is
    :func:`jetson.runtime.control_loop.arming.winner`'s choice (a stop wins)."""
    return [r for i, r in enumerate(requests) if i == 0 or requests[i - 1] != r]


class NavSource(Protocol):
    """What the runtime (:mod:`jetson.runtime.control_loop.runner`, :mod:`jetson.runtime.run_command`) uses of
    its navigation input, once per cycle from the loop's thread; :class:`NavInput` and its transports
    (the UDP input, the ROS node's) are the ones."""

    name: str  # the input's name: the summary's key, its log lines' ("udp", "ros")
    accepted: int  # commands accepted so far
    timeout_ns: int  # no command for this long: the reference is a stop

    @property
    def rejected(self) -> int:
        """Commands rejected so far."""

    def poll(self, now_ns: int) -> None:
        """Read what arrived."""

    def take_requests(self) -> list[str]:
        """The operator's requests received since the last call, oldest first."""

    def take_pose_fixes(self) -> list[HostFix]:
        """The pose fixes received since the last call (the ROS node's /clmr/pose_fix), oldest first."""

    def reference(self, now_ns: int, delta: float) -> tuple[float, float, str]:
        """(v_r, omega_r, why-stopped) for the measured steering angle ``delta``."""

    def offer(self, rec: CycleRecord, status: Callable[[], NavStatus]) -> None:
        """This cycle's record out; never blocks."""

    def describe(self) -> str:
        """One line for the run's plan."""

    def arm_hint(self) -> str:
        """How an operator arms the robot through this input."""

    def counters(self) -> dict[str, Any]:
        """For the run's summary."""

    def close(self) -> None:
        """Release the transport."""


class NavInput:
    """Thread-safe holder of the newest navigation command (subclasses feed it; see module doc)."""

    name = "nav"

    def __init__(self, timeout_s: float, steer_limit: float, log: Callable[[str], None] = print):
        self.timeout_ns = int(timeout_s * 1e9)
        self.limit = steer_limit
        self._lock = threading.Lock()
        self.requests: list[str] = []  # operator's requests received, for the runtime to take
        self.latest: VelocityCommand | None = None
        self.latest_ns = 0
        self.accepted = 0
        self.timeouts = 0
        self.rejections = RejectionLog(log, self.name)
        self.output_failures = RejectionLog(log, self.name, what="output failed")  # sends, publishes
        self._timed_out = True

    # -- fed by the transport (any thread) ---------------------------------------------------------

    def submit(self, cmd: VelocityCommand, now_ns: int | None = None) -> None:
        """An accepted command (a motion, or an operator's request)."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self.accepted += 1
            if cmd.request:
                self.requests.append(cmd.request)
                if cmd.request in ("arm", "reset"):
                    return  # not a motion: the last motion command stands
            self.latest, self.latest_ns = cmd, now_ns
            self._timed_out = False

    def request(self, name: str) -> None:
        """An operator's request by name (``estop``, ``disarm``, ``reset``, ``arm``)."""
        self.submit(VelocityCommand(0.0, None, None, stop=True, request=name))

    def reject(self, exc: Rejected, now_ns: int | None = None) -> None:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:  # counted under the lock, logged after it (a slow log never holds the loop)
            line = self.rejections.count(exc.reason, str(exc), now_ns)
        if line:
            self.rejections.log(line)

    def output_failed(self, reason: str, detail: str, now_ns: int | None = None) -> None:
        """Something this input could not send out (a reply, a publication): counted per reason
        (``output_failures`` in the summary), logged at a bounded rate; never a rejection."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            line = self.output_failures.count(reason, detail, now_ns)
        if line:
            self.output_failures.log(line)

    # -- polled by the runtime's loop -------------------------------------------------------------

    def poll(self, now_ns: int) -> None:
        """Read what arrived (a transport that receives on its own threads has nothing to do)."""

    def take_requests(self) -> list[str]:
        """The operator's requests received since the last call, oldest first (:func:`batch_requests`)."""
        with self._lock:
            out, self.requests = self.requests, []
        return batch_requests(out)

    def take_pose_fixes(self) -> list[HostFix]:
        """The pose fixes received since the last call (none: a transport without them)."""
        return []

    def stale(self, now_ns: int) -> bool:
        with self._lock:
            fresh = self.latest is not None and now_ns - self.latest_ns <= self.timeout_ns
            if not fresh and not self._timed_out:
                self._timed_out = True
                self.timeouts += 1
        return not fresh

    def reference(self, now_ns: int, delta: float) -> tuple[float, float, str]:
        """(v_r, omega_r, why-stopped) for the measured steering angle ``delta``; why is '' when live."""
        if self.stale(now_ns):
            return 0.0, 0.0, f"{self.name}_timeout"
        cmd = self.latest
        if cmd is None:
            return 0.0, 0.0, f"{self.name}_timeout"
        v, omega = steer_reference(cmd, delta, self.limit)
        return v, omega, f"{self.name}_stop" if cmd.stop else ""

    def offer(self, rec: CycleRecord, status: Callable[[], NavStatus]) -> None:
        """This cycle's record (``status()`` builds the rest on demand); must not block."""

    def describe(self) -> str:
        """One line for the run's plan: where the commands come from."""
        return f"{self.name} input"

    def arm_hint(self) -> str:
        """How an operator arms the robot through this input (for the run's announcement)."""
        return f"an arm request on the {self.name} input"

    def counters(self) -> dict[str, Any]:
        """For the run's summary: accepted, rejected (and per reason), timeouts."""
        with self._lock:
            out = {"accepted": self.accepted, "rejected": self.rejections.total, "timeouts": self.timeouts,
                   "rejections": dict(self.rejections.counts)}
            if self.output_failures.counts:
                out["output_failures"] = dict(self.output_failures.counts)
            return out

    @property
    def rejected(self) -> int:
        return self.rejections.total

    @property
    def last_error(self) -> str:
        return self.rejections.last_error

    def close(self) -> None:
        """Release the transport."""


def register(source: str, factory: Callable[..., NavInput]) -> None:
    """``factory(cfg, log) -> NavInput`` for ``[reference] source = <source>`` (e.g. the ROS node)."""
    _FACTORIES[source] = factory


def make_input(source: str, cfg: Any, log: Callable[[str], None]) -> NavInput | None:
    """The registered input of ``source``; ConfigError when the source needs one nobody registered."""
    factory = _FACTORIES.get(source)
    if factory is None:
        raise ConfigError(f"reference.source = {source!r} needs its navigation node: run 'clmr {source}' "
                          f"(or 'clmr sil --{source}')")
    return factory(cfg, log)
