"""Telemetry records as the tools see them: column order, sample keys, rows. Pure functions."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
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


def sample_key(index: int) -> str:
    """Database key of a sample index (zero-padded to 10 digits)."""
    return f"{index:010d}"


def ordered_samples(value: Any) -> list[dict]:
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
