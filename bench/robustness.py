"""Robustness-study speed: draws/s of the serial batches (compiled: jetson/control/kernels.py) and of
Dask distributed, against the same batches without numba (the numpy loop) and one draw at a time
through the engine's float path, in the same process.

    python bench/robustness.py [--spec FILE] [--draws 1000] [--duration 25] [--rate 100] [--repeats 3]
                               [--workers 2] [--chunk N] [--baseline-draws 3] [--numpy-draws 200]
                               [--no-cold] [--no-dask]
    python bench/robustness.py --stability [--spec FILE] [--draws 1000] [--workers 2]

The spec's draws (default: the shipped realistic spec) at a fixed control rate (``--rate``: the
spec's own rate variation is dropped, the aim is stated at 100 Hz). Prints the machine's load, the
compile time (cold, into an empty cache in a child process; and this process's first call, which
loads numba's on-disk cache), the median wall time of ``--repeats`` runs, draws/s, the ratios to
the numpy batches (the first ``--numpy-draws`` draws, projected) and to the baseline, and whether the
serial and the distributed results are identical. Aim: 1,000 draws of 25 s at 100 Hz in <= 20 s
serially on 2 cores.

``--stability``: the control figures of the spec as shipped (its rates too) with the predictor (as
shipped) and without it: stable, diverged and limit-cycle shares (per channel), the stability map's
green edge per rate (every delay bin from 0 up with >= 95 % of its draws stable), and the lemniscate
at 20 ms of delay at 100, 50 and 25 Hz with ideal and motor actuators.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.loop import machine_conditions  # noqa: E402  (one definition of the load report)
from jetson.control import kernels  # noqa: E402
from sim import engine  # noqa: E402
from sim.robustness import execution  # noqa: E402
from sim.robustness.sampling import draw  # noqa: E402
from sim.robustness.spec import load_spec  # noqa: E402

SPEC = Path(__file__).resolve().parents[1] / "sim" / "robustness" / "specs" / "realistic.toml"


def timed(fn, repeats: int):
    """(median wall, walls, last result, median CPU of this process): on a shared machine the wall
    time follows the load, the CPU time the code (the Dask workers' CPU is not this process's)."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), walls, out, statistics.median(cpus)


def listed(walls) -> str:
    return ", ".join(f"{w:.1f}" for w in walls)


