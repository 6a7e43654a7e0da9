"""The SIL plant's cost per 1 ms step: the CLMR model (RK4) beside the MuJoCo car, in the same run.

    python bench/plants.py [--steps 3000] [--repeats 5] [--json]
    python bench/plants.py --closed-loop circle,lemniscate,circle@1.2 [--duration 20]
    python bench/plants.py --feedback 100,1000 [--duration 10]

Each run drives a held-steering circle (drive duty 0.4, the steering held at 0.3 rad by a
proportional duty) in 1 ms plant steps, as the SIL device does at 1 kHz (``advance`` to the next
millisecond: motor models, battery, integration; ``sensors()`` after each step, as the feedback
reads it). Prints medians of the wall time per step (and CPU time) for the model plant, the MuJoCo
plant at its default ``timestep_s`` (0.5 ms: two MuJoCo steps a plant step) and at 1 ms, and the bare
``mj_step`` of the car. The device's budget is the 1 ms period, shared with the firmware model and
the link.

``--closed-loop``: the runtime (``clmr run --arm``, its defaults: Adaptive-NFTSMC, tracking, 100 Hz)
against the SIL device in this process on each plant in turn (``[device.physics] engine``), the
device's loop at SCHED_FIFO 20 on CPU 0 and the runtime's at 21 on CPU 1 where permitted (as
``clmr sil``); prints each run's tracking RMSE and, beside it, the plant's true pose's
(``true_rmse_x``, ``true_rmse_y``, ``odometry_drift_end_m``, ``heading_drift_deg``: :mod:`sim.truth`).

``--feedback``: whether the device keeps its Feedbacks on time with each plant. At each rate, the
runtime (``clmr sil``'s set-up: the device in its own process at SCHED_FIFO 20 on CPU 0, the loop at
21 on CPU 1, where permitted) drives the circle against the device on each plant in turn; the
device's own clock gives each Feedback's lateness (from its slot on the schedule to its bytes queued:
:mod:`sim.device.feedback_timing`, late = more than 1 ms). Beside them, in the same run, a bare
clock: a process scheduled as the device that only sleeps in ``select`` to each slot of the same
period, its lateness the wake-up's (the floor any device loop stands on).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop import machine_conditions  # noqa: E402  (the loop bench's helper)

from sim.device.actuated_robot import Plant  # noqa: E402
from sim.device.device_config import DeviceConfig  # noqa: E402
from sim.device.firmware_model import Outputs  # noqa: E402
from sim.truth import TRUTH_KEYS, TruthRecorder, report_truth  # noqa: E402


def circle(plant, steps: int) -> tuple[float, float]:
    """Wall and CPU seconds of ``steps`` 1 ms steps on the held-steering circle."""
    w0, c0 = time.perf_counter(), time.process_time()
    t0 = plant.t
    for i in range(1, steps + 1):
        steer = max(-1.0, min(1.0, 4.0 * (0.3 - plant.delta)))
        plant.advance(t0 + i * 1e-3, Outputs(0.4, steer, coast=False))
        plant.sensors()
    return time.perf_counter() - w0, time.process_time() - c0


def bare_mj_step(steps: int) -> tuple[float, float]:
    import mujoco

    from sim.physics.mujoco_plant import MujocoPlant

    p = MujocoPlant(DeviceConfig())
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        mujoco.mj_step(p.model, p.data)
    return time.perf_counter() - w0, time.process_time() - c0


def closed_loop(engine: str, path: str, duration: float) -> dict:
    """One ``clmr run`` against the SIL device on the plant of ``engine``; its summary's RMSE.

    ``path`` is a trajectory name, or ``name@speed`` for its top speed in m/s (``circle@1.2``)."""
    trajectory, _, speed = path.partition("@")
    from sim.device import Device
    from sim.device.device_config import SchedulingParams

    base = DeviceConfig().with_device(scheduling=SchedulingParams(realtime_priority=20, cpu=0))
    cfg = base.with_device(physics=dataclasses.replace(base.device.physics, engine=engine))
    dev = Device(cfg).start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            overlay = Path(tmp) / "rt.toml"
            overlay.write_text("[loop]\nrealtime_priority = 21\ncpu = 1\n")
            cmd = [sys.executable, "-m", "jetson.cli", "run", "--port", dev.port, "--arm", "--config",
                   str(overlay), "--trajectory", trajectory, "--duration", str(duration), "--json",
                   "--no-plots", "--quiet", "--out", str(Path(tmp) / "run"),
                   *(["--speed", speed] if speed else [])]
            truth = TruthRecorder(dev).start()  # the plant's pose beside the estimate (sim/truth.py)
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=duration * 5 + 60,
                                 cwd=Path(__file__).resolve().parents[1])
            true = report_truth(Path(tmp) / "run", truth.stop())
        lines = run.stdout.strip().splitlines()
        summary = json.loads(lines[-1]) if lines else {}
        keys = ("rmse_x", "rmse_y", "rmse_v", "rmse_omega")
        return {"engine": engine, "trajectory": path, "exit": run.returncode,
                **{k: summary.get(k) for k in keys}, **{k: true.get(k) for k in TRUTH_KEYS},
                "trips": summary.get("supervisor_trips"),
                "note": "" if run.returncode == 0 else run.stderr.strip().splitlines()[-1:]}
    finally:
        dev.stop()


def bare_clock(conn, period_s: float, seconds: float, priority: int, cpu: int) -> None:
    """Child process: sleep in ``select`` to each slot of an absolute ``period_s`` grid (as the device's
    loop sleeps), scheduled as the device; sends the lateness histogram's figures."""
    from jetson.realtime import bare_grid_lateness, try_realtime
    from sim.device.feedback_timing import FeedbackTiming

    try_realtime(priority, cpu)
    timing = FeedbackTiming()
    for lateness in bare_grid_lateness(period_s, seconds):
        timing.add(lateness)
    conn.send(timing.as_dict())


