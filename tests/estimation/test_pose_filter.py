"""The pose filter (jetson/estimation/pose_filter.py) on simulated drives: the gyro's heading and
bias, the wheel scale from fixes, latency compensation, the gates; and the pose-fix inputs
(jetson/runtime/nav/pose_fix_input.py): JSON and ROS messages to fixes, rejections counted."""

from __future__ import annotations

import json
import math
import random
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.estimation.pose_filter import (
    IB,
    IK,
    ITH,
    IX,
    IY,
    Fix,
    N,
    PoseFilter,
    PoseFilterConfig,
    Step,
    propagate,
)
from jetson.runtime.nav.nav_mapping import Rejected
from jetson.runtime.nav.pose_fix_input import covariance, parse_pose_fix, pose_fix_datagram, pose_fix_from_ros

pytestmark = pytest.mark.unit

L = 0.3
DT = 0.01
SIGMA = 0.005  # mocap: 5 mm
COV = ((SIGMA ** 2, 0.0, 0.0), (0.0, SIGMA ** 2, 0.0), (0.0, 0.0, math.radians(0.3) ** 2))


def drive(*, seconds: float = 25.0, bias_dps: float = 0.3, wheel_scale: float = 1.01,
          understeer: float = 0.99, fix_hz: float = 0.0, latency_s: float = 0.03, gyro: bool = True,
          seed: int = 1,
          stand_s: float = 2.0, bias_step_dps: float = 0.0, cfg: PoseFilterConfig | None = None) -> dict:
    """A 0.6 m/s circle after ``stand_s`` at rest: the encoder counts ``wheel_scale`` times the true
    travel, the car turns ``understeer`` times the kinematic rate, the gyro reads the true rate plus
    its bias (``bias_step_dps`` more from 5 s on) and noise; fixes of the truth (5 mm) at ``fix_hz``,
    arriving ``latency_s`` late."""
    rng = random.Random(seed)
    f = PoseFilter(cfg or PoseFilterConfig(), L)
    f.engage(0.0, 0.0, 0.0, 0.0)
    x = y = th = odo_x = odo_y = odo_th = 0.0
    pending: list[tuple[float, Fix]] = []
    err, odo_err = [], []
    n_fix_every = round(1.0 / (fix_hz * DT)) if fix_hz else 0
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        moving = t > stand_s
        ds = 0.6 * DT if moving else 0.0
        delta = 0.3 if moving else 0.0
        dth = ds * math.tan(delta) / L * understeer
        x += ds * math.cos(th + 0.5 * dth)
        y += ds * math.sin(th + 0.5 * dth)
        th += dth
        ds_w = ds * wheel_scale
        dth_kin = ds_w * math.tan(delta) / L
        odo_x += ds_w * math.cos(odo_th + 0.5 * dth_kin)
        odo_y += ds_w * math.sin(odo_th + 0.5 * dth_kin)
        odo_th += dth_kin
        bias = math.radians(bias_dps + (bias_step_dps if t >= 5.0 else 0.0))
        rate = dth / DT + bias + rng.gauss(0.0, math.radians(0.03)) if gyro else None
        f.step(t, Step(DT, ds_w, dth_kin, rate, not moving))
        if n_fix_every and k % n_fix_every == 0:
            pending.append((t + latency_s, Fix(t, x + rng.gauss(0, SIGMA), y + rng.gauss(0, SIGMA),
                                               th + rng.gauss(0, math.radians(0.3)), COV)))
        while pending and pending[0][0] <= t + 1e-9:
            f.fix(pending.pop(0)[1])
        err.append(math.hypot(f.x[0] - x, f.x[1] - y))
        odo_err.append(math.hypot(odo_x - x, odo_y - y))
    return {"rmse": float(np.sqrt(np.mean(np.square(err)))),
            "odo_rmse": float(np.sqrt(np.mean(np.square(odo_err)))),
            "heading_err_deg": math.degrees(f.x[2] - th), "odo_heading_err_deg": math.degrees(odo_th - th),
            "filter": f}


