"""The control targets of a real robot (tracking mode, 100 Hz unless said), as ``clmr sim`` runs them:
motor actuators, quantised encoders, noise, transport delay and a plant unlike the controller's
model. Figures measured are in sim/README.md ("Control on a real robot"); the bounds here keep an
honest margin to them. One 25 s run at 100 Hz costs about 1-2 s."""

import dataclasses
import functools

import pytest

from jetson.control.gains import AdaptiveNftsmcGains, Limits
from sim.actuator import PlantScale
from sim.engine import simulate
from sim.scenario import ScenarioConfig

pytestmark = pytest.mark.unit

# "realistic": --actuator motor --battery-v 12 --encoder-cpr 192 --noise 1 --delay-ms 10
#              --plant m_c=1.3,I_bzz=1.5,I_wzz=1.5, lemniscate
REALISTIC = ScenarioConfig(mode="tracking", rate_hz=100.0, trajectory="lemniscate", actuator="motor",
                           battery_v=12.0, encoder_cpr=192, noise=1.0, delay_ms=10.0,
                           plant=PlantScale(m_c=1.3, I_bzz=1.5, I_wzz=1.5))
# a 3 m square on an 11.1 V pack
SQUARE = ScenarioConfig(mode="tracking", rate_hz=100.0, trajectory="waypoints", actuator="motor",
                        battery_v=11.1, duration=12.0,
                        waypoints=((0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0), (0.0, 0.0)))


@functools.cache
def realistic(delay_ms: float) -> dict:
    return simulate(dataclasses.replace(REALISTIC, delay_ms=delay_ms)).metrics


@pytest.mark.timeout(120)
def test_realistic_lemniscate_within_3_mm():
    m = realistic(10.0)  # measured 0.67 / 0.69 mm
    assert not m["diverged"] and not m["limit_cycle"], m
    assert m["rmse_x"] <= 0.003 and m["rmse_y"] <= 0.003, m


@pytest.mark.timeout(120)
def test_realistic_with_20_ms_has_no_limit_cycle_and_stays_within_10_mm():
    m = realistic(20.0)  # measured 0.69 / 0.72 mm
    assert not m["diverged"] and not m["limit_cycle"], m
    assert m["rmse_x"] <= 0.010 and m["rmse_y"] <= 0.010, m


@pytest.mark.timeout(120)
def test_realistic_with_50_ms_stays_bounded():
    m = realistic(50.0)  # measured 12 / 11 mm RMSE, 35 mm max
    assert not m["diverged"], m
    assert m["max_abs_x"] <= 0.2 and m["max_abs_y"] <= 0.2, m


@pytest.mark.timeout(120)
def test_25_hz_has_no_limit_cycle_with_the_gain_bound_and_one_without():
    cfg = ScenarioConfig(mode="tracking", rate_hz=25.0, duration=10.0)
    m = simulate(cfg).metrics  # measured 0.5 mm RMSE x
    assert not m["diverged"] and not m["limit_cycle"] and m["rmse_x"] <= 0.003, m
    paper = simulate(dataclasses.replace(cfg, gain_bound="off")).metrics  # the paper's K̂1
    assert paper["diverged"] or paper["limit_cycle"], paper


@pytest.mark.timeout(120)
def test_square_at_the_motors_top_speed_keeps_the_path_without_windup():
    m = simulate(dataclasses.replace(SQUARE, speed=10.0)).metrics  # capped at 0.9 x top speed (1.19 m/s)
    assert not m["diverged"] and not m["limit_cycle"], m
    assert m["max_abs_x"] <= 0.1 and m["max_abs_y"] <= 0.1, m  # measured 8 mm
    assert m["integral_max"] < 0.2 and m["eps_hat_max"] < 0.01, m  # measured 0.037, 1e-4


@pytest.mark.timeout(120)
def test_windup_without_anti_windup_and_none_with_it():
    """Faster than the motors (1.5 m/s on 12 V, no speed cap): the torque saturates for seconds."""
    cfg = dataclasses.replace(SQUARE, battery_v=12.0, speed=1.5, top_speed_fraction=0.0)
    on, off = (simulate(cfg, gains=AdaptiveNftsmcGains(limits=Limits(anti_windup=aw))).metrics
               for aw in (True, False))
    assert on["saturated_fraction"] > 0.3 and not on["diverged"], on
    # measured: with it ∫e ≤ 0.05, ε̂ 1e-4, max error 0.29 m; without it ∫e winds up (0.86 by 10 s) and the
    # run leaves the path (diverged at 11.7 s; before the rate-aware gains: ∫e 6.7, max error 1.35 m)
    assert on["integral_max"] < 0.2 and on["eps_hat_max"] < 0.01, on
    worse = off["diverged"] or (off["integral_max"] > 1.0 and off["eps_hat_max"] > 100 * on["eps_hat_max"]
                                and max(off["max_abs_x"], off["max_abs_y"]) > 2 * max(on["max_abs_x"],
                                                                                     on["max_abs_y"]))
    assert worse, (on, off)
