"""``clmr jog`` driven through a pty that is its terminal (that test: marker ``sil``): keys move the
SIL device's motors at the jog's duty, no key stops them after the timeout, space latches the
e-stop, ``r`` resets it without arming and Enter arms, ``q`` quits with the motors stopped and the
terminal as it was; a jog started on a latched e-stop never resets it by itself."""

from __future__ import annotations

import subprocess
import sys
import termios
import time

import pytest

from jetson.bringup.jog_keys import Jog, KeyReader
from jetson.runtime.configuration.robot_config import robot_config
from sim.sil import launch
from tests.support.repo_paths import repo_env
from tests.support.terminal import TerminalProcess
from tests.support.waiting import wait_for

pytestmark = pytest.mark.timeout(60)
KEY_TIMEOUT_S = 0.3


def JogProcess(port: str, *args: str) -> TerminalProcess:  # noqa: N802 - reads as the class it makes
    """``clmr jog`` with a pty as its terminal: the test types on the master side."""
    return TerminalProcess("jog", "--port", port, *args)


@pytest.fixture(scope="module")
def device():
    dev = launch(robot_config({}))
    yield dev
    dev.stop()


def outputs(dev) -> dict:
    snap = dev.snapshot()
    return {**snap["outputs"], "armed": snap["armed"], "estop": snap["estop"]}


@pytest.mark.sil
def test_keys_move_the_motors_and_no_key_stops_them(device):
    jog = JogProcess(device.port, "--key-timeout", str(KEY_TIMEOUT_S), "--drive-duty", "0.2")
    try:
        wait_for(lambda: jog.said("jog: armed"), 10, lambda: f"the jog to arm: {jog.lines}")
        jog.type(b"w", 10)  # held: the terminal's auto-repeat
        assert outputs(device)["drive_duty"] == pytest.approx(0.2, abs=0.01)
        released = time.monotonic()
        wait_for(lambda: outputs(device)["drive_duty"] == 0.0, 2.0, "the drive to stop without a key")
        assert time.monotonic() - released >= KEY_TIMEOUT_S - 0.1  # it held the key's timeout, then stopped
        jog.type(b"\x1b[C", 6)  # the right arrow: steer right = negative duty
        assert outputs(device)["steer_duty"] < -0.1
        jog.type(b" ")
        wait_for(lambda: outputs(device)["estop"], 1.0, "the e-stop to latch")
        jog.type(b"w", 6)
        assert not outputs(device)["armed"] and outputs(device)["drive_duty"] == 0.0, "moved while e-stopped"
        armed_lines = sum("jog: armed" in line for line in jog.lines)
        jog.type(b"r")
        wait_for(lambda: jog.said("jog: e-stop reset") and not outputs(device)["estop"], 3.0,
                 "r to reset the e-stop")
        time.sleep(0.3)  # a window in which nothing may arm
        assert not outputs(device)["armed"], "a reset must never arm"
        jog.type(b"\r")
        rearmed = lambda: sum("jog: armed" in ln for ln in jog.lines) > armed_lines  # noqa: E731
        wait_for(lambda: outputs(device)["armed"] and rearmed(), 3.0, "Enter to arm after the reset")
        jog.type(b"s", 6)
        assert outputs(device)["drive_duty"] == pytest.approx(-0.2, abs=0.01)
        jog.type(b"q", every_s=0)
        assert jog.proc.wait(5) == 0, jog.proc.stderr.read()
        out = outputs(device)
        assert not out["armed"] and out["drive_duty"] == 0.0 and out["steer_duty"] == 0.0
        assert termios.tcgetattr(jog.slave) == jog.termios_before, "the terminal was not restored"
    finally:
        jog.close()


@pytest.mark.sil
def test_a_jog_started_on_a_latched_estop_never_resets_it(device):
    device.estop_input(True)  # an operator's e-stop before the jog starts
    device.estop_input(False)
    jog = JogProcess(device.port, "--key-timeout", str(KEY_TIMEOUT_S))
    try:
        wait_for(lambda: jog.said("jog: not armed"), 10, lambda: f"the jog to refuse arming: {jog.lines}")
        jog.type(b"\r", 3, every_s=0.2)  # Enter: arming is refused while latched
        jog.type(b"w", 6)
        assert outputs(device)["estop"] and not outputs(device)["armed"]
        assert outputs(device)["drive_duty"] == 0.0
        jog.type(b"r")
        wait_for(lambda: not outputs(device)["estop"], 3.0, "r to reset the e-stop")
        jog.type(b"\r")
        wait_for(lambda: outputs(device)["armed"], 3.0, "Enter to arm")
        jog.type(b"q", every_s=0)
        assert jog.proc.wait(5) == 0
    finally:
        jog.close()


def test_a_duty_above_the_cap_is_refused_before_anything_starts(tmp_path):
    r = subprocess.run([sys.executable, "-m", "jetson.cli", "jog", "--port", str(tmp_path / "none"),
                        "--drive-duty", "0.5", "--max-duty", "0.3"], env=repo_env(), capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and "--drive-duty 0.5" in r.stderr


def test_arrow_keys_split_across_reads_and_the_key_timeout():
    reader = KeyReader()
    assert reader.feed(b"w\x1b[") == ["up"] and reader.feed(b"Dq") == ["left", "quit"]
    assert reader.feed(b"\x1bOB zZ") == ["down", "estop"]  # application mode, unknown keys ignored
    assert reader.feed(b"\x1b") == [] and reader.feed(b"d") == ["right"]  # a lone Esc, then a key
    jog = Jog(0.2, 0.1, timeout_s=0.5)
    jog.press("up", 10.0)
    jog.press("right", 10.2)
    assert jog.duties(10.4) == (0.2, -0.1)
    assert jog.duties(10.6) == (0.0, -0.1)  # the drive's key is 0.6 s old, the steering's 0.4 s
    assert jog.duties(10.8) == (0.0, 0.0)