def test_the_gyro_holds_the_heading_that_understeer_turns_in_the_odometry():
    r = drive()
    assert abs(r["odo_heading_err_deg"]) > 10.0  # 2 % too much kinematic turn over 820 deg: 16 deg
    assert abs(r["heading_err_deg"]) < 0.5
    assert r["rmse"] < 0.2 * r["odo_rmse"]
    assert math.degrees(r["filter"].x[3]) == pytest.approx(0.3, abs=0.01)  # the bias, from the standing


def test_without_a_standing_the_gyro_waits_for_a_known_bias():
    r = drive(stand_s=0.0, bias_dps=3.0)  # never stood: the bias is not known, the gyro is not trusted
    f = r["filter"]
    assert f.gyro_steps == 0 and f.kinematic_steps > 0
    assert r["heading_err_deg"] == pytest.approx(r["odo_heading_err_deg"], abs=0.5)


def test_fixes_bound_the_error_and_identify_the_wheel_scale_and_the_bias():
    r = drive(fix_hz=20.0, bias_dps=0.5, stand_s=0.0)  # never stood: the bias from the fixes alone
    f = r["filter"]
    assert r["rmse"] < 0.003 < 0.1 * r["odo_rmse"]
    assert f.accepted > 450 and not f.rejected
    assert math.degrees(f.x[3]) == pytest.approx(0.5, abs=0.02)
    assert f.x[4] == pytest.approx(1 / 1.01, abs=0.002)  # the true travel per counted travel


def test_a_bias_that_moves_gates_the_fixes_until_the_filter_reanchors():
    alone = drive(bias_dps=0.5, bias_step_dps=0.3)  # the bias moves after the standing: the heading drifts
    assert abs(alone["heading_err_deg"]) > 4.0
    r = drive(fix_hz=20.0, bias_dps=0.5, bias_step_dps=0.3)
    f = r["filter"]
    assert f.rejected.get("gated", 0) >= f.cfg.lockout_fixes and f.reanchored >= 1
    assert abs(r["heading_err_deg"]) < 0.3
    assert r["rmse"] < 0.01 < 0.2 * alone["rmse"]
    assert math.degrees(f.x[3]) == pytest.approx(0.8, abs=0.02)  # the moved bias, from the fixes


def test_latency_compensation_matters():
    on = drive(fix_hz=20.0, latency_s=0.03)
    cfg = PoseFilterConfig(history_s=0.05)
    # fixes applied as if they were of now: stamp = arrival (what a filter without compensation does)
    f = PoseFilter(cfg, L)
    assert on["rmse"] < 0.002
    rng = random.Random(2)
    f.engage(0.0, 0.0, 0.0, 0.0)
    x = y = th = 0.0
    lagged: list[tuple[float, float, float]] = []
    errs = []
    for k in range(1, 2501):
        t = k * DT
        ds, delta = 0.6 * DT, 0.3
        dth = ds * math.tan(delta) / L
        x += ds * math.cos(th + 0.5 * dth)
        y += ds * math.sin(th + 0.5 * dth)
        th += dth
        f.step(t, Step(DT, ds, dth, dth / DT + rng.gauss(0, 1e-3), False))
        lagged.append((x, y, th))
        if k % 5 == 0 and len(lagged) > 3:
            lx, ly, lth = lagged[-4]  # 30 ms old truth, stamped now
            f.fix(Fix(t, lx, ly, lth, COV))
        errs.append(math.hypot(f.x[0] - x, f.x[1] - y))
    assert float(np.sqrt(np.mean(np.square(errs)))) > 3 * on["rmse"]


