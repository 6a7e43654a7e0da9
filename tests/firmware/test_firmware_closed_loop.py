"""Closed loop: ``clmr sil --firmware``, the runtime against the real firmware on simavr, the SIL
device's plant turning the measured PWM into encoder edges; the paper's circle end to end, on the
default robot.toml (its encoders are ones the Mega counts without loss: jetson/motor.py DEFAULT_CPR)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.pil, pytest.mark.timeout(120)]
REPO = Path(__file__).resolve().parents[2]
DURATION_S = 8.0


def test_clmr_sil_firmware_tracks_the_circle(firmware_build, tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "-m", "jetson.cli", "sil", "--firmware", "--duration",
         str(DURATION_S), "--json", "--quiet", "--no-plots", "--out", str(out)],
        env=env, capture_output=True, text=True, timeout=100)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    print(f"\nfirmware closed loop {DURATION_S:g} s: rmse_x {s['rmse_x'] * 1e3:.2f} mm, "
          f"rmse_y {s['rmse_y'] * 1e3:.2f} mm, armed {s['armed_cycles']} cycles, "
          f"trips {s['supervisor_trips']}, MCU faults {s['mcu_fault_events']}")
    assert s["reference_time_s"] >= DURATION_S - 1e-6
    assert s["rmse_x"] <= 0.03 and s["rmse_y"] <= 0.03
    assert s["armed_cycles"] >= 0.8 * DURATION_S * 100
    assert not {"drive_encoder", "steer_encoder"} & set(s["mcu_fault_events"])  # no edge lost
    # the plant behind the simulated MCU really drove the circle of Eq. 58 (centre (0, 1.5), r 1.5)
    plant = s["plant_final"]
    assert math.hypot(plant["x"], plant["y"] - 1.5) == pytest.approx(1.5, abs=0.05)
    assert plant["t"] >= DURATION_S
