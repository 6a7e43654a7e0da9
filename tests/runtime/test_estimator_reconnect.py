"""The odometry across a reconnect: bridged when the MCU ran on, reset when it restarted.

A scripted Mega drives an arc (constant speed, steering at a constant rate) and samples it every
feedback period as the firmware does (counts since its boot, ``micros()`` since its boot); the link
drops for a while (the frames of the outage are lost) and comes back, to the same boot or to a
restarted MCU. The estimator is fed as each ``Runtime.step`` feeds it: on a new connection
``reconnect`` with the lost connection's clock sync, then each feedback and its arrival time.
The last test drops the SIL device's port (its firmware model running on) under ``clmr run``'s loop.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import pytest

from jetson.motor import (
    EncodersConfig,
    MotorsConfig,
    SteerSensorParams,
    drive_encoder,
    steer_encoder,
    wrap_int32,
)
from jetson.runtime.configuration.settings import EstimatorConfig, SupervisorConfig
from jetson.runtime.control_loop.estimator import U32, Estimator, McuClock, bridge_verdict
from protocol import Feedback
from tests.support.waiting import wait_for

DRIVE = drive_encoder(MotorsConfig(), EncodersConfig())
STEER = steer_encoder(MotorsConfig(), EncodersConfig())
POT = SteerSensorParams()
L = 0.2  # m
PERIOD_S = 0.01  # the Mega's feedback period at 100 Hz
LATENCY_S = 0.0005  # sampling -> arrival on the host
V, DELTA0, OMEGA = 0.4, 0.1, 0.3  # m/s, rad, rad/s (the steering turns on through the outage)
BEFORE_S = 0.5  # driving before the link drops
MAX_GAP_S = EstimatorConfig().bridge_gap_s
MAX_SPEED = SupervisorConfig().max_speed
POSE_TOL_M = 0.002  # the bridged pose against the true arc (a reset loses V x the gap: 80 mm at 0.2 s)


def delta_at(t: float) -> float:
    return DELTA0 + OMEGA * t


def true_pose(t: float, steps_per_s: int = 20_000) -> tuple[float, float, float]:
    """The arc driven from the origin for ``t`` seconds (Eq. 1, 3 integrated finely)."""
    x = y = th = 0.0
    n = max(1, round(t * steps_per_s))
    h = t / n
    for k in range(n):
        dth = V * math.tan(delta_at((k + 0.5) * h)) / L * h
        x += V * math.cos(th + 0.5 * dth) * h
        y += V * math.sin(th + 0.5 * dth) * h
        th += dth
    return x, y, th


@dataclass
class Mega:
    """The scripted MCU: booted at host time ``boot_s``, its ``micros()`` reading ``clock0_us`` then.

    Booted before the test (``boot_s < 0``), the robot had driven ``travelled_m`` when the arc began."""

    boot_s: float = -600.0  # up for ten minutes when the test starts
    clock0_us: int = 0
    travelled_m: float = 10.0

    def frame(self, t: float) -> Feedback:
        """The Feedback sampled at host time ``t`` (s; the robot on its arc since t = 0)."""
        cpm, cpr = DRIVE.counts_per_unit, STEER.counts_per_unit
        if self.boot_s < 0:
            drive = math.floor((self.travelled_m + V * t) * cpm)
            steer = math.floor(delta_at(t) * cpr) + 12_345  # the wheels were not centred at the boot
        else:  # counts from zero where the robot stood at its boot
            drive = math.floor(V * t * cpm) - math.floor(V * self.boot_s * cpm)
            steer = math.floor(delta_at(t) * cpr) - math.floor(delta_at(self.boot_s) * cpr)
        micros = (self.clock0_us + round((t - self.boot_s) * 1e6)) % U32
        adc = round(POT.center_adc + delta_at(t) * POT.counts_per_rad)
        return Feedback(mcu_time_us=micros, drive_count=wrap_int32(drive), steer_count=wrap_int32(steer),
                        battery_mv=12000, steer_sensor=adc)


@dataclass
class Host:
    """The runtime's side: estimator, clock sync, arrival times, the log."""

    est: Estimator = field(default_factory=lambda: Estimator(DRIVE, STEER, L, steer_sensor=POT))
    clock: McuClock = field(default_factory=McuClock)
    arrival: dict = field(default_factory=dict)
    lines: list = field(default_factory=list)

    def feed(self, mega: Mega, t0: float, t1: float, latency_s: float = LATENCY_S) -> None:
        """Every frame sampled in [t0, t1), arriving ``latency_s`` later."""
        for k in range(round(t0 / PERIOD_S), round(t1 / PERIOD_S)):
            fb = mega.frame(k * PERIOD_S)
            self.arrival[id(fb)] = (k * PERIOD_S + latency_s) * 1e9
            s = self.est.update(fb)
            self.clock.update(s.t, self.arrival[id(fb)])

    def reconnect(self, max_gap_s: float = MAX_GAP_S) -> None:
        self.est.reconnect(self.clock, lambda fb: self.arrival[id(fb)], max_gap_s=max_gap_s,
                           max_speed=MAX_SPEED, log=self.lines.append)
        self.clock.reset()


