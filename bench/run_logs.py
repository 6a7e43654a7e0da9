"""Benchmark of the run logs: what the MCAP sink costs per cycle beside the CSV sink, in the same run.

    python bench/run_logs.py                   # 100 and 1000 Hz, 5 s each
    python bench/run_logs.py --rates 500 --duration 10 --json

For each rate it runs the whole runtime against a SIL device (as bench/loop.py does) with both
run logs, and times every drain of each sink inside the loop: median and p99 microseconds per
record, the largest backlog, and the file bytes per cycle. Each such run is followed, in the same
process, by one at the same rate with the MCAP sink left out (the CSV alone: the baseline), the
pairs repeated (``--repeats``): the loop's period error p99 and missed deadlines with and without
it, medians over the runs and each run's p99. Last, the run's records replayed through fresh
sinks outside the loop (no sleeps between them, warm caches): median microseconds per record.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from loop import machine_conditions, percentile, print_machine_or_json  # noqa: E402  (the loop bench's helpers)

from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables  # noqa: E402
from jetson.runtime.control_loop import runner  # noqa: E402
from jetson.runtime.control_loop.cycle import COLUMNS  # noqa: E402
from jetson.runtime.logs.cyclelog import CycleLog  # noqa: E402
from jetson.runtime.logs.mcap_log import McapLog  # noqa: E402
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides  # noqa: E402


class Timed:
    """Per-record costs of each sink's drains (ns per record, one value per drain that wrote)."""

    def __init__(self) -> None:
        self.costs: dict[str, list[float]] = {"csv": [], "mcap": []}
        self.backlog: dict[str, int] = {"csv": 0, "mcap": 0}
        self.records: list = []
        self._saved: list = []

    def install(self) -> None:
        for cls, name in ((CycleLog, "csv"), (McapLog, "mcap")):
            drain = cls.drain
            self._saved.append((cls, drain))

            def timed(sink, until_ns, now=time.monotonic_ns, _drain=drain, _name=name):
                self.backlog[_name] = max(self.backlog[_name], sink.backlog)
                t0 = time.perf_counter_ns()
                n = _drain(sink, until_ns, now)
                if n:
                    self.costs[_name].append((time.perf_counter_ns() - t0) / n)
                return n
            cls.drain = timed
        append = McapLog.append
        self._saved.append((McapLog, append))

        def keep(sink, rec, ns, _append=append):
            self.records.append((rec, ns))
            _append(sink, rec, ns)
        McapLog.append = keep

    def remove(self) -> None:
        for cls, fn in reversed(self._saved):
            setattr(cls, fn.__name__, fn)


def run_once(rate_hz: float, seconds: float, priority: int, with_mcap: bool) -> tuple[dict, Timed, dict]:
    """One run at ``rate_hz``: (summary, sink timings, file sizes)."""
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(priority), {"loop": {"rate_hz": rate_hz}}))
    timed = Timed()
    run_log = runner.run_log
    if not with_mcap:
        runner.run_log = lambda *args, **kwargs: None
    dev = launch(cfg, realtime_priority=priority)
    timed.install()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rt = runner.Runtime(cfg, dev.port, Path(tmp), log=lambda m: print(m, file=sys.stderr), arm=True)
            s = rt.run(seconds)
            sizes = {name: (Path(tmp) / name).stat().st_size for name in ("cycles.csv", "run.mcap")
                     if (Path(tmp) / name).exists()}
    finally:
        timed.remove()
        runner.run_log = run_log
        dev.stop()
    return s, timed, sizes


