"""The runtime's estimator chain on a recorded drive (tests/estimation/data/mujoco_lemniscate.json.gz,
made by record_drive.py: the runtime on the lemniscate, the MuJoCo car, every Feedback with the car's
true pose when it was sampled). Replayed here through the very objects the runtime builds (the
estimator of its config, the IMU reader, the pose fusion): the fused pose stays within millimetres of
the truth, and the odometry alone does not; 20 Hz fixes of the recorded truth, 30 ms late, hold it
tighter still."""

from __future__ import annotations

import gzip
import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

from jetson.estimation.imu import ImuReader
from jetson.estimation.pose_filter import PoseFilterConfig
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.control_loop.assembly import estimator_for
from jetson.runtime.control_loop.pose_fusion import PoseFusion
from jetson.runtime.nav.pose_fix_input import HostFix
from protocol.messages import Feedback

pytestmark = pytest.mark.unit

COV = ((2.5e-5, 0.0, 0.0), (0.0, 2.5e-5, 0.0), (0.0, 0.0, 2.5e-5))  # 5 mm, 5 mrad
RECORDING = Path(__file__).resolve().parent / "data" / "mujoco_lemniscate.json.gz"


def recording() -> list[tuple[Feedback, list[float]]]:
    with gzip.open(RECORDING, "rt") as fh:
        rec = json.load(fh)
    return [(Feedback(**s["feedback"]), s["truth"]) for s in rec["samples"]]


def replay(pose_cfg: PoseFilterConfig, fix_hz: float = 0.0, latency_s: float = 0.03,
           overrides: dict | None = None) -> dict:
    """The recorded Feedbacks through the runtime's chain (its config with ``overrides``: a
    calibration the car does not have); the fused pose against the recorded truth."""
    cfg = load_robot_config(overrides=overrides)
    est, imu, pose = estimator_for(cfg), ImuReader(cfg.runtime.imu), PoseFusion(pose_cfg, cfg.robot.L)
    rng = random.Random(3)
    pending: list[tuple[float, HostFix]] = []
    errs, moved, last = [], 0.0, None
    every = round(100.0 / fix_hz) if fix_hz else 0
    for k, (fb, truth) in enumerate(recording()):
        s = est.update(fb)
        fused = pose.update(s, est.travel, imu.update(s.t, fb))
        if every and k % every == 0:  # a mocap frame of the truth, stamped at the sample, arriving late
            fix = HostFix(round(s.t * 1e9), truth[0] + rng.gauss(0, 0.005), truth[1] + rng.gauss(0, 0.005),
                          truth[2] + rng.gauss(0, 0.005), COV, "test")
            pending.append((s.t + latency_s, fix))
        while pending and pending[0][0] <= s.t:
            pose.fix(pending.pop(0)[1], 0.0)  # the host clock is the Feedback clock here
            fused = pose.state or fused
        errs.append(math.hypot(fused.x - truth[0], fused.y - truth[1]))
        if last is not None:
            moved += math.hypot(truth[0] - last[0], truth[1] - last[1])
        last = truth
        heading = math.degrees(math.remainder(fused.theta - truth[2], 2 * math.pi))
    return {"rmse": float(np.sqrt(np.mean(np.square(errs)))), "end": errs[-1], "heading_deg": heading,
            "moved": moved, "filter": pose.filter}


def test_the_recording_is_a_drive():
    samples = recording()
    assert len(samples) >= 1200 and all(fb.imu_samples > 0 for fb, _ in samples[10:])
    r = replay(PoseFilterConfig(enabled=False))
    assert r["moved"] > 4.0  # metres of the lemniscate


def test_the_fused_pose_follows_the_recorded_truth():
    r = replay(PoseFilterConfig())
    print(f"\nrecorded MuJoCo lemniscate, {r['moved']:.1f} m: fused {r['rmse'] * 1e3:.2f} mm RMS, heading "
          f"{r['heading_deg']:+.3f} deg, gyro steps {r['filter'].gyro_steps}")
    assert r["filter"].engaged and r["filter"].gyro_steps > 1000
    assert r["rmse"] <= 0.002 and abs(r["heading_deg"]) <= 0.1


def test_a_steering_centre_off_by_a_degree_turns_the_odometry_not_the_fused_heading():
    centre_off = {"encoders": {"steer_sensor": {"center_adc": 512.0 + 217.3 * math.radians(1.0)}}}
    odometry = replay(PoseFilterConfig(enabled=False), overrides=centre_off)
    fused = replay(PoseFilterConfig(), overrides=centre_off)
    print(f"\nsteering centre 1 deg off: odometry {odometry['rmse'] * 1e3:.1f} mm RMS, heading "
          f"{odometry['heading_deg']:+.2f} deg; fused {fused['rmse'] * 1e3:.1f} mm, "
          f"{fused['heading_deg']:+.3f} deg")
    assert abs(odometry["heading_deg"]) > 5.0
    assert abs(fused["heading_deg"]) <= 0.2 and fused["rmse"] <= 0.2 * odometry["rmse"]


def test_fixes_find_a_wheel_radius_two_percent_off_and_hold_the_pose():
    radius_off = {"motors": {"wheel_radius_m": 0.033 * 1.02}}  # the config's radius: the car's is 0.033
    alone = replay(PoseFilterConfig(), overrides=radius_off)
    r = replay(PoseFilterConfig(), fix_hz=20.0, overrides=radius_off)
    f = r["filter"]
    print(f"\nwheel radius 2 % off: without fixes {alone['rmse'] * 1e3:.1f} mm RMS, end "
          f"{alone['end'] * 1e3:.1f} mm; with 20 Hz fixes {r['rmse'] * 1e3:.2f} mm, end "
          f"{r['end'] * 1e3:.2f} mm, wheel scale {f.x[4]:.4f}, {f.accepted} accepted, rejected {f.rejected}")
    assert alone["rmse"] > 0.01  # the path drawn 2 % too large about its start
    assert f.accepted >= 0.9 * 14 * 20 - 5 and sum(f.rejected.values()) <= 2
    assert r["rmse"] <= 0.004 and r["end"] <= 0.004
    assert f.x[4] == pytest.approx(1 / 1.02, abs=0.003)  # the true travel per counted travel