def outage(gap_s: float, after: Mega | None = None, before: Mega | None = None, max_gap_s: float = MAX_GAP_S,
           first_latency_s: float = LATENCY_S) -> Host:
    """Drive BEFORE_S, lose the link for ``gap_s``, come back to ``after`` (None: the same boot), drive on."""
    before = before or Mega()
    host = Host()
    host.reconnect()  # the first connection
    host.feed(before, 0.0, BEFORE_S)
    host.reconnect(max_gap_s)
    assert host.est.state is None  # nothing stale is served while the new connection says nothing
    back = BEFORE_S - PERIOD_S + gap_s
    host.feed(after or before, back, back + PERIOD_S, first_latency_s)
    host.feed(after or before, back + PERIOD_S, back + 0.2)
    return host


def pose_error(host: Host, t: float) -> float:
    s = host.est.state
    x, y, _ = true_pose(t)
    return math.hypot(s.x - x, s.y - y)


def last_t(gap_s: float) -> float:
    return BEFORE_S - PERIOD_S + gap_s + 0.2 - PERIOD_S


def test_the_same_boot_across_a_200_ms_outage_keeps_the_pose_on_the_arc():
    host = outage(0.2)
    assert any("same MCU boot" in line and "80 mm" in line for line in host.lines), host.lines
    t = last_t(0.2)
    s = host.est.state
    assert pose_error(host, t) < POSE_TOL_M
    assert s.theta == pytest.approx(true_pose(t)[2], abs=0.002)
    assert s.delta == pytest.approx(delta_at(t), abs=0.002)  # the homing kept (the counts did not restart)
    assert s.v == pytest.approx(V, abs=0.01) and s.omega == pytest.approx(OMEGA, abs=0.05)
    assert s.t == pytest.approx(t, abs=1e-6)  # the MCU time runs on
    # the same stream reset at the reconnect (as before) would have lost the outage's travel
    reset = Host()
    reset.feed(Mega(), 0.0, BEFORE_S)
    reset.est.reset()
    reset.feed(Mega(), BEFORE_S - PERIOD_S + 0.2, t + PERIOD_S)
    assert pose_error(reset, t) > 0.07


def test_a_restarted_mcu_resets_the_odometry_and_homes_again():
    restarted = Mega(boot_s=BEFORE_S + 0.05)  # booted during the outage: clock and counts from zero
    host = outage(0.2, after=restarted)
    assert any("not bridged" in line and "restarted" in line for line in host.lines), host.lines
    t = last_t(0.2)
    s = host.est.state
    # the pose held at the drop, the outage's travel lost (as before), the steering homed afresh
    assert pose_error(host, t) == pytest.approx(V * (0.2 - PERIOD_S), abs=0.005)
    assert s.delta == pytest.approx(delta_at(t), abs=0.01)
    assert s.t == pytest.approx(0.2 - PERIOD_S, abs=1e-6)  # the MCU time since the new connection


