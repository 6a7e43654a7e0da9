"""Benchmark of the run logs: what the MCAP sink costs per cycle beside the CSV sink, in the same run.

    python bench/run_logs.py                   # 100 and 1000 Hz, 3 pairs of 4 s runs each
    python bench/run_logs.py --rates 500 --duration 10 --json

For each rate it runs the whole runtime against a SIL device (as bench/loop.py does) with both
run logs and times, inside the loop, what each sink costs the loop's thread per record: the CSV's
append and its drain (the row formatted and written), the MCAP log's append and its drain (the
record pickled and put into the pipe of its writer process, which does the encoding and the
writing); median and p99 microseconds per record, their ratio (MCAP / CSV, the same runs). Beside
them: what the writer process spends per record (its own figures, wall time: a CPU it shares
included), the largest MCAP backlog the loop saw (records queued in its process and in the pipe),
the backlog when the run ended and the records dropped (the writer keeps up when none is dropped
and the backlog stays within a flush period, 0.25 s of cycles), and the file bytes per cycle.
Each such run is followed, in the same process, by one at the same rate with the MCAP sink left
out (``[loop] mcap_log = false``: the CSV alone, the baseline), the pairs repeated
(``--repeats``): the loop's period error p99 and missed deadlines with and without it, medians
over the runs and each run's p99. Last, the run's records replayed through fresh sinks outside
the loop, in this process (no sleeps between them, warm caches): median microseconds per record.
"""

from __future__ import annotations

import argparse
import fcntl
import math
import statistics
import struct
import sys
import tempfile
import termios
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from loop import machine_conditions, percentile, print_machine_or_json  # noqa: E402  (the loop bench's helpers)

from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables  # noqa: E402
from jetson.runtime.control_loop import runner  # noqa: E402
from jetson.runtime.control_loop.cycle import COLUMNS  # noqa: E402
from jetson.runtime.logs.cyclelog import FLUSH_EVERY_S, CycleLog  # noqa: E402
from jetson.runtime.logs.log_process import LogProcess  # noqa: E402
from jetson.runtime.logs.mcap_log import McapLog  # noqa: E402
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides  # noqa: E402


def _in_pipe(sink: LogProcess) -> int:
    """Bytes in the MCAP writer's pipe, not yet read by the writer (FIONREAD; 0 where unknown)."""
    try:
        return struct.unpack("i", fcntl.ioctl(sink._fd, termios.FIONREAD, b"\0\0\0\0"))[0]
    except OSError:
        return 0


class Timed:
    """What each sink costs the loop's thread per record (its append, plus its drain: the CSV's rows
    formatted and written, the MCAP log's records put into its writer's pipe), what the MCAP writer
    process spends per record (its own figures), the backlogs the loop saw (the MCAP log's: the
    records queued in the loop's process and those in the pipe)."""

    def __init__(self) -> None:
        self.costs: dict[str, list[float]] = {"csv": [], "mcap": []}
        self.backlog: dict[str, int] = {"csv": 0, "mcap": 0}
        self.at_close = 0  # the MCAP records not yet read by the writer when the run ended
        self.dropped = 0
        self.writer: dict = {}
        self.records: list = []
        self._append_ns = {"csv": 0, "mcap": 0}
        self._bytes = [0, 0]  # pickled bytes and records appended (a record's size in the pipe)
        self._saved: list = []

    def _patch(self, cls: type, name: str, make) -> None:
        fn = getattr(cls, name)
        self._saved.append((cls, name, fn))
        setattr(cls, name, make(fn))

    def install(self) -> None:
        self._patch(CycleLog, "append", lambda fn: self._timed_append("csv", fn))
        self._patch(LogProcess, "append", lambda fn: self._timed_append("mcap", fn, keep=True))
        self._patch(CycleLog, "drain", lambda fn: self._timed_drain("csv", fn))
        self._patch(LogProcess, "drain", lambda fn: self._timed_drain("mcap", fn))
        self._patch(LogProcess, "close", self._counted_close)

    def _timed_append(self, name: str, fn, keep: bool = False):
        def timed(sink, *args):
            t0 = time.perf_counter_ns()
            fn(sink, *args)
            self._append_ns[name] = time.perf_counter_ns() - t0
            if keep:
                self.records.append(args)
                if sink.backlog:
                    self._bytes[0] += len(sink._pending[-1])
                    self._bytes[1] += 1
        return timed

    def _mcap_backlog(self, sink: LogProcess) -> int:
        size = self._bytes[0] / self._bytes[1] if self._bytes[1] else 1.0
        return sink.backlog + int(_in_pipe(sink) / size)

    def _timed_drain(self, name: str, fn):
        def timed(sink, until_ns, now=time.monotonic_ns):
            t0 = time.perf_counter_ns()
            n = fn(sink, until_ns, now)
            dt = time.perf_counter_ns() - t0
            if name == "mcap":  # one drain per cycle, one record per cycle
                self.costs[name].append(self._append_ns[name] + dt)
                self.backlog[name] = max(self.backlog[name], self._mcap_backlog(sink))
            else:
                self.backlog[name] = max(self.backlog[name], sink.backlog)
                if n:
                    self.costs[name].append(self._append_ns[name] + dt / n)
            return n
        return timed

    def _counted_close(self, fn):
        def close(sink):
            self.at_close = max(self.at_close, self._mcap_backlog(sink))
            problem = fn(sink)
            self.dropped += sink.dropped
            self.writer = dict(sink.writer)
            return problem
        return close

    def remove(self) -> None:
        for cls, name, fn in reversed(self._saved):
            setattr(cls, name, fn)


