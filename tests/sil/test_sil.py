"""End-to-end over a real pty: the runtime against the SIL device (marker ``sil``)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time

import pytest
from sil_snapshots import driving, stopped

from jetson.runtime.control_loop.runner import Runtime
from tests.support.keys import Keys
from tests.support.lateness import bare_lateness_s, slack_s
from tests.support.repo_paths import repo_env
from tests.support.waiting import wait_for

pytestmark = pytest.mark.sil
# Position RMSE allowed on the circle, about twice what a loaded 2-core machine measured: 1.5-1.8 mm
# over 25 s at 100 Hz, 2.7-3.7 mm over the 4-8 s runs, 4.6-5.6 mm over 2-3 s (the start transient
# weighs more in a short run).
RMSE_BOUND_M = 0.008
SHORT_RUN_RMSE_BOUND_M = 0.012


def position_rmse(summary: dict) -> float:
    return math.hypot(summary["rmse_x"], summary["rmse_y"])


def report(label: str, s: dict) -> None:
    """Print a run's figures (pytest -s shows them)."""
    print(f"\n{label}: rmse_x {s['rmse_x'] * 1e3:.2f} mm, rmse_y {s['rmse_y'] * 1e3:.2f} mm, "
          f"period p99 {s['period_error_p99_us']:.0f} us, misses {s['deadline_miss_ratio']:.4f}")


def run_circle(device_for, sil_config, tmp_path, rate_hz: float, seconds: float):
    """The default circle at ``rate_hz`` for ``seconds`` against a fresh device: (summary, device)."""
    cfg = sil_config(loop={"rate_hz": rate_hz})
    dev = device_for(cfg)
    s = Runtime(cfg, dev.port, tmp_path, arm=True).run(seconds)
    report(f"circle {seconds:g} s @{rate_hz:g} Hz", s)
    return s, dev


@pytest.mark.timeout(90)
def test_circle_tracked_within_8_mm_at_100_hz(device_for, sil_config, tmp_path):
    """Done-when: the paper's circle, 25 s, Adaptive-NFTSMC in tracking mode at 100 Hz."""
    s, dev = run_circle(device_for, sil_config, tmp_path, 100.0, 25.0)
    late = bare_lateness_s()  # this run's bare timer lateness, the device still streaming
    assert position_rmse(s) <= RMSE_BOUND_M
    assert s["reference_time_s"] >= 25.0 - 1e-6
    assert s["armed_cycles"] >= 0.95 * 2500
    assert s["crc_errors"] == 0  # a clean link: no frame ever fails its CRC
    # the phase lock acts on fresh measurements (unlocked, the age would be anywhere in 0..10 ms): a
    # median within 3 ms, plus the loop's wake-up as late as a bare timer here
    assert s["feedback_age_p50_us"] < slack_s(0.003, wakeups=1, lateness_s=late) * 1e6, \
        f"bare timer lateness {late * 1e3:.1f} ms"
    # the robot really drove the circle: the plant's own pose is on the circle of Eq. 58
    plant = dev.snapshot()["plant"]
    assert math.hypot(plant["x"], plant["y"] - 1.5) == pytest.approx(1.5, abs=0.05)
    assert (tmp_path / "cycles.csv").stat().st_size > 0 and (tmp_path / "summary.json").exists()


@pytest.mark.timeout(60)
def test_circle_at_1_khz(device_for, sil_config, tmp_path):
    """The same loop at the top rate: the device streams FEEDBACK every 1 ms, the loop keeps up."""
    s, _ = run_circle(device_for, sil_config, tmp_path, 1000.0, 4.0)
    late = bare_lateness_s()  # this run's bare timer lateness, the device still streaming
    assert position_rmse(s) <= RMSE_BOUND_M
    assert s["armed_cycles"] >= 0.9 * 4000 and s["crc_errors"] == 0
    assert s["frames"] >= 0.9 * 4000  # about one FEEDBACK per millisecond
    # each Command reaches the Mega before its next sample (about 0.8 ms): with the Feedbacks read in
    # the cycle instead of the spin before it, stamped late, the sync locked a period late (1.7-1.8 ms)
    assert s["cmd_to_feedback_p50_us"] < slack_s(0.0013, wakeups=1, lateness_s=late) * 1e6, \
        f"command->feedback p50 {s['cmd_to_feedback_p50_us']:.0f} us, bare timer lateness {late * 1e3:.1f} ms"


