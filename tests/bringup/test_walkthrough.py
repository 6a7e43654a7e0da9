"""The bring-up walk-through against ``clmr device`` as a person follows it (marker ``sil``): the
commands of jetson/runtime/README.md's *Against the SIL device*, each in its own process, the
calibration answered at a terminal (a real pseudo-terminal) from what the device prints, nothing
written but the answers. The robot is the hidden one of conftest.py (wiring faults, constants,
CPRs, pot, end stops and boot angle unlike robot.toml's); robot.toml starts as the packaged
template. Calibrate encoders, steering and motors with ``--write robot.toml``, ``clmr bench``
passes every check, then, off the blocks, ``clmr run`` tracks the circle."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from jetson.bringup.bench_checks import NAMES, WATCHDOG_LIMIT_MS, model_speed
from jetson.config import to_mapping
from jetson.config_doc import toml_value
from jetson.runtime.configuration.robot_config import load_robot_config
from sim.device.process import REPO_ROOT
from sim.sil import DEVICE_CPU, SIL_RT_PRIORITY, sil_overrides
from tests.bringup.conftest import TRUE_ENCODERS, TRUE_STOP_DEG, hidden_robot, true_motors, true_tau
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.sil, pytest.mark.timeout(300)]

CLMR = [sys.executable, "-m", "jetson.cli"]
TEMPLATE = REPO_ROOT / "jetson" / "robot.toml"


def toml_text(doc: dict, prefix: str = "") -> str:
    """A nested mapping as TOML tables (what a person would type into truth.toml)."""
    keys = "".join(f"{k} = {toml_value(v)}\n" for k, v in doc.items() if not isinstance(v, dict))
    head = f"[{prefix}]\n" if prefix and keys else ""
    subs = "".join(toml_text(v, f"{prefix}.{k}" if prefix else k)
                   for k, v in doc.items() if isinstance(v, dict))
    return head + keys + ("\n" if head else "") + subs


class Device:
    """``clmr device`` in its own process; its lines kept as a person at the robot sees them."""

    def __init__(self, truth: Path, *args: str) -> None:
        argv = [*CLMR, "device", "--config", str(truth), "--name", "ttyCLMRwalk", *args]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, cwd=REPO_ROOT, env=repo_env())
        assert self.proc.stdout is not None
        self.port = self.proc.stdout.readline().split()[3]
        self.lines: list[str] = []
        self.mark = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def watch(self) -> None:
        """The person looks at the wheels from now on."""
        self.mark = len(self.lines)

    def seen(self, pattern: str, enough=bool) -> list[re.Match]:
        """The lines since :meth:`watch` that match, once ``enough`` of them (3 s at most)."""
        deadline = time.monotonic() + 3.0
        while True:
            found = [m for x in self.lines[self.mark :] if (m := re.search(pattern, x))]
            if enough(found) or time.monotonic() > deadline:
                return found
            time.sleep(0.05)  # the look's poll period

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def answer(device: Device, question: str) -> str:
    """What the person answers, read off the device's lines only."""
    if "wheels turn?" in question or "How many turns" in question:
        told = device.seen(r"drive wheel: ([0-9.]+) turns (forward|backward)")
        assert told, device.lines[device.mark :]
        return told[0].group(2 if "wheels turn?" in question else 1)
    if "wheels steer?" in question:
        told = device.seen(r"steering: from .* deg \(([0-9.]+) deg (left|right)\)")
        assert told, device.lines[device.mark :]
        return told[0].group(2)
    if "from stop to stop" in question:
        stops = device.seen(r"steering +([-+0-9.]+) deg \(\+ left\) (LEFT|RIGHT) STOP",
                            lambda found: {m.group(2) for m in found} == {"LEFT", "RIGHT"})
        angles = {m.group(2).lower(): float(m.group(1)) for m in stops}
        assert len(angles) == 2, device.lines[device.mark :]
        return f"{angles['left'] - angles['right']:g}"
    raise AssertionError(f"a question the walk-through does not expect: {question!r}")


PROMPT = re.compile(r"(press Enter when ready[^\n]*\) |[^\n]*[?\]] )$")


