"""Controllers: finite output for any finite input, NaN rejection, closed forms, integration rule,
the Lyapunov decrease of Eq. 29/50 along the ideal loop, batch path equal to the scalar path."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.config import ConfigError
from jetson.control import NAMES, gains_from_mapping, make_controller
from jetson.control.gains import SurfaceGains
from jetson.control.laws import nftsm_surface, xi, xi_inv_chi
from jetson.ops import ARRAY
from jetson.reference import RefSample, make_trajectory
from sim import paper
from sim.engine import simulate
from sim.scenario import ScenarioConfig

pytestmark = pytest.mark.unit

G = SurfaceGains()
finite = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-310, 1e300, -1e300, 1.7e308, -1.7e308]),
)


def upd(c, t, w, delta, r, advance=True):
    """One ``update`` from a measured ``w = (v, ω)`` and a reference sample."""
    return c.update(t, w[0], w[1], delta, r.v, r.omega, r.v_dot, r.omega_dot, advance)


def tq(out):
    return np.array([out.torque_drive, out.torque_steer])


def ref(v=0.6, omega=0.0, v_dot=0.0, omega_dot=0.0):
    return RefSample(0.0, 0.0, 0.0, 0.0, v, 0.13, omega, 0.4, v_dot, omega_dot)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(
    t1=st.floats(0, 1e6),
    dt=st.one_of(st.floats(0, 10), st.just(5e-324)),
    v=finite,
    om=finite,
    de=finite,
    vr=finite,
    wr=finite,
    vd=finite,
    wd=finite,
)
def test_finite_torque_for_finite_input(name, t1, dt, v, om, de, vr, wr, vd, wd):
    c = make_controller(name)
    for t in (t1, t1 + dt, t1 + 2 * dt):
        out = upd(c, t, (v, om), de, ref(vr, wr, vd, wd))
        assert not out.rejected
        assert np.all(np.isfinite(tq(out))), out
        assert np.all(np.isfinite((out.s_v, out.s_omega))) and math.isfinite(out.eps_hat)


@pytest.mark.parametrize("name", NAMES)
def test_zero_error_gives_finite_feedforward(name):
    c = make_controller(name)
    r = ref(0.6, 0.0)
    for t in (0.0, 0.001, 0.002):
        out = upd(c, t, (0.6, 0.0), 0.13, r)
        assert np.all(np.isfinite(tq(out)))
    np.testing.assert_allclose((out.s_v, out.s_omega), 0.0, atol=0.0)
    # e = 0, steady circle: the torque is the model term only (M̄ẇ_r + V̄w = 0 for ω = 0)
    np.testing.assert_allclose(tq(out), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_input_is_rejected_without_moving(name, bad):
    c = make_controller(name)
    good = upd(c, 0.0, (1.0, 1.0), 0.13, ref())
    out = upd(c, 0.001, (bad, 1.0), 0.13, ref())
    assert out.rejected and np.all(tq(out) == 0.0)
    out2 = upd(c, 0.001, (1.0, 1.0), 0.13, ref(omega_dot=bad))
    assert out2.rejected and np.all(tq(out2) == 0.0)
    # the state was left untouched: the next good sample equals a fresh controller's second sample
    fresh = make_controller(name)
    upd(fresh, 0.0, (1.0, 1.0), 0.13, ref())
    np.testing.assert_array_equal(
        tq(upd(c, 0.001, (0.9, 0.8), 0.13, ref())), tq(upd(fresh, 0.001, (0.9, 0.8), 0.13, ref()))
    )
    assert not good.rejected


@settings(max_examples=300, deadline=None)
@given(ie=st.floats(-10, 10), e=st.floats(-10, 10).filter(lambda x: abs(x) > 1e-6))
def test_closed_form_xi_inv_chi(ie, e):
    chi = e + G.alpha * G.phi * abs(ie) ** (G.phi - 1.0) * e  # errata: corrected χ
    assert xi_inv_chi(ie, e, G) == pytest.approx(chi / xi(e, G), rel=1e-9, abs=1e-300)


def test_xi_inv_chi_at_zero_error():
    assert xi_inv_chi(3.0, 0.0, G) == 0.0
    assert math.isfinite(xi_inv_chi(3.0, 5e-324, G))


def test_surface_eq24():
    ie, e = 0.3, -0.2
    expect = ie + 0.8 * abs(ie) ** 2.6 - abs(e) ** (9 / 7)
    assert nftsm_surface(ie, e, G) == pytest.approx(expect)


def test_trapezoidal_integral_is_exact_for_linear_error():
    c = make_controller("smc", gains={"c": 1.0, "k1": 1.0, "k2": 0.0})
    r = ref(0.0, 0.0)
    for i in range(11):
        t = 0.1 * i
        out = upd(c, t, (t, 0.0), 0.0, r)  # e_v = t
    # s = e + c ∫e = 1 + 0.5 exactly (trapezoid integrates a line exactly)
    assert out.s_v == pytest.approx(1.5, abs=1e-12)


def test_uncommitted_evaluation_does_not_change_state():
    a, b = make_controller("adaptive-nftsmc"), make_controller("adaptive-nftsmc")
    for c in (a, b):
        upd(c, 0.0, (1.0, 1.0), 0.13, ref())
    upd(a, 0.0005, (0.5, 0.3), 0.13, ref(), advance=False)  # an RK4 stage
    np.testing.assert_array_equal(
        tq(upd(a, 0.001, (0.9, 0.8), 0.13, ref())), tq(upd(b, 0.001, (0.9, 0.8), 0.13, ref()))
    )


def test_reset_forgets_history():
    c = make_controller("adaptive-nftsmc")
    first = upd(c, 0.0, (1.0, 1.0), 0.13, ref())
    for i in range(1, 50):
        upd(c, 0.001 * i, (0.9, 0.5), 0.13, ref())
    c.reset()
    again = upd(c, 0.0, (1.0, 1.0), 0.13, ref())
    np.testing.assert_array_equal(tq(first), tq(again))
    assert again.eps_hat == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_array_path_equals_scalar_path(name):
    traj = make_trajectory("circle")
    rng = np.random.default_rng(1)
    V, W = rng.uniform(-1, 2, 5), rng.uniform(-2, 2, 5)
    batch = make_controller(name, xp=ARRAY)
    singles = [make_controller(name) for _ in range(5)]
    for i in range(20):
        t = 0.01 * i
        r = traj.sample(t)
        Tb = tq(batch.update(t, V * 0.9**i, W * 0.8**i, 0.13, r.v, r.omega, r.v_dot, r.omega_dot))
        for n, c in enumerate(singles):
            Ts = tq(c.update(t, V[n] * 0.9**i, W[n] * 0.8**i, 0.13, r.v, r.omega, r.v_dot, r.omega_dot))
            assert Ts[0] == pytest.approx(Tb[0][n], rel=1e-12, abs=1e-12)
            assert Ts[1] == pytest.approx(Tb[1][n], rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("name", paper.CONTROLLERS)  # the paper's three
def test_lyapunov_does_not_increase_on_ideal_loop(name):
    """Eq. 29 V = ½ sᵀs along the ideal closed loop (Eq. 39/50: V̇ ≤ 0), per RK4 step."""
    cfg = ScenarioConfig(controller=name, duration=3.0)
    res = simulate(cfg, record=True)
    s = np.stack([res.series["s_v"], res.series["s_omega"]])
    V = 0.5 * np.sum(s * s, axis=0)
    assert V[0] > 0.1
    rise = np.diff(V)
    # integration error allowance: relative 1e-6 of V plus an absolute floor far below V(0)
    assert np.all(rise <= 1e-6 * V[:-1] + 1e-12), (rise.max(), np.argmax(rise))
    assert V[-1] < 1e-6 * V[0]


def test_gains_from_toml_table_validated():
    g = gains_from_mapping("adaptive-nftsmc", {"k1": 40.0, "surface": {"alpha": 0.5}})
    assert g.k1 == 40.0 and g.surface.alpha == 0.5
    for bad in ({"k1": -1.0}, {"surface": {"a_over_b": 2.5}}, {"kk": 1.0}, {"sigma": float("nan")}):
        with pytest.raises(ConfigError):
            gains_from_mapping("adaptive-nftsmc", bad)
    with pytest.raises(ValueError):
        make_controller("pid")


def test_eps_hat_grows_only_while_sliding_variable_nonzero():
    """Eq. 34: ε̂ stays constant while s = 0 (measured speeds equal to the reference's), then grows
    at every step once s ≠ 0."""
    c = make_controller(
        "adaptive-nftsmc", gains=dataclasses.replace(gains_from_mapping("adaptive-nftsmc", {}), eta3=1.0)
    )
    r = ref()
    on_surface = [upd(c, 0.001 * i, (r.v, r.omega), 0.13, r) for i in range(10)]
    assert all(out.s_v == 0.0 and out.s_omega == 0.0 for out in on_surface)
    assert {out.eps_hat for out in on_surface} == {0.0}  # constant while s = 0
    off = [upd(c, 0.001 * i, (1.0, 1.0), 0.13, r) for i in range(10, 20)]
    assert all(out.s_v != 0.0 and out.s_omega != 0.0 for out in off)
    eps = [0.0] + [out.eps_hat for out in off]
    assert all(b > a for a, b in zip(eps, eps[1:], strict=False))  # grows at every step while s ≠ 0
