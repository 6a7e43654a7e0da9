"""Done-when: ``clmr run`` killed with SIGKILL at random moments, then ``clmr log repair``.

20 runs of the circle at 50 Hz against the SIL device (each its own), five at a time, each killed
at a moment drawn by a seeded RNG while it drives (a run that ended by itself first, e.g. a trip
on the loaded machine, is not counted: a further batch makes up the 20). After the repair, the
indexed reader reads at least as many cycles from ``run.mcap`` as ``cycles.csv`` kept, the CSV
and the MCAP's own records (before the repair added the CSV's last rows) reach to at most 1 s
before the kill, and summary.json is a recovered one with the CSV's cycle count.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from jetson import cli
from jetson.runtime.configuration.robot_config import load_robot_config
from jetson.runtime.logs.mcap_log import rebuild
from jetson.runtime.logs.run_summary import load_log
from sim.sil import launch
from tests.support.repo_paths import repo_env

pytestmark = [pytest.mark.sil, pytest.mark.timeout(240)]
RUNS, AT_ONCE, MAX_BATCHES = 20, 5, 8  # five at a time: ten starved one run's logs for 2.8 s
KILL_AFTER_S = (0.05, 3.0)  # after the first row reached cycles.csv (the runs last 4 s)
BOUND_S = 1.0
SEED = 20261224


def _first_row(csv_path) -> bool:
    try:
        with csv_path.open("rb") as fh:
            return fh.read().count(b"\n") >= 2
    except OSError:
        return False


def _finished(folder) -> bool:
    """The run reached its own end (a trip, its duration) before the kill: its final summary is there."""
    try:
        return bool(json.loads((folder / "summary.json").read_text()).get("finished"))
    except (OSError, ValueError):
        return False


def _batch(parent, first: int, delays: list[float]) -> list[tuple]:
    """Start len(delays) runs at once, kill each ``delay`` after its first row: (folder, kill Unix
    ns, whether its run was still going then)."""
    cfg = load_robot_config()
    devices = [launch(cfg, realtime_priority=0) for _ in delays]  # no SCHED_FIFO: several share the cores
    procs, out = [], []
    try:
        for k, dev in enumerate(devices):
            folder = parent / f"{first + k:02d}" / "run"  # a parent each: no start-up repair of the others
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--trajectory", "circle",
                 "--arm", "--duration", "4", "--rate", "50", "--quiet", "--no-plots", "--out", str(folder)],
                env=repo_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            out.append([folder, None, None, False])
        deadline = time.monotonic() + 60
        while any(o[2] is None for o in out) and time.monotonic() < deadline:
            for k, o in enumerate(out):
                if o[2] is not None:
                    continue
                if o[1] is None and _first_row(o[0] / "cycles.csv"):
                    o[1] = time.monotonic() + delays[k]
                if o[1] is not None and time.monotonic() >= o[1]:
                    o[3] = procs[k].poll() is None
                    o[2] = time.time_ns()
                    procs[k].send_signal(signal.SIGKILL)
            time.sleep(0.002)  # the watch's poll period
        assert all(o[2] is not None for o in out), "a run logged no row within 60 s"
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
        for dev in devices:
            dev.stop()
    return [(o[0], o[2], o[3] and not _finished(o[0])) for o in out]


def test_twenty_runs_killed_at_random_moments_are_repaired(tmp_path, capsys):
    rng = random.Random(SEED)
    killed: list[tuple] = []
    for batch in range(MAX_BATCHES):
        if sum(alive for _, _, alive in killed) >= RUNS:
            break
        killed += _batch(tmp_path, batch * AT_ONCE, [rng.uniform(*KILL_AFTER_S) for _ in range(AT_ONCE)])
    killed = [k for k in killed if k[2]]
    assert len(killed) >= RUNS, f"only {len(killed)} runs were alive when killed"
    report = []
    for folder, kill_ns, _ in killed[:RUNS]:
        assert cli.main(["log", "check", str(folder)]) == 1  # unfinished: something to repair
        assert cli.main(["log", "repair", str(folder)]) == 0, capsys.readouterr().out
        assert cli.main(["log", "check", str(folder)]) == 0, capsys.readouterr().out
        rows = load_log(folder / "cycles.csv")
        with (folder / "run.mcap").open("rb") as fh:
            states = [(m.log_time, json.loads(m.data)["t"])
                      for _, _, m in make_reader(fh).iter_messages(topics=["/state"])]
        assert len(states) >= rows.size > 0
        unix_t0 = states[0][0] - states[0][1] * 1e9  # Unix ns of the run's t = 0
        kill_t = (kill_ns - unix_t0) * 1e-9
        own = rebuild(folder / "run.mcap.torn", None)["last_t"] if (folder / "run.mcap.torn").exists() \
            else states[-1][1]
        csv_t = float(rows["t"][-1])
        report.append((round(kill_t, 2), round(kill_t - csv_t, 3), round(kill_t - (own or 0.0), 3)))
        assert csv_t >= kill_t - BOUND_S, (folder, kill_t, csv_t)
        assert own is not None and own >= kill_t - BOUND_S, (folder, kill_t, own)
        s = json.loads((folder / "summary.json").read_text())
        if not s.get("finished"):
            assert s["recovered"] and s["cycles"] == rows.size
    lag_csv = sorted(r[1] for r in report)
    lag_mcap = sorted(r[2] for r in report)
    print(f"\n{RUNS} kills at t = {min(r[0] for r in report):.2f}..{max(r[0] for r in report):.2f} s: "
          f"kill - last CSV row median {lag_csv[RUNS // 2]:.3f} s, max {lag_csv[-1]:.3f} s; kill - last MCAP "
          f"cycle of the file itself median {lag_mcap[RUNS // 2]:.3f} s, max {lag_mcap[-1]:.3f} s")
