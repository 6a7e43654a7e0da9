"""Done-when: the disk fills during a run. ``clmr run --out`` on a 512 KiB tmpfs (as root; without
the right to mount, a 128 KiB file-size limit, RLIMIT_FSIZE, which gives EFBIG instead): control
goes on to the run's end, the logs stop with one line each naming the file, the end counts the
cycles not logged, ``--json`` still prints the summary (from memory), the exit status is
EXIT_LOG_FAILED, the CSV ends on a whole row and the telemetry to the ESP32 went on."""

from __future__ import annotations

import json
import resource
import subprocess
import sys

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.logs.run_folder import CHECK_PROBLEMS, check, csv_tail
from jetson.runtime.run_command import EXIT_LOG_FAILED
from sim.sil import launch
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.sil, pytest.mark.timeout(90)]
DISK = 512 * 1024
FILE_LIMIT = 128 * 1024  # without a tmpfs: both logs pass it within the run (the CSV: ~380 B per cycle)
RUN_S = 5.0


@pytest.fixture
def small_disk(tmp_path):
    """(a folder on a 512 KiB file system, or None, a preexec_fn limiting file sizes instead)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK // 1024}k", "tmpfs", str(mnt)],
                       capture_output=True)
    if r.returncode == 0:
        yield mnt, None
        subprocess.run(["umount", "-l", str(mnt)], check=False)
        return

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT, FILE_LIMIT))
    yield mnt, limit


def test_a_disk_that_fills_stops_the_logs_never_the_control(small_disk, tmp_path):
    mnt, limit = small_disk
    config = tmp_path / "robot.toml"
    config.write_text("[loop]\nmin_free_mb = 0\n")  # the default 50 would refuse this disk at start
    cfg = load_robot_config()
    dev = launch(cfg, realtime_priority=0)
    out = mnt / "run"
    try:
        cmd = [sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--trajectory", "circle",
               "--arm", "--duration", f"{RUN_S:g}", "--quiet", "--no-plots", "--json", "--out", str(out),
               "--config", str(config)]
        r = subprocess.run(cmd, env=repo_env(), capture_output=True, text=True, timeout=60, preexec_fn=limit)
        relayed = dev.snapshot()["firmware"]["relayed"]
    finally:
        dev.stop()
    err = r.stderr.splitlines()
    assert r.returncode == EXIT_LOG_FAILED, r.stderr[-3000:]
    summary = json.loads(r.stdout)  # --json: the summary from memory
    assert summary["reference_time_s"] >= RUN_S - 1e-6 and not summary["ended_by"]  # control went on
    assert summary["armed_cycles"] >= 0.9 * RUN_S * cfg.runtime.loop.rate_hz
    for name in ("cycles.csv", "run.mcap"):
        stops = [ln for ln in err if ln.startswith(f"runtime: {name}: ") and "this log stops here" in ln]
        lost = [ln for ln in err if ln.startswith(f"runtime: {name}: ") and "cycles not logged" in ln]
        assert len(stops) == 1 and len(lost) == 1, r.stderr[-3000:]
        logged = int(stops[0].split("after ")[1].split()[0])
        not_logged = int(lost[0].split(": ")[-1].split()[0])
        assert logged + not_logged == summary["cycles"] and logged < 0.9 * summary["cycles"]
    assert err[-1].startswith("run: the run's logs failed (") and "control went on" in err[-1]
    said = summary["run_logs"]  # the summary names the failed logs too (none of run.mcap's records dropped)
    assert {p.split(":")[0] for p in said["problems"]} >= {"cycles.csv", "run.mcap"}
    assert said["mcap_dropped"] == 0
    rows, torn, _ = csv_tail(out / "cycles.csv")
    assert torn == 0 and 0 < rows < summary["cycles"]  # ends on a whole row
    every = round(cfg.runtime.loop.rate_hz / cfg.runtime.loop.telemetry_hz)
    assert relayed >= 0.9 * summary["cycles"] / every  # the telemetry went on after the logs stopped
    # the final summary.json fits in what the logs' truncation freed, or it is one more line
    final = json.loads((out / "summary.json").read_text()).get("finished")
    assert final or any(ln.startswith("runtime: summary.json: not written") for ln in err)
    assert check(out)[0] == CHECK_PROBLEMS  # run.mcap could not be closed: clmr log repair, given space
    print(f"\nfull disk ({'tmpfs' if limit is None else 'RLIMIT_FSIZE'}): {rows} rows logged of "
          f"{summary['cycles']} cycles; {relayed} telemetry frames relayed; final summary.json: "
          f"{bool(final)}")
