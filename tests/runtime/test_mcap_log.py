"""The MCAP run log without a run: encodings, bad values, the sink's budget and bounds (no sim/)."""

from __future__ import annotations

import math
import os
import typing

import pytest
from mcap_reading import conforms, read_mcap, strict_json

from jetson.reference import make_trajectory
from jetson.runtime.control_loop.cycle import COLUMNS, CycleRecord
from jetson.runtime.control_loop.supervisor import Event
from jetson.runtime.logs.cyclelog import CycleLog
from jetson.runtime.logs.log_schemas import (
    CYCLE_CHANNELS,
    EVENTS_TOPIC,
    LINK_COUNTERS,
    LINK_COUNTERS_TOPIC,
    PATH_TOPIC,
    event_level,
    int_fields,
    number_text,
)
from jetson.runtime.logs.mcap_log import McapLog, path_points, write_records

KINDS = typing.get_type_hints(CycleRecord)
PER_CYCLE = {ch.topic for ch in CYCLE_CHANNELS}


def record(i: int, **changes: float) -> CycleRecord:
    """A record whose every column differs per cycle and per column."""
    values = [(i * 0.01 + j * 1.25 + 1e-7 * i * j) if KINDS[c] is float else i + j
              for j, c in enumerate(COLUMNS)]
    return CycleRecord._make(values)._replace(**changes)


def write_log(path, records, **kwargs) -> McapLog:
    log = McapLog(path, **kwargs)
    for i, rec in enumerate(records):
        log.append(rec, 1_000_000_000 + i * 10_000_000)
        log.drain(2**62)
    assert log.close() == ""
    return log


@pytest.mark.parametrize("value, text", [
    (1.5, "1.5"), (-0.0, "-0.0"), (1e300, "1e+300"), (5e-324, "5e-324"), (3, "3"), (True, "1"),
    (math.nan, "null"), (math.inf, "null"), (-math.inf, "null"), (None, "null"), ("1.5", "null"),
    ([1.0], "null"), (float("nan"), "null")])
def test_number_text_is_json_and_non_finite_is_null(value, text):
    assert number_text(value) == text


def test_non_finite_values_never_break_a_message(tmp_path):
    """NaN (no link, disarmed) and infinities become null on the clmr.* channels, valid JSON each
    time; on a foxglove.* channel (numbers wanted) that cycle has no message."""
    bad = record(3, x=math.nan, theta=math.inf, x_r=-math.inf, e_v=math.nan, torque_drive=math.inf,
                 feedback_age_us=math.nan, battery_v=math.nan)
    write_log(tmp_path / "run.mcap", [record(0), bad, record(2)])
    log = read_mcap(tmp_path / "run.mcap")
    for topic in ("/pose", "/tf", "/pose/reference"):
        assert log.counts[topic] == 2, topic
        times = [m.log_time for m in log.messages[topic]]
        assert times[1] - times[0] == 20_000_000, topic  # cycles 0 and 2
    only_theta = record(4, theta=math.nan)  # one value missing is enough
    write_log(tmp_path / "theta.mcap", [only_theta, record(5)])
    assert read_mcap(tmp_path / "theta.mcap").counts["/pose"] == 1
    state = log.values("/state")[1]
    assert state["x"] is None and state["y"] == bad.y and state["theta"] is None
    assert log.values("/tracking")[1]["e_x"] is None and log.values("/tracking")[1]["e_v"] is None
    assert log.values("/control")[1]["torque_drive"] is None
    assert log.values("/loop")[1]["feedback_age_us"] is None and log.values("/link")[1]["battery_v"] is None
    for topic in PER_CYCLE:
        for value in log.values(topic):
            assert conforms(value, log.schemas[topic][2]) == [], topic


