"""Done-when: a real run's ``run.mcap`` (the runtime against the SIL device) read back with the
``mcap`` reader: channel set, message counts = cycles logged, monotonic times, values = the CSV.

The run ends with Ctrl-C (KeyboardInterrupt) about 2.5 s after its first cycle (the MCAP writer
process starts before it): the log is closed (index, summary) all the same.
"""

from __future__ import annotations

import csv
import math
import signal
import subprocess
import sys
import time

import pytest
from foxglove_check import invalid
from mcap_reading import conforms, read_mcap

from jetson.reference import make_trajectory
from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
from jetson.runtime.control_loop.cycle import COLUMNS
from jetson.runtime.control_loop.runner import Runtime
from jetson.runtime.logs.log_schemas import (
    CYCLE_CHANNELS,
    EVENTS_TOPIC,
    LINK_COUNTERS,
    LINK_COUNTERS_TOPIC,
    PATH_TOPIC,
)
from jetson.runtime.logs.robot_urdf import URDF_TOPIC
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides
from tests.support.repo_paths import repo_env
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(90)]
RUN_S = 2.5
RATE_HZ = 100.0
FOXGLOVE = {"/pose": "foxglove.PoseInFrame", "/pose/reference": "foxglove.PoseInFrame",
            "/tf": "foxglove.FrameTransform", PATH_TOPIC: "foxglove.SceneUpdate",
            EVENTS_TOPIC: "foxglove.Log"}


