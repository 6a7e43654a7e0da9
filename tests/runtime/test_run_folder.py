"""Run folders that did not end, without a run (no sim/): flushes, a failed write, torn tails,
the MCAP rebuild, the recovered summary, the checkpoint's statistics, ``clmr log`` and its codes."""

from __future__ import annotations

import errno
import json
import math
import os

import numpy as np
import pytest
from mcap.reader import make_reader
from test_mcap_log import record

from jetson import cli
from jetson.runtime.control_loop.cycle import COLUMNS
from jetson.runtime.logs import cyclelog
from jetson.runtime.logs.cyclelog import CycleLog, SpoolFile
from jetson.runtime.logs.mcap_log import McapLog, indexed_problem, rebuild
from jetson.runtime.logs.run_folder import (
    CHECK_IN_USE,
    CHECK_NOT_A_RUN,
    CHECK_OK,
    CHECK_PROBLEMS,
    FolderLock,
    RunFolder,
    check,
    csv_tail,
    repair,
    repair_unfinished,
    write_summary,
)
from jetson.runtime.logs.run_summary import (
    SERIES,
    RunStats,
    StatsDigest,
    load_log,
    stat_fields,
    stats_from_log,
    summarise,
)
from tests.support.waiting import wait_for

PERIOD_NS = 10_000_000


def state_count(path) -> int:
    with open(path, "rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages(topics=["/state"]))


def killed_folder(folder, cycles: int = 120, flush_every: int = 25, csv_extra: int = 7):
    """A run folder as SIGKILL leaves it: logs flushed every ``flush_every`` cycles, the CSV
    ``csv_extra`` rows ahead of the MCAP and ending in half a row, summary.json a checkpoint."""
    folder.mkdir(parents=True, exist_ok=True)
    summarise_args = dict(rate_hz=100.0, duration_s=0.0, link={"reconnects": 2}, decoder={"frames": 9},
                          supervisor_trips={"stale_feedback": 1}, watchdog_trips=0,
                          extra={"controller": "adaptive-nftsmc", "final_mode": "armed"})
    doc = summarise(RunStats(), **summarise_args)
    doc.update(finished=False, checkpoint_t_s=0.0, started_unix_ns=10**18, pid=1)
    (folder / "summary.json").write_text(json.dumps(doc))
    csv, log = CycleLog(folder / "cycles.csv", COLUMNS), McapLog(folder / "run.mcap")
    for i in range(cycles + csv_extra):
        rec = record(i)._replace(t=i * 0.01, fb_seq=i, armed=1, mode=2)
        csv.append(rec)
        csv.drain(2**62)
        if i < cycles:
            log.append(rec, 10**18 + i * PERIOD_NS)
            log.drain(2**62)
        if i % flush_every == 0 and i < cycles:
            log.flush()
        csv.flush()
    with open(folder / "cycles.csv", "a") as fh:
        fh.write("1.25,0.5,2")  # torn: no newline, 3 fields
    return cycles + csv_extra


def test_a_sink_flushes_to_its_file_every_quarter_second_in_the_idle_time(tmp_path):
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS)
    clock = [0]
    sizes = []
    for i in range(100):  # 1 s at 100 Hz
        clock[0] = i * PERIOD_NS
        csv.append(record(i))
        csv.drain(clock[0] + PERIOD_NS // 2, now=lambda: clock[0])
        sizes.append((tmp_path / "cycles.csv").stat().st_size)
    grew = [i for i in range(1, 100) if sizes[i] > sizes[i - 1]]
    assert grew == [25, 50, 75]  # every 25 cycles: 0.25 s (the rows formatted before)
    assert csv.logged == 75 and csv.not_logged == 25
    assert csv.close() == "" and len((tmp_path / "cycles.csv").read_text().splitlines()) == 101


def test_a_flush_that_no_longer_fits_waits_for_a_drain_with_time(tmp_path):
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS)
    csv.append(record(0))
    csv.drain(10**9, now=lambda: 0)
    due = int(cyclelog.FLUSH_EVERY_S * 1e9)
    csv.drain(due + 10, now=lambda: due)  # due, no time for it
    assert csv.logged == 0
    csv.drain(10**10, now=lambda: due)
    assert csv.logged == 1
    csv.close()


