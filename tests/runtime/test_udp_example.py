"""The example UDP client (jetson/runtime/examples/udp_circle.py) drives a circle through ``clmr run --udp``
against the SIL device and prints the odometry the runtime answers with (marker ``sil``)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys

import numpy as np
import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from sim.sil import free_udp_port, launch
from tests.support.repo_paths import REPO, repo_env

pytestmark = pytest.mark.sil
EXAMPLE = REPO / "jetson" / "runtime" / "examples" / "udp_circle.py"
SPEED, RADIUS, SECONDS = 0.4, 1.0, 5.0


def odometry_lines(text: str) -> np.ndarray:
    """(x, y, v) of the client's printed odometry lines."""
    rows = []
    for line in text.splitlines():
        if line.startswith("t="):
            f = dict(kv.split("=") for kv in line.split() if "=" in kv)
            rows.append((float(f["x"]), float(f["y"]), float(f["v"])))
    return np.array(rows)


@pytest.mark.timeout(90)
def test_the_example_client_drives_a_circle_and_prints_the_odometry(tmp_path):
    cfg = load_robot_config()
    dev = launch(cfg)
    port = free_udp_port()
    (tmp_path / "robot.toml").write_text("[reference]\nremote_arm = true\n")  # the client may arm
    cmd = ["run", "--port", dev.port, "--udp", str(port), "--duration", "0", "--quiet", "--no-plots",
           "--json", "--out", str(tmp_path / "run"), "--config", str(tmp_path / "robot.toml")]
    run = subprocess.Popen([sys.executable, "-m", "jetson.cli", *cmd], env=repo_env(), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        client = subprocess.run([sys.executable, str(EXAMPLE), "--port", str(port), "--speed", str(SPEED),
                                 "--radius", str(RADIUS), "--seconds", str(SECONDS), "--wheelbase",
                                 str(cfg.robot.L)], capture_output=True, text=True, timeout=60)
        plant = dev.snapshot()["plant"]
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGTERM)
        out, err = run.communicate(timeout=30)
        dev.stop()
    assert client.returncode == 0, client.stderr
    odo = odometry_lines(client.stdout)
    final = json.loads(client.stdout.rsplit("final: ", 1)[1])
    print(f"\n{len(odo)} odometry lines; final {final['odom']}; plant x {plant['x']:.3f} y {plant['y']:.3f}")
    assert len(odo) >= 0.8 * 10 * SECONDS  # udp_reply_hz = 10 by default
    assert np.max(odo[:, 2]) == pytest.approx(SPEED, abs=0.05)
    moving = odo[odo[:, 2] > 0.5 * SPEED]
    assert np.hypot(moving[:, 0], moving[:, 1] - RADIUS) == pytest.approx(RADIUS, abs=0.05)  # on the circle
    # the last reply: disarmed at rest, its odometry where the plant really is
    assert final["status"]["mode"] == "idle" and final["status"]["reason"] == "operator"
    assert abs(final["odom"]["v"]) < 0.02
    assert math.hypot(final["odom"]["x"] - plant["x"], final["odom"]["y"] - plant["y"]) < 0.02
    assert run.returncode == 0, err
    udp = json.loads(out)["udp"]
    assert udp["rejected"] == 0 and udp["accepted"] >= 0.8 * 20 * SECONDS and udp["replies"] > 0
