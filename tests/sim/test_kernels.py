"""The compiled kernels (jetson/control/kernels.py, numba) equal the interpreted ones and the project's
Python definitions: the law's pieces and one controller update over 10,000 random states, whole
paper-mode and tracking runs (metrics and every recorded series), and the batch's compiled RK4 step.

With numba installed (CI: .ci/setup) ``kernels`` is the compiled build and ``kernels.interpreted()``
the same source as plain Python; without it both are the interpreted build and the comparisons
against the Python definitions still run."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from jetson.control import NAMES, kernels, make_controller
from jetson.control.laws import adaptive_gain, model_inversion, soft_sign, surface_constants, surface_terms_of
from jetson.dynamics import ModelConstants, RobotParams, state_derivative
from jetson.ops import ARRAY, SCALAR
from sim import engine
from sim.engine import RECORD_FIELDS, simulate
from sim.scenario import ScenarioConfig

pytestmark = pytest.mark.unit

COMPILED = kernels
INTERPRETED = kernels.interpreted()
N_STATES = 10_000
TOL = 1e-12


def close(a, b) -> bool:
    """Equal to 1e-12 (relative, or absolute near 0); NaN equals NaN."""
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


def test_the_interpreted_twin_is_the_same_source_uncompiled():
    assert INTERPRETED.COMPILED is False
    assert INTERPRETED.__file__ == kernels.__file__
    if kernels.COMPILED:  # numba's dispatchers, and the plain functions beside them
        assert hasattr(kernels.update, "py_func") and not hasattr(INTERPRETED.update, "py_func")


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(25)
    wide = lambda lo, hi: rng.uniform(lo, hi, N_STATES)  # noqa: E731
    small = rng.choice([0.0, -0.0, 1e-310, 3e-5, -3e-5, 1e-3], N_STATES)
    e = np.where(rng.random(N_STATES) < 0.05, small, wide(-3, 3))
    return {"ie": wide(-2, 2), "e": e, "edot": wide(-50, 50), "delta": wide(-0.8, 0.8), "v": wide(-2, 2),
            "omega": wide(-5, 5), "theta": wide(-7, 7), "u1": wide(-100, 100), "u2": wide(-100, 100),
            "T1": wide(-40, 40), "T2": wide(-1, 1), "sigma": rng.choice([0.0, 0.8], N_STATES)}


def test_the_laws_pieces_and_the_model_over_random_states(states):
    """Eq. 24/25/34 (surface), Eq. 33 (gain), Eq. 47 (soft sign), Eq. 57 (inversion) and Eq. 5 + 19
    (state derivative): compiled = interpreted = jetson.control.laws / jetson.dynamics."""
    sc = surface_constants(make_controller("adaptive-nftsmc").gains.surface)
    k = ModelConstants.of(RobotParams())
    mk = kernels.model_of(k)
    S = states
    for i in range(N_STATES):
        ie, e, de, v, om = S["ie"][i], S["e"][i], S["delta"][i], S["v"][i], S["omega"][i]
        ie, e, de, v, om = float(ie), float(e), float(de), float(v), float(om)
        want = surface_terms_of(ie, e, sc, SCALAR)
        for K in (COMPILED, INTERPRETED):
            got = K.surface(ie, e, *sc)
            assert all(close(a, b) for a, b in zip(got, want, strict=True)), (i, got, want)
        z = float(S["edot"][i])
        want_g = adaptive_gain(z, 30.0, 1.1, 3e-5)
        sigma = float(S["sigma"][i])
        want_s = soft_sign(e, sigma)
        u1, u2 = float(S["u1"][i]), float(S["u2"][i])
        want_m = model_inversion(k, de, v, om, u1, u2)
        T1, T2, th = float(S["T1"][i]), float(S["T2"][i]), float(S["theta"][i])
        want_d = state_derivative(k, th, de, v, om, T1, T2)
        for K in (COMPILED, INTERPRETED):
            assert close(K.adaptive_gain(z, 30.0, 1.1, 3e-5), want_g)
            assert close(K.soft_sign(e, sigma), want_s)
            assert all(close(a, b) for a, b in zip(K.model_inversion(mk, de, v, om, u1, u2), want_m,
                                                              strict=True))
            assert all(close(a, b) for a, b in zip(K.derivative(mk, th, de, v, om, T1, T2), want_d,
                                                              strict=True))


def _controllers():
    out = [(name, make_controller(name)) for name in NAMES]
    bounded = make_controller("adaptive-nftsmc", gains={"leakage": 0.5, "limits": {"edot_filter_tau": 0.005,
                                                                                    "torque_drive_max": 8.0}})
    bounded.bound_gains((400.0, 300.0), (40.0, 30.0))  # K̂1 and the soft sign's slope, per channel
    out.append(("adaptive-nftsmc, bounded", bounded))
    return out


@pytest.mark.parametrize("name, ctrl", _controllers(), ids=lambda x: x if isinstance(x, str) else "")
def test_one_update_equals_the_controller_class_over_random_states(name, ctrl):
    """10,000 random samples through the controller (committed or not, time steps of 0 to 20 ms, the
    clamps and the anti-windup binding, non-finite inputs): every field of each ``ControlResult`` and
    the committed state equal in the class, the compiled and the interpreted kernel."""
    rng = np.random.default_rng(sum(map(ord, name)))
    packs = [kernels.pack(ctrl), INTERPRETED.pack(ctrl)]
    ctrl.use_class_definition()  # the class's own Python definition (what the kernel replaces for one robot)
    ctrl.reset()
    t = 0.0
    for i in range(N_STATES):
        t += float(rng.choice([0.0, 1e-3, 5e-4, 0.02]) * rng.random())
        v, om, de = rng.normal(0.6, 1.0), rng.normal(0.0, 3.0), rng.uniform(-1.0, 1.0)
        vr, omr, vdr, odr = rng.normal(0.6, 0.5), rng.normal(0.0, 2.0), rng.normal(0, 5), rng.normal(0, 20)
        args = [t, float(v), float(om), float(de), float(vr), float(omr), float(vdr), float(odr)]
        if rng.random() < 0.002:
            args[int(rng.integers(0, 8))] = float(rng.choice([math.nan, math.inf]))
        advance = bool(rng.random() < 0.4)
        want = ctrl.update(*args, advance=advance)
        for K, (kind, c, b, mk, cs) in zip((COMPILED, INTERPRETED), packs, strict=True):
            got = K.update(kind, c, b, mk, cs, *args, advance)
            assert got[11] == float(want.rejected), (i, name)
            pairs = zip(got, want, strict=True)
            assert all(close(a, w) for a, w in pairs if not isinstance(w, bool)), (i, name, got, want)
        assert np.array_equal(packs[0][4], packs[1][4], equal_nan=True)
        assert close(packs[0][4][4], ctrl.integrals[0]) and close(packs[0][4][5], ctrl.integrals[1])


def test_one_robots_controller_runs_the_kernel():
    ctrl = make_controller("adaptive-nftsmc")
    assert ctrl.kernel is not None and ctrl.kernel.__module__ == "jetson.control.kernels_interpreted"
    assert ctrl.kernel is INTERPRETED.update or not kernels.COMPILED  # one interpreted build per process
    r = ctrl.update(0.0, 0.6, 0.1, 0.05, 0.5, 0.0, 0.0, 0.0)
    assert isinstance(r.torque_drive, float) and ctrl.integrals == (0.0, 0.0)
    assert ctrl.update(0.01, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).rejected
    assert make_controller("smc", xp=ARRAY).kernel is None  # a batch: numpy (jetson.control.laws)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("over", [
    {"scenario": "disturbed", "duration": 5.0},
    {"mode": "tracking", "trajectory": "lemniscate", "rate_hz": 100.0, "actuator": "motor",
     "encoder_cpr": 192, "noise": 1.0, "delay_ms": 10.0, "duration": 4.0},
    {"mode": "tracking", "trajectory": "waypoints", "waypoints": [[0, 0], [3, 0], [3, 3]], "rate_hz": 100.0,
     "actuator": "motor", "speed": 1.5, "top_speed_fraction": 0.0, "duration": 5.0, "controller": "anftsmc"},
])
def test_whole_runs_with_the_controller_class_python_definition_are_the_same(over, monkeypatch):
    """The engine's Python loop with the controllers' own Python definition (no kernel) against the
    default (the kernel in the controller, the compiled closed loop where it applies): identical runs,
    the motors' saturation flags, the anti-windup and the bounded gains included."""
    cfg = dataclasses.replace(ScenarioConfig(), **over)
    default = simulate(cfg, record=True)

    made = []

    def python_definition(*args, **kwargs):
        ctrl = make_controller(*args, **kwargs)
        ctrl.use_class_definition()
        made.append(ctrl)
        return ctrl

    monkeypatch.setattr(engine, "make_controller", python_definition)  # the engine's controller
    monkeypatch.setattr(engine, "KERNEL", None)
    _same_run(simulate(cfg, record=True), default)
    assert made and all(c.kernel is None for c in made)