@pytest.mark.timeout(60)
def test_a_mega_that_resets_when_its_port_opens_is_still_brought_up(device_for, sil_config, tmp_path):
    """Opening a real Mega's port resets it: it ignores the host while it boots, then says Hello."""
    cfg = sil_config(device={"firmware": {"reset_on_open": True, "boot_s": 1.0}})
    dev = device_for(cfg)
    s = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True).run(2.0)
    report("circle 2 s after a 1 s boot", s)
    assert s["reference_time_s"] >= 2.0 - 1e-6 and s["reconnects"] == 0 and s["link"]["opens"] == 1
    assert position_rmse(s) <= SHORT_RUN_RMSE_BOUND_M and not s["supervisor_trips"]


@pytest.mark.timeout(60)
def test_sigkill_of_the_runtime_stops_the_motors_within_the_watchdog(device_for, sil_config, tmp_path):
    cfg = sil_config()
    dev = device_for(cfg)
    env = repo_env()
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "run", "--port", dev.port,
                             "--trajectory", "circle", "--arm", "--duration", "0",
                             "--quiet", "--no-plots", "--out", str(tmp_path / "run")], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: driving(dev.snapshot()) and dev.snapshot()["plant"]["v"] > 0.3, 15,
                 "the runtime to drive the robot above 0.3 m/s")
        late = bare_lateness_s()  # this run's timer lateness, while the robot drives
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(5)
        snap = wait_for(lambda: (lambda s: s if stopped(s) else None)(dev.snapshot()), 2.0,
                        "the motors to stop after SIGKILL", period_s=0.002)
        elapsed = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            proc.kill()
    watchdog_s = cfg.runtime.link.watchdog_ms / 1000
    print(f"\nmotors stopped {elapsed * 1000:.0f} ms after SIGKILL (watchdog {watchdog_s * 1000:.0f} ms)")
    # + snapshot polling and IPC, and the device's and this poll's wake-ups as late as a bare timer here
    assert elapsed <= watchdog_s + slack_s(0.03, lateness_s=late), f"bare timer lateness {late * 1e3:.1f} ms"
    assert snap["watchdog_tripped"] and not snap["armed"]
    # and the motors stay off: the robot rolls to a halt
    wait_for(lambda: abs(dev.snapshot()["plant"]["v"]) < 0.05, 5.0, "the robot to roll to a halt")
    assert stopped(dev.snapshot())


@pytest.mark.timeout(60)
def test_sigterm_ends_clmr_run_gracefully_with_motors_stopped_and_a_summary(device_for, sil_config, tmp_path):
    cfg = sil_config()
    dev = device_for(cfg)
    env = repo_env()
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "run", "--port", dev.port,
                             "--trajectory", "circle", "--arm", "--duration", "0",
                             "--quiet", "--no-plots", "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: driving(dev.snapshot()), 15, "the runtime to drive the robot")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    snap = dev.snapshot()
    assert stopped(snap) and not snap["watchdog_tripped"]  # stopped by the runtime, not the watchdog
    summary = json.loads((out / "summary.json").read_text())
    assert summary["armed_cycles"] > 0 and (out / "cycles.csv").stat().st_size > 0


