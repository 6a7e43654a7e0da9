"""Control under delay and slow rates: the state predictor, the per-channel gains for the rate and the
delay, the per-channel limit-cycle and saturation figures and the robustness report's words. Figures
measured (bench/robustness.py --stability) are in sim/README.md ("Control on a real robot")."""

import dataclasses
import math

import numpy as np
import pytest

from jetson.control import make_controller
from jetson.control.controllers import ControlResult, LawInputs
from jetson.control.laws import nftsm_surface
from jetson.control.predictor import StatePredictor
from jetson.control.tuning import (
    INERTIA_FLOOR,
    channel_bounds,
    effective_delay,
    loop_gain_limit,
    steering_angle_gain,
)
from jetson.dynamics import ModelConstants, RobotParams
from jetson.ops import ARRAY, SCALAR
from sim.engine import simulate
from sim.metrics import ControlMonitor
from sim.rigid_body import rk4_step
from sim.robustness import execution
from sim.robustness.report import markdown
from sim.robustness.sampling import draw
from sim.robustness.spec import load_spec
from sim.scenario import ScenarioConfig

pytestmark = pytest.mark.unit

LEMNISCATE = ScenarioConfig(mode="tracking", trajectory="lemniscate", rate_hz=100.0, delay_ms=20.0)
STATE = [0.1, -0.2, 0.3, 0.05, 0.6, 0.4]  # x, y, θ, δ, v, ω


# -- predictor -------------------------------------------------------------------------------------

def _applied(cmds, period: float, horizon: float, h: float = 1e-4):
    """The model from STATE over ``horizon`` with the commands in flight applied as the plant gets them:
    ``cmds[j]`` (the latest first) from ``horizon − (j+1) period`` to ``horizon − j period``."""
    k, st = ModelConstants.of(RobotParams()), list(STATE)
    for n in range(int(round(horizon / h))):
        t = (n + 0.5) * h
        j = int(math.floor((horizon - t) / period))
        T = cmds[j] if j < len(cmds) else (0.0, 0.0)
        st = rk4_step(k, st, h, lambda stage, s, T=T: T, SCALAR)
    return st


def test_the_prediction_is_the_model_over_the_commands_in_flight():
    period, cmds = 0.01, [(2.0, 0.01), (-1.0, -0.02), (4.0, 0.03)]
    p = StatePredictor(period=period)
    for c in reversed(cmds):  # the oldest pushed first
        p.push(*c)
    for horizon in (0.004, 0.01, 0.025):
        got, want = p.predict(STATE, horizon), _applied(cmds, period, horizon)
        assert got == pytest.approx(want, rel=1e-6, abs=1e-9), horizon
    assert p.predict(STATE, 0.0) == STATE  # no horizon: the measurement
    moved = p.predict(STATE, 0.025)
    assert abs(moved[4] - STATE[4]) > 0.005 and abs(moved[5] - STATE[5]) > 0.01  # the commands act


def test_a_batch_predicts_each_run_over_its_own_horizon():
    period, cmds = 0.02, [(1.0, 0.02), (-3.0, 0.01)]
    one, many = StatePredictor(period=period), StatePredictor(period=period, xp=ARRAY)
    for c in reversed(cmds):
        one.push(*c)
        many.push(np.full(3, c[0]), np.full(3, c[1]))
    horizons = np.array([0.0, 0.013, 0.035])
    batch = many.predict([np.full(3, x) for x in STATE], horizons, lag=0.005)
    for n, horizon in enumerate(horizons):
        alone = one.predict(STATE, float(horizon), lag=0.005)
        assert [b[n] for b in batch] == pytest.approx(alone, rel=1e-12, abs=1e-15)


def test_the_predictor_is_inert_without_delay_and_in_paper_mode():
    paper = ScenarioConfig(duration=2.0)
    assert simulate(paper).metrics == simulate(dataclasses.replace(paper, predictor="off")).metrics
    sampled = dataclasses.replace(paper, rate_hz=100.0, mode="tracking")  # no delay, exact sensors
    assert simulate(sampled).metrics == simulate(dataclasses.replace(sampled, predictor="off")).metrics


# -- gains for the rate and the delay ---------------------------------------------------------------

