"""Draws: each draw's parameters and simulation seed, from the study's seed alone.

Draw ``i`` has its own generator, ``default_rng(SeedSequence(study.seed).spawn(N)[i])``, which is
``SeedSequence(study.seed, spawn_key=(i,))`` whatever ``N``: a draw is the same in a study of 10
draws and of 10,000, and can be rerun alone. Its first number is the run's seed (the disturbance's
and the sensors' random sequences), then one value per varied key in the order of the keys' names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.robustness.spec import Choice, LogUniform, Normal, Spec, Uniform, Varied

SEED_SPAN = 2**63  # ScenarioConfig.seed's range


@dataclass(frozen=True)
class Draws:
    """``n`` draws: ``seeds[i]`` and ``values[path][i]`` (Python floats or ints)."""

    seeds: tuple
    values: dict  # path -> tuple of n values

    @property
    def n(self) -> int:
        return len(self.seeds)

    def row(self, i: int) -> dict:
        """Draw ``i``'s varied values by path."""
        return {path: vals[i] for path, vals in self.values.items()}


def draw_value(rng: np.random.Generator, var: Varied):
    """One value of ``var`` (an int for an integer key)."""
    d = var.dist
    if isinstance(d, Choice):
        p = np.asarray(d.weights) / sum(d.weights) if d.weights else None
        x = d.values[int(rng.choice(len(d.values), p=p))]
    elif isinstance(d, Uniform):
        if var.kind is int:
            return int(rng.integers(int(d.low), int(d.high), endpoint=True))
        x = rng.uniform(d.low, d.high)
    elif isinstance(d, Normal):
        x = min(max(rng.normal(d.mean, d.std), d.low), d.high)
    elif isinstance(d, LogUniform):
        x = min(max(math.exp(rng.uniform(math.log(d.low), math.log(d.high))), d.low), d.high)
    else:  # pragma: no cover - the spec admits no other
        raise TypeError(f"unknown distribution {d!r}")
    return int(round(x)) if var.kind is int else float(x)


def draw(spec: Spec, n: int) -> Draws:
    """The first ``n`` draws of ``spec``."""
    seeds: list[int] = []
    cols: dict[str, list[float | int]] = {v.path: [] for v in spec.vary}
    for child in np.random.SeedSequence(spec.study.seed).spawn(n):
        rng = np.random.default_rng(child)
        seeds.append(int(rng.integers(SEED_SPAN)))
        for var in spec.vary:
            cols[var.path].append(draw_value(rng, var))
    return Draws(tuple(seeds), {path: tuple(vals) for path, vals in cols.items()})
