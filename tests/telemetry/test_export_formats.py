"""``clmr telemetry export --format csv|jsonl|mcap`` against the local database filled by the real
forwarder: the MCAP file on the run log's channels, read back with the ``mcap`` reader."""

from __future__ import annotations

import csv
import math

import pytest
from firebase_admin import db as fdb
from telemetry_frames import close, expected, mode_reason
from test_tools import ROBOT, filled  # noqa: F401  (the fixture: 1234 samples sent by the forwarder)

from jetson.cli import main as clmr
from jetson.runtime.logs.log_schemas import CYCLE_CHANNELS, EVENTS_TOPIC, PATH_TOPIC
from tests.runtime.foxglove_check import invalid
from tests.runtime.mcap_reading import conforms, read_mcap
from web.telemetry import reader
from web.telemetry.records import columns

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(60)]
SAMPLES = 1234
MCAP_MAGIC = b"\x89MCAP0\r\n"


def export(url: str, out, *extra: str) -> int:
    return clmr(["telemetry", "export", "--database-url", url, "--out", str(out), *extra])


@pytest.mark.usefixtures("filled")
def test_mcap_export_has_the_run_logs_channels_and_the_samples_values(rtdb, admin_app, tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert export(rtdb.url, out, "--format", "mcap", "--page", "500") == 0
    assert f"{SAMPLES} samples" in capsys.readouterr().err
    log = read_mcap(out)
    # no theta_r in the telemetry: no /pose/reference (foxglove.PoseInFrame wants numbers), the path
    # instead; no pose variances either (a channel none of whose columns a sample has is not written)
    per_sample = {ch.topic for ch in CYCLE_CHANNELS} - {"/pose/reference", "/pose/covariance"}
    assert set(log.counts) == per_sample | {EVENTS_TOPIC, PATH_TOPIC}
    assert all(log.counts[topic] == SAMPLES for topic in per_sample) and log.counts[PATH_TOPIC] == 1
    assert invalid(log) == {}  # Foxglove's schemas (pinned) for the foxglove.* channels
    for topic, messages in log.messages.items():
        times = [m.log_time for m in messages]
        assert all(b > a for a, b in zip(times, times[1:], strict=False)), topic
        assert all(conforms(m.value, log.schemas[topic][2]) == [] for m in messages), topic
    run = reader.runs(admin_app, ROBOT)[-1]
    start_ns = reader.run_started_ms(admin_app, ROBOT, run) * 1_000_000
    assert log.metadata["clmr.run"] == {"robot": ROBOT, "run": run, "source": "telemetry"}
    state, control, loop = log.values("/state"), log.values("/control"), log.values("/loop")
    for i in (0, 499, 500, 1233):
        want = expected(i)
        assert log.messages["/pose"][i].log_time == start_ns + round(want["t"] * 1e9)
        got = {k: state[i][k] for k in ("t", "x", "y", "theta", "v", "omega", "delta", "mode")}
        got.update({k: control[i][k] for k in ("torque_drive", "torque_steer", "duty_drive", "duty_steer",
                                               "k1_v", "k2_v", "eps_hat")})
        got["deadline_misses"] = loop[i]["missed"]
        assert close(got, {k: want[k] for k in got}), i
        assert state[i]["armed"] == int(want["armed"]) and state[i]["t_ref"] is None  # not in telemetry
        err = log.values("/tracking")[i]
        assert math.isclose(err["e_x"], state[i]["x"] - log.values("/reference")[i]["x_r"], rel_tol=1e-12)
    events = log.values(EVENTS_TOPIC)  # the samples' mode changes every sample
    assert len(events) == SAMPLES
    mode, reason = mode_reason(7)
    assert events[7]["message"] == f"mode={mode.name.lower()} reason={reason.name.lower()}"


@pytest.mark.usefixtures("filled")
def test_the_format_defaults_from_the_extension(rtdb, tmp_path):
    assert export(rtdb.url, tmp_path / "a.mcap") == 0
    assert (tmp_path / "a.mcap").read_bytes().startswith(MCAP_MAGIC)
    assert export(rtdb.url, tmp_path / "a.csv", "--format", "csv") == 0
    with (tmp_path / "a.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == SAMPLES and list(rows[0]) == columns()


@pytest.mark.parametrize("args, message", [
    (["--out", "x.mcap", "--format", "csv"], "--out x.mcap does not match --format csv"),
    (["--out", "x.csv", "--format", "mcap"], "--out x.csv does not match --format mcap"),
    (["--out", "x.jsonl", "--format", "mcap"], "does not match --format mcap"),
    (["--out", "x.txt"], "--out x.txt: the extension names no format"),
])
def test_an_extension_that_does_not_match_the_format_is_a_one_line_error(args, message, tmp_path, capsys,
                                                                          monkeypatch):
    """Checked before the database is asked (here one that would refuse for want of credentials)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("GOOGLE_APPLICATION_CREDENTIALS", raising=False)
    monkeypatch.delenv("FIREBASE_DATABASE_EMULATOR_HOST", raising=False)
    code = clmr(["telemetry", "export", "--database-url", "https://example-project.firebaseio.com", *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []


def test_bad_samples_never_break_the_mcap_file(rtdb, admin_app, tmp_path, capsys):
    """Values the database may hold that are not numbers: null in the message; a sample without a
    usable time is left out and counted."""
    run = "20261217T120000Z"
    good = {k: v for k, v in expected(1).items()}
    samples = {"0000000000": dict(expected(0)), "0000000001": dict(good, i=1, x="oops", theta=[1, 2]),
               "0000000002": dict(expected(2), t="later"), "0000000003": dict(expected(3), mode=99)}
    fdb.reference(f"/robots/{ROBOT}/runs/{run}/samples", app=admin_app).set(samples)
    out = tmp_path / "bad.mcap"
    assert export(rtdb.url, out, "--run", run) == 0
    assert "1 without a usable time left out" in capsys.readouterr().err
    log = read_mcap(out)
    assert log.counts["/state"] == 3 and log.counts["/pose"] == 2  # no pose of the bad one (foxglove.*)
    state = log.values("/state")[1]
    assert state["x"] is None and state["theta"] is None and state["y"] == pytest.approx(good["y"])
    assert invalid(log) == {}
    assert log.values(EVENTS_TOPIC)[-1]["message"].startswith("mode=99 ")  # an unknown code, as its number


def test_samples_out_of_the_wires_time_range_are_left_out():
    from web.telemetry.formats import cycle_rows

    samples = [{"t": 0.0}, {"t": -1.0}, {"t": 1e300}, {"t": float("nan")}, {"t": True}, {"t": 0.02},
               {"t": 0.01}, {"t": 4294967.295}]
    rows, skipped = cycle_rows(samples)
    assert [r["t"] for r in rows] == [0.0, 0.02, 4294967.295] and skipped == 5


def test_a_run_start_that_cannot_be_believed_counts_the_times_from_zero(tmp_path):
    from web.telemetry.formats import write_mcap

    for started in (None, -5, 10**20):
        out = tmp_path / "x.mcap"
        counts, skipped = write_mcap(out, [{"t": 0.5, "x": 1.0}], started, {})
        assert counts["/state"] == 1 and "/pose" not in counts and skipped == 0  # no y, theta: no pose
        assert read_mcap(out).messages["/state"][0].log_time == 500_000_000
