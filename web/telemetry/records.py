"""Telemetry records as the tools see them: column order, sample keys, rows. Pure functions."""

from __future__ import annotations

import datetime
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from enum import IntEnum
from typing import Any

from protocol import TelemetryControl, TelemetryState
from protocol.flags import RunMode, StopReason
from protocol.messages import spec_of

_RENAMED = {"battery_mv": "battery_v"}   # the forwarder publishes SI units


def columns() -> list[str]:
    """Sample keys in a reader-friendly order, from the protocol's telemetry table."""
    state = [f.name for f in spec_of(TelemetryState).fields if f.name not in ("sample", "t_ms")]
    control = [_RENAMED.get(f.name, f.name) for f in spec_of(TelemetryControl).fields if f.name != "sample"]
    return ["i", "t", *state, *control, "armed", "estop"]


def ordered_samples(value: Any) -> list[Mapping[str, Any]]:
    """A samples node (object keyed by sample key; a REST reply may also be a list) in index order."""
    if isinstance(value, Mapping):
        items = [v for _, v in sorted(value.items())]
    elif isinstance(value, list):
        items = [v for v in value if v is not None]
    else:
        return []
    return [v for v in items if isinstance(v, Mapping)]


def header_for(samples: Iterable[Mapping[str, Any]]) -> list[str]:
    """The known columns, then any other key found in the samples (sorted)."""
    known = columns()
    extra = sorted({k for s in samples for k in s} - set(known))
    return known + extra


def csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float) and not math.isfinite(value):
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def code_name(codes: type[IntEnum], value: Any) -> str:
    """Lower-case name of a code field (``mode``: RunMode, ``reason``: StopReason), e.g. ``tripped``;
    an unknown code as its number (a newer runtime), a missing or non-integer value as ``-``."""
    if not isinstance(value, int) or isinstance(value, bool):
        return "-"
    try:
        return codes(value).name.lower()
    except ValueError:
        return str(value)


def status_line(status: Mapping[str, Any]) -> str:
    """One human line of a status record (the latest sample)."""
    def num(key: str, fmt: str) -> str:
        v = status.get(key)
        return format(v, fmt) if isinstance(v, (int, float)) and not isinstance(v, bool) else "-"
    flags = [name for name in ("armed", "estop") if status.get(name)]
    return (f"run {status.get('run', '-')} i={status.get('i', '-')} t={num('t', '.2f')}s "
            f"x={num('x', '.3f')} y={num('y', '.3f')} theta={num('theta', '.3f')} v={num('v', '.3f')} "
            f"e_v={num('e_v', '.4f')} e_omega={num('e_omega', '.4f')} "
            f"T=({num('torque_drive', '.3f')},{num('torque_steer', '.3f')}) "
            f"battery={num('battery_v', '.2f')}V mode={code_name(RunMode, status.get('mode'))} "
            f"reason={code_name(StopReason, status.get('reason'))} {' '.join(flags) or 'disarmed'}")


def json_line(record: Mapping[str, Any]) -> str:
    return json.dumps(record, separators=(",", ":"), sort_keys=False)


def index_step(indices: Sequence[int]) -> int:
    """The spacing of a run's sample indices: the greatest common divisor of the gaps between
    consecutive ones (the runtime sends every ``telemetry_every``-th cycle, the forwarder may keep
    every ``keep_every``-th sample; a lost sample only makes one gap a multiple of it). 1 when
    there are fewer than two distinct indices."""
    step = 0
    for a, b in zip(indices, indices[1:], strict=False):
        if b > a:
            step = math.gcd(step, b - a)
    return step or 1


def missing_samples(indices: Sequence[int]) -> tuple[int, int]:
    """``(missing, step)``: samples absent between the first and the last index at the run's step."""
    if not indices:
        return 0, 1
    step = index_step(indices)
    return (indices[-1] - indices[0]) // step + 1 - len(set(indices)), step


def utc_text(ms: Any) -> str:
    """A wall-clock time in ms as ``2026-12-17 10:30:00 UTC``; ``-`` when not a number."""
    if not isinstance(ms, (int, float)) or isinstance(ms, bool) or not math.isfinite(ms):
        return "-"
    return datetime.datetime.fromtimestamp(ms / 1000, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_duration(text: str) -> float:
    """``90s``, ``30m``, ``12h``, ``7d``, ``2w`` (or combinations: ``1d12h``) -> seconds (> 0)."""
    parts = re.fullmatch(r"(?:\d+(?:\.\d+)?[smhdw])+", text.strip().lower())
    if not parts:
        raise ValueError(f"duration {text!r}: expected a number with a unit s, m, h, d or w (e.g. 7d, 12h)")
    total = sum(float(n) * _UNITS[u] for n, u in re.findall(r"(\d+(?:\.\d+)?)([smhdw])", text.lower()))
    if total <= 0:
        raise ValueError(f"duration {text!r} must be longer than zero")
    return total
