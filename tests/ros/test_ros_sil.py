"""Done-when of the ROS node: ``clmr sil --ros`` driven by a TEB-like cmd_vel stream from another
rospy process (a roscore of the test's own; marker ``sil``).

The stream drives one full circle of radius 0.5 m in TEB's steering-angle convention
(``_cmd_angle_instead_rotvel:=true``). The node's /odom must follow the plant's true pose
(/sil/true_pose, stamped on the same clock) within 10 mm RMSE, /diagnostics must report the
supervisor's mode, and when the stream stops the robot must stop once ``~cmd_timeout_s`` has
passed. Dead reckoning drifts with the distance travelled (the steering zero homed from the
potentiometer is good to about its ADC step, 1/217 rad): the circle is a small one, 3.1 m (the
README gives the measured RMSE). The probe also sends the truth back as 5 mm pose fixes on
/clmr/pose_fix (PoseWithCovarianceStamped, the truth's stamp): the pose filter takes them (counted in
the summary) and /odom's covariance is the filter's, held under the fixes' own.

A second test runs ``clmr ros --port`` (no --arm, ``[reference] remote_arm = true``) against the SIL
device: armed over /clmr/arm, it follows cmd_vel, and /clmr/disarm stops it.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys

import numpy as np
import pytest
from ros_master import SYSTEM_PYTHON

from jetson.ros.ros_settings import RosConfig
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.nav.nav_odometry import pose_covariance
from sim.sil import TRUE_POSE_HZ, launch
from tests.support.repo_paths import REPO, repo_env

pytestmark = pytest.mark.sil
SPEED, RADIUS = 0.4, 0.5  # m/s, m
RAMP_S = 1.0  # the probe's speed ramp (TEB's acceleration limit)
DRIVE_S, AFTER_S = 2 * math.pi * RADIUS / SPEED + 0.5 * RAMP_S, 2.0  # one full circle
RMSE_BOUND_M = 0.010
BRAKE_S = 0.5  # after the reference stops: the robot at rest within this (measured ~0.1 s)
STILL = 0.05  # m/s
FIX_SIGMA_M = 0.005  # the truth as 5 mm pose fixes (a mocap through ROS)
PROBE = REPO / "tests" / "ros" / "ros_probe.py"


def errors_against_truth(odom: np.ndarray, truth: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """(stamp, position error) of /odom, interpolated at the true pose's stamps in [t0, t1]."""
    t = truth[(truth[:, 0] >= max(t0, odom[0, 0])) & (truth[:, 0] <= min(t1, odom[-1, 0]))]
    assert len(t) >= 20, f"only {len(t)} true poses overlap the odometry"
    ex = np.interp(t[:, 0], odom[:, 0], odom[:, 1]) - t[:, 1]
    ey = np.interp(t[:, 0], odom[:, 0], odom[:, 2]) - t[:, 2]
    return np.column_stack((t[:, 0], np.hypot(ex, ey)))


