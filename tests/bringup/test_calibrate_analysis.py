"""The calibration's pure parts: wiring verdicts from counts, CPR snapping, the steering geometry, the
overlay's TOML, the operator's answers, and the identification against the SIL plant stepped
offline (no real time: its true constants differ from the defaults the fit starts from)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import tomllib

from jetson.bringup.calibrate_command import main, render_overlay
from jetson.bringup.calibrate_common import CalibrationError, Operator, Report, kept_on_error
from jetson.bringup.calibrate_encoders import cpr_lines, encoder_verdict, snap_cpr
from jetson.bringup.calibrate_motors import chirp, programme
from jetson.bringup.calibrate_steering import steering_geometry
from jetson.bringup.identify import Series, identify
from jetson.bringup.session import SessionError
from jetson.motor import drive_actuator, drive_encoder
from sim.device.actuated_robot import Plant
from sim.device.firmware_model import Outputs
from tests.bringup.conftest import TRUE_MOTORS, calibrate_args, hidden_robot

pytestmark = pytest.mark.unit

FORWARD = list(range(0, 400, 4))


@pytest.mark.parametrize(
    "counts,motion,fault,motor_invert,encoder_invert",
    [
        (FORWARD, 1, "", False, False),
        (FORWARD, -1, "wrong_way", True, True),  # backward motion, counts rising: both reversed
        ([-c for c in FORWARD], 1, "wrong_way", False, True),
        ([-c for c in FORWARD], -1, "", True, False),
        ([5] * 50, 1, "not_counting", False, None),
        ([0, 1, 1, 0, 0, 1, 1, 0] * 10, 1, "one_channel", False, None),
        ([3] * 50, 0, "motor_not_turning", None, None),
    ],
)
def test_the_counts_of_a_run_name_the_wiring(counts, motion, fault, motor_invert, encoder_invert):
    v = encoder_verdict("drive", counts, motion)
    assert (v.fault, v.motor_invert, v.encoder_invert) == (fault, motor_invert, encoder_invert), v.text


def test_counts_without_motion_are_not_guessed_at():
    with pytest.raises(CalibrationError, match="no motion was seen"):
        encoder_verdict("steer", FORWARD, 0)


@pytest.mark.parametrize(
    "measured,standard,confident,lines",
    [
        (256.0, 256, True, 256),
        (253.2, 256, True, 252),  # 2.75 turns counted for 2.72: within 2 % of 256, snapped to it
        (190.6, 192, True, 192),
        (155.9, 160, False, 156),  # 78 deg read for 76: 2.6 % off, asked
        (150.0, 160, False, None),  # 6.2 % off, not a whole number of lines
        (296.0, 320, False, 296),
        (3.0, 4, False, 4),
    ],
)
def test_a_measured_cpr_snaps_to_a_standard_count_within_2_percent(measured, standard, confident, lines):
    snap = snap_cpr(measured)
    assert (snap.standard, snap.confident, snap.lines) == (standard, confident, lines)
    assert snap.off == pytest.approx((measured - standard) / standard)


class Asked:
    """An operator that answers ``answer`` (or has no one to ask: None) and records the questions."""

    def __init__(self, answer: str | None) -> None:
        self.answer, self.asked, self.said = answer, [], []

    def respond(self, key: str, question: str) -> str:
        self.asked.append((key, question))
        if self.answer is None:
            raise CalibrationError(f"the operator must answer: {question} (give --answer {key}=...)")
        return self.answer

    def operator(self) -> Operator:
        return Operator(self.respond, say=self.said.append)


def cpr_report(measured: float, answer: str | None, configured: int = 192):
    report, asked = Report("encoders"), Asked(answer)
    kept = cpr_lines(report, asked.operator(), "drive", measured, configured, "2.75 turns miscounted")
    return report, asked, kept


def test_a_snapped_cpr_says_from_what_to_what_and_is_written_without_a_question():
    report, asked, kept = cpr_report(253.2, None)
    assert kept == 256 and asked.asked == []
    assert "snapped from 253.20 to 256 (the nearest standard count, -1.1 %)" in report.lines[0]
    assert report.overlay == {"encoders": {"drive": {"cpr": 256}}}


@pytest.mark.parametrize(
    "answer,kept", [("standard", 320), ("m", 296), ("296", 296), ("again", None), (None, None)]
)
def test_a_cpr_far_from_a_standard_one_is_confirmed_and_measure_again_is_never_written(answer, kept):
    report, asked, got = cpr_report(296.0, answer)
    assert got == kept and [k for k, _ in asked.asked] == ["drive_cpr"]
    assert "-7.5 % from the nearest standard count, 320 (2.75 turns miscounted?)" in report.lines[0]
    assert report.overlay == ({"encoders": {"drive": {"cpr": kept}}} if kept else {})
    if kept is None:
        assert "cpr not written: measure again" in report.lines[-1]
        assert report.findings["drive_cpr"] is None and "measure again" in report.comments[-1]


def test_a_mistyped_confirmation_is_asked_again():
    answers = iter(["yes", "s"])
    op = Operator(lambda key, q: next(answers), say=lambda m: None)
    report = Report("encoders")
    assert cpr_lines(report, op, "steer", 155.9, 192, "78 deg misread") == 160


def test_watch_waits_until_the_operator_is_ready_and_a_stopped_procedure_keeps_its_findings():
    events = []
    op = Operator(
        lambda k, q: "", say=lambda m: events.append(("say", m)), ready=lambda t: events.append(("ready", t))
    )
    op.watch("the drive moves")
    assert events == [("say", "watch: the drive moves"), ("ready", "the drive moves")]
    report = Report("motors")
    with pytest.raises(SessionError) as err, kept_on_error(report):
        report.say("drive: R = 2.9 ohm")
        raise SessionError("link lost")
    assert err.value.report is report  # type: ignore[attr-defined]


def test_the_steering_geometry_from_its_stops_and_the_pot():
    per_rad = 1200.0
    left, right = (0.66 - 0.12) * per_rad, (-0.66 - 0.12) * per_rad  # stops at +-0.66 rad, zero 0.12 off
    g = steering_geometry(left, right, per_rad, 531 + 0.66 * -190, 531 - 0.66 * -190)
    assert g.left_deg == pytest.approx(math.degrees(0.66)) and g.right_deg == pytest.approx(
        -math.degrees(0.66)
    )
    assert g.centre_offset_deg == pytest.approx(-math.degrees(0.12))
    assert (g.pot_counts_per_rad, g.pot_center_adc) == (pytest.approx(-190.0), pytest.approx(531.0))
    assert steering_geometry(left, right, per_rad, None, None).pot_counts_per_rad is None


def test_the_overlay_is_toml_that_reads_back():
    overlay = {
        "motors": {"drive": {"invert": True, "resistance_ohm": 2.9}},
        "encoders": {"steer": {"cpr": 160}, "steer_sensor": {"present": False}},
        "robot": {"delta_max_deg": 37.0},
    }
    text = render_overlay(overlay, ["a comment"], "title")
    assert text.startswith("# title\n# a comment\n")
    assert tomllib.loads(text) == overlay


def test_the_operators_answers_are_checked():
    op = Operator(lambda key, q: {"m": "f", "bad": "sideways", "n": "2.5", "far": "1e9"}[key])
    assert op.choice("m", "?", {"forward": "1", "backward": "-1"}) == "1"
    with pytest.raises(CalibrationError, match="none of"):
        op.choice("bad", "?", {"forward": "1", "backward": "-1"})
    assert op.number("n", "?", 0.0, 10.0) == 2.5
    with pytest.raises(CalibrationError, match="outside"):
        op.number("far", "?", 0.0, 10.0)


def test_a_missing_answer_or_a_high_duty_ends_the_command_before_anything_moves(capsys, tmp_path):
    args = calibrate_args("encoders", "--port", "/nonexistent/tty", "--duty", "0.9")
    assert main(args) == 1
    assert "--duty must be in (0, 0.5]" in capsys.readouterr().err
    args.duty, args.answer = None, ["nokey"]
    assert main(args) == 1
    assert "expected KEY=VALUE" in capsys.readouterr().err
    args.answer = ["drive_motion=forward"]  # pytest's stdin is no terminal: the rest cannot be asked
    assert main(args) == 1
    assert "give --answer for drive_turns, steer_motion, steer_span_deg" in capsys.readouterr().err


def plant_run(truth, steps, dt=0.002):
    """The drive of the hidden plant stepped offline through a programme of (seconds, duty | None)."""
    plant = Plant(truth)
    enc = drive_encoder(truth.motors, truth.encoders)
    t, rows = 0.0, []
    for seconds, duty in steps:
        for _ in range(round(seconds / dt)):
            u = duty(t) if callable(duty) else duty
            out = Outputs(coast=True) if u is None else Outputs(u, 0.0, coast=False)
            plant.advance(t + dt, out)
            t += dt
            s = plant.sensors()
            rows.append(
                (t, s.drive_count / enc.counts_per_unit, u or 0.0, u is not None, s.battery_mv * 1e-3)
            )
    t, p, u, driven, vb = (np.array(c) for c in zip(*rows, strict=True))
    return Series(t, p, u, driven.astype(bool), vb, np.ones(len(t), bool))


def drive_programme_run():
    """The hidden robot's drive through the procedure's programme and chirp, and its truth."""
    truth = hidden_robot(drive_motor="ok")  # the plant's truth; the fit knows only n, J, eta and the limit
    cap = 0.3
    steps = [(sec, None if lvl is None else lvl * cap) for sec, lvl in programme(quick=False)]
    steps.append((2.0, lambda t: cap * (0.55 + 0.4 * chirp(t % 2.0, 2.0, 0.5, 4.0))))
    return truth, plant_run(truth, steps)


def identify_drive(truth, run: Series):
    act = drive_actuator(replace(truth.motors, drive=replace(TRUE_MOTORS.drive, resistance_ohm=1.0)))
    return identify(
        run,
        ratio=act.ratio,
        inertia=truth.robot.mass,
        efficiency=act.motor.efficiency,
        current_limit_a=act.motor.current_limit_a,
        v_min=0.03,
    )


def test_identification_recovers_the_hidden_drive_motor_within_5_percent():
    truth, run = drive_programme_run()
    fit = identify_drive(truth, run)
    true = TRUE_MOTORS.drive
    assert fit.resistance_ohm == pytest.approx(true.resistance_ohm, rel=0.05)
    assert fit.torque_constant == pytest.approx(true.torque_constant, rel=0.05)
    assert fit.dead_band == pytest.approx(true.dead_band, abs=0.01)
    assert fit.coulomb == pytest.approx(truth.device.plant.drive_coulomb_n, rel=0.5)
    assert fit.residual_ratio < 0.2


def test_a_glitch_of_the_counts_is_left_out_of_the_fit():
    """The counts stand still for 60 ms and jump back (a late encoder reading): its few windows are
    outliers, left out (fitted with them: R -101 %, k -101 %, residual 87 %)."""
    truth, run = drive_programme_run()
    frozen = (run.t > 1.4) & (run.t < 1.46)
    p = np.where(frozen, run.p[np.searchsorted(run.t, 1.4)], run.p)
    fit = identify_drive(truth, replace(run, p=p))
    true = TRUE_MOTORS.drive
    assert fit.resistance_ohm == pytest.approx(true.resistance_ohm, rel=0.05)
    assert fit.torque_constant == pytest.approx(true.torque_constant, rel=0.05)
    assert fit.residual_ratio < 0.2


def test_a_procedure_that_stops_prints_what_it_found_and_writes_it_as_partial(tmp_path, capsys, monkeypatch):
    from jetson.bringup import calibrate_command

    def stops(args, op=None):
        report = Report("motors")
        with kept_on_error(report):
            report.say("drive: R = 2.900 ohm")
            report.set("motors.drive.resistance_ohm", 2.9)
            raise SessionError("link lost")

    monkeypatch.setattr(calibrate_command, "run", stops)
    args = calibrate_args("motors", "--port", "x", "--out", str(tmp_path))
    assert main(args) == 1
    out = capsys.readouterr()
    assert "stopped before the end; found so far:\ndrive: R = 2.900 ohm" in out.out and "link lost" in out.err
    partial = tomllib.loads((tmp_path / "calibrate-motors-partial.toml").read_text())
    assert partial == {"motors": {"drive": {"resistance_ohm": 2.9}}}
    assert not (tmp_path / "calibrate-motors.toml").exists()


@pytest.mark.parametrize("terminal,wait,prompted", [(True, True, 1), (True, False, 0), (False, True, 0)])
def test_enter_is_awaited_before_a_motion_on_a_terminal(monkeypatch, capsys, terminal, wait, prompted):
    from jetson.bringup import calibrate_command

    prompts = []
    monkeypatch.setattr(calibrate_command.sys.stdin, "isatty", lambda: terminal, raising=False)
    monkeypatch.setattr("builtins.input", lambda text="": prompts.append(text) or "")
    calibrate_command.terminal_operator({}, wait=wait).watch("the drive moves")
    assert "watch: the drive moves" in capsys.readouterr().out
    assert len(prompts) == prompted and all(p.startswith("press Enter when ready") for p in prompts)
