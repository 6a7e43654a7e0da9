"""The study's TOML spec: a base scenario, the distributions of what varies, and the study's own keys.

```toml
[study]                 # StudyConfig: seed, chunk, worst, stable_rmse
seed = 2026
[scenario]              # ScenarioConfig keys, exactly as `clmr sim --config` reads them
mode = "tracking"
[gains]                 # optional: the controller's gains, as `clmr sim --config`
[vary.delay_ms]         # one table per varied key: a ScenarioConfig key path
dist = "uniform"        # uniform (low, high), normal (mean, std, clipped to [low, high]),
low = 0.0               # log-uniform (low, high > 0), choice (values, optional weights)
high = 30.0
```

A varied key is a path into :class:`~sim.scenario.ScenarioConfig` (``rate_hz``,
``robot.m_c``, ``disturbance.amplitude``, ...): its allowed range is the field's own (one
definition, ``jetson.config.bounded``), and every value a distribution can give is checked
against it at load, with the same :class:`~jetson.config.ConfigError` that names the key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, get_type_hints

from jetson.config import ConfigError, bounded, from_mapping, load_toml
from jetson.control import gains_from_mapping
from sim.scenario import ScenarioConfig, load_scenario

DISTRIBUTIONS = ("uniform", "normal", "log-uniform", "choice")


@dataclass(frozen=True)
class StudyConfig:
    """The study itself (``[study]``): where the draws come from and how they are cut into batches."""

    seed: int = bounded(0, 0, 2**63 - 1, doc="root of every draw's parameters and seed (SeedSequence)")
    chunk: int = bounded(250, 1, 100000, doc="draws per vectorised batch (fixed by the spec, never by "
                         "the worker count: serial and distributed runs compute the same batches)")
    worst: int = bounded(10, 0, 1000, doc="worst draws listed in the report")
    stable_rmse: float = bounded(0.1, 0.0, 1e6, lo_open=True, unit="m",
                                 doc="a draw whose position RMSE exceeds this counts as unstable")
    physics: str = bounded("model", choices=("model", "mujoco"),
                           doc="the plant: the model engine's vectorised batches, or the MuJoCo car one draw "
                               "at a time (sim/physics/closed_loop.py: tracking, motors, sampled; slower)")


@dataclass(frozen=True)
class Uniform:
    low: float = bounded(0.0)
    high: float = bounded(1.0)


@dataclass(frozen=True)
class Normal:
    """Normal, clipped to ``[low, high]``."""

    mean: float = bounded(0.0)
    std: float = bounded(1.0, 0.0, None)
    low: float = bounded(-1.0)
    high: float = bounded(1.0)


@dataclass(frozen=True)
class LogUniform:
    low: float = bounded(1.0, 0.0, None, lo_open=True)
    high: float = bounded(2.0, 0.0, None, lo_open=True)


@dataclass(frozen=True)
class Choice:
    values: tuple = ()
    weights: tuple = ()


_CLASSES = {"uniform": Uniform, "normal": Normal, "log-uniform": LogUniform, "choice": Choice}
_REQUIRED = {"uniform": ("low", "high"), "normal": ("mean", "std", "low", "high"),
             "log-uniform": ("low", "high"), "choice": ("values",)}


@dataclass(frozen=True)
class Varied:
    """One varied key: its path in ScenarioConfig, its kind (float or int) and its distribution."""

    path: str
    kind: type
    dist: Any


@dataclass(frozen=True)
class Spec:
    study: StudyConfig
    scenario: ScenarioConfig
    gains: Any  # a gains dataclass, or None for the controller's defaults
    vary: tuple  # of Varied, sorted by path (the order of the spec's tables does not matter)
    source: dict  # the TOML as read (for the report)


def field_at(path: str) -> tuple:
    """``(type hint, metadata)`` of the ScenarioConfig field at dotted ``path``; ConfigError if none."""
    cls, hint, meta = ScenarioConfig, None, None
    for part in path.split("."):
        if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
            raise ConfigError(f"vary.{path}: {part!r} is not a table of [scenario]")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if part not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"vary.{path}: no such [scenario] key (known here: {known})")
        hint, meta = get_type_hints(cls)[part], fields[part].metadata
        cls = hint
    if hint not in (float, int) or not meta:
        raise ConfigError(f"vary.{path}: only a numeric [scenario] key can vary")
    return hint, meta


def _check_in_range(path: str, key: str, values, hint: type, meta) -> None:
    """Each value must lie in the field's range (the field's own ``bounded`` metadata)."""
    probe = dataclasses.make_dataclass("Probe", [(key, hint, dataclasses.field(default=0, metadata=meta))])
    for value in values:
        from_mapping(probe, {key: value}, f"vary.{path}")


def parse_distribution(path: str, table: Any) -> Varied:
    """One ``[vary.<path>]`` table, checked: its keys, its distribution, its values in the key's range."""
    hint, meta = field_at(path)
    where = f"vary.{path}"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table with dist = one of {', '.join(DISTRIBUTIONS)}")
    table = dict(table)
    name = table.pop("dist", None)
    if name not in _CLASSES:
        allowed = ", ".join(map(repr, DISTRIBUTIONS))
        raise ConfigError(f"{where}.dist = {name!r} is not allowed (one of {allowed})")
    missing = [k for k in _REQUIRED[name] if k not in table]
    if missing:
        raise ConfigError(f"{where}: dist = {name!r} needs {', '.join(missing)}")
    if name == "choice":
        dist = _choice(where, table)
        _check_in_range(path, "values", dist.values, hint, meta)
        if hint is int and any(v != int(v) for v in dist.values):
            raise ConfigError(f"{where}.values: an integer key takes integer values, got {list(dist.values)}")
        return Varied(path, hint, dist)
    for key in ("low", "high", "mean"):  # the raw TOML values: an integer key rejects 0.5 here
        if key in table:
            _check_in_range(path, key, [table[key]], hint, meta)
    dist = from_mapping(_CLASSES[name], table, where)
    if dist.low > dist.high:
        raise ConfigError(f"{where}: low = {dist.low} is above high = {dist.high}")
    return Varied(path, hint, dist)


