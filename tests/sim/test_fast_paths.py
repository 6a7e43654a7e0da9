"""The speed-oriented forms agree with the plain ones: the single-run (float) and batch (array)
simulator paths, the shared-power surface terms, the tan-only reduced model, the two-float
max/min and the clip ufunc."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.control.gains import SurfaceGains
from jetson.control.laws import surface_terms
from jetson.dynamics import ModelConstants, RobotParams, reduced_matrices
from jetson.ops import ARRAY, SCALAR
from sim import paper
from sim.engine import RECORD_FIELDS, simulate
from sim.metrics import KEYS
from sim.scenario import ScenarioConfig

pytestmark = pytest.mark.unit

G = SurfaceGains()
K = ModelConstants.of(RobotParams())
SEEDS = [2, 7]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("controller", paper.CONTROLLERS)
@pytest.mark.parametrize("rate_hz", [0.0, 100.0])
def test_batch_path_equals_single_runs_in_paper_mode(controller, rate_hz):
    """Every recorded series and metric of a batch equals the single run of the same seed."""
    cfg = ScenarioConfig(controller=controller, scenario="disturbed", rate_hz=rate_hz, duration=0.6)
    batch = simulate(cfg, seeds=SEEDS, record=True)
    for n, seed in enumerate(SEEDS):
        one = simulate(dataclasses.replace(cfg, seed=seed), record=True)
        for name in RECORD_FIELDS:
            np.testing.assert_allclose(batch.series[name][:, n], one.series[name], rtol=1e-9, atol=1e-12,
                                       err_msg=name)
        for key in KEYS:
            b, o = batch.metrics[key][n], one.metrics[key]
            assert b == o if isinstance(o, bool) or o is None else b == pytest.approx(o, rel=1e-9), key
    assert batch.series["x"].shape == (len(one.series["t"]), len(SEEDS))
    assert batch.metrics["rms_torque_drive"][0] != batch.metrics["rms_torque_drive"][1]  # seeds differ


def _surface_plain(ie, e, g):
    """Eq. 24, the closed-form ξ⁻¹χ and Eq. 34's term written with separate powers and copysign."""
    sig = lambda x, p: math.copysign(abs(x) ** p, x)  # noqa: E731
    s = ie + g.alpha * sig(ie, g.phi) + g.beta * sig(e, g.a_over_b)
    gain = 1.0 + g.alpha * g.phi * abs(ie) ** (g.phi - 1.0)
    xic = gain * sig(e, 2.0 - g.a_over_b) / (g.beta * g.a_over_b)
    return s, xic, abs(s) * abs(e) ** (g.a_over_b - 1.0)  # Eq. 34's term


small = st.one_of(st.floats(-100, 100), st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-310, 100.0]))


@settings(max_examples=300, deadline=None)
@given(ie=small, e=small)
def test_shared_power_surface_terms_equal_plain_forms(ie, e):
    got, want = surface_terms(ie, e, G), _surface_plain(ie, e, G)
    for a, b in zip(got, want, strict=True):
        assert a == pytest.approx(b, rel=1e-13, abs=1e-300)
    assert math.copysign(1.0, got[0]) == math.copysign(1.0, want[0]) or got[0] == 0.0
    arr = surface_terms(np.array([ie, -ie]), np.array([e, -e]), G, ARRAY)
    for a, b in zip(arr, got, strict=True):
        assert a[0] == pytest.approx(b, rel=1e-13, abs=1e-300)


@settings(max_examples=200, deadline=None)
@given(delta=st.floats(-1.4, 1.4), omega=st.floats(-50, 50))
def test_tan_only_reduced_model_equals_textbook_entries(delta, omega):
    t, sd = math.tan(delta), math.sin(delta)
    L, sec2 = K.L, 1.0 / math.cos(delta) ** 2
    want = (K.m + K.I_b * t * t / (L * L), K.I_w * t / L, K.I_w, 1.0 + sd * sd,
            K.I_b * t * sec2 * omega / (L * L), K.I_w * sec2 * omega / L)
    for a, b in zip(reduced_matrices(K, delta, omega), want, strict=True):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("a", [0.3, -0.0, 0.0, math.nan, math.inf, -math.inf, 5e-324])
@pytest.mark.parametrize("b", [0.3, 0.0, -0.0, math.nan, -1.0, math.inf])
def test_scalar_max_min_are_the_builtins(a, b):
    for mine, ref in ((SCALAR.maximum, max), (SCALAR.minimum, min)):
        got, want = mine(a, b), ref(a, b)
        same_sign = math.copysign(1, got) == math.copysign(1, want)
        assert (math.isnan(got) and math.isnan(want)) or (got == want and same_sign)


def test_array_clip_equals_min_max_and_keeps_nan():
    x = np.array([math.nan, -math.inf, math.inf, -0.0, 0.0, 2.0, -2.0, 0.5])
    got = ARRAY.clip(x, -1.0, 1.0)
    np.testing.assert_array_equal(got, np.minimum(np.maximum(x, -1.0), 1.0))
    assert math.isnan(got[0]) and got.dtype == np.float64
    assert ARRAY.clip(3.0, -1.0, 1.0) == 1.0
