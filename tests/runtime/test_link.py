"""The link manager over a real pseudo-terminal, against a scripted peer playing the Mega."""

from __future__ import annotations

import time

import pytest
from mcu_peer import good_mcu, make_link, pump

from jetson.runtime.control_loop.rates import rate_table
from jetson.runtime.mcu_link.link import LinkState
from protocol import Command, Config, ConfigAck, ConfigResult, Feedback, Hello, Status, encode
from tests.support.waiting import wait_for

pytestmark = pytest.mark.timeout(20)


def test_handshake_then_feedback_through_garbage(peer):
    link = make_link(peer)
    pump(link, peer, good_mcu, until=lambda: link.up)
    assert link.up and link.peer.fw_minor == 1 and link.applied.watchdog_ms == 100
    assert link.config_message().feedback_period_us == 10000
    first = peer.frame(Feedback(mcu_time_us=10, drive_count=5))
    truncated = peer.frame(Feedback(mcu_time_us=20, drive_count=6))[:-3] + b"\x00"
    last = peer.frame(Feedback(mcu_time_us=30, drive_count=7))
    peer.write(b"\x13\x37garbage\x00" + first + bytes([0x55] * 80) + b"\x00" + truncated + last)
    got: list = []  # until both whole Feedbacks are in: a fixed 0.2 s could reach dead_ms
    wait_for(lambda: got.extend(link.poll()) or sum(isinstance(m, Feedback) for m in got) >= 2, 1.0,
             "the two whole Feedbacks", period_s=0.002)
    assert [m.drive_count for m in got + link.poll() if isinstance(m, Feedback)] == [5, 7]
    st = link.decoder.stats
    assert st.framing_errors + st.crc_errors >= 2 and link.up  # counted, not fatal
    seq = link.send(Command(drive_duty=100, flags=1))
    got = []
    wait_for(lambda: got.extend(peer.messages()) or any(isinstance(m, Command) for m in got), 1.0,
             "the command at the peer")
    assert [(m.seq, m.drive_duty) for m in got + peer.messages() if isinstance(m, Command)] == [(seq, 100)]


def test_incompatible_peer_is_refused_and_not_retried(peer):
    link = make_link(peer)
    pump(link, peer, lambda m: [encode(Hello(protocol_version=9), version=9)] if isinstance(m, Hello) else [],
         seconds=0.3)
    assert not link.up and link.fatal and "v9" in link.fatal
    assert link.stats.incompatible == 1 and link.stats.opens == 1  # no reconnect storm


def test_silent_peer_times_out_retries_and_reopens_with_backoff(peer):
    link = make_link(peer, handshake_retries=2)
    hellos = []
    pump(link, peer, lambda m: hellos.append(m) if isinstance(m, Hello) else None, seconds=0.6)
    assert not link.up
    assert link.stats.handshake_timeouts >= 2 and link.stats.opens >= 2
    assert len(hellos) >= 4  # two attempts per opening


def test_busy_mcu_is_disarmed_before_the_config_is_retried(peer):
    link = make_link(peer)
    seen = []

    def busy_once(m):
        seen.append(m)
        if isinstance(m, Config) and sum(isinstance(x, Config) for x in seen) == 1:
            return [ConfigAck(result=int(ConfigResult.BUSY))]
        return good_mcu(m)

    pump(link, peer, busy_once, until=lambda: link.up)
    assert link.up
    kinds = [type(m).__name__ for m in seen]
    first_config = kinds.index("Config")
    assert "Command" in kinds[first_config:] and kinds.count("Config") == 2
    cmd = next(m for m in seen if isinstance(m, Command))
    assert cmd.flags == 0  # a zero command without ENABLE disarms


def test_dead_link_and_vanished_port_close_and_retry_without_raising(peer):
    rates = rate_table(100, telemetry_hz=0, watchdog_ms=100, stale_ms=50, dead_ms=60)
    link = make_link(peer, rates, dead_after_ms=60)
    pump(link, peer, good_mcu, until=lambda: link.up)
    assert link.up
    pump(link, peer, lambda m: None, seconds=0.15)  # the MCU goes quiet
    assert link.stats.disconnects == 1 and "no valid frame" in link.stats.last_error
    pump(link, peer, good_mcu, until=lambda: link.up)
    assert link.up and link.stats.reconnects == 1
    peer.close()  # the port vanishes: the pts node is gone

    def closed_and_retried() -> bool:
        assert link.poll() == []  # never a message, never a raise
        return link.stats.disconnects == 2 and link.stats.open_failures >= 1
    wait_for(closed_and_retried, 1.0, lambda: f"the close and a failed reopen ({link.stats})", period_s=0.005)
    assert not link.up and link.stats.disconnects == 2
    assert link.stats.open_failures >= 1 and link.state is LinkState.CLOSED


def test_an_mcu_that_restarts_behind_the_open_port_is_handshaken_again(peer):
    link = make_link(peer)
    pump(link, peer, good_mcu, until=lambda: link.up)
    seen = int(Status.HOST_SEEN)
    peer.send(Feedback(mcu_time_us=100, status=seen))
    time.sleep(0.06)  # the point: a Feedback read past the grace after the handshake (a wait of that time)
    assert [m.status for m in pump(link, peer, good_mcu, seconds=0.05)] == [seen] and link.up
    hellos = []

    def restarted(m):
        if isinstance(m, Hello):
            hellos.append(m)
        return good_mcu(m)

    peer.send(Feedback(mcu_time_us=5, status=0))  # rebooted: no HOST_SEEN
    pump(link, peer, restarted, seconds=0.5, until=lambda: link.up and hellos)
    assert hellos and link.up and link.stats.mcu_restarts == 1 and link.stats.reconnects == 1
    assert link.stats.opens == 1  # without closing the port


def test_a_peer_that_stops_reading_never_holds_the_sender(peer):
    """The OS's buffer toward a peer that no longer reads fills up: each send then returns at once,
    not sent and counted (pyserial's non-blocking write would retry in a busy loop until the peer
    read), and once the peer reads again a Command goes through whole."""
    link = make_link(peer)
    pump(link, peer, good_mcu, until=lambda: link.up)
    refused, slowest = 0, 0.0
    for _ in range(50_000):  # a pty holds a few tens of kB: full long before this
        t0 = time.perf_counter()
        seq = link.send(Command(drive_duty=0, flags=0))
        slowest = max(slowest, time.perf_counter() - t0)
        if seq is None:
            refused += 1
            if refused >= 5:
                break
    assert refused >= 5, "the buffer never filled"
    assert link.stats.partial_writes >= refused and link.stats.write_errors == 0
    assert slowest < 0.5  # a syscall's time, not a wait for the peer
    while peer.read():  # the peer reads again
        pass
    seq = link.send(Command(drive_duty=123, flags=0))
    got: list = []
    wait_for(lambda: got.extend(peer.messages()) or any(isinstance(m, Command) and m.seq == seq for m in got),
             2.0, "the command after the drain")
    assert [m.drive_duty for m in got if isinstance(m, Command) and m.seq == seq] == [123]
