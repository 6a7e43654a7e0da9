"""The velocity and steering-rate estimates through the frame faults a link and a loaded MCU make.

Each case feeds the estimator the FEEDBACK stream of a robot driving and steering at constant rates,
sampled as the Mega samples it (counts at the sample's instant, MCU microseconds), with one fault
injected: lost, late, repeated, reordered or stale frames, a feedback period the firmware skipped
(LOOP_OVERRUN), the MCU clock's and the counters' wraps, a missing potentiometer reading. None may
move the estimate further from the true rate than one count over the window. Then the stream the
closed loop tripped on (``clmr sil --firmware`` under load): the counts froze, then a backlog came
in one period; the estimate is what was counted, so the supervisor sees the overspeed at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import pytest

from jetson.motor import (
    STEER_SENSOR_NONE,
    EncodersConfig,
    MotorsConfig,
    SteerSensorParams,
    drive_encoder,
    steer_encoder,
    wrap_int32,
)
from jetson.runtime.configuration.settings import SupervisorConfig
from jetson.runtime.control_loop.estimator import Estimator
from jetson.runtime.control_loop.supervisor import Supervisor
from protocol import Feedback

pytestmark = pytest.mark.unit

DRIVE = drive_encoder(MotorsConfig(), EncodersConfig())
STEER = steer_encoder(MotorsConfig(), EncodersConfig())
POT = SteerSensorParams()
PERIOD_US = 10_000  # the Mega's feedback period at 100 Hz
WINDOW_S = 0.01  # robot.toml [estimator] velocity_window_ms
V_TRUE = 0.6  # m/s
OMEGA_TRUE = 0.8  # rad/s, steering rate
N = 60  # samples per stream
K = 30  # the sample a fault hits


def true_counts(t_us: float) -> tuple[int, int]:
    """Drive and steering counts the MCU reads ``t_us`` after the first sample (floor: edges so far)."""
    t = t_us * 1e-6
    return math.floor(V_TRUE * t * DRIVE.counts_per_unit), math.floor(OMEGA_TRUE * t * STEER.counts_per_unit)


def frame(t_us: int, t0_us: int = 0, n0: int = 0, pot: bool = True) -> Feedback:
    """The Feedback sampled ``t_us`` after the first, on an MCU clock at ``t0_us`` and counters at ``n0``."""
    drive, steer = true_counts(t_us)
    adc = round(POT.center_adc + OMEGA_TRUE * t_us * 1e-6 * POT.counts_per_rad) if pot else STEER_SENSOR_NONE
    return Feedback(mcu_time_us=(t0_us + t_us) % (1 << 32), drive_count=wrap_int32(n0 + drive),
                    steer_count=wrap_int32(n0 + steer), battery_mv=12000, steer_sensor=adc)


def grid() -> list[int]:
    return [k * PERIOD_US for k in range(N)]


def lost(times: list[int], n: int) -> list[int]:
    return times[:K] + times[K + n:]


def late(times: list[int]) -> list[int]:
    """One sample taken 1.9 ms after its slot (the MCU loop was busy); the next on the grid."""
    return times[:K] + [times[K] + 1900] + times[K + 1:]


def overrun(times: list[int]) -> list[int]:
    """The firmware's loop a whole period late: the slot is skipped, the sample taken when it runs."""
    return times[:K] + [times[K] + 12_000] + times[K + 2:]


def repeated(times: list[int]) -> list[int]:
    return times[:K + 1] + [times[K]] + times[K + 1:]


def swapped(times: list[int]) -> list[int]:
    return times[:K] + [times[K + 1], times[K]] + times[K + 2:]


def stale(times: list[int]) -> list[int]:
    """A frame from 200 ms ago arrives again."""
    return times[:K + 1] + [times[K - 20]] + times[K + 1:]


CASES: dict[str, tuple[Callable[[], list[int]], dict]] = {
    "clean": (grid, {}),
    "one_lost": (lambda: lost(grid(), 1), {}),
    "three_lost": (lambda: lost(grid(), 3), {}),
    "late_sample": (lambda: late(grid()), {}),
    "skipped_period": (lambda: overrun(grid()), {}),
    "repeated": (lambda: repeated(grid()), {}),
    "reordered": (lambda: swapped(grid()), {}),
    "stale": (lambda: stale(grid()), {}),
    "mcu_clock_wrap": (grid, {"t0_us": (1 << 32) - K * PERIOD_US - 3000}),
    "counter_wrap": (grid, {"n0": (1 << 31) - 2000}),
}


