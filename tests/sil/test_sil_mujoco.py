"""The SIL demo on the MuJoCo plant (marker ``sil``; skipped without the ``physics`` extra): ``clmr sil
--physics mujoco`` tracks the circle and prints its summary, and the device keeps its Feedbacks on
time with the slower plant (on the device's clock: the median Feedback within 1 ms of its slot, and at
most 10 % later than that; the share a loaded 2-core host's preemptions leave, 0.2-2 % (12 % at a
load of 9), is far from the regression this guards against, where every Feedback waited for 9 ms of
plant steps)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from jetson.runtime.control_loop.runner import Runtime
from sim.device.feedback_timing import LATE_AFTER_S
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.sil]
pytest.importorskip("mujoco")

SHORT_RUN_RMSE_BOUND_M = 0.012  # test_sil.py's for runs of a few seconds
LATE_SHARE_BOUND = 0.10  # of Feedbacks later than LATE_AFTER_S; the old stepping made all of them late


@pytest.mark.timeout(90)
def test_clmr_sil_physics_mujoco_tracks_the_circle_and_prints_its_summary(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--physics", "mujoco", "--duration", "8",
           "--no-telemetry", "--no-plots", "--out", str(out)]
    proc = subprocess.run(cmd, env=repo_env(), capture_output=True, text=True, timeout=80)
    assert proc.returncode == 0, proc.stderr[-2000:]
    printed = proc.stdout
    assert "tracking RMSE: x " in printed and "reference tracked 8.0 s" in printed, printed[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    print(f"\nclmr sil --physics mujoco, 8 s: rmse_x {summary['rmse_x'] * 1e3:.2f} mm, "
          f"rmse_y {summary['rmse_y'] * 1e3:.2f} mm")
    assert math.hypot(summary["rmse_x"], summary["rmse_y"]) <= SHORT_RUN_RMSE_BOUND_M
    assert summary["reconnects"] == 0 and summary["armed_cycles"] >= 0.9 * 800


@pytest.mark.timeout(60)
def test_feedback_on_time_with_the_mujoco_plant(device_for, sil_config, tmp_path):
    """100 Hz, the rate at which the device used to step a slow plant only at its two events a
    period (a Command, a Feedback due): each Feedback then waited for 9 ms of plant steps."""
    cfg = sil_config()
    dev = device_for(cfg, physics="mujoco")
    s = Runtime(cfg, dev.port, tmp_path, arm=True).run(4.0)
    snap = dev.snapshot()
    timing = snap["feedback_timing"]
    print(f"\nmujoco plant, 100 Hz: {timing}")
    assert snap["physics"] == "mujoco" and timing["feedbacks"] >= 380
    assert timing["late_after_us"] == LATE_AFTER_S * 1e6
    assert timing["p50_us"] <= LATE_AFTER_S * 1e6, timing
    assert timing["late_share"] <= LATE_SHARE_BOUND, timing
    assert math.hypot(s["rmse_x"], s["rmse_y"]) <= SHORT_RUN_RMSE_BOUND_M


@pytest.mark.pil
@pytest.mark.timeout(120)
def test_clmr_sil_firmware_physics_mujoco_drives_the_car_through_the_real_firmware(tmp_path):
    """The simavr rig's bridge integrates the MuJoCo car (sim/device/pil_board.py takes the engine too)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--firmware", "--physics", "mujoco", "--duration", "4",
           "--json", "--quiet", "--no-plots", "--no-telemetry", "--out", str(out)]
    proc = subprocess.run(cmd, env=repo_env(), capture_output=True, text=True, timeout=110)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    print(f"\nclmr sil --firmware --physics mujoco, 4 s: rmse_x {summary['rmse_x'] * 1e3:.2f} mm, "
          f"rmse_y {summary['rmse_y'] * 1e3:.2f} mm")
    assert summary["reference_time_s"] >= 4.0 - 1e-6
    assert math.hypot(summary["rmse_x"], summary["rmse_y"]) <= SHORT_RUN_RMSE_BOUND_M