def test_every_channel_reads_back_with_its_schema_and_the_record_values(tmp_path):
    records = [record(i) for i in range(25)]
    events = [Event(0.0, "starting", "arm_request")]
    log_obj = McapLog(tmp_path / "run.mcap", metadata={"controller": "adaptive-nftsmc"},
                      path_xy=path_points(make_trajectory("circle"), 10.0), events=events,
                      counters=lambda: tuple(range(len(LINK_COUNTERS))), counters_every=10)
    for i, rec in enumerate(records):
        if i == 7:
            events.append(Event(0.07, "armed", "armed"))
        log_obj.append(rec, 1_000_000_000 + i * 10_000_000)
    assert log_obj.backlog == 25
    assert log_obj.close() == ""
    log = read_mcap(tmp_path / "run.mcap")
    assert set(log.counts) == PER_CYCLE | {LINK_COUNTERS_TOPIC, EVENTS_TOPIC, PATH_TOPIC}
    assert {t: log.counts[t] for t in PER_CYCLE} == {t: 25 for t in PER_CYCLE}
    assert log.counts[LINK_COUNTERS_TOPIC] == 3 and log.counts[PATH_TOPIC] == 1
    assert [e["message"] for e in log.values(EVENTS_TOPIC)] == ["mode=armed reason=armed"]  # new ones only
    assert log.metadata["clmr.run"] == {"controller": "adaptive-nftsmc"}
    for topic, (name, encoding, schema) in log.schemas.items():
        assert encoding == "jsonschema" and log.encodings[topic] == "json" and schema["title"] == name
        for value in log.values(topic):
            assert conforms(value, schema) == [], topic
    for ch in CYCLE_CHANNELS:
        if ch.derive is None:  # a flat record: field names and values are the columns'
            assert [list(v.values()) for v in log.values(ch.topic)] == [[getattr(r, c) for c in ch.columns]
                                                                      for r in records]
    poses, transforms, errors = log.values("/pose"), log.values("/tf"), log.values("/tracking")
    assert len(poses) == len(transforms) == len(errors) == len(records)
    for k, rec in enumerate(records):  # (no zip(strict=): these tests run on Python 3.8 too)
        q, tf, err = poses[k]["pose"]["orientation"], transforms[k], errors[k]
        assert math.isclose(math.atan2(2 * q["z"] * q["w"], 1 - 2 * q["z"] ** 2),
                            math.atan2(math.sin(rec.theta), math.cos(rec.theta)), abs_tol=1e-12)
        assert tf["translation"] == {"x": rec.x, "y": rec.y, "z": 0.0} and tf["rotation"] == q
        assert err["e_x"] == rec.x - rec.x_r and -math.pi <= err["e_theta"] < math.pi
    times = [m.log_time for m in log.messages["/pose"]]
    assert times == sorted(times) and times[1] - times[0] == 10_000_000
    sec = log.values("/pose")[0]["timestamp"]
    assert sec["sec"] * 10**9 + sec["nsec"] == times[0] == log.messages["/pose"][0].publish_time
    line = log.values(PATH_TOPIC)[0]["entities"][0]["lines"][0]
    start = make_trajectory("circle").sample(0.0)
    assert line["points"][0] == {"x": start.x, "y": start.y, "z": 0.0} and len(line["points"]) == 201


def test_the_drain_keeps_to_its_budget_and_close_writes_the_rest(tmp_path):
    log = McapLog(tmp_path / "run.mcap")
    for i in range(5):
        log.append(record(i), 10**9 + i)
    clock = iter(range(0, 10**12, 10**5))  # each look at the clock advances 100 us
    assert log.drain(log.item_cost_ns - 1, now=lambda: 0) == 0  # not even one record fits
    assert log.drain(10**9, now=lambda: next(clock)) == 5 and log.backlog == 0
    log.append(record(5), 10**9 + 5)
    log.close()
    assert read_mcap(tmp_path / "run.mcap").counts["/pose"] == 6


def test_a_backlog_past_its_bound_drops_records_and_says_so(tmp_path):
    log = McapLog(tmp_path / "run.mcap", max_backlog=4)
    for i in range(10):
        log.append(record(i), 10**9 + i)
    assert log.backlog == 4 and log.dropped == 6
    assert log.close() == "run.mcap: 6 records dropped"
    assert read_mcap(tmp_path / "run.mcap").counts["/pose"] == 4


