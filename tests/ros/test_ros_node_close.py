"""The ROS node's input at the run's end, on a stand-in rospy (no master): close never races the
publisher thread and never raises, and a publishing failure is an output failure of its own."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

import pytest

from jetson.ros.ros_settings import RosConfig
from jetson.ros.rospy_import import import_rospy
from jetson.runtime.control_loop.cycle import COLUMNS, CycleRecord
from jetson.runtime.nav.nav_status import NavStatus

pytestmark = pytest.mark.timeout(30)
assert import_rospy() is not None  # the message modules of Debian's ROS packages


class Pub:
    def __init__(self, *args, **kw):
        self.sent, self.fail = [], False

    def publish(self, m):
        if self.fail:
            raise RuntimeError("publish() to a closed topic")  # rospy during shutdown
        self.sent.append(m)


class Sub:
    def __init__(self, *args, **kw):
        pass

    def unregister(self):
        raise RuntimeError("already shut down")


FAKE_ROSPY = SimpleNamespace(Publisher=Pub, Subscriber=Sub, Time=lambda s, ns: (s, ns),
                             resolve_name=lambda n: "/clmr/arm")


def record(t: float) -> CycleRecord:
    return CycleRecord._make([0.0] * len(COLUMNS))._replace(t=t, compute_us=100.0, period_error_us=5.0)


STATUS = NavStatus(1_000_000_000, "armed", "none", False, True, "", 5.0, 100.0, 300.0, 0, 10, 1, 0)


def make_input(lines, **kw):
    from jetson.ros.ros_node import RosNavInput

    return RosNavInput(FAKE_ROSPY, RosConfig(publish_tf=False, publish_hz=1.0), 0.2, 0.7, lines.append, **kw)


def test_close_publishes_what_is_queued_counts_failures_and_never_raises():
    lines: list[str] = []
    nav = make_input(lines, publisher_thread=False)  # the queue is close's
    nav.offer(record(0.0), lambda: STATUS)
    nav.offer(record(2.0), lambda: STATUS)
    nav.pub_odom.fail = True
    nav.close()
    c = nav.counters()
    assert nav.pending == 0
    assert c["publish_errors"] == 2 and c["rejected"] == 0
    # /cmd_vel, /clmr/pose_fix and the four operator topics
    assert c["output_failures"] == {"publish": 2, "unsubscribe": 6}
    assert sum("output failed (publish)" in m for m in lines) == 1  # bounded


def test_close_leaves_the_queue_to_a_thread_that_did_not_stop():
    nav = make_input([], close_join_s=0.05)
    release = threading.Event()
    inside = threading.Event()

    def stuck(m):  # the publisher thread blocks in its first publish (rospy stalled in shutdown)
        inside.set()
        release.wait(10)

    nav.pub_odom.publish = stuck
    nav.offer(record(0.0), lambda: STATUS)
    assert inside.wait(5)
    nav.offer(record(2.0), lambda: STATUS)
    nav.close()  # the join times out: nothing is published from here, the queue is the thread's
    assert nav.pending == 1 and nav.pub_diag.sent == []
    release.set()


def test_the_diagnostics_report_the_worst_cycle_since_the_last_one():
    nav = make_input([], publisher_thread=False)
    for i, (pe, cu) in enumerate(((5.0, 100.0), (-900.0, 150.0), (2.0, 4000.0), (1.0, 90.0))):
        nav.offer(record(i * 1.0)._replace(period_error_us=pe, compute_us=cu), lambda: STATUS)
    now = 10**12
    nav.publish_pending(now)
    (diag,) = nav.pub_diag.sent  # at most 2 Hz: one
    values = {kv.key: kv.value for kv in diag.status[0].values}
    assert (values["period_error_max_us"], values["compute_max_us"]) == ("5.0", "100.0")
    nav.offer(record(9.0), lambda: STATUS)
    nav.publish_pending(now + 10**9)  # a second later: the next /diagnostics
    values = {kv.key: kv.value for kv in nav.pub_diag.sent[-1].status[0].values}
    assert (values["period_error_max_us"], values["compute_max_us"]) == ("900.0", "4000.0")
    assert math.isfinite(float(values["period_error_us"]))