def _same_run(a, b) -> None:
    assert a.metrics == b.metrics
    assert set(a.series) == set(b.series)
    for name in a.series:
        x, y = a.series[name], b.series[name]
        assert x.shape == y.shape, name
        assert np.allclose(x, y, rtol=TOL, atol=TOL, equal_nan=True), (name, float(np.nanmax(np.abs(x - y))))


def _three_ways(cfg, monkeypatch):
    """The run through the compiled kernel, the interpreted kernel and the Python loop."""
    out = []
    for K in (COMPILED, INTERPRETED, None):
        monkeypatch.setattr(engine, "KERNEL", K)
        out.append(simulate(cfg, record=True))
    return out


@pytest.mark.timeout(240)
def test_a_whole_paper_run_is_the_same_compiled_interpreted_and_in_the_python_loop(monkeypatch):
    """Section 4.2's run (Adaptive-NFTSMC, disturbed, continuous, 25 s): metrics equal and every recorded
    series equal to 1e-12 (bit for bit on this machine)."""
    comp, interp, loop = _three_ways(ScenarioConfig(scenario="disturbed"), monkeypatch)
    _same_run(comp, interp)
    _same_run(comp, loop)
    assert len(comp.series["t"]) == 25001 and comp.metrics["rmse_v"] < 0.02