def replay(records: list) -> dict[str, float]:
    """The run's records through fresh sinks, one drain per record: median us per record."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        sinks = (("csv", CycleLog(Path(tmp) / "c.csv", COLUMNS)), ("mcap", McapLog(Path(tmp) / "r.mcap")))
        for name, sink in sinks:
            costs = []
            for rec, ns in records:
                if name == "csv":
                    sink.append(rec)
                else:
                    sink.append(rec, ns)
                t0 = time.perf_counter_ns()
                sink.drain(2**62)
                costs.append(time.perf_counter_ns() - t0)
            sink.close()
            out[name] = statistics.median(costs) * 1e-3
    return out


def bench_rate(rate_hz: float, seconds: float, priority: int, repeats: int) -> dict:
    """``repeats`` pairs of runs, with the MCAP log and with the CSV alone, interleaved (the load of
    a shared machine drifts): the sinks' costs pooled, the loop's figures as medians of the runs."""
    costs: dict[str, list[float]] = {"csv": [], "mcap": []}
    backlog = {"csv": 0, "mcap": 0}
    with_p99, base_p99, with_miss, base_miss, sizes, cycles, records = [], [], [], [], {}, 0, []
    for _ in range(repeats):
        s, timed, sizes = run_once(rate_hz, seconds, priority, with_mcap=True)
        base, _, _ = run_once(rate_hz, seconds, priority, with_mcap=False)
        for k in costs:
            costs[k] += timed.costs[k]
            backlog[k] = max(backlog[k], timed.backlog[k])
        with_p99.append(s["period_error_p99_us"])
        base_p99.append(base["period_error_p99_us"])
        with_miss.append(s["deadline_miss_ratio"])
        base_miss.append(base["deadline_miss_ratio"])
        cycles, records = max(1, s["cycles"]), timed.records
    off = replay(records)
    us = {k: [c * 1e-3 for c in v] for k, v in costs.items()}
    return {
        "rate_hz": rate_hz, "runs": repeats, "cycles": cycles,
        "csv_us_per_record_p50": statistics.median(us["csv"]),
        "csv_us_per_record_p99": percentile(us["csv"], 99),
        "mcap_us_per_record_p50": statistics.median(us["mcap"]),
        "mcap_us_per_record_p99": percentile(us["mcap"], 99),
        "mcap_to_csv_ratio": statistics.median(us["mcap"]) / statistics.median(us["csv"]),
        "csv_backlog_max": backlog["csv"], "mcap_backlog_max": backlog["mcap"],
        "csv_bytes_per_cycle": sizes.get("cycles.csv", 0) / cycles,
        "mcap_bytes_per_cycle": sizes.get("run.mcap", 0) / cycles,
        "replay_csv_us_p50": off["csv"], "replay_mcap_us_p50": off["mcap"],
        "period_error_p99_us": statistics.median(with_p99),
        "baseline_period_error_p99_us": statistics.median(base_p99),
        "period_error_p99_us_runs": [round(x, 1) for x in with_p99],
        "baseline_period_error_p99_us_runs": [round(x, 1) for x in base_p99],
        "deadline_miss_ratio": statistics.median(with_miss),
        "baseline_deadline_miss_ratio": statistics.median(base_miss),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", default="100,1000", help="comma-separated loop rates in Hz")
    p.add_argument("--duration", type=float, default=4.0, help="seconds per run")
    p.add_argument("--repeats", type=int, default=3, help="pairs of runs per rate (with MCAP, CSV alone)")
    p.add_argument("--realtime", type=int, default=SIL_RT_PRIORITY, help="SCHED_FIFO priority (0 = none)")
    p.add_argument("--json", action="store_true", help="one JSON object per rate instead of the table")
    args = p.parse_args(argv)
    before = machine_conditions()
    repeats = max(1, args.repeats)
    rows = [bench_rate(float(r), args.duration, args.realtime, repeats) for r in args.rates.split(",")]
    if print_machine_or_json(rows, before, args.json):
        return 0
    head = (f"{'rate':>5} | {'CSV us/rec p50/p99':>18} | {'MCAP us/rec p50/p99':>19} | {'ratio':>5} | "
            f"{'replay CSV/MCAP':>15} | {'backlog CSV/MCAP':>16} | {'B/cycle CSV/MCAP':>16} | "
            f"{'period p99 us (CSV only)':>24} | {'missed % (CSV only)':>19}")
    notes = []
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['rate_hz']:>5.0f} | "
              f"{r['csv_us_per_record_p50']:>8.1f} {r['csv_us_per_record_p99']:>9.1f} | "
              f"{r['mcap_us_per_record_p50']:>9.1f} {r['mcap_us_per_record_p99']:>9.1f} | "
              f"{r['mcap_to_csv_ratio']:>5.1f} | "
              f"{r['replay_csv_us_p50']:>7.1f} {r['replay_mcap_us_p50']:>7.1f} | "
              f"{r['csv_backlog_max']:>7d} {r['mcap_backlog_max']:>8d} | "
              f"{r['csv_bytes_per_cycle']:>7.0f} {r['mcap_bytes_per_cycle']:>8.0f} | "
              f"{r['period_error_p99_us']:>9.1f} ({r['baseline_period_error_p99_us']:>9.1f}) | "
              f"{r['deadline_miss_ratio'] * 100:>6.3f} ({r['baseline_deadline_miss_ratio'] * 100:>6.3f})")
        notes.append(f"{r['rate_hz']:.0f} Hz period p99 per run, with MCAP {r['period_error_p99_us_runs']}, "
                     f"CSV alone {r['baseline_period_error_p99_us_runs']}")
    print("\n".join(notes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