def run_once(rate_hz: float, seconds: float, priority: int, with_mcap: bool) -> tuple[dict, Timed, dict]:
    """One run at ``rate_hz``: (summary, sink timings, file sizes)."""
    loop = {"rate_hz": rate_hz, "mcap_log": with_mcap}  # the baseline: the CSV alone, by the config's key
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(priority), {"loop": loop}))
    timed = Timed()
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
    writer_p50, writer_p99 = [], []
    backlog = {"csv": 0, "mcap": 0}
    with_p99, base_p99, with_miss, base_miss, sizes, cycles, records = [], [], [], [], {}, 0, []
    at_close, dropped = 0, 0
    for _ in range(repeats):
        s, timed, sizes = run_once(rate_hz, seconds, priority, with_mcap=True)
        base, _, _ = run_once(rate_hz, seconds, priority, with_mcap=False)
        for k in costs:
            costs[k] += timed.costs[k]
        for k in backlog:
            backlog[k] = max(backlog[k], timed.backlog[k])
        at_close, dropped = max(at_close, timed.at_close), dropped + timed.dropped
        writer_p50.append(timed.writer.get("us_p50", math.nan))
        writer_p99.append(timed.writer.get("us_p99", math.nan))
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
        "writer_us_per_record_p50": statistics.median(writer_p50),
        "writer_us_per_record_p99": max(writer_p99),
        "csv_backlog_max": backlog["csv"], "mcap_backlog_max": backlog["mcap"],
        "mcap_backlog_at_close_max": at_close, "mcap_dropped": dropped,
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


def _row(r: dict) -> str:
    return (f"{r['rate_hz']:>5.0f} | "
            f"{r['csv_us_per_record_p50']:>8.1f} {r['csv_us_per_record_p99']:>9.1f} | "
            f"{r['mcap_us_per_record_p50']:>9.1f} {r['mcap_us_per_record_p99']:>9.1f} | "
            f"{r['mcap_to_csv_ratio']:>5.2f} | "
            f"{r['writer_us_per_record_p50']:>8.1f} {r['writer_us_per_record_p99']:>9.1f} | "
            f"{r['replay_csv_us_p50']:>7.1f} {r['replay_mcap_us_p50']:>7.1f} | "
            f"{r['csv_backlog_max']:>7d} {r['mcap_backlog_max']:>8d} | "
            f"{r['mcap_backlog_at_close_max']:>6d} {r['mcap_dropped']:>7d} | "
            f"{r['csv_bytes_per_cycle']:>7.0f} {r['mcap_bytes_per_cycle']:>8.0f} | "
            f"{r['period_error_p99_us']:>9.1f} ({r['baseline_period_error_p99_us']:>9.1f}) | "
            f"{r['deadline_miss_ratio'] * 100:>6.3f} ({r['baseline_deadline_miss_ratio'] * 100:>6.3f})")


def _kept_up(r: dict) -> str:
    """Whether the writer kept up: nothing dropped, and a backlog within a flush period of cycles."""
    bound = max(1, int(FLUSH_EVERY_S * r["rate_hz"]))
    ok = r["mcap_dropped"] == 0 and r["mcap_backlog_max"] <= bound
    return (f"{r['rate_hz']:.0f} Hz: the MCAP writer {'kept up' if ok else 'did NOT keep up'} "
            f"(backlog max {r['mcap_backlog_max']} records, bound {bound}; {r['mcap_dropped']} dropped)")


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
            f"{'writer us/rec p50/p99':>18} | {'replay CSV/MCAP':>15} | {'backlog CSV/MCAP':>16} | "
            f"{'at close/dropped':>14} | {'B/cycle CSV/MCAP':>16} | "
            f"{'period p99 us (CSV only)':>24} | {'missed % (CSV only)':>19}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(_row(r))
    for r in rows:
        print(f"{r['rate_hz']:.0f} Hz period p99 per run, with MCAP {r['period_error_p99_us_runs']}, "
              f"CSV alone {r['baseline_period_error_p99_us_runs']}")
    for r in rows:
        print(_kept_up(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
