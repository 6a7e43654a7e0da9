"""``clmr bench`` end to end over a real pty (marker ``sil``): the whole checklist passes against a
SIL device whose truth differs from robot.toml's defaults once robot.toml holds what calibration
finds; a stand-in whose motor, steering range or link differ from what robot.toml says fails
exactly the checks that should see it; no link is one FAIL and the rest reported as not possible."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

from jetson.bringup.bench_checks import NAMES, WATCHDOG_LIMIT_MS, BenchSettings, check_estop_input
from jetson.bringup.bench_command import selected
from jetson.bringup.calibrate_command import render_overlay
from jetson.config_doc import toml_value
from jetson.runtime.configuration.robot_config import robot_config
from protocol import Capabilities, Hello
from sim.device import start_device
from sim.sil import DEVICE_CPU, SIL_RT_PRIORITY, launch, sil_overrides
from tests.bringup.conftest import (
    ENCODERS_OVERLAY,
    TRUE_ENCODERS,
    TRUE_STOP_DEG,
    hidden_robot,
    tool_config,
    true_motors,
)
from tests.support.repo_paths import repo_env
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(90)]


def stand_in(doc: dict | None = None):
    """The SIL device for the robot.toml-shaped ``doc`` in its own process, scheduled as ``clmr sil``
    schedules it."""
    return launch(robot_config(doc or {}))


def robot_toml(path: Path, tables: dict[str, dict]) -> Path:
    """A robot.toml with the SIL loop scheduling (one step above the device) and ``tables``."""
    tables = {**sil_overrides(SIL_RT_PRIORITY), **tables}
    path.write_text("".join(f"[{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in keys.items())
                            for name, keys in tables.items()))
    return path


def bench_argv(port: str, out: Path, config: Path | list[Path], *args: str) -> list[str]:
    """``clmr bench --json`` against ``port`` with ``config`` (several: ``--config`` each), its run
    folder ``out``."""
    files = [a for c in (config if isinstance(config, list) else [config]) for a in ("--config", str(c))]
    return [sys.executable, "-m", "jetson.cli", "bench", "--port", port, "--out", str(out), "--json",
            *files, *args]


def spawn_bench(port: str, tmp_path: Path, *args: str) -> subprocess.Popen:
    """``clmr bench`` running in the background (the SIL loop scheduling), its pipes open."""
    config = robot_toml(tmp_path / "robot.toml", {})
    return subprocess.Popen(bench_argv(port, tmp_path / "run", config, *args), env=repo_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def clmr_bench(port: str, out: Path, *args: str, tables: dict[str, dict] | None = None,
               config: Path | list[Path] | None = None) -> tuple[int, dict, str]:
    """Run ``clmr bench --json`` with ``config`` or a robot.toml of ``tables``; (exit status, its report,
    its stderr)."""
    config = config or robot_toml(out.parent / "robot.toml", tables or {})
    r = subprocess.run(bench_argv(port, out, config, *args), env=repo_env(), capture_output=True, text=True,
                       timeout=80, stdin=subprocess.DEVNULL)
    assert r.stdout.strip(), r.stderr[-3000:]
    return r.returncode, json.loads(r.stdout), r.stderr


def statuses(report: dict) -> dict[str, str]:
    return {c["name"]: c["status"] for c in report["checks"]}


def lines(report: dict) -> str:
    """The report's lines (an assertion's message)."""
    return "\n".join(f"{c['status']} {c['name']}: {c['figure']} ({c['detail']})" for c in report["checks"])


def true_motor_keys() -> dict[str, dict[str, dict[str, float]]]:
    """The ``[motors]`` keys ``clmr calibrate motors`` finds for :func:`hidden_robot`, at their true values:
    the motor constants and the friction of the SIL plant (``[device.plant]``)."""
    keys = ("resistance_ohm", "torque_constant", "dead_band", "friction_coulomb", "friction_viscous")
    motors = true_motors(hidden_robot())
    return {"motors": {ch: {k: getattr(getattr(motors, ch), k) for k in keys} for ch in ("drive", "steer")}}


def calibrated(tmp_path: Path, motors: bool = True) -> list[Path]:
    """robot.toml for :func:`hidden_robot` and the overlays ``clmr calibrate`` leaves, as several
    ``--config`` files in order: the wiring and CPRs (encoders), delta_max 1 deg inside the stops and
    the pot's scale (steering), the motor constants and friction (motors; ``motors=False``: the
    template's, uncalibrated); robot.toml has the SIL loop scheduling."""
    pot = TRUE_ENCODERS.steer_sensor
    pot_scale = {"center_adc": pot.center_adc, "counts_per_rad": pot.counts_per_rad}
    steering = {"robot": {"delta_max_deg": TRUE_STOP_DEG - 1.0}, "encoders": {"steer_sensor": pot_scale}}
    path, _ = tool_config(tmp_path, sil_overrides(SIL_RT_PRIORITY))
    files = [path]
    overlays = [("encoders", ENCODERS_OVERLAY), ("steering", steering)]
    for name, overlay in overlays + ([("motors", true_motor_keys())] if motors else []):
        files.append(tmp_path / f"calibrate-{name}.toml")
        files[-1].write_text(render_overlay(overlay))
    return files