def test_an_outage_longer_than_bridge_gap_s_resets():
    host = outage(MAX_GAP_S + 0.1)
    assert any("longer than bridge_gap_s" in line for line in host.lines), host.lines
    assert host.est.state.t == pytest.approx(0.2 - PERIOD_S, abs=1e-6)
    assert pose_error(host, last_t(MAX_GAP_S + 0.1)) > 0.1
    never = outage(0.05, max_gap_s=0.0)  # bridge_gap_s = 0: always reset
    assert any("not bridged" in line for line in never.lines), never.lines


def test_a_first_frame_later_than_the_latency_allowed_resets():
    host = outage(0.1, first_latency_s=0.5 * MAX_GAP_S + 0.05)  # the frame waited 300 ms somewhere
    assert any("not bridged" in line and "advanced" in line for line in host.lines), host.lines


@pytest.mark.parametrize("gap_s", [0.05, 0.2])
def test_a_wrap_of_micros_during_the_outage_is_bridged(gap_s):
    wraps = Mega(clock0_us=U32 - round((600.0 + BEFORE_S) * 1e6) - 20_000)  # wraps 20 ms into the gap
    host = outage(gap_s, before=wraps)
    assert host.est.state is not None
    assert any("same MCU boot" in line for line in host.lines), host.lines
    assert pose_error(host, last_t(gap_s)) < POSE_TOL_M


def test_a_restart_near_the_wrap_with_counts_near_zero_is_not_bridged():
    """A clock near its wrap cannot tell a restart from the same boot: counts near zero decide."""
    last = Feedback(mcu_time_us=U32 - 30_000, drive_count=40, steer_count=3)
    fresh = Feedback(mcu_time_us=150_000, drive_count=2, steer_count=0)  # 120 ms later, as if wrapped
    host_ns = 0.18e9  # the restart booted 30 ms after the last sample: 150 ms since, 180 ms elapsed
    why = bridge_verdict(last, 0.0, fresh, host_ns, DRIVE.counts_per_unit, MAX_GAP_S, MAX_SPEED)
    assert "restart is possible" in why
    moved = Feedback(mcu_time_us=150_000, drive_count=wrap_int32(8_000_000 + 2000), steer_count=0)
    last_far = Feedback(mcu_time_us=U32 - 30_000, drive_count=8_000_000, steer_count=3)
    assert bridge_verdict(last_far, 0.0, moved, host_ns, DRIVE.counts_per_unit, MAX_GAP_S, MAX_SPEED) == ""


UP = 600_000_000  # us: ten minutes since the boot


@pytest.mark.parametrize("last_us, new_us, host_s, last_n, new_n, expect", [
    (UP, UP + 200_000, 0.2005, 700_000, 701_000, ""),  # the same boot
    (UP, UP + 60_000, 0.3005, 700_000, 700_500, ""),  # the same, its first frame 240 ms late
    (UP, 150_000, 0.2005, 700_000, 1000, "went back"),  # restarted
    (UP, UP + 50_000, 0.4005, 700_000, 700_500, "advanced"),  # 50 ms in 400 ms: not this clock
    (UP, UP + 230_000, 0.2005, 700_000, 701_000, "advanced"),  # ran ahead of the host
    (UP, UP + 200_000, 0.2005, 700_000, 900_000, "jumped"),  # 14 m in 200 ms
    (UP, UP + 200_000, 0.2005, 700_000, 0, "jumped"),  # the counts back at zero
    (UP, UP + 200_000, 0.6, 700_000, 701_000, "longer than"),  # past bridge_gap_s
    (200_000, 400_000, 0.2005, 0, 5, "near its boot"),  # right after its boot: a restart looks alike
])
def test_bridge_verdict(last_us, new_us, host_s, last_n, new_n, expect):
    """The verdict on a first feedback ``host_s`` (host time) after the last one."""
    last = Feedback(mcu_time_us=last_us, drive_count=last_n)
    fb = Feedback(mcu_time_us=new_us, drive_count=new_n)
    why = bridge_verdict(last, 0.0, fb, host_s * 1e9, DRIVE.counts_per_unit, MAX_GAP_S, MAX_SPEED)
    assert (expect in why) if expect else why == "", why


