"""``clmr calibrate odometry``'s analysis on synthetic runs of a kinematic car (Eq. 1, 3) whose rolling
radius, steering offset, wheelbase and understeer are known: what the tool computes from the counts,
the gyro and the operator's tape, and what a wrong or mistyped answer does. No device, no time."""

from __future__ import annotations

import math

import pytest
import tomllib

from jetson.bringup.calibrate_command import main, render_overlay, terminal_operator
from jetson.bringup.calibrate_common import CalibrationError, Operator
from jetson.bringup.calibrate_odometry import (
    SETTLE_S,
    StraightRun,
    Track,
    Window,
    arc_length,
    circle_fit,
    circle_report,
    distance_report,
    pot_centre,
    window,
)
from jetson.runtime.configuration.robot_config import robot_config
from tests.bringup.conftest import calibrate_args

pytestmark = pytest.mark.unit

CFG = robot_config({})  # the tool's robot.toml: radius 33 mm, L 0.2 m, the pot at 512
DT = 0.01


def straight_run(r_true: float, L_true: float, offset: float, v: float = 0.3, cruise_s: float = 3.0,
                 accel: float = 0.5) -> tuple[StraightRun, float]:
    """A car with rolling radius ``r_true`` and its wheels ``offset`` rad left of the estimate's zero,
    held at 0 by the estimate: standing 1 s, a ramp, a cruise, a ramp down, standing. The encoder's
    travel is the config's radius times the wheel's angle. Returns the run and the true chord."""
    tr = Track(bias=0.002, bias_known=True)
    x = y = th = travel = 0.0
    t, speed, phases = 0.0, 0.0, []
    profile = [(1.0, 0.0)] + [(v / accel, accel), (cruise_s, 0.0), (v / accel, -accel)] + [(0.5, 0.0)]
    for seconds, a in profile:
        phases.append(t)
        for _ in range(round(seconds / DT)):
            speed = max(speed + a * DT, 0.0)
            rate = speed * math.tan(offset) / L_true  # Eq. 3 at the true angle
            x += speed * math.cos(th + 0.5 * rate * DT) * DT  # Eq. 1
            y += speed * math.sin(th + 0.5 * rate * DT) * DT
            th += rate * DT
            travel += speed * DT * CFG.motors.wheel_radius_m / r_true
            t += DT
            tr.t.append(t)
            tr.mcu_us.append(round(t * 1e6))
            tr.travel.append(travel)
            tr.yaw_rate.append(rate if t > 0.6 else None)  # the bias known after [imu] standstill_s
            tr.delta.append(0.0)
    return StraightRun(tr, rest=round(1.0 / DT) - 1, cruise=(phases[2], phases[3])), math.hypot(x, y)


def tape(chord: float, *wrong: str) -> tuple[Operator, list[str]]:
    """An operator who types ``wrong`` answers first, then the chord to the millimetre."""
    answers = list(wrong) + [f"{chord:.3f}"]
    said: list[str] = []
    return Operator(lambda key, q: answers.pop(0), say=said.append), said


def test_the_rolling_radius_and_the_trim_of_a_car_that_curved():
    r_true, offset = 0.0345, math.radians(1.2)
    run, chord = straight_run(r_true, CFG.robot.L, offset)
    op, _ = tape(chord)
    report = distance_report(run, CFG, op, 1.0, log=lambda m: None)
    f = report.findings
    assert f["heading_change_rad"] == pytest.approx(f["counted_m"] * 0.0345 / 0.033 * math.tan(offset) / 0.2,
                                                    rel=1e-3)
    assert f["true_arc_m"] > f["true_chord_m"]  # the tape measured the chord
    assert f["wheel_radius_m"] == pytest.approx(r_true, rel=5e-4)  # the tape's millimetre
    assert f["steer_offset_rad"] == pytest.approx(offset, abs=math.radians(0.005))
    sensor = CFG.encoders.steer_sensor
    assert report.overlay == {"motors": {"wheel_radius_m": pytest.approx(r_true, rel=5e-4)},
                              "encoders": {"steer_sensor": {"center_adc": pytest.approx(
                                  sensor.center_adc - sensor.counts_per_rad * offset, abs=0.02)}}}
    assert "1.200 deg left of the estimate's angle" in "\n".join(report.lines)


def test_a_wrong_tape_gives_a_wrong_radius():
    run, chord = straight_run(0.0345, CFG.robot.L, 0.0)
    report = distance_report(run, CFG, tape(0.97 * chord)[0], 1.0, log=lambda m: None)
    assert report.findings["wheel_radius_m"] == pytest.approx(0.97 * 0.0345, rel=5e-4)
    assert report.findings["wheel_radius_m"] != pytest.approx(0.0345, rel=0.02)


def test_a_mistyped_distance_is_asked_again_and_one_that_stays_wrong_ends_the_procedure():
    run, chord = straight_run(0.0345, CFG.robot.L, 0.0)
    op, said = tape(chord, "1,07", "70")  # a comma, then centimetres: outside 0.05..20 x --distance
    report = distance_report(run, CFG, op, 1.0, log=lambda m: None)
    assert report.findings["wheel_radius_m"] == pytest.approx(0.0345, rel=5e-4)
    assert said == ["true_distance_m: '1,07' is not a number: answer again",
                    "true_distance_m: 70 is outside 0.05..20: answer again"]
    with pytest.raises(CalibrationError, match="not a number"):
        distance_report(run, CFG, tape(chord, "x", "y", "z")[0], 1.0, log=lambda m: None)


