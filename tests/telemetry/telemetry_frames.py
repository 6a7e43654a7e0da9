"""Test helpers: real telemetry frames (``protocol.Encoder``) on a real pty, and what must arrive.

The pty plays the Mega's Serial1 (or the SIL device's relay port): the test writes frames on the
master side, the forwarder opens the slave path with pyserial.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from pathlib import Path

from protocol import Encoder, Status, TelemetryControl, TelemetryState
from protocol.flags import RunMode, StopReason
from protocol.messages import spec_of
from tests.support import pty

FORWARDER_DIR = Path(__file__).resolve().parents[2] / "esp32"
if str(FORWARDER_DIR) not in sys.path:
    sys.path.insert(0, str(FORWARDER_DIR))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def messages(i: int) -> tuple[TelemetryState, TelemetryControl]:
    """Both halves of sample i (deterministic values that differ per sample and per field)."""
    t = i * 0.02
    state = TelemetryState(sample=i, t_ms=20 * i, x=math.cos(t), y=math.sin(t),
                           theta=t + 0.5, v=0.5 + 0.001 * i, omega=-0.01 * i, delta=0.1 * math.sin(3 * t),
                           x_r=2 * math.cos(t), y_r=2 * math.sin(t), v_r=0.5, omega_r=0.25,
                           duty_drive=i % 201 - 100, duty_steer=100 - 7 * i % 201)
    status = int(Status.ARMED) if i % 7 else int(Status.ARMED | Status.ESTOP)
    control = TelemetryControl(sample=i, e_v=0.01 * i, e_omega=-0.002 * i,
                               torque_drive=1.5 + 0.01 * i, torque_steer=-0.3, k1_v=50 + i, k1_omega=40.0,
                               k2_v=10.0 + 0.5 * i, k2_omega=9.0, eps_hat=0.001 * i,
                               period_error_us=(i % 50) - 25, compute_us=300 + i % 100,
                               deadline_misses=i // 100, battery_mv=12400 - i % 1000, status=status,
                               faults=i % 3, mode=mode_reason(i)[0], reason=mode_reason(i)[1])
    return state, control


def mode_reason(i: int) -> tuple[RunMode, StopReason]:
    """Sample i's (mode, reason): samples 0 .. len(RunMode) * len(StopReason) - 1 carry every pair."""
    return list(RunMode)[i % len(RunMode)], list(StopReason)[i // len(RunMode) % len(StopReason)]


def frames(i: int) -> bytes:
    """Both frames of sample i, stamped by one sender's encoder with seq 2i and 2i + 1."""
    encoder = Encoder(first_seq=2 * i)
    return b"".join(encoder.encode(m) for m in messages(i))


def expected(i: int) -> dict:
    """The database record of sample i (floats as f32, so compare with :func:`close`): every field
    of the protocol's two telemetry messages, battery in V, the duties as fractions, armed and estop
    from the status bits."""
    state, control = messages(i)
    rec = {"i": i, "t": state.t_ms / 1000.0}
    for msg, skip in ((state, ("sample", "t_ms")), (control, ("sample",))):
        for field in spec_of(msg).fields:
            value = getattr(msg, field.name)
            if field.name in skip:
                continue
            if field.name == "battery_mv":
                rec["battery_v"] = value / 1000.0
            elif field.name in ("duty_drive", "duty_steer"):
                rec[field.name] = value / 100.0                 # whole percent on the wire, a fraction stored
            else:
                rec[field.name] = f32(value) if field.kind == "f32" else int(value)
    rec["armed"] = bool(control.status & Status.ARMED)
    rec["estop"] = bool(control.status & Status.ESTOP)
    return rec


def close(got: dict, want: dict) -> bool:
    """Same keys; numbers equal within f32 precision (the forwarder sends 8 significant digits)."""
    if set(got) != set(want):
        return False
    for k, w in want.items():
        g = got[k]
        if isinstance(w, bool) or isinstance(w, int) and not isinstance(g, float):
            if g != w:
                return False
        elif not math.isclose(g, w, rel_tol=1e-7, abs_tol=1e-12):
            return False
    return True


class Pty(pty.Pty):
    """The shared raw pty (``path`` is the side the forwarder opens) that also plays samples."""

    def play(self, first: int, count: int, rate_hz: float) -> None:
        """Write samples first..first+count-1 in real time at ``rate_hz``."""
        t0 = time.monotonic()
        for k in range(count):
            delay = t0 + k / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # paces the stream
            self.write(frames(first + k))


def in_process(pty: Pty, url: str, token: str, robot: str = "clmr-01", port: str = "", **settings):
    """The forwarder in host mode in this process (so its counters can be read), on ``pty``
    (or on ``port``, a path that leads to it)."""
    import fwd_host

    port = port or pty.path
    fwd = fwd_host.start(dict({"database_url": url, "robot": robot, "auth": {"token": token},
                               "serial": {"port": port}}, **settings))
    if not fwd.wait_open():
        fwd.stop(drain_ms=0)
        raise RuntimeError(f"the forwarder did not open {port}")
    return fwd

