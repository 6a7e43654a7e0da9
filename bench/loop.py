"""Benchmark of the runtime's fixed-rate loop against the SIL device over a real pty.

    python bench/loop.py                       # 100, 200, 500, 1000 Hz, 5 s each
    python bench/loop.py --rates 1000 --duration 10 --json
    python bench/loop.py --rates 100 --repeat 5        # five runs, the medians of their ratios

For each rate it runs the whole runtime (link, estimator, supervisor, controller, actuation,
telemetry, CSV log) against a SIL device in its own process, and first a baseline in the same
process: the bare absolute-deadline clock with no work, at the same rate and priority. It prints
p50/p99/max period error (and the p99 ratio to the baseline), compute time per cycle, the
missed-deadline ratio and the command->feedback latency (command sent -> first feedback sampled
after the MCU took it, on the host clock via the MCU time sync), the tracking RMSE of the estimate
and, beside it, of the plant's true pose (``true_rmse_x``/``true_rmse_y``, the odometry's drift at the
end: :mod:`sim.truth`), and the hot path: the same cycle code back to back with warm caches
(:func:`hot_path`; on the in-process board, and again with that board behind a real pty: the
port's system calls in the cycle as in the loop's, before the loop and after it), with the loop's
compute p50 as a ratio to each (to the pty's: to the mean of before and after, ``hot_pty_after_*``),
and the cold path: the same again with the loop's idle time slept before each cycle and no
warm-up (:func:`cold_path`; where a sleeping thread loses its caches, as on a virtual machine, the
loop's compute lies between the two).
Aim: 1 kHz with p99 <= 200 us and <= 0.1 % misses. Before the runs, in the same process: the cost
of one cycle's record (``cycle_records.cycle_record``, by field name, as the loop builds it), and of
its construction alone by keyword against positional, armed and disarmed (warm caches: a tight loop).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jetson.control.controllers import ControlResult  # noqa: E402
from jetson.realtime import realtime  # noqa: E402
from jetson.reference import RefSample  # noqa: E402
from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables  # noqa: E402
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML  # noqa: E402
from jetson.runtime.control_loop.clock import FixedRateClock, Tick  # noqa: E402
from jetson.runtime.control_loop.cycle import CycleRecord  # noqa: E402
from jetson.runtime.control_loop.cycle_records import Control, Timing, cycle_record  # noqa: E402
from jetson.runtime.control_loop.estimator import State  # noqa: E402
from jetson.runtime.control_loop.runner import Runtime  # noqa: E402
from jetson.runtime.control_loop.supervisor import Mode  # noqa: E402
from protocol import Feedback  # noqa: E402
from sim.device.device_config import load_device_config  # noqa: E402
from sim.device.pty_port import PtyPort  # noqa: E402
from sim.device.sim_url import SimBoard  # noqa: E402
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides  # noqa: E402
from sim.truth import TRUTH_KEYS, TruthRecorder, report_truth  # noqa: E402

BASELINE_S = 2.0
HOT_CYCLES = 3000  # the hot path's back-to-back cycles (the first second's start left in)
AWAIT_NS = 100_000  # the pty hot path's wait for the board's bytes before each cycle (they are there)
COLD_S = 3.0  # the cold path's run (s at the loop's rate, one sleep per cycle)
RECORD_BUILDS = 10_000  # per timed batch
RECORD_BATCHES = 7


def percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))] if xs else float("nan")


def baseline(rate_hz: float, seconds: float, priority: int, cpu: int, spin_us: float) -> dict:
    """The bare clock: what the kernel and the interpreter give before any work is done."""
    period = round(1e9 / rate_hz)
    errors, skipped = [], 0
    with realtime(priority, cpu):
        clock = FixedRateClock(period, spin_ns=int(spin_us * 1000))
        for _ in range(int(seconds * rate_hz)):
            tick = clock.wait()
            errors.append(tick.period_error_ns * 1e-3)
            skipped += tick.skipped
    return {"p50_us": statistics.median(errors), "p99_us": percentile(errors, 99), "max_us": max(errors),
            "skipped": skipped, "cycles": len(errors)}


def _median_us(build, args: tuple, builds: int, batches: int, **kw) -> float:
    """us per ``build(*args, **kw)``: the median of ``batches`` timed batches of ``builds`` calls."""
    per = []
    for _ in range(batches):
        start = time.perf_counter_ns()
        for _ in range(builds):
            build(*args, **kw)
        per.append((time.perf_counter_ns() - start) * 1e-3 / builds)
    return statistics.median(per)


def record_cost(builds: int = RECORD_BUILDS, batches: int = RECORD_BATCHES) -> dict:
    """us per cycle record, armed (an estimate and a control) and disarmed (an estimate only): the
    whole ``cycle_record`` (a dict of the fields, NaN by default, then the record by field name), and
    the record's construction alone from the same values by keyword (``CycleRecord(**fields)``)
    against positionally (``tuple.__new__``, as the loop built it before, skipping ``__new__``)."""
    s = State(t=1.0, x=0.5, y=0.2, theta=0.1, v=0.4, delta=0.05, omega=0.01, battery_v=12.1, status=0x31,
              faults=0, last_cmd_seq=41, samples=100)
    ref = RefSample(t=1.0, x=0.5, y=0.2, theta=0.1, v=0.4, delta=0.05, omega=0.01, theta_dot=0.0, v_dot=0.0,
                    omega_dot=0.0)
    law = ControlResult(0.2, 0.01, s_v=0.001, s_omega=0.002, k1_v=1.0, k1_omega=1.1, k2_v=2.0, k2_omega=2.1,
                        eps_hat=0.03)
    c = Control(1500, -200, 0.001, 0.002, 0.2, 0.01, law, ref, ref)
    fb, timing = Feedback(seq=100, mcu_time_us=1_000_000), Timing(1.2, 350.0, 800.0, 9800.0, 0, 41)
    out = {}
    for case, mode, control in (("armed", Mode.ARMED, c), ("disarmed", Mode.IDLE, None)):
        args = (1.0, 0.9, mode, s, control, (1500, -200), timing, 100, fb)
        rec = cycle_record(*args)
        fields, values = rec._asdict(), tuple(rec)
        assert CycleRecord(**fields) == rec == tuple.__new__(CycleRecord, values)
        out[f"record_{case}_us"] = _median_us(cycle_record, args, builds, batches)
        out[f"record_keyword_{case}_us"] = _median_us(CycleRecord, (), builds, batches, **fields)
        out[f"record_positional_{case}_us"] = _median_us(tuple.__new__, (CycleRecord, values), builds,
                                                          batches)
    return out


class JumpClock:
    """Host nanoseconds that run in real time and jump forward on request: a cycle's compute is
    measured on it as in the loop, while the cycles follow each other with no wait between them."""

    def __init__(self) -> None:
        self.offset = -time.monotonic_ns()

    def __call__(self) -> int:
        return self.offset + time.monotonic_ns()

    def jump_to(self, ns: int) -> None:
        self.offset += max(0, ns - self())


class BoardTime:
    """The in-process board's own time inside the runtime's reads and writes (the firmware model and
    the plant answering), left out of the hot path's compute: on the robot that work is the Mega's."""

    def __init__(self, board) -> None:
        self.ns = 0
        for name in ("host_write", "host_read", "host_waiting"):
            setattr(board, name, self._timed(getattr(board, name)))

    def _timed(self, call):
        def timed(*args):
            start = time.perf_counter_ns()
            try:
                return call(*args)
            finally:
                self.ns += time.perf_counter_ns() - start
        return timed


class PtyBridge:
    """The in-process board behind a real pty: the runtime opens the slave with pyserial, as it
    opens the SIL device's port, and makes the same system calls; the board is pumped between the
    cycles (its Feedback written to the master before each, the host's bytes read after), so that
    none of its time falls inside a cycle."""

    def __init__(self, board) -> None:
        self.board, self.port, self._out = board, PtyPort("ttyCLMRhot"), bytearray()

    @property
    def url(self) -> str:
        return self.port.path

    def to_host(self) -> None:
        """The board brought to now; what it sent since, into the pty (the rest kept for later)."""
        self._out += self.board.host_read(1 << 16)
        del self._out[:self.port.write(bytes(self._out))]

    def from_host(self) -> None:
        data = self.port.read()
        if data:
            self.board.host_write(data)

    def close(self) -> None:
        self.port.close()


def hot_path(cfg, cycles: int, rest_s: float = 0.0, key: str = "hot", pty: bool = False) -> dict:
    """The same cycle code back to back with warm caches (``Runtime.step`` against the in-process
    ``clmr-sim://`` board, armed, the board brought to each deadline before the cycle and its time
    inside the cycle subtracted): the compute the loop's cycles would take with nothing between
    them. p50/p99 of the record's ``compute_us`` less the board's, and the board's p50 share.

    ``pty``: the board behind a real pty instead (:class:`PtyBridge`), so that the cycle makes the
    port's system calls (pyserial's read and write of a pty) as the loop's does, and the Feedback is
    read and decoded ahead of the deadline as in :meth:`Runtime.run` (here by ``Link.await_bytes``;
    there by the spin's ``Link.read_arrived``, where the phase lock puts its arrival): the same code
    as the loop's, transport included (the board's time then falls between the cycles: its share is 0).

    ``rest_s`` > 0: the cold path instead, the thread asleep that long before each cycle (the loop's
    idle time, without its warm-up): where the machine loses a sleeping thread's caches, this is
    the cycle as the loop would run it with nothing done about that (keys ``cold_*``)."""
    period = round(1e9 / cfg.runtime.loop.rate_hz)
    clock = JumpClock()
    board = SimBoard(load_device_config(DEFAULT_ROBOT_TOML), clock=clock)
    bridge = PtyBridge(board) if pty else None
    board_time = BoardTime(board)
    rt = Runtime(cfg, board.url if bridge is None else bridge.url, None, log=lambda m: None, arm=True,
                 clock=clock)
    deadline, computes, boards = clock(), [], []
    try:
        for k in range(cycles):
            deadline += period
            clock.jump_to(deadline)
            if bridge is None:
                board.catch_up()
            else:  # the Feedback read as it arrives, before the deadline, as run()'s spin does
                bridge.to_host()
                rt.link.await_bytes(time.monotonic_ns() + AWAIT_NS)
            if rest_s > 0.0 and rt.supervisor.armed:
                time.sleep(rest_s)
            board_time.ns = 0
            rec = rt.step(Tick(0, deadline, clock(), 0), k / cfg.runtime.loop.rate_hz).record
            if rec.armed:
                computes.append(rec.compute_us - board_time.ns * 1e-3)
                boards.append(board_time.ns * 1e-3)
            if bridge is not None:
                bridge.from_host()
    finally:
        rt.close_logs()
        rt.link.close()
        if bridge is not None:
            bridge.close()
    if not computes:
        raise RuntimeError(f"the {key} path never armed ({rt.supervisor.reason})")
    return {f"{key}_compute_p50_us": statistics.median(computes),
            f"{key}_compute_p99_us": percentile(computes, 99),
            f"{key}_board_p50_us": statistics.median(boards), f"{key}_cycles": len(computes)}


def cold_path(cfg, cycles: int) -> dict:
    """:func:`hot_path` with the loop's idle time slept before each cycle (a period less the spin)."""
    loop = cfg.runtime.loop
    return hot_path(cfg, cycles, max(1.0 / loop.rate_hz - loop.spin_us * 1e-6, 0.0), key="cold")