def _choice(where: str, table: dict) -> Choice:
    unknown = sorted(set(table) - {"values", "weights"})
    if unknown:
        keys = ", ".join(f"{where}.{k}" for k in unknown)
        raise ConfigError(f"unknown key(s) {keys} (known: values, weights)")
    values, weights = table["values"], table.get("weights", [])
    if not isinstance(values, list) or not values or not all(_is_number(v) for v in values):
        raise ConfigError(f"{where}.values: expected a non-empty list of numbers, got {values!r}")
    if not isinstance(weights, list) or not all(_is_number(w) and w >= 0 for w in weights):
        raise ConfigError(f"{where}.weights: expected a list of numbers >= 0, got {weights!r}")
    if weights and (len(weights) != len(values) or sum(weights) <= 0):
        raise ConfigError(f"{where}.weights: need one weight per value and a positive sum, got {weights!r}")
    return Choice(tuple(values), tuple(float(w) for w in weights))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_spec(path: str) -> Spec:
    """Read and check a spec file (ConfigError naming the key on any bad value)."""
    data = load_toml(path)
    unknown = sorted(set(data) - {"study", "scenario", "gains", "vary"})
    if unknown:
        raise ConfigError(f"unknown table(s) {', '.join(unknown)} (known: study, scenario, gains, vary)")
    study = from_mapping(StudyConfig, data.get("study"), "study")
    scenario, gains = load_scenario(path)  # [scenario] and [gains] exactly as `clmr sim --config`
    scenario.hold_steps  # noqa: B018  (a rate that does not divide the step: a clear error now)
    if gains is not None:
        gains = gains_from_mapping(scenario.controller, gains, "gains")
    vary = data.get("vary", {})
    if not isinstance(vary, dict) or not vary:
        raise ConfigError("vary: the spec needs at least one [vary.<key>] table")
    varied = tuple(parse_distribution(path, vary[path]) for path in sorted(vary))
    if any(v.path == "seed" for v in varied):
        raise ConfigError("vary.seed: every draw has its own seed already (from study.seed)")
    if study.physics == "mujoco":
        check_mujoco(dict(data.get("scenario", {})), varied)
    return Spec(study, scenario, gains, varied, data)


def check_mujoco(table: dict, varied: tuple) -> None:
    """``study.physics = "mujoco"``: ConfigError naming every [scenario] key and every varied key the
    MuJoCo car cannot take (sim.physics.closed_loop: NOT_APPLICABLE, CONTRADICTED)."""
    from sim.physics.closed_loop import CONTRADICTED, NOT_APPLICABLE, refused_in_table
    from sim.physics.factory import require_engine

    bad = refused_in_table(table)
    bad += [f"vary.{v.path}" for v in varied if v.path.split(".")[0] in NOT_APPLICABLE]
    for v in varied:  # a numeric key whose contradicting value a draw could give (rate_hz = 0)
        value, d = CONTRADICTED.get(v.path), v.dist
        if value is not None and (getattr(d, "low", None) == value or value in getattr(d, "values", ())):
            bad.append(f"vary.{v.path} = {value!r}")
    if bad:
        raise ConfigError(f"study.physics = 'mujoco': {', '.join(bad)} cannot apply to the MuJoCo car (its "
                          "own step and battery, its true state read; sim/physics/closed_loop.py)")
    require_engine("mujoco")