def test_the_speed_check_tells_a_calibrated_robot_from_an_uncalibrated_one(tmp_path):
    """Issue 26's case: the check passed at -4.4 % with the template's motor constants and at -14.8 %
    once calibrated (its model left the friction out). With the friction calibrate motors finds, the
    calibrated robot is within a few per cent and the uncalibrated one fails."""
    dcfg = hidden_robot()
    sched = replace(dcfg.device.scheduling, realtime_priority=SIL_RT_PRIORITY, cpu=DEVICE_CPU)
    dev = start_device(dcfg.with_device(scheduling=sched))
    errors = {}
    try:
        for name, motors in (("calibrated", True), ("uncalibrated", False)):
            folder = tmp_path / name
            folder.mkdir()
            files = calibrated(folder, motors=motors)
            _, report, err = clmr_bench(dev.port, folder / "run", "--checks", "link,speed", config=files)
            assert report["config"] == " + ".join(str(p) for p in files)  # several --config, in order
            speed = {c["name"]: c for c in report["checks"]}["speed"]
            errors[name] = (speed["status"], speed["values"].get("error"), speed["figure"])
    finally:
        dev.stop()
    print(f"\nspeed check on the hidden robot: {errors}")
    assert errors["calibrated"][0] == "PASS" and abs(errors["calibrated"][1]) <= 0.02, errors
    assert errors["uncalibrated"][0] == "FAIL", errors


def test_a_robot_unlike_its_config_fails_exactly_the_checks_that_see_it(tmp_path):
    # the stand-in's drive motor is slower per volt (a stronger magnet: 0.03 N m/A against the
    # config's 0.0185), its steering motor is wired reversed and its end stops are at +-35 deg (the
    # config says 45): the bench runs with the packaged robot.toml
    dev = stand_in({"motors": {"drive": {"torque_constant": 0.03}},
                    "device": {"hardware": {"steer_motor": "reversed", "steer_stop_deg": 35.0}}})
    try:
        code, report, err = clmr_bench(dev.port, tmp_path / "run")
    finally:
        dev.stop()
    want = dict.fromkeys(NAMES, "PASS") | {"signs": "FAIL", "speed": "FAIL", "steering": "FAIL"}
    assert statuses(report) == want, lines(report) + err[-2000:]
    assert code == 1 and not report["passed"]
    by = {c["name"]: c for c in report["checks"]}
    assert "steer: counts the wrong way" in by["signs"]["detail"] and "drive" not in by["signs"]["detail"]
    assert by["speed"]["values"]["error"] < -0.3  # 0.0185 / 0.03: 38 % slower than the model
    assert by["steering"]["values"]["right_deg"] == pytest.approx(35, abs=1)  # negative duty: to the left