def test_without_a_pot_the_trim_is_printed_and_commented_not_keyed():
    cfg = robot_config({"encoders": {"steer_sensor": {"present": False}}})
    run, chord = straight_run(0.033, cfg.robot.L, math.radians(-0.8))
    report = distance_report(run, cfg, tape(chord)[0], 1.0, log=lambda m: None)
    assert report.findings["steer_offset_rad"] == pytest.approx(math.radians(-0.8), abs=math.radians(0.005))
    assert "encoders" not in report.overlay
    assert "no key" in report.comments[0] and "right" in report.comments[0]
    text = render_overlay(report.overlay, report.comments)
    assert tomllib.loads(text) == report.overlay


def test_an_arc_is_longer_than_its_chord():
    R, phi = 2.0, 0.6
    assert arc_length(2 * R * math.sin(phi / 2), phi) == pytest.approx(R * phi, rel=1e-12)
    assert arc_length(1.5, 0.0) == 1.5
    assert pot_centre(512.0, 217.3, math.radians(1.0)) == pytest.approx(512.0 - 217.3 * math.radians(1.0))


def circle_track(L: float, K: float, delta: float, speeds: list[float],
                 hold_s: float = 2.0) -> tuple[Track, list]:
    """A car in steady circles: each speed held ``hold_s``, ``tan(delta) = L kappa + K v^2 kappa``; one
    Feedback in three without an IMU sample (the next one's mean stands for it)."""
    tr, t, travel, spans = Track(bias_known=True), 0.0, 0.0, []
    for v in speeds:
        kappa = math.tan(delta) / (L + K * v * v)
        t0 = t
        for i in range(round(hold_s / DT)):
            t += DT
            travel += v * DT
            tr.t.append(t)
            tr.mcu_us.append(round(t * 1e6))
            tr.travel.append(travel)
            tr.yaw_rate.append(None if i % 3 == 1 else v * kappa)
            tr.delta.append(delta)
        spans.append((t0 + SETTLE_S, t - 0.1))  # inside the steady part (the next speed's ramp follows)
    return tr, spans


def test_the_circles_give_the_wheelbase_and_the_understeer_gradient():
    L, K, delta = 0.21, 0.004, math.radians(25.0)
    tr, spans = circle_track(L, K, delta, [0.25, 0.5])
    windows = [window(tr, *span) for span in spans]
    assert windows[1].a_y == pytest.approx(0.25 * math.tan(delta) / (L + K * 0.25), rel=1e-6)
    assert windows[0].imu_share == pytest.approx(2 / 3, abs=0.01)
    report = circle_report(windows, True, (), CFG)
    assert report.findings["L"] == pytest.approx(L, rel=1e-6)
    assert report.findings["K"] == pytest.approx(K, rel=1e-4)
    assert report.overlay == {"robot": {"L": pytest.approx(L, abs=1e-5)}}
    assert "understeer gradient K = +0.004000" in report.comments[0]
    # one speed: the kinematic wheelbase, which takes the understeer in
    one = circle_fit([(w.curvature, w.a_y, math.tan(w.delta)) for w in windows[1:]])
    assert one.K is None and one.L == pytest.approx(L + K * 0.25, rel=1e-6)
    with pytest.raises(CalibrationError, match="needs the gyro"):
        circle_report(windows, False, (), CFG)
    with pytest.raises(CalibrationError, match="stopped"):
        circle_report(windows, True, ("stale_feedback",), CFG)


def test_a_window_with_too_few_samples_is_refused():
    tr, _ = circle_track(0.2, 0.0, 0.3, [0.3], hold_s=0.5)
    with pytest.raises(CalibrationError, match="no samples"):
        window(tr, 10.0, 11.0)
    assert isinstance(window(tr, 0.0, 0.4), Window)


def test_the_command_asks_for_the_distance_before_anything_moves(capsys):
    args = calibrate_args("odometry", "--port", "/nonexistent/tty")
    assert main(args) == 1
    assert "give --distance D" in capsys.readouterr().err
    args = calibrate_args("odometry", "--distance", "1.5", "--port", "/nonexistent/tty")
    assert main(args) == 1  # pytest's stdin is no terminal
    assert "give --answer for true_distance_m" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        calibrate_args("odometry", "--distance", "1", "--circle", "--port", "x")
    assert calibrate_args("odometry", "--circle", "--speeds", "0.2,0.4", "--port", "x").speeds == (0.2, 0.4)
    # an --answer that is not accepted is asked again: on the terminal, or (none here) an error
    op = terminal_operator({"true_distance_m": "1,5"})
    op.say = lambda m: None
    with pytest.raises(CalibrationError, match="must answer again"):
        op.number("true_distance_m", "?", 0.0, 10.0)
    capsys.readouterr()
