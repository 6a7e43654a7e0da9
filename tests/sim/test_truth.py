"""The true pose beside the estimate (sim/truth.py): alignment on the MCU clock, the figures' definitions,
and ``clmr sim``'s parity keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.metrics import TRUTH_KEYS as SIM_TRUTH_KEYS
from sim.truth import TRUTH_KEYS, interpolate, true_pose, truth_figures, unwrap_u32

pytestmark = pytest.mark.unit

R, V = 1.5, 0.6  # the packaged circle: centre (0, R), counter-clockwise from the origin


def circle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = V * t / R
    return R * np.sin(a), R - R * np.cos(a), a


def snapshots(boot: int, t0: float, t1: float, hz: float = 50.0, mcu0: float = 0.0) -> list[tuple]:
    t = np.arange(t0, t1, 1.0 / hz)
    x, y, th = circle(t)
    return [(boot, int(round(mcu0 + ti * 1e6)), xi, yi, thi, V)
            for ti, xi, yi, thi in zip(t, x, y, th, strict=True)]


def cycle_log(mcu_us: np.ndarray, est_offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    names = ("t", "x", "y", "theta", "x_r", "y_r", "fb_seq", "feedback_seq", "mcu_time_us")
    d = np.zeros(len(mcu_us), dtype=[(n, float) for n in names])
    t = np.asarray(mcu_us, dtype=float) * 1e-6
    x, y, th = circle(t)
    d["t"], d["mcu_time_us"] = t + 0.5, mcu_us
    d["x"], d["y"], d["theta"] = x + est_offset[0], y + est_offset[1], th + est_offset[2]
    d["x_r"], d["y_r"] = x, y
    d["fb_seq"] = d["feedback_seq"] = np.arange(len(mcu_us))
    return d


def test_the_truth_is_interpolated_at_each_sample_s_mcu_time():
    samples = snapshots(1, 0.0, 5.0)
    q = np.arange(10_000, 4_900_000, 7_777.0)  # between snapshots
    got = interpolate(samples, q)
    x, y, th = circle(q * 1e-6)
    assert np.max(np.hypot(got[:, 0] - x, got[:, 1] - y)) < 1e-6  # Hermite with the plant's velocity
    assert np.max(np.abs(got[:, 2] - th)) < 1e-6
    assert np.isnan(interpolate(samples, np.array([-1.0, 6e6]))).all()  # outside the snapshots: unknown


def test_only_the_last_boot_is_compared_and_a_wrap_is_no_restart():
    old = snapshots(0, 0.0, 2.0)  # before the port open's reset: another clock
    new = snapshots(1, 0.0, 3.0)
    mcu = np.concatenate([np.arange(0, 1_000_000, 10_000), np.arange(0, 2_500_000, 10_000)]).astype(float)
    d = cycle_log(mcu)
    truth, why = true_pose(d, old + new)
    assert not why
    assert np.isnan(truth[:100]).all() and np.isfinite(truth[100:]).all()
    f = truth_figures(d, truth)
    assert f["true_rmse_x"] < 1e-6 and f["odometry_drift_end_m"] < 1e-6
    near = 2**32 - 50_000.0
    assert unwrap_u32(np.array([near, near + 30_000, 10_000.0]))[-1] == 2**32 + 10_000


def test_the_figures_definitions():
    mcu = np.arange(0, 2_000_000, 10_000, dtype=float)
    samples = snapshots(0, 0.0, 2.1)
    d = cycle_log(mcu, est_offset=(0.003, -0.004, math.radians(359.5)))  # a heading 0.5 deg low, wrapped
    d["x_r"] += 0.002  # the reference 2 mm off the truth in x
    truth, why = true_pose(d, samples)
    f = truth_figures(d, truth)
    assert not why and set(TRUTH_KEYS) <= set(f)
    assert f["true_rmse_x"] == pytest.approx(0.002, abs=1e-6)
    assert f["true_rmse_y"] == pytest.approx(0, abs=1e-6)
    assert f["odometry_drift_end_m"] == pytest.approx(0.005, abs=1e-6)
    assert f["heading_drift_deg"] == pytest.approx(-0.5, abs=1e-6)
    assert f["true_pose_cycles"] == len(mcu)


def test_a_log_without_the_mcu_time_says_so():
    d = cycle_log(np.arange(0, 100_000, 10_000, dtype=float))
    old = d[[n for n in d.dtype.names if n != "mcu_time_us"]]
    truth, why = true_pose(old, snapshots(0, 0.0, 1.0))
    assert "mcu_time_us" in why and np.isnan(truth).all()


def test_clmr_sim_reports_the_same_keys_its_state_being_the_truth():
    from sim.engine import simulate
    from sim.scenario import ScenarioConfig

    m = simulate(ScenarioConfig(duration=1.0)).metrics
    assert SIM_TRUTH_KEYS == TRUTH_KEYS
    assert m["true_rmse_x"] == m["rmse_x"] and m["true_rmse_y"] == m["rmse_y"]
    assert m["odometry_drift_end_m"] == 0.0 and m["heading_drift_deg"] == 0.0