def run(times: list[int], use_sensor: bool = False, pot_missing: frozenset[int] = frozenset(),
        **clock) -> Iterator[tuple[int, object]]:
    """Feed the stream; yield (newest MCU time fed so far, state) after each frame."""
    est = Estimator(DRIVE, STEER, 0.2, window_s=WINDOW_S, steer_sensor=POT, use_sensor=use_sensor)
    newest = -1
    for i, t_us in enumerate(times):
        s = est.update(frame(t_us, pot=i not in pot_missing, **clock))
        newest = max(newest, t_us)
        yield newest, s


def quantum(counts_per_unit: float) -> float:
    """The largest error of a count difference over the window: one count (floor at both ends)."""
    return 1.0 / counts_per_unit / WINDOW_S + 1e-9


@pytest.mark.parametrize("case", list(CASES))
def test_frame_faults_never_move_the_estimate_off_the_true_rates(case):
    times_of, clock = CASES[case]
    times = times_of()
    steps = list(run(times, **clock))
    assert len(steps) == len(times)
    for newest, s in steps[2:]:
        assert s.v == pytest.approx(V_TRUE, abs=quantum(DRIVE.counts_per_unit)), (case, newest)
        assert s.omega == pytest.approx(OMEGA_TRUE, abs=quantum(STEER.counts_per_unit)), (case, newest)
        # the state is the newest sample's: its time is the MCU time elapsed since the first
        assert s.t == pytest.approx(newest * 1e-6, abs=1e-9), (case, newest)
    newer = [t for i, t in enumerate(times) if t > max(times[:i], default=-1)]
    assert steps[-1][1].samples == len(newer)  # each sample newer than the last counted, once


def test_a_missing_pot_reading_does_not_jump_to_the_encoders_angle():
    # the steering encoder counts from where it powered up: here 0.3 rad away from the pot's zero
    clock = {"n0": round(-0.3 * STEER.counts_per_unit)}
    steps = list(run(grid(), use_sensor=True, pot_missing=frozenset({K, K + 1}), **clock))
    pot_q = 1.0 / abs(POT.counts_per_rad)  # the pot's rounding, at each end of a difference
    for k, (newest, s) in enumerate(steps[2:], start=2):
        assert s.delta == pytest.approx(OMEGA_TRUE * newest * 1e-6, abs=pot_q + 2 / STEER.counts_per_unit), k
        bound = 2 * pot_q / WINDOW_S + quantum(STEER.counts_per_unit)
        assert s.omega == pytest.approx(OMEGA_TRUE, abs=bound), k


def test_the_counts_of_the_closed_loop_trip_are_reported_as_counted():
    """The Feedback of a ``clmr sil --firmware`` run that tripped ``speed_limit`` at 8.11 s (MCU
    times, drive counts): the firmware plant's bridge was preempted for 38 ms, the simulated encoder
    froze, then the plant's backlog came in 581 counts in one period (4.18 m/s; the plant drove
    1.2-1.4 m/s). The estimate is exactly the counted travel over the MCU time: nothing invented,
    nothing hidden; a real overspeed is seen in the first period that counts it."""
    fed = [(8_050_188, 57_600), (8_060_200, 57_703), (8_070_100, 57_703), (8_080_200, 57_703),
           (8_090_204, 57_745), (8_100_092, 57_922), (8_110_104, 58_503), (8_120_104, 58_949)]
    est = Estimator(DRIVE, STEER, 0.2, window_s=WINDOW_S)
    sup = Supervisor(SupervisorConfig(), stale_us=100_000, steer_trip_rad=math.radians(50))
    verdicts = []
    for i, (t_us, n) in enumerate(fed):
        s = est.update(Feedback(mcu_time_us=t_us, drive_count=n))
        if i:  # counted travel since the newest earlier sample at least a window old
            t0, n0 = max((p for p in fed[:i] if t_us - p[0] >= WINDOW_S * 1e6), default=fed[0])
            assert s.v == pytest.approx((n - n0) / DRIVE.counts_per_unit / ((t_us - t0) * 1e-6), rel=1e-12)
            verdicts.append(sup.violation(s))
    assert verdicts == [""] * 5 + ["speed_limit"] * 2
