"""Bad input to the runtime's edges is a counted rejection, never an exception in the loop."""

from __future__ import annotations

import struct

import pytest
from mcu_peer import good_mcu, make_link, pump

from jetson.runtime.control_loop.cycle import F32_MAX
from jetson.runtime.mcu_link.link import LinkState
from jetson.runtime.nav.udp_reference import parse_command
from protocol import TelemetryControl, encode
from tests.support.lateness import bare_lateness_s, slack_s
from tests.support.waiting import wait_for

pytestmark = pytest.mark.timeout(20)


@pytest.mark.parametrize("datagram", [
    b'{"v": 1' + b"0" * 400 + b', "delta": 0.1}',       # an integer beyond the float range
    b'{"v": 0.5, "yaw_rate": 9' + b"9" * 400 + b"}",
    b'{"linear": {"x": 1' + b"0" * 400 + b'}, "angular": {"z": 0}}',
    b"[" * 1500,                                         # nesting deeper than the parser's stack
    b'{"v": 0.5, "delta": ' + b"[" * 1500 + b"}",
])
def test_udp_datagrams_that_break_the_json_layer_are_rejected(datagram):
    with pytest.raises(ValueError):
        parse_command(datagram, 0.2)


def test_a_message_the_encoder_refuses_is_counted_and_the_link_stays_up(peer):
    link = make_link(peer)
    pump(link, peer, good_mcu, seconds=2.0, until=lambda: link.state is LinkState.UP)
    assert link.state is LinkState.UP
    huge = TelemetryControl(k1_v=1e300)  # does not fit a float32
    with pytest.raises(ValueError):
        encode(huge)  # the codec refuses it ...
    assert link.send(huge) is None  # ... and the link counts it instead of raising
    assert link.stats.encode_errors == 1
    assert "not sent" in link.stats.last_error
    peer.messages()  # what the handshake left
    assert link.send(TelemetryControl(k1_v=F32_MAX)) is not None  # the saturated value goes out ...
    assert link.state is LinkState.UP and link.stats.encode_errors == 1
    got = wait_for(peer.messages, 1.0, "the saturated TelemetryControl at the peer")
    assert [m.k1_v for m in got if isinstance(m, TelemetryControl)] == [F32_MAX]  # ... and arrives intact
    assert F32_MAX == struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]  # the largest finite float32


def test_await_bytes_stamps_a_feedback_when_it_arrives_not_at_the_next_poll(peer):
    """The clock sync needs arrival times: a frame written while the loop idles is stamped then."""
    import threading
    import time

    from protocol import Feedback, Status

    link = make_link(peer)
    pump(link, peer, good_mcu, seconds=2.0, until=lambda: link.state is LinkState.UP)
    assert link.up
    sent = {}

    def mcu():
        time.sleep(0.02)  # the frame comes 20 ms into the idle wait (the point)
        sent["ns"] = time.monotonic_ns()
        peer.send(Feedback(mcu_time_us=1000, status=int(Status.HOST_SEEN)))

    writer = threading.Thread(target=mcu)
    writer.start()
    t0 = time.monotonic_ns()
    link.await_bytes(t0 + 120_000_000)  # idles 120 ms; the frame comes after 20 ms
    writer.join()
    assert time.monotonic_ns() - t0 >= 115_000_000  # it idled to the end, reading on the way
    msgs = link.poll()
    fb = [m for m in msgs if isinstance(m, Feedback)]
    assert len(fb) == 1 and fb[0].mcu_time_us == 1000
    stamp = link.arrival_ns(fb[0])
    late = bare_lateness_s()  # this run's bare timer lateness: the idle wait's select may wake that late
    # stamped at arrival (within 15 ms and that lateness), not ~100 ms later at the poll
    assert 0 <= stamp - sent["ns"] < slack_s(0.015, wakeups=1, lateness_s=late) * 1e9, \
        f"stamped {(stamp - sent['ns']) * 1e-6:.1f} ms after the write (bare lateness {late * 1e3:.1f} ms)"
    assert link.read_ns - stamp > 50_000_000


def test_read_arrived_reads_what_came_without_waiting_and_stamps_it_then(peer):
    """The loop's spin reads the port this way before each deadline: what arrived is taken for the
    next poll, stamped at that read, and an empty port returns at once."""
    import time

    from protocol import Feedback, Status

    link = make_link(peer)
    pump(link, peer, good_mcu, seconds=2.0, until=lambda: link.state is LinkState.UP)
    assert link.up
    t0 = time.monotonic_ns()
    link.read_arrived()  # nothing there: no wait
    assert time.monotonic_ns() - t0 < 20_000_000 and link.poll() == []
    peer.send(Feedback(mcu_time_us=2000, status=int(Status.HOST_SEEN)))
    before = link.stats.bytes_in
    end = time.monotonic() + 2.0
    while link.stats.bytes_in == before and time.monotonic() < end:  # the spin's calls, until it is in
        link.read_arrived()
    stamped = link.read_ns
    assert link.stats.bytes_in > before, "read_arrived never read the Feedback"
    time.sleep(0.05)  # the cycle's poll comes later
    fb = [m for m in link.poll() if isinstance(m, Feedback)]
    assert [m.mcu_time_us for m in fb] == [2000]
    assert link.arrival_ns(fb[0]) == stamped  # the read's stamp, not the poll's
    assert link.read_ns - stamped >= 40_000_000