def _number(text: str) -> float | None:
    x = float(text)
    return x if math.isfinite(x) else None


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(run folder, summary, runtime) of a short circle ended by Ctrl-C."""
    overrides = merge_tables(sil_overrides(SIL_RT_PRIORITY), {"loop": {"rate_hz": RATE_HZ}})
    cfg = load_robot_config(overrides=overrides)
    out = tmp_path_factory.mktemp("run")
    dev = launch(cfg)
    try:
        rt = Runtime(cfg, dev.port, out, log=lambda m: None, arm=True)
        wall0 = time.time_ns()
        started: list[float] = []  # the loop's first cycle (after the logs opened: the writer's start)

        def ctrl_c() -> bool:
            started[:] = started or [time.monotonic()]
            if time.monotonic() - started[0] > RUN_S:
                raise KeyboardInterrupt
            return False

        summary = rt.run(0.0, should_stop=ctrl_c)
        wall1 = time.time_ns()
    finally:
        dev.stop()
    assert rt.interrupted
    with (out / "cycles.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return out, summary, rt, rows, (wall0, wall1)


def test_channels_and_counts_match_the_cycles_logged(run):
    out, summary, rt, rows, _ = run
    log = read_mcap(out / "run.mcap")
    per_cycle = {ch.topic for ch in CYCLE_CHANNELS}
    assert set(log.counts) == per_cycle | {LINK_COUNTERS_TOPIC, EVENTS_TOPIC, PATH_TOPIC, URDF_TOPIC}
    assert len(rows) == summary["cycles"] > 0.8 * RUN_S * RATE_HZ
    assert log.counts[URDF_TOPIC] == 1 and log.schemas[URDF_TOPIC][0] == "std_msgs/String"
    for ch in CYCLE_CHANNELS:  # a foxglove.* channel: the cycles with its values (no null there)
        want = sum(all(_number(row[c]) is not None for c in ch.columns) for row in rows) if ch.whole \
            else len(rows)
        assert log.counts[ch.topic] == len(log.messages[ch.topic]) == want, ch.topic
    assert log.counts["/pose"] > 0.9 * len(rows)
    every = round(RATE_HZ / 10)
    assert log.counts[LINK_COUNTERS_TOPIC] == math.ceil(len(rows) / every)
    assert log.counts[PATH_TOPIC] == 1
    assert [(e["message"]) for e in log.values(EVENTS_TOPIC)] == [
        f"mode={e.mode} reason={e.reason}" for e in rt.supervisor.events]
    assert "mode=armed reason=armed" in [e["message"] for e in log.values(EVENTS_TOPIC)]
    for topic, name in FOXGLOVE.items():
        assert log.schemas[topic][0] == name
    assert log.metadata["clmr.run"]["columns"] == ",".join(COLUMNS)
    assert log.metadata["clmr.run"]["trajectory"] == "circle"


def test_timestamps_are_the_cycles_host_times_and_monotonic(run):
    out, _, _, rows, (wall0, wall1) = run
    log = read_mcap(out / "run.mcap")
    for topic, messages in log.messages.items():
        times = [m.log_time for m in messages]
        assert all(b > a for a, b in zip(times, times[1:], strict=False)) or topic == PATH_TOPIC, topic
        assert all(m.publish_time == m.log_time for m in messages)
        assert wall0 <= times[0] and times[-1] <= wall1, topic  # the host's clock, during the run
    times = [m.log_time for m in log.messages["/state"]]
    period = 1e9 / RATE_HZ
    for row, ns in zip(rows, times, strict=True):  # deadlines: the grid time plus the phase lock slews
        assert abs((ns - times[0]) - float(row["t"]) * 1e9) < 3 * period
    stamp = log.values("/pose")[-1]["timestamp"]
    assert stamp["sec"] * 10**9 + stamp["nsec"] == log.messages["/pose"][-1].log_time == times[-1]


def test_decoded_values_equal_the_csv(run):
    out, _, _, rows, _ = run
    log = read_mcap(out / "run.mcap")
    assert invalid(log) == {}  # every message against its schema: Foxglove's (pinned) for foxglove.*
    for ch in CYCLE_CHANNELS:
        for value in log.values(ch.topic):
            assert conforms(value, log.schemas[ch.topic][2]) == [], ch.topic
        if ch.derive is not None:
            continue
        for row, value in zip(rows, log.values(ch.topic), strict=True):
            assert list(value) == list(ch.columns)
            for c in ch.columns:
                want = _number(row[c])
                assert value[c] == pytest.approx(want, rel=1e-8, abs=1e-12) if want is not None \
                    else value[c] is None, (ch.topic, c)
    armed = 0
    cycle_ns = [m.log_time for m in log.messages["/state"]]
    poses = {m.log_time: m.value for m in log.messages["/pose"]}  # foxglove.*: cycles with the values
    refs = {m.log_time: m.value for m in log.messages["/pose/reference"]}
    for row, ns, err in zip(rows, cycle_ns, log.values("/tracking"), strict=True):
        x, x_r = _number(row["x"]), _number(row["x_r"])
        assert (ns in poses) == (x is not None) and (ns in refs) == (x_r is not None)
        if x is not None:
            pose = poses[ns]
            assert pose["pose"]["position"]["x"] == pytest.approx(x, rel=1e-8)
        if x is not None and x_r is not None:
            ref = refs[ns]
            armed += 1
            assert ref["pose"]["position"]["x"] == pytest.approx(x_r, rel=1e-8)
            assert err["e_x"] == pytest.approx(x - x_r, abs=2e-8)  # the CSV's 9 digits of x and x_r
            q = pose["pose"]["orientation"]
            theta = math.atan2(2 * q["z"] * q["w"], 1 - 2 * q["z"] ** 2)
            assert math.cos(theta - float(row["theta"])) == pytest.approx(1.0, abs=1e-12)
    assert armed > 0.4 * len(rows)  # the robot tracked much of the run (link-up and arming come first)
    line = log.values(PATH_TOPIC)[0]["entities"][0]["lines"][0]
    start = make_trajectory("circle").sample(0.0)
    assert (line["points"][0]["x"], line["points"][0]["y"]) == pytest.approx((start.x, start.y))
    counters = log.values(LINK_COUNTERS_TOPIC)
    assert list(counters[-1]) == list(LINK_COUNTERS) and counters[-1]["frames"] > 0
    assert all(b["frames"] >= a["frames"] for a, b in zip(counters, counters[1:], strict=False))


def test_ctrl_c_of_clmr_run_leaves_a_closed_run_mcap(tmp_path):
    """The real signal path: SIGINT to ``clmr run`` while it drives; the file has its summary
    and as many messages per channel as the CSV has rows (a foxglove.* one: rows with its values)."""
    cfg = load_robot_config(overrides=sil_overrides(SIL_RT_PRIORITY))
    dev = launch(cfg)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--trajectory", "circle", "--arm",
           "--duration", "0", "--quiet", "--no-plots", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=repo_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        csv_path = out / "cycles.csv"
        wait_for(lambda: csv_path.exists() and csv_path.stat().st_size > 60_000, 20,
                 "clmr run to log about 150 cycles")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        dev.stop()
    with csv_path.open() as fh:
        table = list(csv.DictReader(fh))
    rows = len(table)
    log = read_mcap(out / "run.mcap")
    assert rows > 100 and all(log.counts[ch.topic] == rows for ch in CYCLE_CHANNELS if not ch.whole)
    for ch in CYCLE_CHANNELS:  # foxglove.*: the rows with the channel's values
        if ch.whole:
            want = sum(all(_number(r[c]) is not None for c in ch.columns) for r in table)
            assert log.counts[ch.topic] == want, ch.topic


def test_mcap_log_false_writes_the_csv_alone(tmp_path):
    """``[loop] mcap_log = false`` (for long 1 kHz runs on a slow host): no run.mcap, the CSV as ever."""
    cfg = load_robot_config(overrides=sil_overrides(SIL_RT_PRIORITY))
    dev = launch(cfg)
    out, config = tmp_path / "run", tmp_path / "robot.toml"
    config.write_text("[loop]\nmcap_log = false\n")
    cmd = [sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--trajectory", "circle", "--arm",
           "--duration", "1", "--no-plots", "--out", str(out), "--config", str(config)]
    try:
        run = subprocess.run(cmd, env=repo_env(), capture_output=True, text=True, timeout=60)
    finally:
        dev.stop()
    assert run.returncode == 0, run.stderr[-2000:]
    assert "(cycles.csv, summary.json" in run.stdout, run.stdout[-1000:]
    assert (out / "cycles.csv").stat().st_size > 0 and not (out / "run.mcap").exists()
