"""Running the draws: the same batches serially or on Dask distributed, with the same numbers.

The draws are cut into consecutive chunks of ``study.chunk`` (the spec's, never the worker
count's); a chunk is one task. Inside it, draws that share the values of the keys the engine
cannot take per run (e.g. the control rate) form one vectorised :func:`sim.engine.simulate`
batch, in the order of first appearance. numpy's SIMD kernels may round differently with the
array length, so equal results need equal batches: the serial run computes these very chunks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from sim.robustness.sampling import Draws
from sim.scenario import ScenarioConfig


def _per_run_names() -> dict:
    """Varied key path -> the engine's ``per_run`` name, for the keys it takes as (N,) arrays in one
    batch: the plant's scales (``plant.m_c`` -> ``m_c``) and the realism options (``delay_ms``).
    Every other varied key is per batch: its draws are grouped by value."""
    from sim.actuator import PLANT_KEYS
    from sim.engine import REALISM_KEYS

    return {**{f"plant.{k}": k for k in PLANT_KEYS}, **{k: k for k in REALISM_KEYS}}


PER_RUN = _per_run_names()


@dataclass(frozen=True)
class Chunk:
    """One task: draws ``start .. start + len(seeds) - 1``."""

    start: int
    seeds: tuple
    values: dict  # path -> tuple of values, one per draw of the chunk


@dataclass(frozen=True)
class ChunkResult:
    start: int
    metrics: dict  # metric key -> list, one per draw of the chunk, in draw order
    wall_s: float


def chunks(draws: Draws, size: int) -> list:
    """Consecutive chunks of ``size`` draws (the last one shorter)."""
    out = []
    for start in range(0, draws.n, size):
        stop = min(start + size, draws.n)
        out.append(Chunk(start, draws.seeds[start:stop],
                         {p: v[start:stop] for p, v in draws.values.items()}))
    return out


def replaced(cfg, path: str, value):
    """``cfg`` with the field at dotted ``path`` set to ``value`` (nested frozen dataclasses)."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(cfg, **{head: value})
    return dataclasses.replace(cfg, **{head: replaced(getattr(cfg, head), rest, value)})


def groups(chunk: Chunk) -> list:
    """Index lists of the draws of ``chunk`` that share their per-batch values (first-seen order)."""
    keys = sorted(p for p in chunk.values if p not in PER_RUN)
    found: dict = {}
    for i in range(len(chunk.seeds)):
        found.setdefault(tuple(chunk.values[p][i] for p in keys), []).append(i)
    return list(found.values())


def batches(base: ScenarioConfig, chunk: Chunk) -> Iterator:
    """``(cfg, seeds, per_run, index)`` of each batch of ``chunk``: ``cfg`` carries the group's
    per-batch values, ``per_run`` the engine's (N,) arrays, ``index`` the draws' places in the chunk."""
    for idx in groups(chunk):
        cfg, per_run = base, {}
        for path, vals in chunk.values.items():
            if path in PER_RUN:
                per_run[PER_RUN[path]] = np.asarray([vals[i] for i in idx])
            else:
                cfg = replaced(cfg, path, vals[idx[0]])
        yield cfg, [chunk.seeds[i] for i in idx], per_run, idx


def run_chunk(base: ScenarioConfig, gains, chunk: Chunk, physics: str = "model") -> ChunkResult:
    """Simulate one chunk: one vectorised batch per group of per-batch values (``physics = "mujoco"``:
    each draw alone against the MuJoCo car, :func:`sim.physics.closed_loop.simulate_mujoco`)."""
    from sim.engine import simulate

    t0 = time.perf_counter()
    n = len(chunk.seeds)
    merged: dict = {}
    if physics == "mujoco":
        from sim.physics.closed_loop import simulate_mujoco

        for i, seed in enumerate(chunk.seeds):
            cfg = dataclasses.replace(base, seed=seed)
            for path, vals in chunk.values.items():
                cfg = replaced(cfg, path, vals[i])
            for key, v in simulate_mujoco(cfg, gains=gains).metrics.items():
                merged.setdefault(key, [None] * n)[i] = v
        return ChunkResult(chunk.start, merged, time.perf_counter() - t0)
    for cfg, seeds, per_run, idx in batches(base, chunk):
        res = simulate(cfg, seeds=seeds, gains=gains, **({"per_run": per_run} if per_run else {}))
        for key, vals in res.metrics.items():
            col = merged.setdefault(key, [None] * n)
            for i, v in zip(idx, vals, strict=True):
                col[i] = v
    return ChunkResult(chunk.start, merged, time.perf_counter() - t0)


def run_one(base: ScenarioConfig, gains, draws: Draws, i: int, physics: str = "model") -> dict:
    """Draw ``i`` alone through the engine's float path (one run, no batch): its metrics."""
    from sim.engine import simulate

    if physics == "mujoco":  # every draw runs alone there: its chunk's own run
        one = Chunk(i, (draws.seeds[i],), {p: (v,) for p, v in draws.row(i).items()})
        return {k: v[0] for k, v in run_chunk(base, gains, one, physics).metrics.items()}
    cfg, per_run = dataclasses.replace(base, seed=draws.seeds[i]), {}
    for path, value in draws.row(i).items():
        if path in PER_RUN:
            per_run[PER_RUN[path]] = value
        else:
            cfg = replaced(cfg, path, value)
    return simulate(cfg, gains=gains, per_run=per_run or None).metrics


def merge(results: list, n: int) -> dict:
    """Metric key -> list over all ``n`` draws, from chunk results in any order."""
    out: dict = {}
    for r in sorted(results, key=lambda r: r.start):
        for key, vals in r.metrics.items():
            out.setdefault(key, []).extend(vals)
    if any(len(v) != n for v in out.values()):
        raise RuntimeError("chunk results do not cover the draws")
    return out


def run_serial(base: ScenarioConfig, gains, plan: list, progress: Callable[[int], object] = lambda n: None,
               physics: str = "model") -> list:
    """Every chunk in this process, in order."""
    out = []
    for chunk in plan:
        out.append(run_chunk(base, gains, chunk, physics))
        progress(len(chunk.seeds))
    return out


def run_distributed(client, base: ScenarioConfig, gains, plan: list,
                    progress: Callable[[int], object] = lambda n: None, physics: str = "model") -> list:
    """Every chunk as one task on a Dask ``client``; results as they complete."""
    from distributed import as_completed

    # the scenario travels with each task (a few kB): no scattered data whose hash-named key a
    # previous study's release could drop under this one
    futures = [client.submit(run_chunk, base, gains, chunk, physics, pure=False) for chunk in plan]
    out = []
    for fut in as_completed(futures):
        res = fut.result()
        out.append(res)
        progress(len(res.metrics["diverged"]))
    return out


@contextlib.contextmanager
def client(address: str | None, workers: int) -> Iterator:
    """A Dask client: of the running scheduler at ``address``, else of a LocalCluster of ``workers``
    single-threaded processes (closed on exit)."""
    from distributed import Client, LocalCluster

    if address:
        with Client(address, timeout="10s") as c:
            yield c
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as c:
        yield c
