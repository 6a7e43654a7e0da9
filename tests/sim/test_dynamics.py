"""Reduced model: closed forms against Eq. 12/14/16 products, SPD, passivity, energy conservation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jetson.config import ConfigError
from jetson.dynamics import (
    ModelConstants,
    RobotParams,
    accelerations,
    full_matrices,
    kinetic_energy,
    reduced_matrices,
)
from sim.rigid_body import rk4_step

pytestmark = pytest.mark.unit

P = RobotParams()
K = ModelConstants.of(P)
DMAX = math.radians(45.0) - 1e-9

angles = st.floats(-math.pi, math.pi)
deltas = st.floats(-DMAX, DMAX)
speeds = st.floats(-3.0, 3.0)


def closed(delta, omega):
    m11, m12, m22, b11, v11, v21 = reduced_matrices(K, delta, omega)
    return (np.array([[m11, m12], [m12, m22]]), np.diag([b11, 1.0]), np.array([[v11, 0.0], [v21, 0.0]]))


@settings(max_examples=200, deadline=None)
@given(x=speeds, y=speeds, th=angles, de=deltas, v=speeds, om=speeds)
def test_closed_forms_equal_matrix_products(x, y, th, de, v, om):
    M, V, B, S, Sdot = full_matrices(P, (x, y, th, de), (v, om))
    Mb, Bb, Vb = closed(de, om)
    np.testing.assert_allclose(Mb, S.T @ M @ S, rtol=1e-12, atol=1e-12)  # Eq. 16, M̄ = SᵀMS
    np.testing.assert_allclose(Bb, S.T @ B, rtol=1e-12, atol=1e-12)  # B̄ = SᵀB
    np.testing.assert_allclose(Vb, S.T @ (M @ Sdot + V @ S), rtol=1e-10, atol=1e-10)  # V̄ = Sᵀ(MṠ + VS)


@settings(max_examples=200, deadline=None)
@given(de=deltas, v=speeds, om=speeds)
def test_mbar_spd_and_passive(de, v, om):
    Mb, _, Vb = closed(de, om)
    assert np.allclose(Mb, Mb.T)
    assert np.all(np.linalg.eigvalsh(Mb) > 0.0)
    # dM̄/dt along δ̇ = ω, by central difference in δ
    h = 1e-6
    dM = (closed(de + h, om)[0] - closed(de - h, om)[0]) / (2 * h) * om
    w = np.array([v, om])
    scale = 1.0 + abs(w @ dM @ w) + abs(w @ Vb @ w)
    assert abs(w @ (dM - 2.0 * Vb) @ w) / scale < 1e-6


@settings(max_examples=8, deadline=None)
@given(de=st.floats(-0.5, 0.5), v=st.floats(0.1, 2.0), om=st.floats(-0.02, 0.02), th=angles)
def test_energy_conserved_without_input(de, v, om, th):
    s = [0.0, 0.0, th, de, v, om]
    e0 = kinetic_energy(K, de, v, om)
    for _ in range(10000):  # 10 s at 1 ms RK4
        s = rk4_step(K, s, 1e-3, lambda stage, q: (0.0, 0.0))
    e1 = kinetic_energy(K, s[3], s[4], s[5])
    assert abs(e1 - e0) / e0 < 1e-6


def test_accelerations_solve_the_reduced_model():
    de, v, om, T1, T2 = 0.3, 0.7, -0.4, 2.0, 0.01
    Mb, Bb, Vb = closed(de, om)
    a = np.array(accelerations(K, de, v, om, T1, T2))
    np.testing.assert_allclose(Mb @ a + Vb @ np.array([v, om]), Bb @ np.array([T1, T2]), atol=1e-12)  # Eq. 15


def test_table2_reading_and_overrides():
    assert P.mass == pytest.approx(3.22)
    assert P.inertia_w == pytest.approx(0.004)
    assert P.inertia_b == pytest.approx(2.3 * 0.01 + 0.015 + 2 * 0.23 * (0.04 + 2 * 0.0025) + 0.008)
    assert P.inertia_c == pytest.approx(2.3 * 0.1 + 2 * 0.2 * 0.23)
    q = RobotParams.from_mapping({"m": 4.0, "I_b": 0.1})
    assert q.mass == 4.0 and q.inertia_b == 0.1 and q.inertia_w == pytest.approx(0.004)


@pytest.mark.parametrize(
    "table", [{"L": -1.0}, {"m_c": float("nan")}, {"wheels": 4}, {"delta_max_deg": 90.0}]
)
def test_bad_robot_config_is_rejected(table):
    with pytest.raises(ConfigError):
        RobotParams.from_mapping(table)