def test_a_failed_write_truncates_to_the_last_flush_stops_the_log_and_counts(tmp_path, monkeypatch):
    """A full disk: the write lands half a batch, then ENOSPC. The file ends at the last complete
    flush (no torn row), one line names the file, the end counts the cycles not logged."""
    lines = []
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS, report=lines.append)
    for i in range(10):
        csv.append(record(i))
    csv.drain(2**62)
    csv.flush()
    good = (tmp_path / "cycles.csv").stat().st_size
    real_write = os.write
    calls = []

    def full(fd, data):
        calls.append(len(data))
        if len(calls) == 1:
            return real_write(fd, bytes(data[: len(data) // 2]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(cyclelog.os, "write", full)
    for i in range(10, 30):
        csv.append(record(i))
    csv.drain(2**62)
    csv.flush()
    monkeypatch.undo()
    for i in range(30, 40):
        csv.append(record(i))
        csv.drain(2**62)
    assert (tmp_path / "cycles.csv").stat().st_size == good and csv.broken
    assert lines == ["runtime: cycles.csv: No space left on device: this log stops here after 10 cycles "
                     "(control goes on)"]
    assert csv.close() == "cycles.csv: No space left on device: 30 cycles not logged"
    assert csv_tail(tmp_path / "cycles.csv") == (10, 0, "")
    with pytest.raises(OSError):
        SpoolFile(tmp_path / "nowhere" / "x")


def test_the_mcap_log_after_a_failed_write_is_a_valid_prefix(tmp_path, monkeypatch):
    log = McapLog(tmp_path / "run.mcap")
    for i in range(30):
        log.append(record(i), 10**18 + i * PERIOD_NS)
        log.drain(2**62)
    log.flush()
    def broken(fd, data):
        raise OSError(errno.EIO, "EIO")
    monkeypatch.setattr(cyclelog.os, "write", broken)
    for i in range(30, 60):
        log.append(record(i), 10**18 + i * PERIOD_NS)
        log.drain(2**62)
    assert log.close() == "run.mcap: EIO: 30 cycles not logged"
    monkeypatch.undo()
    assert indexed_problem(tmp_path / "run.mcap").startswith("not closed")
    assert rebuild(tmp_path / "run.mcap", tmp_path / "r.mcap")["cycles_mcap"] == 30
    assert indexed_problem(tmp_path / "r.mcap") == "" and state_count(tmp_path / "r.mcap") == 30


@pytest.mark.parametrize("tail, rows, why", [
    (b"", 3, ""), (b"1,2,3", 3, "a last line without its newline"), (b"1,2\n", 3, "a last line of 2 fields")])
def test_a_torn_csv_tail_is_found(tmp_path, tail, rows, why):
    path = tmp_path / "cycles.csv"
    path.write_bytes(b"a,b,c\n1,2,3\n4,5,6\n7,8,9\n" + tail)
    got = csv_tail(path)
    assert got[0] == rows and got[1] == len(tail) and got[2].startswith(why)


def test_repair_rebuilds_the_mcap_drops_the_torn_row_and_recovers_the_summary(tmp_path):
    folder = tmp_path / "run"
    total = killed_folder(folder)
    code, lines = check(folder)
    assert code == CHECK_PROBLEMS and [ln.split(":")[0] for ln in lines] == ["cycles.csv", "run.mcap",
                                                                             "summary.json"]
    assert "a last line without its newline" in lines[0] and "not closed" in lines[1]
    code, lines = repair(folder)
    assert code == CHECK_OK, lines
    assert lines[1].startswith("run.mcap: rebuilt with its index: 101 cycles from the file, 26 from "
                               "cycles.csv")
    d = load_log(folder / "cycles.csv")
    assert d.size == total and state_count(folder / "run.mcap") == total  # the MCAP >= the CSV
    assert (folder / "run.mcap.torn").exists()
    s = json.loads((folder / "summary.json").read_text())
    assert s["recovered"] and not s["finished"] and "did not end" in s["recovery_reason"]
    assert s["cycles"] == total and s["armed_cycles"] == total and s["reconnects"] == 2
    assert s["supervisor_trips"] == {"stale_feedback": 1} and s["controller"] == "adaptive-nftsmc"
    assert s["rmse_x"] == pytest.approx(math.sqrt(np.mean((d["x"] - d["x_r"]) ** 2)))
    assert (folder / "summary.txt").exists()
    assert check(folder)[0] == CHECK_OK and repair(folder) == (CHECK_OK, ["cycles.csv: ok, 127 rows",
                                                                         "run.mcap: ok", "summary.json: ok"])
    with open(folder / "run.mcap", "rb") as fh:  # times: the CSV's rows continue the file's grid
        times = [m.log_time for _, _, m in make_reader(fh).iter_messages(topics=["/state"])]
    assert np.all(np.diff(times) == PERIOD_NS)


def test_an_mcap_cut_anywhere_gives_every_complete_chunk(tmp_path):
    log = McapLog(tmp_path / "run.mcap", metadata={"controller": "x"})
    for i in range(200):
        log.append(record(i), 10**18 + i * PERIOD_NS)
        log.drain(2**62)
        if i % 20 == 19:
            log.flush()
    data = (tmp_path / "run.mcap").read_bytes()
    kept = []
    for cut in range(0, len(data) + 1, len(data) // 37):
        (tmp_path / "t.mcap").write_bytes(data[:cut])
        r = rebuild(tmp_path / "t.mcap", tmp_path / "r.mcap")
        assert indexed_problem(tmp_path / "r.mcap") == ""
        assert state_count(tmp_path / "r.mcap") == r["cycles_mcap"]
        kept.append(r["cycles_mcap"])
    assert kept == sorted(kept) and kept[-1] >= 180 and 0 in kept


def test_check_and_the_cli_codes(tmp_path, capsys):
    assert check(tmp_path)[0] == CHECK_NOT_A_RUN
    folder = tmp_path / "run"
    killed_folder(folder)
    lock = FolderLock.take(folder)
    try:
        assert check(folder)[0] == CHECK_IN_USE and repair(folder)[0] == CHECK_IN_USE
        assert repair_unfinished(tmp_path) == ""  # a live run's folder is never touched
    finally:
        lock.release()
    assert cli.main(["log", "check", str(folder)]) == CHECK_PROBLEMS
    assert cli.main(["log", "repair", str(folder)]) == CHECK_OK
    assert cli.main(["log", "check", str(folder), str(tmp_path / "none")]) == CHECK_NOT_A_RUN
    out = capsys.readouterr().out
    assert "run.mcap: rebuilt with its index" in out and f"{folder}: summary.json: ok, recovered" in out


def test_a_later_run_repairs_the_unfinished_folders_beside_its_own_in_one_line(tmp_path, capsys):
    killed_folder(tmp_path / "a")
    killed_folder(tmp_path / "b")
    (tmp_path / "c").mkdir()  # killed before its first row: the header and the mark at start
    (tmp_path / "c" / "cycles.csv").write_text(",".join(COLUMNS) + "\n")
    (tmp_path / "c" / "summary.json").write_text('{"finished": false}')
    write_summary(tmp_path / "d", {"cycles": 0}) if (tmp_path / "d").mkdir() is None else None  # finished
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[loop]\nmin_free_mb = 1e6\n")  # refused after the repair: no device needed
    code = cli.main(["run", "--port", "/dev/null", "--config", str(cfg), "--out", str(tmp_path / "new")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "MB free on the file system" in err[0] and "min_free_mb" in err[0]
    cfg.write_text("[loop]\nmin_free_mb = 0\nduration_s = 0.05\n")
    master, slave = os.openpty()  # a port that opens, with no Mega behind it
    try:
        cli.main(["run", "--port", os.ttyname(slave), "--config", str(cfg), "--out",
                  str(tmp_path / "new"), "--quiet", "--no-plots"])
    finally:
        os.close(master)
        os.close(slave)
    line = [ln for ln in capsys.readouterr().err.splitlines() if "unfinished" in ln]
    assert len(line) == 1
    assert line[0].startswith(f"run: repaired 3 unfinished run folders under {tmp_path}: a (")
    assert check(tmp_path / "a")[0] == check(tmp_path / "b")[0] == check(tmp_path / "c")[0] == CHECK_OK
    assert json.loads((tmp_path / "new" / "summary.json").read_text())["finished"] is True


def test_the_checkpoint_is_written_at_start_and_every_5_s_and_its_statistics_are_within_1_percent(tmp_path):
    st = RunStats()
    rng = np.random.default_rng(7)
    folder = RunFolder(tmp_path, st, lambda t, stats: summarise(
        st, rate_hz=100.0, duration_s=t, link={}, decoder={}, supervisor_trips={}, watchdog_trips=0,
        stats=stats), log=print, checkpoint_every_s=5.0)
    assert json.loads((tmp_path / "summary.json").read_text())["finished"] is False
    assert FolderLock.take(tmp_path) is None  # locked while the run lasts
    for name in SERIES:
        getattr(st, name).frombytes(rng.lognormal(3, 1, 20_000).tobytes())
    st.cycles = st.deadlines = 20_000
    for t in (0.01, 0.02, 5.0, 5.01):
        for _ in range(30):
            folder.drain(2**62, t)
    assert folder.checkpoints == 2
    wait_for(lambda: json.loads((tmp_path / "summary.json").read_text())["checkpoint_t_s"] == 5.0, 5.0,
             "the thread to write the checkpoint")
    folder.stop()
    doc = json.loads((tmp_path / "summary.json").read_text())
    exact = stat_fields(st)
    assert doc["checkpoint_t_s"] == 5.0 and doc["cycles"] == 20_000
    for key, value in exact.items():
        assert doc[key] == pytest.approx(value, rel=0.01), key
    folder.release()
    assert FolderLock.take(tmp_path) is not None


def test_stats_from_the_log_are_the_summary_s(tmp_path):
    """Rows held (the same feedback sample) count once in the tracking errors, as in the loop."""
    csv = CycleLog(tmp_path / "cycles.csv", COLUMNS)
    st = RunStats()
    for i in range(50):
        rec = record(i)._replace(fb_seq=i // 2, cmd_latency_us=float(i // 5), t=i * 0.01, missed=1)
        csv.append(rec)
        st.add(rec, tracked=i % 2 == 0)
        st.cmd_latency_us.append(float(i // 5)) if i % 5 == 0 else None
    csv.close()
    st.cycles, st.deadlines, st.missed = 50, 50, 1
    st.armed_cycles = int(sum(record(i).armed for i in range(50)))
    got = stats_from_log(load_log(tmp_path / "cycles.csv"), 100.0)
    for key, value in stat_fields(st).items():
        assert stat_fields(got)[key] == pytest.approx(value, rel=1e-6), key
    assert (got.cycles, got.deadlines, got.missed, got.armed_cycles) == (50, 50, 1, st.armed_cycles)
    digest = StatsDigest(got)
    while not digest.step():
        pass
    assert digest.fields()["rmse_x"] == pytest.approx(stat_fields(got)["rmse_x"])