def test_fixes_out_of_history_in_the_future_or_far_off_are_rejected_and_counted():
    f = PoseFilter(PoseFilterConfig(), L)
    f.engage(0.0, 0.0, 0.0, 0.0, bias=0.0)
    for k in range(1, 101):
        f.step(k * DT, Step(DT, 0.006, 0.0, 0.0, False))
    x0 = f.x.copy()
    assert not f.fix(Fix(0.2, 0.0, 0.0, 0.0, COV))  # 0.8 s old: beyond history_s 0.5
    assert not f.fix(Fix(1.5, 0.6, 0.0, 0.0, COV))  # 0.5 s in the future
    assert not f.fix(Fix(1.0, 5.0, 0.0, 0.0, COV))  # 4.4 m from the estimate: gated
    assert not f.fix(Fix(math.nan, 0.6, 0.0, 0.0, COV))
    assert f.rejected == {"too_old": 1, "future": 1, "gated": 1, "nonfinite": 1}
    assert np.array_equal(f.x, x0)  # nothing applied
    assert f.fix(Fix(0.98, 0.59, 0.004, 0.0, COV))  # 20 ms old, 4 mm off: applied, replayed to now
    assert f.accepted == 1 and f.x[1] > x0[1]


def test_the_heading_innovation_is_wrapped():
    f = PoseFilter(PoseFilterConfig(), L)
    f.engage(0.0, 0.0, 0.0, 3.13, bias=0.0)
    f.step(DT, Step(DT, 0.0, 0.0, 0.0, False))
    wide = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 0.01 ** 2))
    assert f.fix(Fix(DT, 0.0, 0.0, -3.13, wide))  # 0.023 rad away across +-pi, not 6.26
    assert 3.13 < f.x[2] < 3.13 + 0.024


def test_a_position_only_fix_and_the_covariance_stays_symmetric_positive():
    r = drive(seconds=6.0, fix_hz=10.0)
    p = r["filter"].p
    assert np.allclose(p, p.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(p) > -1e-15)
    f = r["filter"]
    assert f.fix(Fix(f.t, float(f.x[0]) + 0.002, float(f.x[1]), None, ((SIGMA ** 2, 0.0), (0.0, SIGMA ** 2))))


# -- the inputs ------------------------------------------------------------------------------------------


def test_the_json_fix_round_trips_and_its_stamp_becomes_monotonic_time():
    import time

    t_unix = time.time() - 0.03
    data = pose_fix_datagram(1.0, -2.0, 0.5, t_unix, (1e-4, 2e-4, 3e-4))
    hf = parse_pose_fix(json.loads(data), arrival_ns=0, sigma_m=0.01, sigma_rad=0.01)
    assert (hf.x, hf.y, hf.theta) == (1.0, -2.0, 0.5)
    assert hf.cov == ((1e-4, 0.0, 0.0), (0.0, 2e-4, 0.0), (0.0, 0.0, 3e-4))
    assert abs(hf.stamp_ns - (time.monotonic_ns() - 30_000_000)) < 5_000_000
    no_t = parse_pose_fix({"pose": {"x": 0, "y": 0}}, arrival_ns=123, sigma_m=0.02, sigma_rad=0.1)
    assert no_t.stamp_ns == 123 and no_t.theta is None and no_t.cov == ((4e-4, 0.0), (0.0, 4e-4))


@pytest.mark.parametrize(("obj", "reason"), [
    ({"v": 1.0}, "not_pose"),
    ({"pose": {"x": 1.0}}, "missing"),
    ({"pose": {"x": "1", "y": 0}}, "not_number"),
    ({"pose": {"x": True, "y": 0}}, "not_number"),
    ({"pose": {"x": 1e400, "y": 0}}, "nonfinite"),
    ({"pose": {"x": 0, "y": 0, "cov": [1e-4, -1e-4]}}, "bad_cov"),
    ({"pose": {"x": 0, "y": 0, "cov": [1e-4, 1e-3, 0.0, 1e-4]}}, "bad_cov"),  # not symmetric
    ({"pose": {"x": 0, "y": 0, "cov": [1e-4]}}, "bad_cov"),
])
def test_bad_fixes_are_rejected_with_a_reason(obj, reason):
    with pytest.raises(Rejected) as exc:
        parse_pose_fix(obj, arrival_ns=0, sigma_m=0.01, sigma_rad=0.01)
    assert exc.value.reason == reason