def test_two_reconnects_without_a_frame_between_bridge_from_the_last_sample():
    mega, host = Mega(), Host()
    host.reconnect()
    host.feed(mega, 0.0, BEFORE_S)
    host.reconnect()
    host.reconnect()  # came up, went down again before any feedback
    host.feed(mega, BEFORE_S - PERIOD_S + 0.15, BEFORE_S + 0.3)
    assert any("same MCU boot" in line for line in host.lines), host.lines
    assert pose_error(host, BEFORE_S + 0.3 - PERIOD_S) < POSE_TOL_M


def test_a_stale_frame_after_a_bridge_is_ignored():
    mega, host = Mega(), Host()
    host.reconnect()
    host.feed(mega, 0.0, BEFORE_S)
    stale = mega.frame(BEFORE_S - 2 * PERIOD_S)
    host.reconnect()
    host.feed(mega, BEFORE_S + 0.1, BEFORE_S + 0.2)
    before = host.est.state
    assert host.est.update(stale) is before  # older than the last: nothing new


# -- through the SIL device ------------------------------------------------------------------------

@pytest.mark.sil
@pytest.mark.timeout(60)
def test_sil_port_vanishing_without_a_reboot_keeps_the_odometry(tmp_path):
    """The SIL device's port vanishes for 0.1 s, its firmware model running on (no reboot); the
    runtime reconnects, bridges the odometry, and its pose ends where the plant is (at the last
    cycle, on the MCU clock: sim/truth.py; the plant's pose after the run has coasted on)."""
    from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
    from jetson.runtime.control_loop.runner import Runtime
    from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides
    from sim.truth import TruthRecorder, report_truth

    # a generous bound: the decision is the unit tests'; here the device must not have restarted
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(SIL_RT_PRIORITY),
                                                   {"estimator": {"bridge_gap_s": 1.5}}))
    dev = launch(cfg)
    lines: list[str] = []
    try:
        truth = TruthRecorder(dev).start()
        rt = Runtime(cfg, dev.port, tmp_path, log=lines.append, arm=True)

        def fault() -> None:
            wait_for(lambda: rt.supervisor.armed, 20.0, "the start (it waits ~1 s for the gyro's bias)")
            time.sleep(1.5)  # drives for a while before the glitch
            dev.vanish(0.1, reboot=False)  # a USB glitch: the MCU and its counters run on

        th = threading.Thread(target=fault)
        th.start()
        s = rt.run(5.0)
        th.join()
        true = report_truth(tmp_path, truth.stop())
        resets = dev.snapshot()["resets"]
    finally:
        dev.stop()
    bridged = [line for line in lines if "same MCU boot" in line]
    error = true["odometry_drift_end_m"]
    print(f"\n{bridged}; the pose at the last cycle {error * 1e3:.1f} mm from the plant's")
    assert resets == 0 and s["reconnects"] == 1
    assert len(bridged) == 1, [line for line in lines if "odometry" in line]
    travelled_mm = float(bridged[0].split(" over ")[1].split(" mm")[0])
    # measured: the runs without an outage end 11-22 mm from the plant (the SIL odometry's drift), with
    # the outage bridged 11-19 mm; reset instead (bridge_gap_s = 0) 118 mm, the outage's ~100 mm lost
    assert travelled_mm >= 50 and error * 1e3 < 0.5 * travelled_mm