def test_a_write_error_is_kept_not_raised(tmp_path):
    log = McapLog(tmp_path / "run.mcap")
    log.append(record(0), 10**9)
    assert log.spool is not None
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, log.spool.fileno())  # the disk fills under the writer: every write fails with ENOSPC
    os.close(full)
    clock = iter(range(0, 10**12, 10**8))  # each look at the clock advances 0.1 s: the flushes fall due
    for i in range(1, 400):  # enough for a chunk to be written
        log.append(record(i), 10**9 + i)
        log.drain(2**62, now=lambda: next(clock))
    assert log.error and log.broken and log.not_logged > 0
    assert log.close().startswith("run.mcap: ")


def test_the_csv_log_is_the_same_sink(tmp_path):
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS)
    csv.append(record(0))
    csv.append(record(1, x=math.nan))
    assert csv.drain(0, now=lambda: 0) == 0 and csv.backlog == 2
    csv.close()
    lines = (tmp_path / "cycles.csv").read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS) and len(lines) == 3 and lines[2].split(",")[4] == "nan"


def test_records_by_name_fill_the_channels_they_have_columns_for(tmp_path):
    """The export's path: mappings, some columns absent (null), events in time order."""
    rows = [{"t": 0.1 * i, "x": 1.0 * i, "y": 2.0, "theta": 0.5, "e_v": 0.01 * i, "mode": 3}
            for i in range(4)] + [{"t": 0.5, "x": "bad", "theta": None}]
    counts = write_records(tmp_path / "x.mcap", rows, 10**18, [(0.0, "idle", "awaiting_arm"),
                                                                (0.25, "tripped", "speed_limit")])
    log = read_mcap(tmp_path / "x.mcap")
    assert counts == log.counts
    assert set(log.counts) == {"/pose", "/tf", "/state", "/tracking", EVENTS_TOPIC}
    assert log.counts["/pose"] == 4 and log.counts["/state"] == 5 and log.counts[EVENTS_TOPIC] == 2
    assert log.values("/state")[1] == {"t": 0.1, "t_ref": None, "mode": 3, "armed": None, "x": 1.0, "y": 2.0,
                                       "theta": 0.5, "v": None, "omega": None, "delta": None}
    assert log.values("/state")[4]["x"] is None  # the last row's pose: no /pose, /tf message
    assert log.messages["/pose"][-1].log_time == log.messages["/tf"][-1].log_time == 10**18 + 300_000_000
    assert [m.value["level"] for m in log.messages[EVENTS_TOPIC]] == [2, 4]
    times = sorted((m.log_time, t) for t, ms in log.messages.items() for m in ms)
    assert [t for _, t in times if t == EVENTS_TOPIC] and times[0][0] == 10**18
    event_times = [m.log_time for m in log.messages[EVENTS_TOPIC]]
    assert event_times == [10**18, 10**18 + 250_000_000]


def test_event_levels():
    assert event_level("tripped", "speed_limit") == event_level("estop", "estop") == 4
    assert event_level("starting", "stale_feedback") == 3 and event_level("armed", "armed") == 2


def test_strict_json_refuses_nan():
    with pytest.raises(ValueError):
        strict_json(b'{"x": NaN}')


def test_the_time_check_follows_the_measured_cost(tmp_path):
    """Items that take 1 ms each (a loaded machine) raise the estimate: a drain with 1.5 ms left
    then writes none, instead of running into the deadline."""
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS)
    for i in range(40):
        csv.append(record(i))
    ticks = [0]

    def clock() -> int:  # each look at the clock: 1 ms later
        ticks[0] += 1_000_000
        return ticks[0]
    assert csv.drain(ticks[0] + 1_500_000, now=clock) == 1  # the first estimate (20 us) lets one in
    for _ in range(5):
        csv.drain(ticks[0] + 3_000_000, now=clock)
    assert csv.cost_estimate_ns > 1.5e6
    left = csv.backlog
    assert csv.drain(ticks[0] + 1_500_000, now=lambda: ticks[0]) == 0 and csv.backlog == left
    assert csv.drain(10**12, now=clock) == left  # time enough: all of it
    csv.close()


