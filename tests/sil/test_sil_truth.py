"""The plant's true pose beside the estimate: the packaged circle against the SIL device (marker ``sil``).

The model plant's odometry biases fixed (the steering count read at its centre, the potentiometer
homing averaged over HOME_SAMPLES readings, the first HOME_BEFORE_ARM of them at rest before the
start's arm, as clmr sil does): the circle's true RMSE, the plant's pose against the reference at
each measurement's MCU time, is within 5 mm (before: 18-46 mm over 25 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from jetson.runtime.control_loop.runner import Runtime
from jetson.runtime.logs.run_summary import load_log
from sim.truth import TRUE_POSE_CSV, TRUE_POSE_TOPIC, TruthRecorder, report_truth
from tests.runtime.mcap_reading import conforms, read_mcap

pytestmark = pytest.mark.sil
TRUE_RMSE_BOUND_M = 0.005


@pytest.mark.timeout(60)
def test_the_circle_true_pose_within_5_mm_and_in_the_run_folder(device_for, sil_config, tmp_path):
    cfg = sil_config()
    dev = device_for(cfg)
    truth = TruthRecorder(dev).start()
    s = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True, home_before_arm=True).run(10.0)
    f = report_truth(tmp_path, truth.stop())
    print(f"\ncircle 10 s: rmse_x {s['rmse_x'] * 1e3:.2f} mm, true_rmse_x {f['true_rmse_x'] * 1e3:.2f} mm, "
          f"true_rmse_y {f['true_rmse_y'] * 1e3:.2f} mm, drift {f['odometry_drift_end_m'] * 1e3:.2f} mm, "
          f"heading {f['heading_drift_deg']:+.3f} deg")
    assert "true_pose_error" not in f, f
    assert s["reference_time_s"] >= 10.0 - 1e-6 and not s["supervisor_trips"]
    assert f["true_rmse_x"] <= TRUE_RMSE_BOUND_M and f["true_rmse_y"] <= TRUE_RMSE_BOUND_M
    assert f["odometry_drift_end_m"] <= 0.01 and abs(f["heading_drift_deg"]) <= 0.5
    d = load_log(tmp_path / "cycles.csv")
    assert f["true_pose_cycles"] >= 0.95 * d.size  # every cycle with a feedback has its truth
    rows = (tmp_path / TRUE_POSE_CSV).read_text().splitlines()
    assert rows[0] == "t,feedback_seq,mcu_time_us,x,y,theta" and len(rows) - 1 == f["true_pose_cycles"]
    m = read_mcap(tmp_path / "run.mcap")  # Foxglove shows both paths: /pose and the plant's
    assert m.schemas[TRUE_POSE_TOPIC][0] == m.schemas["/pose"][0] == "foxglove.PoseInFrame"
    poses = m.values(TRUE_POSE_TOPIC)
    assert len(poses) == f["true_pose_cycles"] and m.counts[TRUE_POSE_TOPIC] == len(poses)
    assert not conforms(poses[-1], m.schemas[TRUE_POSE_TOPIC][2])
    assert poses[-1]["frame_id"] == "odom" and 0.0 <= poses[-1]["pose"]["position"]["y"] <= 3.1
    assert len(m.values("/pose")) == int(np.isfinite(d["x"]).sum())  # the run's own, where it has a pose