@pytest.mark.timeout(120)
def test_sil_ros_follows_a_teb_circle_reports_its_mode_stops_on_a_timeout_and_estops(roscore, tmp_path):
    L = load_robot_config().robot.L
    timeout_s = RosConfig().cmd_timeout_s
    env = roscore.env(repo_env())
    sil = subprocess.Popen([sys.executable, "-m", "jetson.cli", "sil", "--ros", "--no-telemetry", "--quiet",
                            "--no-plots", "--duration", "0", "--json", "--out", str(tmp_path / "run"),
                            "_cmd_angle_instead_rotvel:=true"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    probe_out = tmp_path / "probe.json"
    try:
        stream = ["--speed", SPEED, "--steer", math.atan(L / RADIUS), "--drive", DRIVE_S, "--after", AFTER_S,
                  "--request", "estop", "--armed",  # clmr sil arms once its steering is homed
                  "--fix-sigma", FIX_SIGMA_M]  # the truth back as pose fixes on /clmr/pose_fix
        probe = subprocess.run([SYSTEM_PYTHON, str(PROBE), *map(str, stream), "--out", str(probe_out)],
                               env=roscore.env(), capture_output=True, text=True, timeout=60)
        assert probe.returncode == 0, probe.stderr
    finally:
        if sil.poll() is None:
            sil.send_signal(signal.SIGTERM)  # ends the run like Ctrl-C: motors stopped, summary
        out, err = sil.communicate(timeout=30)
    assert sil.returncode == 0, err
    summary = json.loads(out)
    got = json.loads(probe_out.read_text())
    start, stopped = got["started"], got["stopped"]
    odom = np.array([r[:4] for r in got["odom"]])
    truth = np.array(got["truth"])
    assert {tuple(r[4:6]) for r in got["odom"]} == {("odom", "base_link")}  # REP-105 frames
    # the robot's model for RViz and Foxglove (jetson/runtime/logs/robot_urdf.py), from [robot]
    assert got["robot_description"].lstrip().startswith("<?xml") and "<robot" in got["robot_description"]
    assert 'name="base_link"' in got["robot_description"]
    cov = np.array([r[6] for r in got["odom"]])  # x variance: the pose filter's, bounded by the fixes
    pf = summary["pose_filter"]
    assert pf["engaged"] and pf["fixes_accepted"] >= 0.5 * TRUE_POSE_HZ * DRIVE_S, pf
    assert np.all(cov < FIX_SIGMA_M ** 2) and cov[-1] < 0.01 * pose_covariance(1.0)[0], cov[-5:]

    # /odom follows the plant's true pose, while driving and after
    err = errors_against_truth(odom, truth, start, stopped + AFTER_S)
    rmse = float(np.sqrt(np.mean(err[:, 1] ** 2)))
    travel = float(np.sum(np.hypot(np.diff(truth[:, 1]), np.diff(truth[:, 2]))))
    worst = err[np.argmax(err[:, 1])]
    said = (f"/odom vs true pose: RMSE {rmse * 1e3:.2f} mm over {travel:.2f} m travelled, worst "
            f"{worst[1] * 1e3:.1f} mm at {worst[0] - start:.2f} s; link: {summary['reconnects']} reconnects, "
            f"trips {summary['supervisor_trips']}")
    print("\n" + said)
    assert travel > 0.95 * 2 * math.pi * RADIUS  # it drove the whole circle
    assert rmse <= RMSE_BOUND_M, said
    # on the circle of the stream: centre (0, R), radius R (steering-angle convention honoured)
    driving = truth[(truth[:, 0] > start + 2.0) & (truth[:, 0] < stopped)]
    assert np.hypot(driving[:, 1], driving[:, 2] - RADIUS) == pytest.approx(RADIUS, abs=0.05)

    # the same pose on tf; the steering angle of the stream on /joint_states
    tf = {r[0]: r[3:] for r in got["tf"]}
    assert {(r[1], r[2]) for r in got["tf"]} == {("odom", "base_link")}
    same = [(tf[r[0]], r[1:3]) for r in got["odom"] if r[0] in tf]
    assert len(same) > 0.9 * len(got["odom"]) and all(a == pytest.approx(b) for a, b in same)
    steer = [j[2][0] for j in got["joints"] if start + 2.0 < j[0] < stopped]
    assert {tuple(j[1]) for j in got["joints"]} == {("steering",)}
    assert np.median(steer) == pytest.approx(math.atan(L / RADIUS), abs=0.01)

    # stopping cmd_vel stops the robot within the timeout (plus the braking)
    v_after = odom[odom[:, 0] > stopped + timeout_s + BRAKE_S, 3]
    assert len(v_after) > 10 and np.all(np.abs(v_after) < STILL), v_after
    still_moving = odom[(odom[:, 0] > stopped) & (odom[:, 0] < stopped + 0.2), 3]
    assert len(still_moving) and np.all(still_moving > 0.5 * SPEED)  # the timeout stopped it, nothing earlier

    # /diagnostics reports the mode: armed and following while driving, a timed-out reference after
    diags = [d for d in got["diagnostics"] if d["name"] == "clmr: runtime"]
    during = [d for d in diags if start + 1.0 < d["t"] < stopped]
    late = [d for d in diags if stopped + timeout_s + 0.5 < d["t"] < got["requested"]]
    assert during and all(d["level"] == 0 and d["values"]["mode"] == "armed" for d in during)
    assert late and all(d["level"] == 1 and d["values"]["reference"] == "ros_timeout" for d in late)
    assert {"link_up", "reason", "period_error_us", "missed"} <= set(during[0]["values"])
    # the operator's e-stop on /clmr/estop
    estopped = [d for d in diags if d["t"] > got["requested"] + 0.3]
    assert estopped and all(d["values"]["mode"] == "estop" and d["level"] >= 1 for d in estopped)

    assert summary["ros"]["accepted"] >= 0.8 * 10 * DRIVE_S and summary["ros"]["rejected"] == 0
    assert summary["ros"]["timeouts"] >= 1 and summary["ros"]["publish_dropped"] == 0


@pytest.mark.timeout(90)
def test_clmr_ros_on_a_port_arms_over_ros_follows_cmd_vel_and_disarms(roscore, tmp_path):
    """``clmr ros --port`` without --arm: idle until /clmr/arm, then it follows the stream;
    /clmr/disarm stops it (mode idle, reason operator)."""
    cfg = load_robot_config()
    dev = launch(cfg, realtime_priority=0)
    (tmp_path / "robot.toml").write_text("[reference]\nremote_arm = true\n")  # ROS may arm (always stop)
    ros = subprocess.Popen([sys.executable, "-m", "jetson.cli", "ros", "--port", dev.port, "--duration", "0",
                            "--config", str(tmp_path / "robot.toml"), "--quiet", "--no-plots", "--json",
                            "--out", str(tmp_path / "run"), "_diagnostics_hz:=10"],
                           env=roscore.env(repo_env()), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    probe_out = tmp_path / "probe.json"
    drive_s = 2.5
    try:
        stream = ["--speed", SPEED, "--steer", 0.0, "--drive", drive_s, "--after", 0.0, "--request", "disarm"]
        stream.append("--arm")
        probe = subprocess.run([SYSTEM_PYTHON, str(PROBE), *map(str, stream), "--out", str(probe_out)],
                               env=roscore.env(), capture_output=True, text=True, timeout=60)
        assert probe.returncode == 0, probe.stderr
    finally:
        if ros.poll() is None:
            ros.send_signal(signal.SIGTERM)
        out, err = ros.communicate(timeout=30)
        dev.stop()
    assert ros.returncode == 0, err
    got = json.loads(probe_out.read_text())
    diags = [d for d in got["diagnostics"] if d["name"] == "clmr: runtime"]
    before = [d["values"] for d in diags if d["t"] < got["arm_requested"]]
    connected = [v for v in before if v["mode"] != "disconnected"]  # the first cycles: the link not yet up
    assert connected and all(v["mode"] == "idle" and v["reason"] == "awaiting_arm" for v in connected), before
    assert got["armed_at"] and got["armed_at"] - got["arm_requested"] < 3.0
    odom = np.array([r[:4] for r in got["odom"]])
    driving = odom[(odom[:, 0] > got["started"] + 1.0) & (odom[:, 0] < got["stopped"])]
    assert len(driving) > 20 and np.median(driving[:, 3]) == pytest.approx(SPEED, abs=0.05)  # it moves
    assert odom[-1, 1] > 0.6 * SPEED * (drive_s - RAMP_S)  # straight ahead along x
    after = [d["values"] for d in diags if d["t"] > got["requested"] + 0.5]
    assert after and all(v["mode"] == "idle" and v["reason"] == "operator" for v in after)
    stopped = odom[odom[:, 0] > got["requested"] + 1.0, 3]
    assert len(stopped) > 5 and np.all(np.abs(stopped) < STILL), stopped
    summary = json.loads(out)
    assert summary["armed_by_operator"] and summary["final_reason"] == "operator"