def test_the_loop_gain_limit_and_the_bounds_per_channel():
    assert loop_gain_limit(0.04, 0.0) == pytest.approx(25.0)  # deadbeat: G T = 1, half of 2
    assert loop_gain_limit(0.01, 0.01) == pytest.approx(math.sin(math.pi / 6) / 0.01)
    per_run = loop_gain_limit(0.01, np.array([0.0, 0.01, 0.04]))
    assert per_run[0] > per_run[1] > per_run[2] > 0.0  # more delay, smaller gain
    assert effective_delay(0.02, 0.005) == pytest.approx(0.025)
    assert effective_delay(0.02, 0.005, predicted=True) == pytest.approx(0.25 * 0.025)
    g = make_controller("adaptive-nftsmc").gains
    b = channel_bounds(g, 0.01, 0.0)
    base = 100.0 / (g.surface.beta * g.surface.a_over_b)
    assert b.k1_max == pytest.approx(tuple(r * base for r in INERTIA_FLOOR))
    assert b.slope_max == b.k1_max and b.k1_max[1] < b.k1_max[0]  # the steering's inertia: less certain
    assert steering_angle_gain(20.0, 0.01, 0.0) == 20.0  # 100 Hz: the tracking law's own
    assert steering_angle_gain(20.0, 0.04, 0.0) == pytest.approx(0.5 * INERTIA_FLOOR[1] * 25.0)


def _soft_sign_slope(ctrl) -> float:
    """``(K̂2 + ε̂)/σ`` as the steering torque shows it: ``−∂T2/∂s / I_w − K̂1`` at ``s = 0``, e = 0.1 rad/s
    (``s`` moved by ``∫e`` alone, δ = 0: ``T2 = I_w u2 + …``)."""
    g, e, d = ctrl.gains.surface, 0.1, 1e-7
    lo, hi = -1.0, 0.0  # ∫e with s(∫e, e) = 0 (s rises with ∫e)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if nftsm_surface(mid, e, g) < 0.0 else (lo, mid)
    out = [ctrl.law(LawInputs(0.0, 0.0, lo + x, 0.0, e, 0.0, 1.0, 0.0, 0.6, 0.3, 0.0, 0.0)) for x in (-d, d)]
    return -(out[1].torque_steer - out[0].torque_steer) / (out[1].s_omega - out[0].s_omega) / ctrl.model.I_w \
        - out[0].k1_omega


def test_the_controller_keeps_both_bounds_per_channel():
    c = make_controller("adaptive-nftsmc")
    c.bound_gains((30.0, 10.0), (20.0, 5.0))
    r = c.update(0.0, 0.6 + 1e-3, 0.3 + 1e-3, 0.0, 0.6, 0.3, 0.0, 0.0)  # small errors: K̂1 ~ 400 unbounded
    assert (r.k1_v, r.k1_omega) == (30.0, 10.0)
    assert _soft_sign_slope(c) == pytest.approx(5.0, rel=0.05)  # (K̂2 + ε̂)/σ held at the steer's bound
    free = make_controller("adaptive-nftsmc")
    assert _soft_sign_slope(free) == pytest.approx(30.0 / 0.8, rel=0.05)  # the paper's K̂2/σ (|ė| = 1)
    c.bound_gains((1e6, 1e6), (1e6, 1e6))  # a looser bound keeps the tighter one
    assert c.update(0.01, 0.6 + 1e-3, 0.3, 0.0, 0.6, 0.3, 0.0, 0.0).k1_v == 30.0


# -- the lemniscate at 20 ms ------------------------------------------------------------------------

@pytest.mark.timeout(120)
@pytest.mark.parametrize("actuator", ["ideal", "motor"])
def test_the_lemniscate_with_20_ms_stays_within_10_mm_without_a_limit_cycle(actuator):
    m = simulate(dataclasses.replace(LEMNISCATE, actuator=actuator)).metrics  # measured 0.58 / 0.53 mm
    assert not m["diverged"] and not m["limit_cycle"], m
    assert m["rmse_x"] <= 0.010 and m["rmse_y"] <= 0.010, m


@pytest.mark.timeout(120)
def test_at_25_hz_and_30_ms_the_prediction_is_what_keeps_the_path():
    cfg = dataclasses.replace(LEMNISCATE, rate_hz=25.0, delay_ms=30.0, actuator="motor", encoder_cpr=192,
                              noise=1.0, duration=12.0)
    on = simulate(cfg).metrics  # measured 1.1 mm RMSE, 8 mm max
    off = simulate(dataclasses.replace(cfg, predictor="off")).metrics  # measured 103 mm, 0.51 m max
    assert not on["diverged"] and not on["limit_cycle"] and on["rmse_x"] <= 0.005, on
    assert off["diverged"] or off["rmse_x"] > 10 * on["rmse_x"], off