def run_rate(rate_hz: float, seconds: float, priority: int, hot_cycles: int = HOT_CYCLES) -> dict:
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(priority), {"loop": {"rate_hz": rate_hz}}))
    hot = hot_path(cfg, hot_cycles)
    hot_pty = hot_path(cfg, hot_cycles, key="hot_pty", pty=True)  # before the loop (after it: the bracket)
    cold = cold_path(cfg, max(int(COLD_S * rate_hz), 200))
    loop = cfg.runtime.loop
    base = baseline(rate_hz, min(seconds, BASELINE_S), loop.realtime_priority, loop.cpu, loop.spin_us)
    dev = launch(cfg, realtime_priority=priority)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            truth = TruthRecorder(dev).start()  # the plant's pose beside the estimate (sim/truth.py)
            rt = Runtime(cfg, dev.port, Path(tmp), log=lambda m: print(m, file=sys.stderr), arm=True)
            s = rt.run(seconds)
            true = report_truth(tmp, truth.stop())
    finally:
        dev.stop()
    after = hot_path(cfg, hot_cycles, key="hot_pty_after", pty=True)
    # the machine's speed changes by the minute: the loop against the pty hot path before and after it
    bracket = 0.5 * (hot_pty["hot_pty_compute_p50_us"] + after["hot_pty_after_compute_p50_us"])
    return {
        "rate_hz": rate_hz,
        "period_error_p50_us": s["period_error_p50_us"], "period_error_p99_us": s["period_error_p99_us"],
        "period_error_max_us": s["period_error_max_us"],
        "baseline_p99_us": base["p99_us"],
        "p99_ratio_to_baseline": s["period_error_p99_us"] / base["p99_us"] if base["p99_us"] > 0 else None,
        "compute_p50_us": s["compute_p50_us"], "compute_p99_us": s["compute_p99_us"],
        "deadline_miss_ratio": s["deadline_miss_ratio"], "deadline_misses": s["deadline_misses"],
        "cmd_to_feedback_p50_us": s["cmd_to_feedback_p50_us"],
        "cmd_to_feedback_p99_us": s["cmd_to_feedback_p99_us"],
        "feedback_age_p50_us": s["feedback_age_p50_us"], "rmse_x_mm": s["rmse_x"] * 1e3,
        "rmse_y_mm": s["rmse_y"] * 1e3, "supervisor_trips": s["supervisor_trips"], "cycles": s["cycles"],
        **{k: true.get(k) for k in TRUTH_KEYS}, **hot, **hot_pty, **after, **cold,
        "compute_to_hot_ratio": s["compute_p50_us"] / hot["hot_compute_p50_us"],
        "compute_to_hot_pty_ratio": s["compute_p50_us"] / bracket,
        "cold_to_hot_ratio": cold["cold_compute_p50_us"] / hot["hot_compute_p50_us"],
    }