@pytest.mark.timeout(60)
def test_device_vanishing_and_returning_reconnects_within_1_s_and_waits_for_a_new_arm(device_for, sil_config,
                                                                                       tmp_path):
    """A USB power cycle of 0.6 s: longer than resume_window_s and an MCU restart, so the runtime
    reconnects within 1 s but never drives again by itself; a new arm request does."""
    cfg = sil_config()
    dev = device_for(cfg)
    keys = Keys()
    rt = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True)
    away_s, samples = 0.6, []
    state = {"vanished_at": None, "idle_after_return": None}
    done = threading.Event()

    def fault():  # drives for a while before the fault (a loaded machine arms later: waited for)
        try:
            wait_for(lambda: rt.supervisor.armed, 10.0, "the start's arm")
            time.sleep(0.3)
            state["vanished_at"] = time.monotonic()
            dev.vanish(away_s, reboot=True)  # a USB power cycle: counters restart, the MCU disarms
            wait_for(lambda: rt.link.up and rt.supervisor.reason == "outage", 3.0, "the outage to be named")
            returned = time.monotonic()
            still = []
            while time.monotonic() - returned < 0.5:
                still.append(dev.snapshot()["armed"])
                time.sleep(0.01)  # the watch's sample period
            state["idle_after_return"] = not any(still)
            keys.press("arm")  # the operator's new arm request
            time.sleep(0.5)  # watched a while after it
        finally:
            done.set()

    def watch():
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not done.is_set():
            snap = dev.snapshot()
            samples.append((time.monotonic(), snap["port"]["present"], stopped(snap), snap["armed"]))
            time.sleep(0.01)  # the watch's sample period

    threads = [threading.Thread(target=fault), threading.Thread(target=watch)]
    for th in threads:
        th.start()
    s = rt.run(5.0, operator=keys)
    for th in threads:
        th.join()
    late = bare_lateness_s()  # this run's bare timer lateness, the device still running
    t0 = state["vanished_at"]
    assert t0 is not None
    # while the port was away (after the MCU's watchdog could act), nothing drove the motors: the
    # watchdog + 50 ms for the snapshot's round trip, and the device's and the watch's wake-ups as
    # late as a bare timer here
    grace = cfg.runtime.link.watchdog_ms / 1000 + slack_s(0.05, lateness_s=late)
    away = [smp for smp in samples if not smp[1]]
    assert away, "the port never vanished"
    moving = [(round(t - t0, 3), stopped, armed) for t, _, stopped, armed in away
              if t > t0 + grace and not (stopped and not armed)]
    assert not moving, f"motors driven while the port was away: {moving}"
    # one reconnect, within 1 s of the port's return; no re-arm by itself
    assert s["reconnects"] == 1 and s["disconnects"] == 1
    reconnect_s = s["max_outage_s"] - away_s
    print(f"\nreconnected {reconnect_s * 1000:.0f} ms after the port returned")
    assert reconnect_s <= slack_s(1.0, lateness_s=late), f"bare timer lateness {late * 1e3:.1f} ms"
    assert state["idle_after_return"] is not None, "the fault thread stopped early (its exception above)"
    assert state["idle_after_return"], "the robot re-armed by itself after an outage beyond the window"
    # re-armed only by the new request, through the safe start
    reasons = [e["reason"] for e in s["events"]]
    i = reasons.index("link_down")
    assert "outage" in reasons[i + 1:] and reasons[-2:] == ["arm_request", "armed"], reasons
    # and the run finished its reference
    assert s["reference_time_s"] >= 5.0 - 1e-6


@pytest.mark.timeout(90)
def test_one_percent_corruption_counted_and_tracking_within_2x(device_for, sil_config, tmp_path):
    results = {}
    for name, faults in (("clean", ""), ("corrupt", "corrupt_rate=0.01")):
        cfg = sil_config()
        dev = device_for(cfg, faults=faults)
        rt = Runtime(cfg, dev.port, tmp_path / name, log=lambda m: None, arm=True)
        results[name] = (rt.run(8.0), dev.snapshot())
        dev.stop()
    clean, corrupt = results["clean"][0], results["corrupt"][0]
    dev_side = results["corrupt"][1]["decoder"]
    print(f"\nclean {position_rmse(clean) * 1e3:.2f} mm, "
          f"1 % corruption {position_rmse(corrupt) * 1e3:.2f} mm; "
          f"rejected: runtime {corrupt['frames_rejected']} (CRC {corrupt['crc_errors']}), "
          f"device CRC {dev_side['crc_errors']}")
    assert clean["frames_rejected"] == 0 and position_rmse(clean) <= RMSE_BOUND_M
    assert corrupt["crc_errors"] > 0 and corrupt["frames_rejected"] >= corrupt["crc_errors"]
    assert dev_side["crc_errors"] > 0  # the device's side counts its rejections too
    assert corrupt["reference_time_s"] >= 8.0 - 1e-6  # the run completed
    assert position_rmse(corrupt) <= 2.0 * position_rmse(clean)