def feedback_run(engine: str, rate_hz: float, seconds: float) -> dict:
    """The runtime against the device on ``engine``'s plant (clmr sil's scheduling); the device's own
    Feedback timing and the run's tracking."""
    from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
    from jetson.runtime.control_loop.runner import Runtime
    from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides

    loop = {"loop": {"rate_hz": rate_hz}}
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(SIL_RT_PRIORITY), loop))
    dev = launch(cfg, realtime_priority=SIL_RT_PRIORITY, physics=engine)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            s = Runtime(cfg, dev.port, Path(tmp), log=lambda m: None, arm=True).run(seconds)
        timing = dev.snapshot()["feedback_timing"]
    finally:
        dev.stop()
    return {"plant": engine, "rate_hz": rate_hz, **timing, "rmse_x_mm": s["rmse_x"] * 1e3,
            "rmse_y_mm": s["rmse_y"] * 1e3}


def feedback_report(rates: list[float], seconds: float, as_json: bool, before: str) -> int:
    import multiprocessing

    from sim.sil import DEVICE_CPU, SIL_RT_PRIORITY

    ctx = multiprocessing.get_context("spawn")
    rows = []
    for rate in rates:
        conn, child = ctx.Pipe()
        proc = ctx.Process(target=bare_clock, args=(child, 1.0 / rate, seconds, SIL_RT_PRIORITY, DEVICE_CPU))
        proc.start()
        rows.append({"plant": "bare clock", "rate_hz": rate, **conn.recv()})
        proc.join()
        rows += [feedback_run(engine, rate, seconds) for engine in ("model", "mujoco")]
    machine = f"before {before}; after {machine_conditions()}"
    if as_json:
        print(json.dumps({"machine": machine, "seconds": seconds, "rows": rows}))
        return 0
    print(f"machine: {machine}")
    print(f"{seconds:g} s per run; late: queued more than {rows[0]['late_after_us']:g} us after its slot")
    print(f"{'rate':>6} | {'plant':<10} | {'feedbacks':>9} | {'late':>7} | {'> 500 us':>8} | {'p50 us':>6} | "
          f"{'p99 us':>6} | {'max us':>7} | rmse x, y")
    print("-" * 96)
    for r in rows:
        rmse = f"{r['rmse_x_mm']:.2f}, {r['rmse_y_mm']:.2f} mm" if "rmse_x_mm" in r else ""
        print(f"{r['rate_hz']:>6g} | {r['plant']:<10} | {r['feedbacks']:>9} | "
              f"{100 * r['late_share']:>6.2f}% | {100 * r['late_share_500us']:>7.2f}% | "
              f"{r['p50_us']:>6.0f} | {r['p99_us']:>6.0f} | "
              f"{r['max_us']:>7.0f} | {rmse}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=3000, help="1 ms steps per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    ap.add_argument("--closed-loop", default="",
                    help="comma-separated trajectories, name or name@speed (circle@1.2): a run on each plant")
    ap.add_argument("--duration", type=float, default=20.0, help="--closed-loop, --feedback: seconds per run")
    ap.add_argument("--feedback", default="", metavar="HZ,...",
                    help="loop rates: the late Feedback share on each plant beside a bare clock")
    args = ap.parse_args(argv)
    before = machine_conditions()
    if args.feedback:
        return feedback_report([float(r) for r in args.feedback.split(",")], args.duration, args.json, before)
    if args.closed_loop:
        runs = [closed_loop(engine, traj, args.duration) for traj in args.closed_loop.split(",")
                for engine in ("model", "mujoco")]
        print(f"machine: before {before}; after {machine_conditions()}")
        for r in runs:
            if args.json:
                print(json.dumps(r))
                continue
            mm = ("_x", "_y", "_m")
            figures = " ".join(f"{k} {r[k] * 1e3:.2f} mm" if k.endswith(mm) else f"{k} {r[k]:.4f}"
                               for k in ("rmse_x", "rmse_y", "rmse_v", "rmse_omega", *TRUTH_KEYS)
                               if r[k] is not None)
            print(f"{r['trajectory']:<14} {r['engine']:<7} exit {r['exit']}  {figures} {r['note'] or ''}")
        return 0
    cfg = DeviceConfig()
    makers = {"model (RK4, 1 ms)": lambda: Plant(cfg)}
    from sim.physics.mujoco_plant import MujocoPlant

    try:
        import mujoco  # noqa: F401
        have_mujoco = True
    except ImportError:
        have_mujoco = False
    if have_mujoco:
        ph = cfg.device.physics
        coarse = cfg.with_device(physics=dataclasses.replace(ph, timestep_s=0.001))
        name = f"mujoco ({ph.timestep_s * 1e3:g} ms x {round(1e-3 / ph.timestep_s)})"
        makers[name] = lambda: MujocoPlant(cfg)
        makers["mujoco (1 ms x 1)"] = lambda: MujocoPlant(coarse)
    rows = []
    for name, make in makers.items():
        walls, cpus = [], []
        for _ in range(args.repeats):  # each repeat a fresh plant: the same 3 s of driving
            w, c = circle(make(), args.steps)
            walls.append(w / args.steps * 1e6)
            cpus.append(c / args.steps * 1e6)
        rows.append({"plant": name, "wall_us_per_step": statistics.median(walls),
                     "cpu_us_per_step": statistics.median(cpus)})
    if have_mujoco:
        n = 2 * args.steps
        walls, cpus = zip(*(bare_mj_step(n) for _ in range(args.repeats)), strict=True)
        rows.append({"plant": "bare mj_step (0.5 ms)", "wall_us_per_step": statistics.median(walls) / n * 1e6,
                     "cpu_us_per_step": statistics.median(cpus) / n * 1e6})
    machine = f"before {before}; after {machine_conditions()}"
    if args.json:
        print(json.dumps({"machine": machine, "steps": args.steps, "repeats": args.repeats, "rows": rows}))
        return 0
    print(f"machine: {machine}")
    print(f"{args.steps} steps of 1 ms, median of {args.repeats}")
    print(f"{'plant':<24} | {'wall us/step':>12} | {'cpu us/step':>11} | {'x model (cpu)':>13}")
    print("-" * 70)
    base = rows[0]["cpu_us_per_step"]  # CPU time: the wall time follows a shared machine's load
    for r in rows:
        print(f"{r['plant']:<24} | {r['wall_us_per_step']:>12.1f} | {r['cpu_us_per_step']:>11.1f} | "
              f"{r['cpu_us_per_step'] / base:>13.2f}")
    if not have_mujoco:
        print("mujoco is not installed (pip install -e '.[physics]'): the model plant only")
    return 0


if __name__ == "__main__":
    sys.exit(main())