def test_a_full_covariance_must_be_positive_definite():
    assert covariance([1e-4, 5e-5, 5e-5, 1e-4], 2, 0.01, 0.01) == ((1e-4, 5e-5), (5e-5, 1e-4))
    with pytest.raises(Rejected):
        covariance([1e-4, 2e-4, 2e-4, 1e-4], 2, 0.01, 0.01)  # symmetric, not positive definite


def ros_msg(x: float, y: float, yaw: float, stamp_ns: int, cov: list[float]) -> SimpleNamespace:
    q = SimpleNamespace(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=0.0), orientation=q)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(to_nsec=lambda: stamp_ns)),
                           pose=SimpleNamespace(pose=pose, covariance=cov))


def test_a_ros_pose_with_covariance_becomes_a_fix():
    import time

    cov = [0.0] * 36
    cov[0], cov[7], cov[35], cov[1], cov[6] = 4e-4, 9e-4, 1e-3, 1e-4, 1e-4
    hf = pose_fix_from_ros(ros_msg(1.0, 2.0, 2.5, time.time_ns() - 10_000_000, cov))
    assert (hf.x, hf.y) == (1.0, 2.0) and hf.theta == pytest.approx(2.5)
    assert hf.cov == ((4e-4, 1e-4, 0.0), (1e-4, 9e-4, 0.0), (0.0, 0.0, 1e-3))
    assert abs(hf.stamp_ns - (time.monotonic_ns() - 10_000_000)) < 5_000_000
    zeros = pose_fix_from_ros(ros_msg(0.0, 0.0, 0.0, 1, [0.0] * 36))  # an unset covariance: the defaults
    assert zeros.cov[0][0] == pytest.approx(1e-4)
    with pytest.raises(Rejected):
        pose_fix_from_ros(ros_msg(math.nan, 0.0, 0.0, 1, cov))


def test_a_rehearsal_keeps_nothing():
    """The runtime's warm-up runs the filter's last step again before each deadline: the state, its
    covariance and the counts stay as they were, and the next step is the one it would have been."""
    f = drive(seconds=3.0)["filter"]
    twin = drive(seconds=3.0)["filter"]
    x, p, steps = f.x.copy(), f.p.copy(), (f.gyro_steps, f.kinematic_steps)
    f.rehearse()
    assert np.array_equal(f.x, x) and np.array_equal(f.p, p) and (f.gyro_steps, f.kinematic_steps) == steps
    nxt = Step(DT, 0.006, 0.006 * math.tan(0.3) / L, math.radians(0.3), False)
    f.step(3.01, nxt)
    twin.step(3.01, nxt)
    assert np.array_equal(f.x, twin.x) and np.array_equal(f.p, twin.p)
    PoseFilter(PoseFilterConfig(), L).rehearse()  # not engaged, no step yet: nothing to do


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=25, max_size=25), st.lists(st.floats(-1.0, 1.0), min_size=8,
                                                                          max_size=8),
       st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6))
def test_the_sparse_propagation_is_the_dense_f_p_ft_plus_q(a, g, q):
    """propagate() (the predict's covariance, written for F's eight entries off the identity) equals
    the textbook dense F P F^T + Q for any covariance and any Jacobian of that shape."""
    m = np.array(a).reshape(N, N)
    p = m @ m.T  # symmetric, positive semi-definite
    f = np.eye(N)
    f[IX, ITH], f[IX, IB], f[IX, IK], f[IY, ITH], f[IY, IB], f[IY, IK], f[ITH, IB], f[ITH, IK] = g
    qm = np.zeros((N, N))
    qm[IX, IX], qm[IY, IY], qm[IX, IY], qm[ITH, ITH], qm[IB, IB], qm[IK, IK] = q
    qm[IY, IX] = qm[IX, IY]
    assert np.allclose(propagate(p, tuple(g), tuple(q)), f @ p @ f.T + qm, rtol=1e-12, atol=1e-12)
