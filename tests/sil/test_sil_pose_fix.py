"""The pose filter end to end (marker ``sil``; the ``physics`` extra): ``clmr sil --physics mujoco
--mocap 20`` on the lemniscate, the MuJoCo car's gyro in every Feedback (the SIL device's IMU model)
and a simulated 20 Hz mocap (5 mm, 30 ms late: sim/mocap.py) on the runtime's UDP pose-fix port,
while garbage and far-off fixes arrive on the same port. The runtime knows where the car is to a
few mm, every bad datagram is counted under its reason, and the run ends normally."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
import time

import pytest

from jetson.runtime.nav.pose_fix_input import pose_fix_datagram
from sim.sil import free_udp_port
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.sil]
pytest.importorskip("mujoco")

SECONDS = 8.0
BAD = [b"\xff\xfe not json", b'{"pose": {"x": NaN, "y": 0}}', b'{"pose": {"x": 0}}', b"[1, 2]"]


@pytest.mark.timeout(120)
def test_mocap_fixes_hold_the_pose_to_millimetres_and_bad_datagrams_are_counted(tmp_path):
    port = free_udp_port()
    overlay = tmp_path / "fixes.toml"
    overlay.write_text(f"[pose_filter]\nfix_udp_port = {port}\n")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--physics", "mujoco", "--trajectory", "lemniscate",
           "--mocap", "20", "--duration", str(SECONDS), "--config", str(overlay), "--no-telemetry",
           "--no-plots", "--quiet", "--json", "--out", str(out)]
    stop = threading.Event()
    sent = {"bad": 0, "far": 0}

    link_up = threading.Event()  # the runtime's "link up" line: its pose-fix port was bound before
    err_lines: list[str] = []

    def pester() -> None:  # 4 Hz of garbage and of fixes 3 m off (gated), while the runtime listens
        link_up.wait(60.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.wait(0.25):
                s.sendto(BAD[sent["bad"] % len(BAD)], ("127.0.0.1", port))
                sent["bad"] += 1
                s.sendto(pose_fix_datagram(3.0, 3.0, 0.0, time.time()), ("127.0.0.1", port))
                sent["far"] += 1

    threading.Thread(target=pester, daemon=True).start()
    proc = subprocess.Popen(cmd, env=repo_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def read_stderr() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            err_lines.append(line)
            if "link up" in line:
                link_up.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert proc.stdout is not None
        stdout = proc.stdout.read()  # the run's end (the test's timeout bounds it); stderr: the reader's
        proc.wait(timeout=10)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
    reader.join(5.0)
    assert proc.returncode == 0, "".join(err_lines)[-2000:]
    s = json.loads(stdout.strip().splitlines()[-1])
    pf, udp = s["pose_filter"], s["pose_filter"]["udp"]
    print(f"\nmocap 20 Hz, {SECONDS:g} s lemniscate: est-true {s['pose_error_rmse_m'] * 1e3:.2f} mm, "
          f"true {s['true_rmse_x'] * 1e3:.2f} / {s['true_rmse_y'] * 1e3:.2f} mm, heading "
          f"{s['heading_drift_deg']:+.3f} deg; fixes {pf['fixes_accepted']} accepted, rejected "
          f"{pf['fixes_rejected']}, udp {udp['rejections']}")
    assert pf["engaged"] and pf["gyro_steps"] > 0.9 * SECONDS * 100
    assert pf["fixes_accepted"] >= 0.8 * SECONDS * 20
    # every one the runtime read (it stops reading when its run ends, the process a little later)
    assert pf["fixes_rejected"].get("gated", 0) >= 0.9 * sent["far"] - 3
    assert sum(udp["rejections"].values()) >= 0.9 * sent["bad"] - 3
    assert {"not_json", "missing", "nonfinite", "not_pose"} <= set(udp["rejections"])
    assert s["pose_error_rmse_m"] <= 0.003 and abs(s["heading_drift_deg"]) <= 0.3
    assert math.hypot(s["true_rmse_x"], s["true_rmse_y"]) <= 0.012  # test_sil_mujoco.py's short-run bound
    header = (out / "cycles.csv").read_text().splitlines()[0].split(",")
    assert header[-3:] == ["var_x", "var_y", "var_theta"]
