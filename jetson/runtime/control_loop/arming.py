"""The host's half of the stop contract (PROTOCOL.md 6), written once for ``clmr run`` and the bring-up tools.

Operator requests come from sources (:class:`Source`): the terminal's keys, ``--arm`` at the first
connection, ``clmr reset`` over the local control socket, the Mega itself (its e-stop input and
reset button), and the navigation inputs (UDP, ROS), which are *remote*. :class:`Arming` decides
what each request may do, then hands it to the :class:`~jetson.runtime.control_loop.supervisor.Supervisor`:

* **Stop wins.** Of the requests of one cycle (one datagram, one batch of keys) only the first of
  the highest priority acts: ``estop`` > ``disarm`` > ``reset`` > ``arm``.
* **Stops from anywhere.** Every source may e-stop and disarm, always.
* **Reset is its own act** and never arms: it ends the host's e-stop (Commands stop carrying ESTOP)
  and has the supervisor send RESET, whose first Command is the rising edge the Mega judges.
* **Who may reset or arm.** Local sources always; remote ones only where ``[reference] remote_reset``
  / ``remote_arm`` allow it, and never over a stop that a local source issued (the terminal, the
  control socket, the Mega's input): the stop in force has an :attr:`Arming.owner`.
* **An e-stop reaches the Mega before anything can undo it**: while no Command has carried ESTOP
  since the request, resets and arms are refused.

:meth:`Arming.flags` gives each Command's flags: ESTOP while the host's e-stop stands, RESET while
the supervisor resets, ENABLE when armed, else the stop flags (BRAKE or coast). It also keeps the
Commands' echoes (:class:`~jetson.runtime.control_loop.echoes.CommandEchoes`) and the command-lag and
link-fault supervision (:class:`~jetson.runtime.mcu_link.link_health.LinkHealth`), which trip the supervisor
while it starts or drives. A caller's cycle: :meth:`Arming.connected` on a new connection,
:meth:`Arming.feedback` per Feedback, :meth:`Arming.submit` for the requests, :meth:`Arming.assess`,
:meth:`Arming.flags`, send, :meth:`Arming.sent`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum

from jetson.runtime.control_loop.echoes import CommandEchoes
from jetson.runtime.control_loop.estimator import State
from jetson.runtime.control_loop.supervisor import Mode, Supervisor
from jetson.runtime.mcu_link.link_health import LinkHealth
from protocol import CommandFlags, Feedback, Log, LogCode, ResetSource

ENABLE, RESET, ESTOP = int(CommandFlags.ENABLE), int(CommandFlags.RESET), int(CommandFlags.ESTOP)
KINDS = ("estop", "disarm", "reset", "arm")  # in priority order: a stop wins


class Source(Enum):
    """Where an operator's request came from."""

    TERMINAL = "terminal"  # the keys of clmr run / clmr jog, a bring-up tool's own call
    START = "start"  # --arm, taken at the first connection
    CONTROL = "control"  # clmr reset over the local control socket
    MCU = "mcu"  # the Mega: its e-stop input, its reset button, a latch found at connection
    UDP = "udp"
    ROS = "ros"

    @property
    def remote(self) -> bool:
        """A navigation input: may always stop; may reset or arm only where the config allows it."""
        return self in (Source.UDP, Source.ROS)


@dataclass(frozen=True)
class Request:
    """One operator request: ``kind`` is one of :data:`KINDS`; ``detail`` says who (logged)."""

    kind: str
    source: Source
    detail: str = ""

    def describe(self) -> str:
        return self.source.value + (f" ({self.detail})" if self.detail else "")


def winner(requests: Iterable[Request]) -> Request | None:
    """The request that acts among those of one batch: the first of the highest priority."""
    best: Request | None = None
    for r in requests:
        if r.kind in KINDS and (best is None or KINDS.index(r.kind) < KINDS.index(best.kind)):
            best = r
    return best


