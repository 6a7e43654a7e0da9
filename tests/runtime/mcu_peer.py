"""The Mega's side of the runtime's link, scripted over a pty (``tests.support.pty.ProtocolPeer``).

Its own module (not a test module) so that the link tests and the bad-input tests share it.
"""

from __future__ import annotations

import time

from jetson.runtime.configuration.settings import LinkConfig
from jetson.runtime.control_loop.rates import rate_table
from jetson.runtime.mcu_link.link import Link
from protocol import Config, ConfigAck, Hello

RATES = rate_table(100, telemetry_hz=0, watchdog_ms=100, stale_ms=50, dead_ms=200)


def make_link(peer, rates=RATES, **cfg) -> Link:
    """The runtime's link on the peer's port, with short handshake and backoff times."""
    settings = {"handshake_timeout_s": 0.05, "backoff_initial_s": 0.01, "backoff_max_s": 0.05, **cfg}
    return Link(peer.path, LinkConfig(**settings), rates, 2048, 2048, log=lambda m: None)


def pump(link, peer, answer, seconds=1.0, until=None) -> list:
    """Poll the link and let ``answer(msg)`` reply to each host message (a list of messages or raw
    frames), until ``until()`` or ``seconds`` passed; returns what the link delivered."""
    got = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        got += link.poll()
        for m in peer.messages():
            for out in answer(m) or ():
                peer.write(out) if isinstance(out, bytes) else peer.send(out)
        if until is not None and until():
            break
        time.sleep(0.002)  # the pump's poll period
    return got


def good_mcu(m) -> list:
    """A Mega that answers Hello and acknowledges any Config as applied."""
    if isinstance(m, Hello):
        return [Hello(fw_minor=1)]
    if isinstance(m, Config):
        return [ConfigAck(watchdog_ms=m.watchdog_ms, feedback_period_us=m.feedback_period_us,
                          pwm_hz=m.pwm_hz, drive_cpr=m.drive_cpr, steer_cpr=m.steer_cpr,
                          telemetry_relay=m.telemetry_relay, result=0)]
    return []