@pytest.mark.timeout(60)
def test_clmr_sil_json_and_run_folder(tmp_path):
    out = tmp_path / "run"
    env = repo_env()
    cmd = [sys.executable, "-m", "jetson.cli", "sil", "--duration", "3", "--json", "--no-telemetry",
           "--out", str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=50)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    for key in ("rmse_x", "rmse_y", "period_error_p99_us", "deadline_miss_ratio", "crc_errors", "reconnects",
                "watchdog_trips"):
        assert key in summary
    report("clmr sil, 3 s", summary)
    assert position_rmse(summary) <= SHORT_RUN_RMSE_BOUND_M and summary["reconnects"] == 0
    assert summary["armed_cycles"] > 0 and summary["armed_by_operator"]  # clmr sil arms by itself at start
    for name in ("cycles.csv", "summary.json", "summary.txt", "config.json", "trajectory.png", "signals.png",
                 "timing.png"):
        assert (out / name).stat().st_size > 0, name
    header = (out / "cycles.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "t_ref", "mode", "armed"]
    assert header[-5:] == ["feedback_seq", "mcu_time_us", "var_x", "var_y", "var_theta"]
    # the plant's true pose beside the estimate's, in --json and summary.json (sim/truth.py)
    written = json.loads((out / "summary.json").read_text())
    for key in ("true_rmse_x", "true_rmse_y", "odometry_drift_end_m", "heading_drift_deg"):
        assert isinstance(summary[key], float) and written[key] == summary[key], key
    assert summary["true_rmse_x"] <= SHORT_RUN_RMSE_BOUND_M and summary["odometry_drift_end_m"] < 0.01
    assert (out / "true_pose.csv").stat().st_size > 0
    assert "true pose (the plant's): RMSE x" in (out / "summary.txt").read_text()


@pytest.mark.telemetry
@pytest.mark.timeout(60)
def test_telemetry_reaches_the_realtime_database_through_the_forwarder(device_for, sil_config, tmp_path):
    """Runtime -> Mega (SIL device) -> Serial1 pty -> ESP32 forwarder (host mode) -> local database."""
    from sim.sil import ROBOT_ID, TelemetryStack

    cfg = sil_config()
    dev = device_for(cfg)
    tel = TelemetryStack(dev.telemetry_port)
    try:
        s = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True).run(3.0)
        deadline = time.monotonic() + 5
        status = {}
        while time.monotonic() < deadline:  # the forwarder batches: wait for the last sample
            status = tel.read(f"robots/{ROBOT_ID}/status") or {}
            if status.get("t", 0) >= 2.5:
                break
            time.sleep(0.1)  # the read's poll period
        run = status["run"]
        samples = tel.read(f"robots/{ROBOT_ID}/runs/{run}/samples") or {}
    finally:
        counters = tel.stop()
    assert s["armed_cycles"] > 250
    assert status["armed"] is True and status["t"] >= 2.5
    assert math.hypot(status["x"], status["y"] - 1.5) == pytest.approx(1.5, abs=0.05)  # on the circle
    # about 25 Hz for 3 s, none lost on the way
    assert len(samples) >= 60 and counters["dropped"] == 0 and counters["sent"] >= len(samples)
    assert all(math.isfinite(v) for smp in samples.values() for v in smp.values() if isinstance(v, float))


@pytest.mark.timeout(60)
def test_udp_velocity_reference_drives_and_its_timeout_stops_the_robot(device_for, sil_config, tmp_path):
    import socket

    cfg = sil_config(reference={"source": "udp", "udp_port": 0, "udp_timeout_s": 0.3})
    dev = device_for(cfg)
    rt = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True)
    seen = {}

    def navigation_stack():
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # from the arm (a start with an IMU waits ~1 s for the gyro's bias): 0.4 s of the speed's ramp
        # from rest ([reference] max_accel), then settled over the last half second
        wait_for(lambda: rt.supervisor.armed, 10, "the start's arm")
        start, plants = time.monotonic(), []
        while time.monotonic() - start < 1.5:
            tx.sendto(json.dumps({"v": 0.4, "delta": 0.15}).encode(), rt.udp.address)
            tx.sendto(b"{broken", rt.udp.address)
            time.sleep(0.05)  # the plant's sample period
            if time.monotonic() - start > 1.0:
                plants.append(dev.snapshot()["plant"])
        seen["driving"] = {k: sum(p[k] for p in plants) / len(plants) for k in ("v", "delta")}
        tx.close()

    th = threading.Thread(target=navigation_stack)
    th.start()
    s = rt.run(4.0)
    th.join()
    final = dev.snapshot()["plant"]
    assert seen["driving"]["v"] == pytest.approx(0.4, abs=0.05)
    assert seen["driving"]["delta"] == pytest.approx(0.15, abs=0.03)
    assert abs(final["v"]) < 0.05  # stopped by the timeout
    assert s["udp"]["accepted"] >= 20 and s["udp"]["rejected"] >= 20 and s["udp"]["timeouts"] >= 1
