"""What the MCU's echoed command seq says: which commands it has taken, and when they were sent.

Every FEEDBACK carries ``last_cmd_seq``, the seq of the last COMMAND the MCU accepted. From it the
runtime learns the command->feedback latency (send time of that seq, host clock), whether the
first ENABLE command of an armed period has been taken (the MCU is armed on our command, not on
an old one), and whether a RESET has been answered (its e-stop latch can be judged).
"""

from __future__ import annotations

from protocol import CommandFlags

ENABLE, RESET = int(CommandFlags.ENABLE), int(CommandFlags.RESET)  # plain ints (hot path)


class CommandEchoes:
    """Send times by seq, the last echo seen, the first ENABLE and the first RESET seq of a run of them."""

    def __init__(self) -> None:
        self._sent_ns = [0] * 65536
        self._last_echo = -1
        self._arm_seq: int | None = None  # the first ENABLE command of this armed period
        self._reset_seq: int | None = None  # the first RESET command of this reset
        self._connect_seq: int | None = None  # the first seq of this connection

    def reconnect(self, next_seq: int | None = None) -> None:
        """A new connection (its first Command will have ``next_seq``): the next echo is new whatever
        its seq, and only Commands of this connection count as pending."""
        self._last_echo = -1
        self._connect_seq = next_seq

    def pending_since(self, next_seq: int) -> int | None:
        """Send time (host ns) of the oldest Command of this connection not yet echoed; None if every
        one is (or none was sent). A lost Command counts until a later one is echoed."""
        first = self._connect_seq
        if first is None:
            return None
        echo = self._last_echo
        base = (echo + 1) & 0xFFFF if echo >= 0 and _since(first, echo, next_seq) else first
        if base == next_seq & 0xFFFF:
            return None
        return self._sent_ns[base] or None

    def sent(self, seq: int | None, flags: int, now_ns: int) -> None:
        """A command went out with ``seq`` (None: not sent) and ``flags`` at ``now_ns``."""
        if seq is not None:
            self._sent_ns[seq] = now_ns
            if self._connect_seq is None:
                self._connect_seq = seq
        self._arm_seq = (seq if self._arm_seq is None else self._arm_seq) if flags & ENABLE else None
        self._reset_seq = (seq if self._reset_seq is None else self._reset_seq) if flags & RESET else None

    def new_echo(self, echo: int) -> int | None:
        """The send time of ``echo`` if it is a newly echoed seq with a known send time, else None."""
        if echo == self._last_echo:
            return None
        self._last_echo = echo
        return self._sent_ns[echo] or None

    def acked(self, echo: int, next_seq: int) -> tuple[bool, bool]:
        """(the first ENABLE of this armed period was taken, the first RESET of this reset was)."""
        return _since(self._arm_seq, echo, next_seq), _since(self._reset_seq, echo, next_seq)


def _since(first: int | None, echo: int, next_seq: int) -> bool:
    """``echo`` is one of the commands sent since seq ``first`` (mod 2^16)."""
    if first is None:
        return False
    sent = (next_seq - 1 - first) & 0xFFFF
    return (echo - first) & 0xFFFF <= sent
