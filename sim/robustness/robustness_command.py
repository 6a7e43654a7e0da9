"""``clmr robustness``: a Monte Carlo robustness study from a TOML spec, on Dask distributed.

Draws come from the spec's seed alone, and are cut into batches by the spec alone, so the serial
run (``--serial``), a local cluster (the default) and a running scheduler (``--scheduler``) give
the same numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from jetson.config import ConfigError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spec", required=True, metavar="FILE",
                        help="TOML spec: [study], [scenario], [gains], [vary.<key>] (sim/README.md)")
    parser.add_argument("--draws", type=int, required=True, metavar="N", help="number of draws")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="report folder: report.md, summary.json, draws.csv, figures/")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a running Dask scheduler (e.g. tcp://10.0.0.5:8786); default: a LocalCluster")
    where.add_argument("--serial", action="store_true", help="no Dask: every batch in this process")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="LocalCluster worker processes (default: the CPUs this process may use)")
    parser.add_argument("--json", action="store_true", help="print the aggregate as one JSON object")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def preflight(spec, plan: list) -> None:
    """Every distinct batch configuration simulated for one step: a value the engine refuses (a
    rate that does not divide the step, an option that needs a sampled controller) is a spec
    error now, not a traceback from a worker later."""
    from sim.engine import simulate
    from sim.robustness.execution import PER_RUN, batches

    seen = set()
    for chunk in plan:
        for cfg, seeds, per_run, idx in batches(spec.scenario, chunk):
            one = {k: v[:1] for k, v in per_run.items()}
            key = (cfg, tuple(sorted(per_run)))
            if key in seen:
                continue
            seen.add(key)
            try:
                cfg.hold_steps  # noqa: B018
                if spec.study.physics == "mujoco":
                    preflight_mujoco(spec, cfg, first=len(seen) == 1)
                    continue
                simulate(dataclasses.replace(cfg, duration=cfg.dt), seeds=seeds[:1], gains=spec.gains,
                         per_run=one or None)
            except (ValueError, TypeError) as exc:
                where = ", ".join(f"vary.{p} = {v[idx[0]]}" for p, v in chunk.values.items()
                                  if p not in PER_RUN)
                raise ConfigError(f"{where or 'scenario'}: {exc}") from None


def preflight_mujoco(spec, cfg, first: bool) -> None:
    """``study.physics = "mujoco"``: the draws' control rate divides the step (their per-batch values
    in ``cfg``); the first draw's car built and stepped once (an MJCF the car refuses: now)."""
    from sim.physics.closed_loop import sampled, simulate_mujoco

    sampled(cfg).hold_steps  # noqa: B018
    if first:
        simulate_mujoco(dataclasses.replace(cfg, duration=cfg.dt), gains=spec.gains)


def main(args) -> int:
    from sim.robustness import execution
    from sim.robustness.report import write_report
    from sim.robustness.sampling import draw
    from sim.robustness.spec import load_spec
    from sim.robustness.summary import aggregate

    try:
        if args.draws < 1:
            raise ConfigError(f"--draws must be >= 1, got {args.draws}")
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {args.workers}")
        spec = load_spec(args.spec)
        draws = draw(spec, args.draws)
        plan = execution.chunks(draws, spec.study.chunk)
        preflight(spec, plan)
    except (ConfigError, ValueError) as exc:
        print(f"clmr robustness: {exc}", file=sys.stderr)
        return 2
    from tqdm import tqdm

    t0 = time.perf_counter()  # the cluster's start included: what the user waits for
    with contextlib.ExitStack() as stack:
        if args.serial:
            where, client = "serial", None
        else:
            workers = args.workers or _cpus()
            where = (f"Dask scheduler {args.scheduler}" if args.scheduler
                     else f"Dask LocalCluster ({workers} workers)")
            try:  # an unreachable scheduler is an OSError (one line, exit 1 by the dispatcher)
                client = stack.enter_context(execution.client(args.scheduler, workers))
            except ValueError as exc:
                print(f"clmr robustness: --scheduler {args.scheduler!r}: {exc}", file=sys.stderr)
                return 2
        bar = stack.enter_context(tqdm(total=draws.n, desc="clmr robustness", unit="draw",
                                       disable=args.no_progress, file=sys.stderr))
        physics = spec.study.physics
        if client is None:
            results = execution.run_serial(spec.scenario, spec.gains, plan, bar.update, physics)
        else:
            results = execution.run_distributed(client, spec.scenario, spec.gains, plan, bar.update, physics)
    if physics == "mujoco":
        where += ", the MuJoCo plant"
    wall = time.perf_counter() - t0
    metrics = execution.merge(results, draws.n)
    summary = aggregate(draws, metrics, spec.study, wall, where)
    summary["spec"] = str(args.spec)
    out = Path(args.out)
    write_report(out, str(args.spec), draws, metrics, summary, spec.study.stable_rmse)
    summary["report"] = str(out / "report.md")
    if args.json:
        json.dump(summary, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        q = summary["rmse_xy"]
        mm = "n/a" if q["median"] is None else f"{q['median'] * 1e3:.3g} mm (p90 {q['p90'] * 1e3:.3g} mm)"
        print(f"{draws.n} draws, {where}: {summary['wall_s']} s ({summary['draws_per_s']} draws/s)")
        print(f"  stable {summary['stable_fraction']:.1%}, diverged {summary['diverged_fraction']:.1%}, "
              f"position RMSE median {mm}")
        print(f"  report: {summary['report']}")
    return 0