def _mm(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.2f}"


def _deg(v: float | None) -> str:
    return "n/a" if v is None else f"{v:+.3f}"


def machine_conditions() -> str:
    """Load and competing real-time tasks: figures from a busy machine are not a quiet machine's."""
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    others = 0
    for pid in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                if os.sched_getscheduler(int(pid)) in (os.SCHED_FIFO, os.SCHED_RR) and \
                        not open(f"/proc/{pid}/comm").read().startswith(("migration", "irq/", "watchdog")):
                    others += 1
            except OSError:
                pass
    return f"{os.cpu_count()} CPUs, load average {load:.2f}, {others} other real-time processes"


def print_machine_or_json(rows: list[dict], before: str, as_json: bool) -> bool:
    """The machine's conditions before and after the runs: with ``as_json`` one JSON object per row
    carrying them (True: nothing more to print), else a ``machine:`` line ahead of the caller's table."""
    machine = f"before {before}; after {machine_conditions()}"
    if as_json:
        for r in rows:
            print(json.dumps(dict(r, machine=machine)))
        return True
    print(f"machine: {machine}")
    return False


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", default="100,200,500,1000", help="comma-separated loop rates in Hz")
    p.add_argument("--duration", type=float, default=5.0, help="seconds per rate")
    p.add_argument("--realtime", type=int, default=SIL_RT_PRIORITY, help="SCHED_FIFO priority (0 = none)")
    p.add_argument("--repeat", type=int, default=1,
                   help="runs per rate, one after another (each bracketed by its hot path): the medians of "
                        "their ratios beside the rows, the machine's speed changing by the minute")
    p.add_argument("--json", action="store_true", help="one JSON object per rate instead of the table")
    args = p.parse_args(argv)
    before = machine_conditions()
    record = record_cost()
    rows = [dict(run_rate(float(r), args.duration, args.realtime), **record, repeat=i)
            for r in args.rates.split(",") for i in range(max(1, args.repeat))]
    if print_machine_or_json(rows, before, args.json):
        return 0
    r = {k: f"{v:.2f}" for k, v in record.items()}
    print(f"cycle record, us (median of {RECORD_BATCHES} x {RECORD_BUILDS}, warm), armed / disarmed: "
          f"cycle_record {r['record_armed_us']} / {r['record_disarmed_us']}; the record alone by keyword "
          f"{r['record_keyword_armed_us']} / {r['record_keyword_disarmed_us']}, positional "
          f"{r['record_positional_armed_us']} / {r['record_positional_disarmed_us']}")
    head = (f"{'rate':>6} | {'period error us p50/p99/max':>28} | {'base p99':>8} {'ratio':>6} | "
            f"{'compute us p50/p99':>18} | {'hot p50  ratio':>14} | {'hot pty before/after ratio':>26} | "
            f"{'cold p50  ratio':>15} | "
            f"{'missed':>8} | "
            f"{'cmd->fb us p50/p99':>18} | "
            f"{'RMSE x/y mm':>12} | {'true x/y mm':>12} | {'drift mm, deg':>14}")
    print(head)
    print("-" * len(head))
    for r in rows:
        ratio = r["p99_ratio_to_baseline"]
        print(f"{r['rate_hz']:>6.0f} | {r['period_error_p50_us']:>8.1f} {r['period_error_p99_us']:>9.1f} "
              f"{r['period_error_max_us']:>9.0f} | {r['baseline_p99_us']:>8.1f} "
              f"{ratio if ratio is not None else float('nan'):>6.2f} | "
              f"{r['compute_p50_us']:>8.0f} {r['compute_p99_us']:>9.0f} | "
              f"{r['hot_compute_p50_us']:>7.0f} {r['compute_to_hot_ratio']:>6.2f} | "
              f"{r['hot_pty_compute_p50_us']:>9.0f} {r['hot_pty_after_compute_p50_us']:>9.0f} "
              f"{r['compute_to_hot_pty_ratio']:>6.2f} | "
              f"{r['cold_compute_p50_us']:>8.0f} {r['cold_to_hot_ratio']:>6.2f} | "
              f"{r['deadline_miss_ratio'] * 100:>7.3f}% | "
              f"{r['cmd_to_feedback_p50_us']:>8.0f} {r['cmd_to_feedback_p99_us']:>9.0f} | "
              f"{r['rmse_x_mm']:>5.2f} {r['rmse_y_mm']:>6.2f} | "
              f"{_mm(r['true_rmse_x']):>5} {_mm(r['true_rmse_y']):>6} | "
              f"{_mm(r['odometry_drift_end_m']):>6} {_deg(r['heading_drift_deg']):>7}")
    for line in repeat_medians(rows):
        print(line)
    return 0


MEDIAN_KEYS = ("compute_p50_us", "hot_pty_compute_p50_us", "hot_pty_after_compute_p50_us",
               "compute_to_hot_pty_ratio", "period_error_p99_us", "cmd_to_feedback_p50_us")


def repeat_medians(rows: list[dict]) -> list[str]:
    """Per rate run more than once: the median (and range) of each of MEDIAN_KEYS over its runs."""
    out = []
    for rate in dict.fromkeys(r["rate_hz"] for r in rows):
        runs = [r for r in rows if r["rate_hz"] == rate]
        if len(runs) < 2:
            continue
        parts = []
        for key in MEDIAN_KEYS:
            xs = [r[key] for r in runs]
            parts.append(f"{key} {statistics.median(xs):.2f} ({min(xs):.2f}-{max(xs):.2f})")
        out.append(f"{rate:g} Hz, median of {len(runs)} runs (range): " + "; ".join(parts))
    return out


if __name__ == "__main__":
    sys.exit(main())
