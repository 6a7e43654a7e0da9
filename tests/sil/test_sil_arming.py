"""Arming and stops end to end over the pty, against the SIL device (marker ``sil``): the e-stop
input opened and closed again, a scripted run that trips, a run with nothing to follow."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sil_snapshots import driving

from tests.support.repo_paths import repo_env
from tests.support.stop_races import running
from tests.support.waiting import wait_for

pytestmark = pytest.mark.sil
QUIET_S = 5.0  # the e-stop loop closed again, no arm request: nothing drives for this long


def _clmr_run(port: str, tmp_path: Path, *args: str, config: str = "") -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "jetson.cli", "run", "--port", port, "--quiet", "--no-plots",
           "--out", str(tmp_path / "run"), *args]
    if config:
        (tmp_path / "robot.toml").write_text(config)
        cmd += ["--config", str(tmp_path / "robot.toml")]
    return subprocess.run(cmd, env=repo_env(), capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)


@pytest.mark.timeout(60)
def test_estop_closed_again_never_drives_without_an_arm_request_then_arming_drives(device_for, sil_config,
                                                                                 tmp_path):
    cfg = sil_config()
    dev = device_for(cfg)
    with running(cfg, dev.port, tmp_path) as (rt, keys):
        wait_for(lambda: driving(dev.snapshot()), 15, "the runtime to drive the robot")
        dev.estop_input(True)
        pressed = time.monotonic()
        wait_for(lambda: not dev.snapshot()["armed"], 0.5, "the device to disarm on its e-stop input")
        wait_for(lambda: rt.supervisor.mode.value == "estop", 0.5, "the runtime's supervisor to enter ESTOP")
        print(f"\ne-stop input -> runtime in ESTOP: {(time.monotonic() - pressed) * 1e3:.0f} ms")
        time.sleep(0.2)  # the input held open
        dev.estop_input(False)  # the loop closed again: the robot must stay stopped
        end, driven = time.monotonic() + QUIET_S, []
        while time.monotonic() < end:
            snap = dev.snapshot()
            if snap["armed"] or driving(snap):
                driven.append(round(QUIET_S - (end - time.monotonic()), 3))
            time.sleep(0.02)  # the watch's sample period
        assert not driven, f"driven again without an arm request at {driven[:5]} s"
        assert rt.supervisor.mode.value == "estop"
        keys.press("arm")  # refused: the e-stop is latched
        keys.press("reset")  # the operator's reset: RESET edges, never ENABLE
        wait_for(lambda: rt.supervisor.reason == "reset", 2, "the reset to complete")
        assert not dev.snapshot()["armed"]
        asked = time.monotonic()
        keys.press("arm")  # zero commands, then ENABLE
        wait_for(lambda: driving(dev.snapshot()), 5,
                 lambda: f"the arm request to drive the robot (last events {rt.supervisor.events[-5:]})")
        print(f"\narm request after the reset -> driving: {(time.monotonic() - asked) * 1e3:.0f} ms")
    reasons = [e.reason for e in rt.supervisor.events]
    assert reasons[reasons.index("estop") + 1:][:3] == ["reset", "arm_request", "armed"]


@pytest.mark.timeout(60)
def test_a_latched_trip_ends_a_scripted_run_with_its_reason_and_a_failing_status(device_for, sil_config,
                                                                                tmp_path):
    dev = device_for(sil_config())
    proc = _clmr_run(dev.port, tmp_path, "--trajectory", "circle", "--arm", "--duration", "6",
                     config="[supervisor]\nmax_speed = 0.3\n")  # the circle runs at 0.6 m/s
    assert proc.returncode == 5, proc.stderr
    assert "speed_limit" in proc.stderr and "Traceback" not in proc.stderr
    assert not dev.snapshot()["armed"]


@pytest.mark.timeout(60)
def test_clmr_run_with_nothing_to_follow_connects_and_never_moves(device_for, sil_config, tmp_path):
    dev = device_for(sil_config())
    moved = []
    stop = threading.Event()

    def watch():
        while not stop.is_set():
            snap = dev.snapshot()
            if snap["armed"] or abs(snap["plant"]["v"]) > 1e-3:
                moved.append(snap["plant"]["v"])
            time.sleep(0.02)  # the watch's sample period

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        proc = _clmr_run(dev.port, tmp_path, "--arm", "--duration", "2")  # --arm, but no reference
    finally:
        stop.set()
        watcher.join()
    assert proc.returncode == 0, proc.stderr
    assert "reference: none" in proc.stdout and "link up" in proc.stderr
    assert not moved


@pytest.mark.timeout(60)
def test_clmr_sil_start_failures_are_one_line(tmp_path):
    """A UDP port in use, an unwritable run folder, two keys at odds: one line, a failing status."""
    import socket

    env = repo_env()
    blocker = tmp_path / "file"
    blocker.write_text("")
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    base = [sys.executable, "-m", "jetson.cli", "sil", "--duration", "1", "--no-telemetry", "--quiet",
            "--no-plots"]
    at_odds = tmp_path / "robot.toml"
    at_odds.write_text("[supervisor]\nfeedback_stale_ms = 5000\n")
    try:
        for args, code, needle in (
                (["--udp", str(port), "--out", str(tmp_path / "run")], 1, f"127.0.0.1:{port}"),
                (["--out", str(blocker / "run")], 1, "cannot write the run folder"),
                (["--config", str(at_odds)], 2, "supervisor.feedback_stale_ms = 5000")):
            proc = subprocess.run(base + args, env=env, capture_output=True, text=True, timeout=50)
            assert proc.returncode == code, proc.stderr
            assert needle in proc.stderr and "Traceback" not in proc.stderr
        assert "SIL device on" not in proc.stdout  # keys at odds: refused before the device starts
    finally:
        taken.close()


@pytest.mark.timeout(60)
def test_keys_on_the_terminal_arm_and_estop(device_for, sil_config, tmp_path):
    """stdin a terminal: the run says which keys do what, waits for [a], and [space] is an e-stop."""
    import signal

    dev = device_for(sil_config())
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--trajectory",
                             "circle", "--duration", "0", "--quiet", "--no-plots",
                             "--out", str(tmp_path / "run")],
                            stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=repo_env())
    try:
        wait_for(lambda: dev.snapshot()["host_seen"], 15, "the runtime to connect")
        time.sleep(1.0)  # a window in which nothing may arm
        assert not dev.snapshot()["armed"]  # connected, waiting for the key
        os.write(master, b"a")
        wait_for(lambda: driving(dev.snapshot()), 5, "[a] to arm")
        os.write(master, b" ")
        wait_for(lambda: dev.snapshot()["estop"] and not dev.snapshot()["armed"], 1.0, "[space] to e-stop")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
        os.close(slave)
    assert proc.returncode == 0, err
    assert "[a] arm" in out and "[space]" in out and "circle" in out