def bench_spec(path: str, duration: float, rate: float, chunk: int | None):
    spec = load_spec(path)
    scenario = dataclasses.replace(spec.scenario, duration=duration, rate_hz=rate)
    study = spec.study if chunk is None else dataclasses.replace(spec.study, chunk=chunk)
    vary = tuple(v for v in spec.vary if v.path != "rate_hz")
    return dataclasses.replace(spec, scenario=scenario, study=study, vary=vary)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(SPEC))
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=None, help="draws per batch (default: the spec's)")
    ap.add_argument("--baseline-draws", type=int, default=3, help="draws run one at a time (float path)")
    ap.add_argument("--numpy-draws", type=int, default=200,
                    help="draws run as batches without numba (the numpy loop), projected to --draws")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold compile (a child process)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    ap.add_argument("--stability", action="store_true",
                    help="the control figures instead of the speed: the spec as shipped (its rates too), "
                    "stable/diverged/limit-cycle shares and the stability map's edge per rate, with the "
                    "predictor and with it off; the lemniscate at 20 ms of delay")
    args = ap.parse_args()
    if args.stability:
        return stability(args)

    spec = bench_spec(args.spec, args.duration, args.rate, args.chunk)
    draws = draw(spec, args.draws)
    plan = execution.chunks(draws, spec.study.chunk)
    base, gains = spec.scenario, spec.gains
    print(f"machine: {machine_conditions()}")
    print(f"spec {args.spec}: {args.draws} draws of {args.duration:g} s at {args.rate:g} Hz, "
          f"chunks of {spec.study.chunk}, varied: {', '.join(v.path for v in spec.vary)}")

    if kernels.COMPILED:
        if not args.no_cold:
            print(f"  compile, cold (empty cache, child process): {cold_compile(args.spec):.1f} s")
        t0 = time.perf_counter()
        warm = first_call(args.spec)
        print(f"  first call, numba's on-disk cache: {time.perf_counter() - t0 - warm:.2f} s "
              "(apart from the runs below)")
    else:
        print("  numba is not installed (pip install -e '.[fast-sim]'): the numpy loop only")

    k = min(args.baseline_draws, draws.n)
    w_one, _, _, c_one = timed(lambda: [execution.run_one(base, gains, draws, i) for i in range(k)], 1)
    one_rate = k / w_one
    print(f"  baseline, one draw at a time (float path, {k} draws): {w_one / k:.3f} s per draw "
          f"(CPU {c_one / k:.3f} s) = {one_rate:.2f} draws/s")

    w_ser, walls, ser, c_ser = timed(lambda: execution.run_serial(base, gains, plan), args.repeats)
    ser_rate = draws.n / w_ser
    how = "compiled" if kernels.COMPILED else "numpy loop"
    print(f"  serial batches ({how}): median wall {w_ser:.2f} s (CPU {c_ser:.2f} s) over {args.repeats} "
          f"({listed(walls)}) = {ser_rate:.1f} draws/s, {ser_rate / one_rate:.1f}x the baseline, "
          f"{(draws.n / c_ser) / (k / c_one):.1f}x by CPU time")
    scale = 25.0 / args.duration  # the engine's cost is linear in the simulated time
    proj = "" if (args.draws, args.duration) == (1000, 25.0) else " (projected from this run)"
    print(f"  1,000 draws of 25 s serially: {1000 / ser_rate * scale:.1f} s wall, "
          f"{1000 * c_ser / draws.n * scale:.1f} s CPU{proj}   [aim <= 20 s]")
    if kernels.COMPILED and args.numpy_draws > 0:
        m = min(args.numpy_draws, draws.n)
        sub = execution.chunks(draw(spec, m), spec.study.chunk)
        saved, engine.KERNEL = engine.KERNEL, None
        try:
            w_np, _, _, c_np = timed(lambda: execution.run_serial(base, gains, sub), 1)
        finally:
            engine.KERNEL = saved
        w_c, _, _, c_c = timed(lambda: execution.run_serial(base, gains, sub), 1)
        print(f"  the same {m} draws, numpy loop (no numba): {w_np:.2f} s (CPU {c_np:.2f} s) against "
              f"compiled {w_c:.2f} s (CPU {c_c:.2f} s): {w_np / w_c:.1f}x wall, {c_np / c_c:.1f}x CPU; "
              f"1,000 draws of 25 s: {1000 * c_np / m * scale:.0f} s CPU without numba")
    if args.no_dask:
        return 0

    t0 = time.perf_counter()
    with execution.client(None, args.workers) as client:
        up = time.perf_counter() - t0
        t1 = time.perf_counter()
        client.run(first_call, args.spec)  # each worker loads numba's cache, as this process did above
        warm_s = time.perf_counter() - t1
        w_dis, walls, dis, _ = timed(lambda: execution.run_distributed(client, base, gains, plan),
                                     args.repeats)
    dis_rate = draws.n / w_dis
    print(f"  Dask LocalCluster ({args.workers} worker processes, started in {up:.1f} s, their first calls "
          f"{warm_s:.1f} s): median wall "
          f"{w_dis:.2f} s ({listed(walls)}) = {dis_rate:.1f} draws/s, {dis_rate / one_rate:.1f}x the "
          f"baseline, {dis_rate / ser_rate:.2f}x serial")
    same = execution.merge(ser, draws.n) == execution.merge(dis, draws.n)
    print(f"  serial and distributed results identical: {'yes' if same else 'NO'}")
    per_1000 = 1000 / dis_rate * scale + up + warm_s
    print(f"  1,000 draws of 25 s distributed, the cluster's start and first calls included: {per_1000:.1f} s"
          f"{proj}")
    return 0 if same else 1


COLD = """
import sys, time
sys.path.insert(0, {root!r})
sys.argv = ["x"]
from bench.robustness import first_call
t0 = time.perf_counter()
warm = first_call({spec!r})
print(time.perf_counter() - t0 - warm)
"""