def test_a_run_without_a_trajectory_has_no_path_and_says_so_in_its_metadata(tmp_path):
    from types import SimpleNamespace

    from jetson.runtime.configuration.robot_config import load_robot_config
    from jetson.runtime.logs.mcap_log import run_log
    from jetson.runtime.mcu_link.link import LinkStats
    from protocol.codec import DecoderStats

    cfg = load_robot_config(overrides={"reference": {"source": "udp"}, "loop": {"rate_hz": 200.0}})
    link = SimpleNamespace(stats=LinkStats(bytes_in=7), decoder=SimpleNamespace(stats=DecoderStats(frames=3)))
    runtime = SimpleNamespace(cfg=cfg, port="/dev/null", trajectory=None, link=link,
                              supervisor=SimpleNamespace(events=[]))
    log_obj = run_log(tmp_path / "run.mcap", runtime, 0.0)
    for i in range(45):
        log_obj.append(record(i), 10**9 + i * 5_000_000)
    assert log_obj.close() == ""
    log = read_mcap(tmp_path / "run.mcap")
    assert PATH_TOPIC not in log.counts and log.counts[EVENTS_TOPIC] == 0
    assert log.counts[LINK_COUNTERS_TOPIC] == 3  # 200 Hz: every 20th cycle
    first = log.values(LINK_COUNTERS_TOPIC)[0]
    assert first["bytes_in"] == 7 and first["frames"] == 3
    meta = log.metadata["clmr.run"]
    assert meta["reference"] == "udp" and meta["trajectory"] == "" and meta["rate_hz"] == "200"


def test_a_record_that_cannot_be_encoded_is_dropped_and_reported_never_raised(tmp_path):
    class Weird(float):
        def __float__(self):
            raise RuntimeError("no value")

        def __sub__(self, other):
            raise RuntimeError("no value")

    log_obj = McapLog(tmp_path / "run.mcap")
    for i in range(3):
        log_obj.append(record(i, theta=Weird(1.0)) if i == 1 else record(i), 10**9 + i)
        log_obj.drain(2**62)
    problem = log_obj.close()
    assert problem.startswith("run.mcap: 1 records dropped; a record could not be encoded")
    assert read_mcap(tmp_path / "run.mcap").counts["/pose"] == 2


HELD_SCRIPT = """
import os, signal, sys, threading, time
from jetson.runtime.logs.mcap_log import signals_held

stop = threading.Event()
threading.Thread(target=stop.wait, daemon=True).start()  # another thread (rospy's, the publisher's)
try:
    with signals_held():
        threading.Timer(0.01, os.kill, (os.getpid(), signal.SIG{name})).start()
        for _ in range(40):
            time.sleep(0.005)  # the block's work; the signal arrives meanwhile
        print("block done", flush=True)
    print("after")  # not reached: the signal is delivered as the block ends
except KeyboardInterrupt:
    print("interrupted")
    sys.exit(0)
time.sleep(1)  # the time a held signal would have to arrive
print("not delivered")
"""


@pytest.mark.parametrize("name, code, out", [("INT", 0, "block done\ninterrupted"),
                                             ("TERM", -15, "block done")])
def test_a_signal_during_a_drain_is_held_to_its_end_then_delivered_with_others_threads(name, code, out):
    """Ctrl-C (SIGINT: KeyboardInterrupt) and SIGTERM (default: the process ends) both wait for the
    block, in a process with other threads (where a signal mask does not hold them)."""
    import subprocess
    import sys

    from tests.support.repo_paths import repo_env

    r = subprocess.run([sys.executable, "-c", HELD_SCRIPT.replace("{name}", name)], env=repo_env(),
                       capture_output=True, text=True, timeout=20)
    assert (r.returncode, r.stdout.strip()) == (code, out), r.stderr


def test_the_counters_are_the_int_fields_whether_annotations_are_strings_or_types():
    import dataclasses

    typed = dataclasses.make_dataclass("Typed", [("a", int), ("b", float), ("c", str), ("d", int)])
    assert int_fields(typed) == ("a", "d")

    @dataclasses.dataclass
    class Postponed:  # this module's annotations are strings (from __future__ import annotations)
        a: int = 0
        b: str = ""

    assert int_fields(Postponed) == ("a",)