@pytest.mark.timeout(240)
@pytest.mark.parametrize("over", [
    {"controller": "anftsmc"},
    {"controller": "smc", "scenario": "disturbed", "channels": "both"},
    {"controller": "nftsmc", "rate_hz": 100.0},
    {"mode": "tracking", "rate_hz": 100.0, "scenario": "disturbed"},
    {"mode": "tracking", "trajectory": "lemniscate"},
    {"mode": "tracking", "trajectory": "waypoints", "waypoints": [[0, 0], [2, 0], [2, 2]], "rate_hz": 50.0},
])
def test_the_other_laws_and_the_tracking_mode_are_the_same(over, monkeypatch):
    cfg = dataclasses.replace(ScenarioConfig(duration=3.0), **over)
    comp, interp, loop = _three_ways(cfg, monkeypatch)
    _same_run(comp, interp)
    _same_run(comp, loop)


def test_a_diverging_run_stops_at_the_same_sample(monkeypatch):
    cfg = ScenarioConfig(duration=2.0, error_bound=0.0005, mode="tracking", trajectory="lemniscate")
    comp, _, loop = _three_ways(cfg, monkeypatch)
    assert comp.metrics["diverged"] and comp.metrics["diverged_at"] == loop.metrics["diverged_at"]
    _same_run(comp, loop)


@pytest.mark.timeout(240)
def test_the_batchs_compiled_rk4_step_equals_the_numpy_step(monkeypatch):
    """A realistic batch (motors, encoders, noise, per-run delay and plant): the compiled RK4 step per
    run gives the numpy path's series to rounding (numpy's SIMD sin/cos/tan round differently from
    libm's in the last bit), and the same metrics' flags."""
    rng = np.random.default_rng(3)
    n = 12
    per_run = {"delay_ms": rng.uniform(0, 30, n), "m_c": rng.uniform(0.8, 1.3, n),
               "battery_v": rng.uniform(10.5, 12.6, n), "noise": rng.uniform(0.5, 2, n)}
    cfg = ScenarioConfig(mode="tracking", trajectory="lemniscate", rate_hz=100.0, actuator="motor",
                         encoder_cpr=192, noise=1.0, delay_ms=10.0, duration=1.5)
    out = []
    for K in (COMPILED, INTERPRETED, None):
        monkeypatch.setattr(engine, "KERNEL", K)
        out.append(simulate(cfg, seeds=range(n), per_run=per_run, record=True))
    for res in out[:2]:
        for name in RECORD_FIELDS:
            np.testing.assert_allclose(res.series[name], out[2].series[name], rtol=1e-7, atol=1e-9,
                                       err_msg=name)
        assert res.metrics["diverged"] == out[2].metrics["diverged"]
        assert res.metrics["limit_cycle"] == out[2].metrics["limit_cycle"]
    if kernels.COMPILED:
        _same_run(out[0], out[1])


