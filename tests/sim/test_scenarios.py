"""Section 4 scenarios: the acceptance figures of the simulation core (25 s runs, 1 ms RK4)."""

import dataclasses
import functools

import numpy as np
import pytest

from sim.engine import simulate
from sim.scenario import ScenarioConfig

BASE = ScenarioConfig()
KEYS4 = ("rmse_x", "rmse_y", "rmse_v", "rmse_omega")


@functools.cache
def run(**kw):
    return simulate(dataclasses.replace(BASE, **kw)).metrics


@pytest.mark.timeout(120)
def test_paper_mode_ideal_matches_table4():
    m = run(controller="adaptive-nftsmc")
    assert not m["diverged"]
    # within 1.5x of Table 4 (0.010 m/s, 0.015 rad/s)
    assert 0.010 / 1.5 <= m["rmse_v"] <= 0.010 * 1.5
    assert 0.015 / 1.5 <= m["rmse_omega"] <= 0.015 * 1.5
    assert m["convergence_time"] is not None and m["convergence_time"] <= 1.0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("scenario", ["ideal", "disturbed"])
def test_ranking_adaptive_beats_anftsmc_beats_smc(scenario):
    a, b, c = (
        run(controller=n, scenario=scenario, channels="drive") for n in ("adaptive-nftsmc", "anftsmc", "smc")
    )
    for key in KEYS4:
        assert a[key] < b[key] < c[key], (key, a[key], b[key], c[key])


@pytest.mark.timeout(120)
def test_step_size_converged():
    coarse = run(controller="adaptive-nftsmc")
    fine = simulate(dataclasses.replace(BASE, dt=1e-4)).metrics
    for key in KEYS4 + ("rms_torque_drive", "rms_torque_steer", "convergence_time"):
        assert abs(coarse[key] - fine[key]) <= 0.10 * abs(fine[key]), key


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "kw, bound",
    [({}, 0.005), ({"rate_hz": 100.0}, 0.005), ({"scenario": "disturbed", "channels": "drive"}, 0.010)],
)
def test_tracking_mode_circle_position_error(kw, bound):
    m = run(mode="tracking", **kw)
    assert not m["diverged"]
    assert m["rmse_x"] <= bound and m["rmse_y"] <= bound, m


@pytest.mark.timeout(60)
def test_tracking_mode_other_trajectories():
    for traj in ("lemniscate", "line-turn"):
        m = simulate(dataclasses.replace(BASE, mode="tracking", trajectory=traj, duration=10.0)).metrics
        assert m["rmse_x"] < 0.005 and m["rmse_y"] < 0.005, (traj, m)


@pytest.mark.timeout(60)
def test_tracking_loop_removes_paper_mode_offset():
    paper = simulate(dataclasses.replace(BASE, duration=10.0)).metrics
    tracking = simulate(dataclasses.replace(BASE, duration=10.0, mode="tracking")).metrics
    assert tracking["max_abs_x"] < 0.2 * paper["max_abs_x"]
    assert tracking["max_abs_y"] < 0.2 * paper["max_abs_y"]


@pytest.mark.timeout(60)
def test_batch_equals_single_runs():
    cfg = dataclasses.replace(BASE, scenario="disturbed", channels="drive", mode="tracking", duration=2.0)
    batch = simulate(cfg, seeds=[3, 4, 5])
    for i, seed in enumerate([3, 4, 5]):
        one = simulate(dataclasses.replace(cfg, seed=seed)).metrics
        for key in KEYS4 + ("rms_torque_drive", "max_abs_x"):
            assert batch.metrics[key][i] == pytest.approx(one[key], rel=1e-9)
    assert len(set(batch.metrics["rms_torque_drive"])) == 3  # seeds differ


@pytest.mark.timeout(60)
def test_seeded_disturbance_is_reproducible_and_channel_masked():
    cfg = dataclasses.replace(BASE, scenario="disturbed", channels="drive", duration=1.0)
    a = simulate(cfg, record=True).series
    b = simulate(cfg, record=True).series
    np.testing.assert_array_equal(a["dist_drive"], b["dist_drive"])
    assert np.all(a["dist_steer"] == 0.0) and np.any(a["dist_drive"] != 0.0)
    both = simulate(dataclasses.replace(cfg, channels="both"), record=True).series
    assert np.any(both["dist_steer"] != 0.0)


@pytest.mark.timeout(60)
def test_divergence_is_a_result_not_a_traceback():
    # 100 N/N m random disturbance on both channels: steering flies off, position error explodes
    cfg = dataclasses.replace(
        BASE,
        scenario="disturbed",
        channels="both",
        duration=5.0,
        error_bound=0.05,
        disturbance=dataclasses.replace(BASE.disturbance, amplitude=100.0),
    )
    m = simulate(cfg).metrics
    assert m["diverged"] is True
    assert m["rmse_x"] is None and m["convergence_time"] is None
    assert 0.0 < m["diverged_at"] < 5.0
    assert run(controller="adaptive-nftsmc")["diverged_at"] is None
    batch = simulate(cfg, seeds=[0, 1]).metrics
    assert batch["diverged"] == [True, True]


def test_rate_must_divide_step():
    with pytest.raises(ValueError, match="whole number"):
        simulate(dataclasses.replace(BASE, rate_hz=300.0, duration=0.1))


@pytest.mark.timeout(60)
def test_zero_order_hold_holds_the_torque_between_samples():
    s = simulate(dataclasses.replace(BASE, rate_hz=100.0, duration=0.5), record=True).series
    T = s["torque_drive"]
    blocks = T[:500].reshape(50, 10)  # 10 RK4 steps of 1 ms per 10 ms control period
    assert np.all(blocks == blocks[:, :1])
    assert len(np.unique(blocks[:, 0])) > 40
    c = simulate(dataclasses.replace(BASE, duration=0.5), record=True).series["torque_drive"]
    assert len(np.unique(c[:500])) > 400  # continuous: a new value every step


@pytest.mark.timeout(60)
def test_disturbance_model_of_section_4_2():
    s = simulate(
        dataclasses.replace(BASE, scenario="disturbed", channels="both", duration=3.0), record=True
    ).series
    r_drive = s["dist_drive"] - 0.4 * s["torque_drive"]
    r_steer = s["dist_steer"] - 0.4 * s["torque_steer"]
    for r in (r_drive, r_steer):
        assert np.all(np.abs(r) <= 0.4 + 1e-12)
        blocks = r[:3000].reshape(30, 100)  # held for 0.1 s
        assert np.allclose(blocks, blocks[:, :1], atol=1e-12)
        assert np.std(blocks[:, 0]) > 0.1  # uniform on [-0.4, 0.4]: std 0.23