def test_a_slow_link_fails_the_watchdog_and_latency_checks(tmp_path):
    dev = stand_in({"device": {"faults": {"latency_ms": 30.0}}})
    try:
        code, report, err = clmr_bench(dev.port, tmp_path / "run", "--checks", "link,watchdog,latency")
    finally:
        dev.stop()
    assert statuses(report) == {"link": "PASS", "watchdog": "FAIL", "latency": "FAIL"}, lines(report)
    assert code == 1
    by = {c["name"]: c for c in report["checks"]}
    # the watchdog check either sees the stop too late or, its Commands reaching the Mega 30 ms late,
    # the supervisor trips command_lag before it (PROTOCOL.md 6: the runtime's command-lag supervision)
    wd = by["watchdog"]
    assert wd["values"].get("stop_ms", 0) > WATCHDOG_LIMIT_MS or "command_lag" in wd["detail"], wd
    assert by["latency"]["values"]["p95_ms"] > 30


def test_no_link_is_one_failure_and_the_rest_reported_as_not_possible(tmp_path):
    code, report, _ = clmr_bench(str(tmp_path / "no-such-port"), tmp_path / "run", "--connect-timeout", "0.5")
    assert code == 1
    assert statuses(report) == {"link": "FAIL", **dict.fromkeys(NAMES[1:], "UNAVAILABLE")}
    assert "no-such-port" in report["checks"][0]["detail"]


def test_sigterm_mid_check_stops_the_motors_at_once_and_keeps_the_results_so_far(tmp_path):
    dev = stand_in()
    try:
        proc = spawn_bench(dev.port, tmp_path, "--checks", "link,signs,speed")
        try:
            wait_for(lambda: dev.snapshot()["outputs"]["drive_duty"] > 0.25, 20, "the bench to drive at 0.3")
            proc.terminate()
            wait_for(lambda: dev.snapshot()["outputs"]["drive_duty"] == 0.0, 0.2, "the motors to stop")
            snap = dev.snapshot()
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        dev.stop()
    assert not snap["armed"] and not snap["watchdog_tripped"]  # the bench's zero commands, not the watchdog
    assert proc.returncode == 130, err[-2000:]
    report = json.loads(out)
    assert report["interrupted"] and not report["passed"]
    assert [c["name"] for c in report["checks"]] == ["link"]  # the signs check was cut short: no result


def test_the_estop_loop_check_with_an_operator_at_the_button(tmp_path):
    dev = stand_in()
    try:
        proc = spawn_bench(dev.port, tmp_path, "--checks", "link,estop_input", "--operator-timeout", "10")
        try:
            seen = []
            for line in proc.stderr:  # the person at the robot follows the prompts
                seen.append(line)
                if "OPEN the e-stop loop" in line:
                    dev.estop_input(True)
                elif "CLOSE the e-stop loop" in line:
                    time.sleep(0.5)  # a RESET meanwhile is refused: the loop is still open
                    dev.estop_input(False)
            out = proc.stdout.read()
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        dev.stop()
    report = json.loads(out)
    assert statuses(report) == {"link": "PASS", "estop_input": "PASS"}, lines(report) + "".join(seen)[-2000:]
    assert report["checks"][1]["values"]["held_feedbacks"] >= 40  # latched through the half second closed


def test_the_default_checklist_needs_no_operator_and_a_robot_without_the_input_cannot_do_its_check():
    assert "estop_input" not in NAMES and "estop_input" in selected("all")
    no_input = SimpleNamespace(peer=Hello(capabilities=int(Capabilities.BATTERY_SENSE)))
    result = check_estop_input(no_input, BenchSettings())
    assert result.status == "UNAVAILABLE" and not result.passed
    assert "no hardware e-stop input" in result.detail