def first_call(path: str) -> float:
    """Two tiny batches of the spec (4 draws of 0.05 s, each through the compiled paths); returns the
    second's wall time (the first's minus it is the compile or cache-load time)."""
    tiny = bench_spec(path, 0.05, 100.0, 4)
    plan = execution.chunks(draw(tiny, 4), 4)
    execution.run_serial(tiny.scenario, tiny.gains, plan)
    t0 = time.perf_counter()
    execution.run_serial(tiny.scenario, tiny.gains, plan)
    return time.perf_counter() - t0


def cold_compile(path: str) -> float:
    """The first call's compile time in a child process whose numba cache is empty."""
    import os
    import subprocess
    import tempfile

    root = str(Path(__file__).resolve().parents[1])
    with tempfile.TemporaryDirectory() as cache:
        out = subprocess.run([sys.executable, "-c", COLD.format(root=root, spec=path)], check=True,
                             env={**os.environ, "NUMBA_CACHE_DIR": cache}, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


GREEN = 0.95  # a stability map's cell is green when this share of its draws is stable


def green_edges(smap: dict) -> dict:
    """Per rate: the upper end (ms) of the delay bins that are green from 0 up (0: the first is not)."""
    out = {}
    for rate, row in zip(smap["rate_hz"], smap["stable_fraction"], strict=True):
        edge = 0.0
        for label, share in zip(smap["delay_ms"], row, strict=True):
            if share is None or share < GREEN:
                break
            edge = float(label.split("-")[-1])
        out[rate] = edge
    return out


def stability(args) -> int:
    """The study's control figures, the predictor on (as shipped) against off, in this process."""
    from sim.engine import simulate
    from sim.robustness.summary import aggregate
    from sim.scenario import ScenarioConfig

    spec = load_spec(args.spec)
    draws = draw(spec, args.draws)
    plan = execution.chunks(draws, spec.study.chunk)
    print(f"machine: {machine_conditions()}")
    rates = sorted(set(draws.values.get("rate_hz", ())))
    print(f"spec {args.spec}: {args.draws} draws as shipped (rates {rates}), "
          f"stable = no divergence, no limit cycle, position RMSE <= {spec.study.stable_rmse * 1e3:g} mm")
    with execution.client(None, args.workers) as client:
        for predictor in ("auto", "off"):
            base = dataclasses.replace(spec.scenario, predictor=predictor)
            t0 = time.perf_counter()
            metrics = execution.merge(execution.run_distributed(client, base, spec.gains, plan), draws.n)
            wall = time.perf_counter() - t0
            s = aggregate(draws, metrics, spec.study, wall, "bench")
            edges = green_edges(s["stability_map"]) if s["stability_map"] else {}
            print(f"  predictor {predictor}: stable {s['stable_fraction']:.1%}, diverged "
                  f"{s['diverged_fraction']:.1%}, limit cycle {s['limit_cycle_fraction']:.1%} (drive "
                  f"{s['limit_cycle_fraction_drive']:.1%}, steer {s['limit_cycle_fraction_steer']:.1%}), "
                  f"RMSE median {s['rmse_xy']['median'] * 1e3:.2f} mm, "
                  f"p99 {s['rmse_xy']['p99'] * 1e3:.2f} mm; "
                  f"green (>= {GREEN:.0%} stable) up to: "
                  + ", ".join(f"{r} Hz {e:g} ms" for r, e in edges.items()) + f"  ({wall:.0f} s)")
    print("  [aim: >= 95 % stable, 0 diverged; green to 40 ms at 100 and 50 Hz, 30 ms at 25 Hz]")
    for rate in (100.0, 50.0, 25.0):
        for actuator in ("ideal", "motor"):
            row = []
            for predictor in ("auto", "off"):
                cfg = ScenarioConfig(mode="tracking", trajectory="lemniscate", rate_hz=rate, delay_ms=20.0,
                                     actuator=actuator, predictor=predictor)
                m = simulate(cfg).metrics
                rm = "diverged" if m["diverged"] else f"{m['rmse_x'] * 1e3:.2f} / {m['rmse_y'] * 1e3:.2f} mm"
                cyc = [c for c in ("drive", "steer") if m[f"limit_cycle_{c}"]]
                row.append(f"predictor {predictor}: {rm}, limit cycle {', '.join(cyc) or 'none'}")
            print(f"  lemniscate, 20 ms, {rate:g} Hz, {actuator}: " + "; ".join(row))
    print("  [aim: <= 10 mm RMSE, no limit cycle, ideal and motor]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