def at_the_terminal(argv: list[str], device: Device, timeout_s: float = 120.0) -> tuple[int, str]:
    """``argv`` with a pseudo-terminal as its stdin, stdout and stderr, answered as a person would:
    Enter when asked to get ready (then watching the wheels), each question from the device's lines.
    Its exit status and all it printed."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=REPO_ROOT, env=repo_env(),
                            close_fds=True)
    os.close(slave)
    out, pending = "", ""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    chunk = os.read(master, 4096).decode(errors="replace").replace("\r\n", "\n")
                except OSError:  # the child closed the terminal: it has exited
                    break
                out += chunk
                pending += chunk
                prompt = PROMPT.search(pending)
                if prompt:
                    text = prompt.group(1)
                    if text.startswith("press Enter"):
                        device.watch()
                        reply = ""
                    else:
                        reply = answer(device, text)
                    os.write(master, (reply + "\n").encode())
                    pending = ""
            elif proc.poll() is not None:
                break
        else:
            raise AssertionError(f"{argv[3:5]} still running after {timeout_s:g} s:\n{out[-3000:]}")
        return proc.wait(10), out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)


FIT_LINE = re.compile(r"^(drive|steer): R = ([0-9.]+) ohm .*, k = ([0-9.]+) N m/A .*, dead band "
                      r"([0-9.]+) .*, time constant ([0-9.]+) ms, .*fit residual [0-9.]+ "
                      r"\(([0-9.]+) % of the speed", re.M)


def motors_identified(printed: str, cfg) -> None:
    """Issue 13's motor targets from what ``calibrate motors`` printed and wrote: R and k within 5 %,
    the dead band within 0.01, the time constant within 15 %, the fit's residual under 30 % of the
    signal; the programme's length told before anything moved, a progress line per part; the drive's
    Coulomb friction within 20 % and the bench's speed model from robot.toml within 3 % of the truth's
    (the viscous term trades off with R, k and the Coulomb term: 0.003-0.58 against 0.5 N s/m, the
    Coulomb term then 0.59-0.69 against 0.6 N, one run 15.4 % over; the steering's friction, 2 mN m,
    is below what the fit resolves)."""
    truth = hidden_robot()
    fits = {m.group(1): [float(g) for g in m.groups()[1:]] for m in FIT_LINE.finditer(printed)}
    assert set(fits) == {"drive", "steer"}, printed[-3000:]
    for channel, (r, k, dead_band, tau_ms, residual_pct) in fits.items():
        true = getattr(truth.motors, channel)
        assert r == pytest.approx(true.resistance_ohm, rel=0.05), (channel, fits)
        assert k == pytest.approx(true.torque_constant, rel=0.05), (channel, fits)
        assert dead_band == pytest.approx(true.dead_band, abs=0.01), (channel, fits)
        assert tau_ms * 1e-3 == pytest.approx(true_tau(truth, channel), rel=0.15), (channel, fits)
        assert residual_pct < 30.0, (channel, fits)
        assert getattr(cfg.motors, channel).torque_constant == pytest.approx(k, rel=1e-3)  # written
    told = [x for x in printed.splitlines() if x.startswith("watch: ")]
    assert len(told) == 1 and "about 2" in told[0], told  # before anything moves: the programme's length
    progress = [x for x in printed.splitlines() if x.startswith("calibrate motors: ")]
    assert [x.split(": ")[1] for x in progress] == ["drive"] * 3 + ["steer"] * 4, progress
    plant, true = truth.device.plant, true_motors(truth)
    found = replace(true, drive=cfg.motors.drive)
    speeds = [(model_speed(found, duty, 12.0), model_speed(true, duty, 12.0)) for duty in (0.15, 0.3, 0.5)]
    print(f"\nmotors: {fits}; drive friction {found.drive.friction_coulomb} N + "
          f"{found.drive.friction_viscous} N s/m (true {plant.drive_coulomb_n} + {plant.drive_viscous}); "
          f"model speeds found/true {speeds}")
    assert found.drive.friction_coulomb == pytest.approx(plant.drive_coulomb_n, rel=0.20)
    assert all(f == pytest.approx(t, rel=0.03) for f, t in speeds), speeds  # the bench allows 5 %


def test_the_walk_through_calibrate_write_bench_run_against_clmr_device(tmp_path):
    truth = tmp_path / "truth.toml"
    hidden = hidden_robot()  # the device and the loop scheduled as clmr sil schedules them
    sched = replace(hidden.device.scheduling, realtime_priority=SIL_RT_PRIORITY, cpu=DEVICE_CPU)
    truth.write_text(toml_text(to_mapping(hidden.with_device(scheduling=sched))))
    robot = tmp_path / "robot.toml"
    shutil.copy(TEMPLATE, robot)
    overlay = tmp_path / "sil-loop.toml"
    overlay.write_text(toml_text(sil_overrides(SIL_RT_PRIORITY)))
    merged = subprocess.run([*CLMR, "config", "merge", str(robot), str(overlay), "--write"], env=repo_env(),
                            capture_output=True, text=True, timeout=30)
    assert merged.returncode == 0, merged.stderr

    device = Device(truth, "--on-blocks")
    printed: dict[str, str] = {}
    try:
        for procedure in ("encoders", "steering", "motors"):
            code, printed[procedure] = at_the_terminal(
                [*CLMR, "calibrate", procedure, "--port", device.port, "--config", str(robot),
                 "--write", str(robot), "--out", str(tmp_path / "cal")], device)
            assert code == 0 and f"written: {robot}" in printed[procedure], printed[procedure][-3000:]
        bench = subprocess.run([*CLMR, "bench", "--port", device.port, "--config", str(robot), "--json",
                                "--out", str(tmp_path / "bench")], env=repo_env(), capture_output=True,
                               text=True, timeout=90, stdin=subprocess.DEVNULL)
    finally:
        device.stop()
    report = json.loads(bench.stdout)
    checks = {c["name"]: c for c in report["checks"]}
    summary = {name: (c["status"], c["figure"]) for name, c in checks.items()}
    print(f"\nbench after the walk-through's calibration: {summary}")
    assert {name: c["status"] for name, c in checks.items()} == dict.fromkeys(NAMES, "PASS"), summary
    assert bench.returncode == 0
    assert 50 <= checks["watchdog"]["values"]["stop_ms"] <= WATCHDOG_LIMIT_MS
    assert checks["steering"]["values"]["left_deg"] == pytest.approx(TRUE_STOP_DEG, abs=0.5)
    assert checks["steering"]["values"]["right_deg"] == pytest.approx(-TRUE_STOP_DEG, abs=0.5)

    cfg = load_robot_config(robot)  # what the three --write left in robot.toml (its comments kept)
    assert "# largest |duty| the driver applies" in robot.read_text()
    cprs = (cfg.encoders.drive.cpr, cfg.encoders.steer.cpr)
    assert cprs == (TRUE_ENCODERS.drive.cpr, TRUE_ENCODERS.steer.cpr)
    assert cfg.motors.drive.invert and cfg.encoders.steer.invert and not cfg.encoders.drive.invert
    motors_identified(printed["motors"], cfg)

    device = Device(truth, "--quiet")  # off the blocks, on the floor
    try:
        run = subprocess.run([*CLMR, "run", "--port", device.port, "--config", str(robot), "--trajectory",
                              "circle", "--duration", "4", "--arm", "--json", "--no-plots", "--quiet",
                              "--out", str(tmp_path / "run")], env=repo_env(), capture_output=True, text=True,
                             timeout=60, stdin=subprocess.DEVNULL)
    finally:
        device.stop()
    assert run.returncode == 0, run.stderr[-3000:]
    s = json.loads(run.stdout)
    print(f"clmr run after it: rmse_x {s['rmse_x'] * 1e3:.2f} mm, rmse_y {s['rmse_y'] * 1e3:.2f} mm, "
          f"tracked {s['reference_time_s']:.1f} s")
    assert s["reference_time_s"] >= 4.0 - 1e-6 and s["reconnects"] == 0
    assert max(s["rmse_x"], s["rmse_y"]) <= 0.012