@pytest.mark.timeout(240)
@pytest.mark.parametrize("rate_hz", [0.0, 100.0])
def test_a_batch_without_realism_is_its_compiled_single_runs_and_equals_the_numpy_batch(rate_hz, monkeypatch):
    """With numba a batch of seeds (and plant scales) without the realism options runs as single
    compiled runs; the numpy batch path (without numba) gives the same series to 1e-9."""
    cfg = ScenarioConfig(scenario="disturbed", rate_hz=rate_hz, duration=0.6, controller="anftsmc")
    per_run = {"m_c": np.array([1.0, 1.2, 0.9])}
    seeds = [2, 7, 11]
    batch = simulate(cfg, seeds=seeds, record=True, per_run=per_run)
    for n, seed in enumerate(seeds):
        one = simulate(dataclasses.replace(cfg, seed=seed), record=True,
                       per_run={"m_c": float(per_run["m_c"][n])})
        assert all(batch.metrics[key][n] == one.metrics[key] for key in one.metrics)
        if kernels.COMPILED:
            assert all(np.array_equal(batch.series[name][:, n], one.series[name]) for name in RECORD_FIELDS)
    monkeypatch.setattr(engine, "KERNEL", None)
    numpy_batch = simulate(cfg, seeds=seeds, record=True, per_run=per_run)
    for name in RECORD_FIELDS:
        np.testing.assert_allclose(numpy_batch.series[name], batch.series[name], rtol=1e-9, atol=1e-12,
                                   err_msg=name)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("over", [
    {"actuator": "motor", "encoder_cpr": 192, "noise": 1.0},  # the predictor on (delay_ms 10)
    {"actuator": "motor", "encoder_cpr": 48, "predictor": "off", "scenario": "disturbed", "rate_hz": 50.0},
    {"noise": 2.0, "mode": "paper", "trajectory": "circle"},
])
def test_a_realistic_batch_between_control_samples_compiled_equals_the_numpy_loop(over, monkeypatch):
    """The realistic batch (what clmr robustness runs): the steps between two control samples compiled
    (delay line per run, the motors' forward model, metric sums, RK4) give the numpy loop's metrics
    to rounding, and the interpreted kernel the compiled one's exactly."""
    rng = np.random.default_rng(5)
    n = 8
    per_run = {"delay_ms": rng.uniform(0, 30, n), "m_c": rng.uniform(0.8, 1.3, n),
               "battery_v": rng.uniform(10.5, 12.6, n), "resistance": rng.uniform(0.8, 1.2, n)}
    base = ScenarioConfig(mode="tracking", trajectory="lemniscate", rate_hz=100.0, delay_ms=10.0,
                          duration=1.5)
    cfg = dataclasses.replace(base, **over)
    out = []
    for K in (COMPILED, INTERPRETED, None):
        monkeypatch.setattr(engine, "KERNEL", K)
        out.append(simulate(cfg, seeds=range(n), per_run=per_run).metrics)
    comp, interp, loop = out
    if kernels.COMPILED:
        assert comp == interp
    for key, want in loop.items():
        for a, b in zip(comp[key], want, strict=True):
            exact = isinstance(b, bool) or b is None
            assert a == b if exact else a == pytest.approx(b, rel=1e-9, abs=1e-15), key


@pytest.mark.parametrize("lag", [0.0, 0.0125])
def test_the_predictor_over_runs_through_the_kernel_equals_its_numpy_path(lag):
    """StatePredictor over a batch (what the robustness batches run at every control sample): the
    kernels' predict_runs, compiled and interpreted, against the numpy path over 10,000 random states,
    per-run horizons (some beyond the longest) and the commands in flight, to 1e-12; compiled and
    interpreted bit for bit (the interpreted over the first 500 runs: plain Python, run by run)."""
    from jetson.control.predictor import StatePredictor

    TWIN_RUNS = 500
    rng = np.random.default_rng(11)
    n = N_STATES
    numpy_path, compiled, interp = (StatePredictor(period=0.01, max_horizon=0.05, xp=ARRAY, lag=lag, kernel=k)
                                    for k in (None, COMPILED, INTERPRETED))
    for _ in range(3):
        cmd = (rng.normal(0.0, 5.0, n), rng.normal(0.0, 0.1, n))
        numpy_path.push(*cmd)
        compiled.push(*cmd)
        interp.push(*(c[:TWIN_RUNS] for c in cmd))
        state = [rng.normal(0, 1, n), rng.normal(0, 1, n), rng.normal(0, 3, n), rng.uniform(-0.8, 0.8, n),
                 rng.normal(0.5, 0.5, n), rng.normal(0, 1, n)]
        horizon = rng.uniform(0.0, 0.06, n)  # some beyond max_horizon: clipped
        want = numpy_path.predict(state, horizon)
        got = compiled.predict(state, horizon)
        twin = interp.predict([a[:TWIN_RUNS] for a in state], horizon[:TWIN_RUNS])  # Python: fewer runs
        for a, b, c in zip(got, twin, want, strict=True):
            assert np.array_equal(a[:TWIN_RUNS], b)
            np.testing.assert_allclose(a, c, rtol=TOL, atol=TOL)
    assert StatePredictor(xp=SCALAR, kernel=COMPILED).kernel is None  # floats: the scalar path
