"""The jog's keys and its set point: bytes from a terminal -> key names -> duties, pure logic.

Keys: ``w``/up forward, ``s``/down back, ``a``/left steer left, ``d``/right steer right (each key
press, or its auto-repeat while held, keeps its channel going for ``timeout_s``), ``x`` stop,
space e-stop, ``r`` reset the e-stop (it never arms), Enter arm, ``q`` quit. Arrow keys come as
``ESC [ A``..``D`` (or ``ESC O A``..``D`` in a terminal's application mode).
"""

from __future__ import annotations

from dataclasses import dataclass

ARROWS = {b"A": "up", b"B": "down", b"C": "right", b"D": "left"}
LETTERS = {b"w": "up", b"s": "down", b"a": "left", b"d": "right", b" ": "estop", b"x": "stop", b"r": "reset",
           b"\r": "arm", b"\n": "arm", b"q": "quit", b"\x04": "quit"}  # Ctrl-D: quit as well
MOVES = {"up": ("drive", 1), "down": ("drive", -1), "left": ("steer", 1), "right": ("steer", -1)}
HELP = ("keys: w/up forward, s/down back, a/left steer left, d/right steer right (held: keeps going), "
        "x stop, space E-STOP, r reset the e-stop, Enter arm, q quit")


class KeyReader:
    """Bytes -> key names; an escape sequence split across reads is kept for the next one."""

    def __init__(self) -> None:
        self._pending = b""

    def feed(self, data: bytes) -> list[str]:
        buf, out = self._pending + data, []
        i = 0
        while i < len(buf):
            c = buf[i:i + 1]
            if c == b"\x1b":
                if buf[i + 1:i + 2] not in (b"", b"[", b"O"):
                    i += 1  # a lone Esc key: ignored, the next key counts
                    continue
                if len(buf) - i < 3:
                    break  # the rest of the sequence is still on its way
                if buf[i + 2:i + 3] in ARROWS:
                    out.append(ARROWS[buf[i + 2:i + 3]])
                i += 3
                continue
            key = LETTERS.get(c.lower())
            if key is not None:
                out.append(key)
            i += 1
        self._pending = buf[i:]
        return out


@dataclass
class Jog:
    """The set point: each channel's duty and until when it holds (host seconds)."""

    drive_duty: float
    steer_duty: float
    timeout_s: float
    drive: float = 0.0
    steer: float = 0.0
    drive_until: float = 0.0
    steer_until: float = 0.0

    def press(self, key: str, now: float) -> None:
        """A movement key: its channel at its duty until ``now + timeout_s``; ``stop``: both zero."""
        if key == "stop":
            self.halt()
            return
        channel, sign = MOVES[key]
        if channel == "drive":
            self.drive, self.drive_until = sign * self.drive_duty, now + self.timeout_s
        else:
            self.steer, self.steer_until = sign * self.steer_duty, now + self.timeout_s

    def halt(self) -> None:
        self.drive = self.steer = 0.0
        self.drive_until = self.steer_until = 0.0

    def duties(self, now: float) -> tuple[float, float]:
        """The duties now: a channel whose key has not come for ``timeout_s`` is zero."""
        if now >= self.drive_until:
            self.drive = 0.0
        if now >= self.steer_until:
            self.steer = 0.0
        return self.drive, self.steer
