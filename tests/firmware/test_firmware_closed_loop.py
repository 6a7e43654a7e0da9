"""Closed loop: ``clmr sil --firmware``, the runtime against the real firmware on simavr, the SIL
device's plant turning the measured PWM into encoder edges; the paper's circle end to end, on the
default robot.toml (its encoders are ones the Mega counts without loss: jetson/motor.py DEFAULT_CPR).

The plant's bridge is a Python process: on a loaded machine it is preempted for tens of
milliseconds, the simulated encoders see no edge meanwhile and the plant's motion comes after.
Once, all at once, that read as 2.7-4.2 m/s of a plant at 1-1.4 m/s and tripped ``speed_limit``
(tests/runtime/test_estimator_spikes.py holds the counts). The repeated runs preempt the bridge
on purpose, as a loaded machine does, and no latched trip may follow.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from jetson.runtime.configuration.settings import SupervisorConfig
from jetson.runtime.control_loop.supervisor import LATCHED
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.pil, pytest.mark.timeout(150)]
DURATION_S = 8.0
REPEATS = 3  # preempted runs: each one has STALLS chances to trip
STALLS = 6
STALL_S = 0.06  # under the 100 ms feedback_stale_ms: the runtime must ride it out armed
STALL_EVERY_S = 0.5
DRIVING_AFTER_S = 4.0  # from the harness's start to well after arming (build, boot, handshake)


def clmr_sil_firmware(out: Path, duration_s: float,
                      during: Callable[[subprocess.Popen], None] | None = None) -> tuple[int, dict, str]:
    """Run ``clmr sil --firmware``; ``during(proc)`` runs while it does. Returns the exit status,
    the run's summary and the end of its stderr."""
    env = repo_env()
    proc = subprocess.Popen(
        [sys.executable, "-m", "jetson.cli", "sil", "--firmware", "--duration", str(duration_s), "--json",
         "--quiet", "--no-plots", "--out", str(out)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if during is not None:
            during(proc)
        stdout, stderr = proc.communicate(timeout=100)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    summary = out / "summary.json"
    assert summary.exists(), stderr[-3000:]
    return proc.returncode, json.loads(summary.read_text()), stderr[-3000:]


def assert_no_latched_trip(rc: int, s: dict, stderr: str) -> None:
    # a speed_limit here with a max |v| far above the plant's: the bridge's encoder backlog reached
    # the MCU in a burst (sim/device/pil_board.py drains it at a bounded rate)
    assert not LATCHED & set(s["supervisor_trips"]), (s["supervisor_trips"], s["events"][-4:])
    assert rc == 0, stderr


def _ppid(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as fh:
        return int(fh.read().rsplit(")", 1)[1].split()[1])


def plant_bridge(run: subprocess.Popen, timeout_s: float = 60.0) -> int:
    """The pid of the run's firmware-plant process: the parent of its ``pil_harness``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and run.poll() is None:
        for name in os.listdir("/proc"):
            try:
                if not name.isdigit() or Path(f"/proc/{name}/comm").read_text().strip() != "pil_harness":
                    continue
                bridge = _ppid(int(name))
                if _ppid(bridge) == run.pid:
                    return bridge
            except OSError:  # gone meanwhile
                continue
        time.sleep(0.05)  # the start's poll period
    raise AssertionError("the run's firmware plant did not start")


def preempt_bridge(done: list[int]) -> Callable[[subprocess.Popen], None]:
    """Stop the run's plant bridge STALLS times for STALL_S once the robot drives (SIGSTOP, as a
    scheduler that runs other work does); the count of stalls made goes into ``done``."""
    def during(run: subprocess.Popen) -> None:
        bridge = plant_bridge(run)
        time.sleep(DRIVING_AFTER_S)  # drives before the stalls
        try:
            for _ in range(STALLS):
                os.kill(bridge, signal.SIGSTOP)
                time.sleep(STALL_S)  # the stall itself
                os.kill(bridge, signal.SIGCONT)
                done.append(1)
                time.sleep(STALL_EVERY_S)  # the time between stalls
        except ProcessLookupError:  # the run ended (a trip ends it): the test says why
            pass
        finally:
            try:
                os.kill(bridge, signal.SIGCONT)
            except ProcessLookupError:
                pass
    return during


def max_speed_estimate(out: Path) -> float:
    with (out / "cycles.csv").open() as fh:
        return max((abs(float(r["v"])) for r in csv.DictReader(fh) if r["v"] not in ("", "nan")), default=0.0)


def test_clmr_sil_firmware_tracks_the_circle(firmware_build, tmp_path):
    out = tmp_path / "run"
    rc, s, stderr = clmr_sil_firmware(out, DURATION_S)
    print(f"\nfirmware closed loop {DURATION_S:g} s: rmse_x {(s['rmse_x'] or math.nan) * 1e3:.2f} mm, "
          f"rmse_y {(s['rmse_y'] or math.nan) * 1e3:.2f} mm, armed {s['armed_cycles']} cycles, "
          f"trips {s['supervisor_trips']}, MCU faults {s['mcu_fault_events']}")
    assert_no_latched_trip(rc, s, stderr)
    assert s["reference_time_s"] >= DURATION_S - 1e-6
    assert s["rmse_x"] <= 0.03 and s["rmse_y"] <= 0.03
    assert s["armed_cycles"] >= 0.8 * DURATION_S * 100
    assert not {"drive_encoder", "steer_encoder"} & set(s["mcu_fault_events"])  # no edge lost
    # the firmware's MPU-6050 driver reads the I2C model, whose registers follow the plant: the pose
    # filter's heading comes from that gyro (a part that read a constant would turn the heading away)
    pf = s["pose_filter"]
    print(f"pose filter: {pf['gyro_steps']} gyro steps, bias {pf['gyro_bias_dps']:+.3f} deg/s; estimate - "
          f"truth {s['pose_error_rmse_m'] * 1e3:.2f} mm RMS, heading {s['heading_drift_deg']:+.3f} deg")
    assert pf["gyro_steps"] >= 0.8 * DURATION_S * 100
    assert abs(s["heading_drift_deg"]) <= 0.5 and s["pose_error_rmse_m"] <= 0.01
    # the plant behind the simulated MCU really drove the circle of Eq. 58 (centre (0, 1.5), r 1.5); its
    # pose is read after the run's stop, and the robot brakes off the circle from 1 m/s for as long as a
    # loaded machine takes to get there (0.00-0.06 m seen), hence the band
    plant = s["plant_final"]
    assert math.hypot(plant["x"], plant["y"] - 1.5) == pytest.approx(1.5, abs=0.1)
    assert plant["t"] >= DURATION_S


@pytest.mark.parametrize("repeat", range(REPEATS))
def test_a_preempted_plant_never_reads_as_an_overspeed(firmware_build, tmp_path, repeat):
    out = tmp_path / "run"
    done: list[int] = []
    rc, s, stderr = clmr_sil_firmware(out, DURATION_S, during=preempt_bridge(done))
    v_max = max_speed_estimate(out)
    print(f"\npreempted {len(done)} x {STALL_S * 1e3:g} ms: max |v| estimate {v_max:.2f} m/s, "
          f"trips {s['supervisor_trips']}, rmse_x {(s['rmse_x'] or math.nan) * 1e3:.1f} mm, "
          f"armed {s['armed_cycles']} cycles")
    assert_no_latched_trip(rc, s, stderr)
    assert len(done) == STALLS  # the run lasted through every stall: none can have been missed
    assert v_max < SupervisorConfig().max_speed