@pytest.mark.timeout(120)
def test_the_realistic_spec_is_stable_at_the_edges_of_the_stability_map():
    """Draws of the shipped spec at the delays the map must be green to: 40 ms at 100 and 50 Hz,
    30 ms at 25 Hz (8 s runs, one batch per rate)."""
    spec = load_spec("sim/robustness/specs/realistic.toml")
    d = draw(spec, 6)
    for rate, delay in ((25.0, 30.0), (50.0, 40.0), (100.0, 40.0)):
        base = dataclasses.replace(spec.scenario, rate_hz=rate, duration=8.0)
        values = {p: v for p, v in d.values.items() if p != "rate_hz"}
        values["delay_ms"] = tuple(np.linspace(delay - 8.0, delay, d.n))
        chunk = execution.Chunk(0, d.seeds, values)
        m = execution.run_chunk(base, spec.gains, chunk).metrics
        assert not any(m["diverged"]) and not any(m["limit_cycle"]), (rate, m["limit_cycle_steer"])
        worst = max(math.hypot(x, y) for x, y in zip(m["rmse_x"], m["rmse_y"], strict=True))
        assert worst < spec.study.stable_rmse, (rate, worst)


# -- per-channel figures ----------------------------------------------------------------------------

def test_limit_cycle_and_saturation_per_channel():
    k = np.arange(300)
    mon = ControlMonitor(0.01, (10.0, 1.0), 1, scalar=True)
    for i in k:  # the steering chatters at the sample rate; the drive saturates for 60 samples
        mon.sample(ControlResult(10.0 if i < 60 else 2.0, 0.3 + 0.05 * (-1.0) ** i), (False, bool(i < 30)))
    m = mon.result(False)
    assert m["limit_cycle"] and m["limit_cycle_steer"] and not m["limit_cycle_drive"], m
    assert m["saturated_fraction_drive"] == pytest.approx(60 / 300)
    assert m["saturated_fraction_steer"] == pytest.approx(30 / 300)
    assert m["saturated_fraction"] == pytest.approx(60 / 300)
    alternate = ControlMonitor(0.01, (10.0, 1.0), 1, scalar=True)  # one window each: not sustained
    for i in k:
        w = (i // 50) % 2
        alternate.sample(ControlResult(3.0 + (0.5 * (-1.0) ** i if w else 0.0),
                                       0.3 + (0.0 if w else 0.05 * (-1.0) ** i)))
    assert not alternate.result(False)["limit_cycle"]


def test_the_report_says_what_the_words_mean_and_which_channel_oscillated():
    summary = {"draws": 200, "seed": 1, "chunk": 100, "engine": "serial", "wall_s": 1.0, "draws_per_s": 200.0,
               "stable_fraction": 0.9, "diverged_fraction": 0.0, "stable_rmse": 0.05,
               "limit_cycle_fraction": 0.1, "limit_cycle_fraction_drive": 0.0,
               "limit_cycle_fraction_steer": 0.1,
               "saturated_fraction_drive": {"median": 0.01, "p90": 0.02, "p99": 0.1, "max": 0.2},
               "saturated_fraction_steer": {"median": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0},
               "rmse_xy": {"median": 1e-3, "p90": 2e-3, "p99": 3e-3, "max": 4e-3},
               "rmse_x": {"median": 1e-3, "p90": 2e-3, "p99": 3e-3, "max": 4e-3},
               "rmse_y": {"median": 1e-3, "p90": 2e-3, "p99": 3e-3, "max": 4e-3},
               "sensitivity": {},
               "worst": [{"draw": 3, "seed": 9, "params": {}, "rmse_x": 0.01, "rmse_y": 0.01,
                          "diverged": False, "limit_cycle": True, "limit_cycle_drive": False,
                          "limit_cycle_steer": True}]}
    text = markdown(summary, "spec.toml", [], {"rmse": "r.png", "sensitivity": "s.png"})
    assert "| limit cycle | 10.0% (drive 0.0%, steer 10.0%) |" in text
    for word in ("**stable**", "**limit cycle**", "**diverged**"):
        assert sum(line.startswith(f"- {word}:") for line in text.splitlines()) == 1, word
    assert "within 50 mm" in text and "the steer channel in 20 draws" in text
    assert "| 3 | 9 | 10 | 10 | no | steer |" in text
