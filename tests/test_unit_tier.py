"""The ``unit`` tier's guard (tests/support/unit_tier.py) refuses a process, a pty, a socket connect
or bind and a sleep; tests/conftest.py puts every unit-marked test inside it. This module is not in
the tier itself (it starts the very calls it checks are refused): its one marked test checks the hook."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from tests.support.unit_tier import UnitTierError, forbidden


@pytest.mark.parametrize("call", [
    lambda: subprocess.Popen([sys.executable, "-c", "pass"]),
    lambda: os.openpty(),
    lambda: socket.socket().connect(("127.0.0.1", 9)),
    lambda: socket.socket().bind(("127.0.0.1", 0)),
    lambda: time.sleep(0.01),
], ids=["process", "pty", "connect", "bind", "sleep"])
def test_inside_the_guard_leaving_the_process_or_sleeping_fails(call):
    with forbidden(), pytest.raises(UnitTierError, match="outside the `unit` tier"):
        call()


def test_a_bare_yield_and_other_threads_are_let_through():
    slept = []
    with forbidden():
        time.sleep(0)
        th = threading.Thread(target=lambda: slept.append(time.sleep(0.001) is None))
        th.start()
        th.join()
    assert slept == [True]


def test_the_guard_is_undone_after_the_block():
    originals = (subprocess.Popen.__init__, os.openpty, socket.socket.connect, socket.socket.bind, time.sleep)
    with forbidden():
        assert time.sleep is not originals[-1]
    assert (subprocess.Popen.__init__, os.openpty, socket.socket.connect, socket.socket.bind,
            time.sleep) == originals
    time.sleep(0.001)  # outside the block and outside the tier: allowed


@pytest.mark.unit
def test_a_unit_marked_test_runs_inside_the_guard():
    with pytest.raises(UnitTierError):
        time.sleep(0.001)
