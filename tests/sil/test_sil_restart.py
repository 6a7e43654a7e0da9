"""Stops that hold across a crash and a restart, and ``clmr reset`` (marker ``sil``): ``clmr run``
driven through a pty that is its terminal, against the SIL device. An operator's e-stop, then
SIGKILL, then a restart with ``--arm`` (a service with ``Restart=``): no motion for 10 s; then ``r``
then ``a`` drives. ``clmr reset`` resets through a running runtime's control socket, or the Mega
directly when no runtime holds the port, and says why when the Mega refuses."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jetson.runtime.mcu_link.control_socket import ask
from tests.support.repo_paths import repo_env
from tests.support.stop_races import moving, watch
from tests.support.terminal import TerminalProcess
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(120)]
QUIET_S = 10.0


def RunProcess(port: str, tmp_path: Path, *args: str) -> TerminalProcess:  # noqa: N802 - as the class it makes
    """``clmr run`` with a pty as its terminal (the keys); its stderr lines collected."""
    return TerminalProcess("run", "--port", port, "--quiet", "--no-plots", "--out",
                           str(tmp_path / f"run-{time.monotonic_ns()}"), *args, lines_from="stderr",
                           new_session=True)


def clmr(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "jetson.cli", *args], env=repo_env(), capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)


def test_an_estop_then_sigkill_then_a_restart_with_arm_never_moves_until_reset_then_arm(
        device_for, sil_config, tmp_path):
    dev = device_for(sil_config())
    first = RunProcess(dev.port, tmp_path, "--trajectory", "circle", "--arm")
    try:
        wait_for(lambda: moving(dev.snapshot()), 20, lambda: f"the first run to drive: {first.lines[-5:]}")
        first.type(b" ")  # the operator's e-stop key
        wait_for(lambda: dev.snapshot()["estop"], 2, "the Mega to latch the e-stop")
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(10)
    finally:
        first.close()
    again = RunProcess(dev.port, tmp_path, "--trajectory", "circle", "--arm")  # Restart= with --arm
    try:
        wait_for(lambda: again.said("e-stop latched at the Mega: press r to reset"), 20,
                 lambda: f"the restart to say the e-stop is latched: {again.lines[-5:]}")
        moved = watch(dev, QUIET_S)
        assert not moved, f"the restart moved the robot at {moved[:3]} s"
        assert dev.snapshot()["estop"] and not dev.snapshot()["armed"]
        again.type(b"a")  # arm first: refused, the latch stands
        assert not watch(dev, 0.5) and dev.snapshot()["estop"]
        again.type(b"r")
        wait_for(lambda: not dev.snapshot()["estop"], 3, "r to reset the e-stop")
        assert not watch(dev, 0.5), "a reset must never arm"
        again.type(b"a")
        wait_for(lambda: moving(dev.snapshot()), 5, lambda: f"r then a to drive: {again.lines[-5:]}")
        again.proc.send_signal(signal.SIGTERM)
        again.proc.wait(15)
    finally:
        again.close()


def test_clmr_reset_through_the_runtimes_socket_or_the_mega_directly(device_for, sil_config, tmp_path):
    dev = device_for(sil_config())
    sock = tmp_path / "ctl.sock"
    (tmp_path / "robot.toml").write_text(f'[loop]\ncontrol_socket = "{sock}"\n')
    config = str(tmp_path / "robot.toml")
    run = RunProcess(dev.port, tmp_path, "--trajectory", "circle", "--arm", "--config", config)
    try:
        wait_for(lambda: moving(dev.snapshot()), 20, lambda: f"the run to drive: {run.lines[-5:]}")
        dev.estop_input(True)
        wait_for(lambda: ask(sock, "status")["mode"] == "estop", 3,
                 "the runtime to see the latch in a Feedback")  # before the request
        refused = clmr("reset", "--socket", str(sock))  # the loop still open: the Mega refuses
        assert refused.returncode == 1 and "input is open" in refused.stderr, refused.stderr
        dev.estop_input(False)
        time.sleep(0.2)  # closed longer than the reset's 100 ms
        done = clmr("reset", "--socket", str(sock))
        assert done.returncode == 0 and "e-stop reset" in done.stdout, done.stderr
        assert not dev.snapshot()["estop"] and not watch(dev, 0.5)
        assert wait_for(lambda: run.said("e-stop reset at t = ") and run.said("(control (uid "), 2,
                        "the runtime to log the reset with its source")
        nothing = clmr("reset", "--socket", str(sock))  # nothing latched: refused by the runtime
        assert nothing.returncode == 1 and "no e-stop is latched" in nothing.stderr
        run.type(b"a")
        wait_for(lambda: moving(dev.snapshot()), 5, "a to drive after the reset")
        run.proc.send_signal(signal.SIGTERM)
        run.proc.wait(15)
    finally:
        run.close()
    assert not sock.exists()
    dev.estop_input(True)
    dev.estop_input(False)
    time.sleep(0.2)  # closed longer than the reset's 100 ms
    direct = clmr("reset", "--port", dev.port, "--config", config)
    assert direct.returncode == 0 and f"e-stop reset on {dev.port}" in direct.stdout, direct.stderr
    assert not dev.snapshot()["estop"] and not dev.snapshot()["armed"]
    lonely = clmr("reset", "--socket", str(tmp_path / "none.sock"))
    assert lonely.returncode == 1


def test_a_runtime_frozen_for_1_s_never_resumes_driving_by_itself(device_for, sil_config, tmp_path):
    dev = device_for(sil_config())
    run = RunProcess(dev.port, tmp_path, "--trajectory", "circle", "--arm")
    try:
        wait_for(lambda: moving(dev.snapshot()), 20, lambda: f"the run to drive: {run.lines[-5:]}")
        run.proc.send_signal(signal.SIGSTOP)
        time.sleep(1.0)  # the Mega's watchdog stops the motors meanwhile
        run.proc.send_signal(signal.SIGCONT)
        moved = watch(dev, 1.5)
        assert not moved, f"driving again by itself {moved[:3]} s after SIGCONT"
        wait_for(lambda: run.said("the host was frozen for"), 2,
                 lambda: f"the freeze to be said: {run.lines[-5:]}")
        run.type(b"a")  # the operator's new arm request
        wait_for(lambda: moving(dev.snapshot()), 5, "a new arm request to drive")
        run.proc.send_signal(signal.SIGTERM)
        run.proc.wait(15)
    finally:
        run.close()