@dataclass(frozen=True)
class Permissions:
    """What the remote sources may do besides stopping (``[reference] remote_arm``, ``remote_reset``)."""

    remote_arm: bool = False
    remote_reset: bool = False


class Arming:
    """Requests by source -> the supervisor; the host's e-stop; the flags of each Command."""

    def __init__(self, supervisor: Supervisor, stop_flags: int, health: LinkHealth,
                 permissions: Permissions | None = None, log: Callable[[str], None] = print) -> None:
        self.supervisor = supervisor
        self.health = health
        self.echoes = CommandEchoes()
        self.lag_tripped = False  # this cycle tripped command_lag (the caller flushes its output)
        self._lag_sample: tuple[int, int | None] | None = None  # of the newest Feedback (LinkHealth.check)
        self.stop_flags = stop_flags
        self.permissions = permissions or Permissions()
        self.log = log
        self.estop = False  # Commands carry ESTOP (the host's e-stop stands)
        self.estop_unsent = False  # an e-stop requested that no Command has carried yet
        self.owner: Source | None = None  # who issued the stop in force (an e-stop or a disarm)
        # the Mega's reset button cleared its latch after the newest Feedback was sampled: that
        # Feedback's ESTOP bit is from before the reset (until the next Feedback)
        self._estop_bit_stale = False
        self.refused: dict[str, int] = {}  # refused requests per "kind from source"
        self.last_refusal = ""  # why the last batch's winner was refused ('' if it acted)

    def submit(self, requests: Iterable[Request], t: float, link_up: bool = True) -> Request | None:
        """One batch of requests at run time ``t`` (``link_up``: the link is up now): the winner acts
        if it may (else one line, counted)."""
        r = winner(requests)
        self.last_refusal = ""
        if r is None:
            return None
        why = self.last_refusal = self.refusal(r, link_up)
        if why:
            key = f"{r.kind} from {r.source.value}"
            self.refused[key] = self.refused.get(key, 0) + 1
            self.log(f"runtime: {r.kind} from {r.describe()} refused: {why}")
            return None
        getattr(self, f"_{r.kind}")(r)
        return r

    def refusal(self, r: Request, link_up: bool = True) -> str:
        """Why request ``r`` may not act now ('' if it may)."""
        if r.kind in ("estop", "disarm"):
            return ""
        if r.source.remote:
            allowed = self.permissions.remote_arm if r.kind == "arm" else self.permissions.remote_reset
            if not allowed:
                return f"[reference] remote_{r.kind} is false (a navigation input may only stop)"
            if self.owner is not None and not self.owner.remote:
                return (f"the stop in force was issued by the {self.owner.value}: only a local operator "
                        "may clear it")
        if self.estop_unsent:
            return "the e-stop has not been sent to the MCU yet"
        mode = self.supervisor.mode
        if r.kind == "reset":
            return "" if mode is Mode.ESTOP else "no e-stop is latched"
        if mode is Mode.ESTOP:
            return "the e-stop is latched: reset it first ([r], clmr reset, or the reset button), then arm"
        if not link_up:  # an arm made during an outage is never kept for the link's return
            return "the link is down: arm once it is up"
        return ""

    def _take_owner(self, source: Source) -> None:
        """A stop's issuer; a local one is never replaced by a remote one."""
        if self.owner is None or self.owner.remote:
            self.owner = source

    def _estop(self, r: Request) -> None:
        self.estop = self.estop_unsent = True
        self._take_owner(r.source)

    def _disarm(self, r: Request) -> None:
        self.supervisor.request_disarm()
        self._take_owner(r.source)

    def _reset(self, r: Request) -> None:
        self.estop = False  # the host's e-stop ends; the Mega's latch stays until its RESET edge
        self.supervisor.request_reset(r.describe())

    def _arm(self, r: Request) -> None:
        self.supervisor.request_arm()

    # -- the cycle --------------------------------------------------------------------------------

    def connected(self, next_seq: int) -> None:
        """A new connection: echoes and link counters start afresh."""
        self.echoes.reconnect(next_seq)
        self.health.reconnect()

    def mcu_log(self, log: Log, t: float) -> None:
        """A Log from the Mega: its reset button's reset (``Log(RESET, BUTTON)``) ends the e-stop."""
        if log.code == LogCode.RESET and log.arg == ResetSource.BUTTON:
            # a Feedback read in the same poll before this Log was sampled while still latched: its
            # ESTOP bit must not latch the e-stop again (the operator would have to press twice)
            self._estop_bit_stale = self.supervisor.mcu_reset(t, "the Mega's reset button")

    def feedback(self, fb: Feedback, sampled_ns: int, next_seq: int) -> int | None:
        """One Feedback, sampled at host time ``sampled_ns`` (the MCU clock sync's): the send time of
        the Command it newly echoes (None if none); the link counters and the Commands' lag as of
        that sample noted (a lost Feedback is no lag: stale feedback is the supervisor's)."""
        self._estop_bit_stale = False  # sampled after any reset Log before it
        self.health.feedback(fb.rx_errors, fb.rx_overruns)
        sent = self.echoes.new_echo(fb.last_cmd_seq)
        pending = self.echoes.pending_since(next_seq)
        self._lag_sample = (sampled_ns, pending)
        return sent

    def assess(self, t: float, link_up: bool, age_us: float, s: State | None, next_seq: int,
               now_ns: int) -> Mode:
        """The supervisor's mode for this cycle, with what the MCU's echoes acknowledge and the link's
        health (a ``command_lag`` or ``link_faults`` trip while starting or armed)."""
        sup = self.supervisor
        acked, reset_acked = self.echoes.acked(s.last_cmd_seq, next_seq) if s is not None else (False, False)
        mode = sup.assess(t, link_up, age_us, s, self.estop, mcu_acked=acked, reset_acked=reset_acked,
                          estop_bit_stale=self._estop_bit_stale)
        self.lag_tripped = False
        if link_up and s is not None:
            driving = mode in (Mode.STARTING, Mode.ARMED)
            sample, self._lag_sample = self._lag_sample, None
            trip = self.health.check(now_ns, sample, driving)
            if trip and driving:
                h = self.health
                self.log(f"supervisor: {trip}: " + (
                    f"Commands reach the Mega {h.lag_ms:.0f} ms late (limit {h.limit_ms:g} ms)" if
                    trip == "command_lag" else "the Mega keeps losing frames or bytes (rx_errors "
                    f"{h.rx_errors}, rx_overruns {h.rx_overruns})"))
                sup.trip(trip, t)
                mode = sup.mode
                self.lag_tripped = trip == "command_lag"
        self.observe(mode)
        return mode

    def observe(self, mode: Mode) -> None:
        """After the supervisor's assessment: the stop's owner follows what the MCU and the grant say."""
        if mode is Mode.ESTOP and self.owner is None:
            self.owner = Source.MCU  # latched at the Mega, not by us: its input, or found so
        elif self.supervisor.granted or (mode is Mode.IDLE and self.supervisor.reason == "reset"):
            self.owner = None  # the stop is over: armed again, or the latch was reset

    def flags(self, enable: bool) -> int:
        """This cycle's Command flags: ESTOP while the host's e-stop stands, RESET while resetting."""
        if self.estop:
            return ESTOP
        if self.supervisor.resetting:
            return RESET | self.stop_flags
        return ENABLE if enable else self.stop_flags

    def sent(self, seq: int | None, flags: int, now_ns: int) -> None:
        """A Command went out at ``now_ns`` (``seq`` None: not sent)."""
        self.echoes.sent(seq, flags, now_ns)
        if seq is not None and flags & ESTOP:
            self.estop_unsent = False
