"""The config loader: ranges, types, unknown keys, nested tables, TOML errors."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest
from hypothesis import given
from hypothesis import strategies as st

from jetson.config import ConfigError, bounded, from_mapping, load_toml

pytestmark = pytest.mark.unit


@dataclass(frozen=True)
class Inner:
    rate_hz: float = bounded(100.0, 1.0, 1000.0, unit="Hz")


@dataclass(frozen=True)
class Outer:
    wheelbase: float = bounded(0.2, 0.0, None, lo_open=True, unit="m")
    count: int = bounded(3, 1, 10)
    mode: str = bounded("paper", choices=("paper", "tracking"))
    armed: bool = bounded(False)
    loop: Inner = field(default_factory=Inner)


def test_defaults_and_values():
    cfg = from_mapping(Outer, {"wheelbase": 1, "loop": {"rate_hz": 500}})
    assert cfg.wheelbase == 1.0 and isinstance(cfg.wheelbase, float)
    assert cfg.loop.rate_hz == 500.0
    assert cfg.count == 3 and cfg.mode == "paper"


@pytest.mark.parametrize(
    "table, words",
    [
        ({"wheelbase": 0}, ["wheelbase", "0 < value", "m"]),
        ({"wheelbase": math.nan}, ["wheelbase", "finite"]),
        ({"wheelbase": math.inf}, ["wheelbase", "finite"]),
        ({"count": 11}, ["count", "<= 10"]),
        ({"count": 2.5}, ["count", "integer"]),
        ({"mode": "fast"}, ["mode", "'paper'"]),
        ({"armed": 1}, ["armed", "true or false"]),
        ({"wheelbase": "long"}, ["wheelbase", "number"]),
        ({"colour": "red"}, ["colour", "known"]),
        ({"loop": {"rate_hz": 0.5}}, ["loop.rate_hz", "1.0 <= value <= 1000.0 Hz"]),
        ({"loop": {"rate": 5}}, ["loop.rate"]),
        ({"loop": 5}, ["loop", "table"]),
    ],
)
def test_bad_values_name_key_and_range(table, words):
    with pytest.raises(ConfigError) as err:
        from_mapping(Outer, table)
    for w in words:
        assert w in str(err.value)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_is_accepted_only_inside_its_range(x):
    try:
        cfg = from_mapping(Inner, {"rate_hz": x})
    except ConfigError:
        assert not (1.0 <= x <= 1000.0)
    else:
        assert 1.0 <= x <= 1000.0 and cfg.rate_hz == x  # accepted as given, never clamped


def test_load_toml_errors_name_the_file(tmp_path):
    bad = tmp_path / "robot.toml"
    bad.write_text("wheelbase = = 3\n")
    with pytest.raises(ConfigError, match="robot.toml"):
        load_toml(bad)
    with pytest.raises(ConfigError, match="no such config file"):
        load_toml(tmp_path / "missing.toml")
    good = tmp_path / "ok.toml"
    good.write_text("wheelbase = 0.3\n[loop]\nrate_hz = 200\n")
    assert from_mapping(Outer, load_toml(good)).loop.rate_hz == 200.0
