"""The files ``clmr telemetry export`` writes: CSV, JSON lines, MCAP. The format and the file's
extension must agree; the MCAP file uses the run log's channels (:mod:`jetson.runtime.logs.log_schemas`).

The telemetry carries no reference heading (``theta_r``), so an export has no ``/pose/reference``
(``foxglove.PoseInFrame`` wants a number there): the reference's positions while armed are drawn as
``/path/reference`` instead, the line the run log draws from the trajectory."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from jetson.runtime.logs.mcap_log import PATH_MAX_POINTS, write_records
from protocol.flags import RunMode, StopReason

from .records import code_name, csv_cell, header_for, json_line

EXTENSIONS = {"csv": ".csv", "jsonl": ".jsonl", "mcap": ".mcap"}
FORMATS = tuple(EXTENSIONS)
# telemetry sample keys that name a cycles.csv column differently
TO_COLUMN = {"deadline_misses": "missed"}
MAX_T_S = 0xFFFFFFFF / 1000.0  # a sample's time is a u32 of ms on the wire
LATEST_START_MS = 4_102_444_800_000  # 2100-01-01: a run's start beyond it is not believed
PATH_STEP_M = 0.005  # the reference path's points at least this far apart


class FormatError(ValueError):
    """The output file and the format do not agree."""


def output_format(fmt: str | None, out: Path) -> str:
    """The format to write ``out`` in: ``fmt``, or the one its extension names; FormatError when
    they disagree or the extension names none."""
    ext = out.suffix.lower()
    if fmt is None:
        for name, e in EXTENSIONS.items():
            if ext == e:
                return name
        choices = ", ".join(EXTENSIONS.values())
        raise FormatError(f"--out {out.name}: the extension names no format ({choices}); give --format")
    if fmt not in EXTENSIONS:
        raise FormatError(f"--format {fmt}: choose from {', '.join(FORMATS)}")
    if ext != EXTENSIONS[fmt]:
        raise FormatError(f"--out {out.name} does not match --format {fmt} (a {fmt} file ends in "
                          f"{EXTENSIONS[fmt]})")
    return fmt


def write_csv(out: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    header = header_for(rows)
    with out.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for row in rows:
            writer.writerow([csv_cell(row.get(k)) for k in header])


def write_jsonl(out: Path, rows: Iterable[Mapping[str, Any]]) -> None:
    with out.open("w", encoding="utf-8") as fh:
        for row in rows:
            fh.write(json_line(row) + "\n")


def _time(row: Mapping[str, Any]) -> float:
    t = row.get("t")
    return float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else math.nan


def cycle_rows(samples: Iterable[Mapping[str, Any]]) -> tuple[list[dict], int]:
    """Samples as records by cycles.csv column name, and how many were left out: a sample without a
    time ``t`` the telemetry can carry (0 to 2^32 ms), or earlier than the one before (the log's
    times only go forward)."""
    rows, skipped, last = [], 0, 0.0
    for s in samples:
        t = _time(s)
        if not last <= t <= MAX_T_S:  # NaN fails too
            skipped += 1
            continue
        last = t
        rows.append({TO_COLUMN.get(k, k): v for k, v in s.items()})
    return rows, skipped


def mode_events(rows: Iterable[Mapping[str, Any]]) -> list[tuple[float, str, str]]:
    """``(t, mode, reason)`` at each change of the samples' mode or stop reason (protocol codes, named)."""
    out, last = [], None
    for row in rows:
        if "mode" not in row and "reason" not in row:
            continue
        event = (code_name(RunMode, row.get("mode")), code_name(StopReason, row.get("reason")))
        if event != last:
            out.append((_time(row), *event))
            last = event
    return out


def _finite(v: Any) -> float | None:
    """``v`` as a float if it is a finite number (not a bool), else None."""
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def reference_path(rows: Iterable[Mapping[str, Any]]) -> list[tuple[float, float]]:
    """The reference's ``(x_r, y_r)`` of the armed samples (a disarmed one holds the last value, or 0),
    points at least :data:`PATH_STEP_M` apart, at most ``PATH_MAX_POINTS`` (evenly thinned)."""
    pts: list[tuple[float, float]] = []
    for row in rows:
        x, y = _finite(row.get("x_r")), _finite(row.get("y_r"))
        if row.get("armed") is not True or x is None or y is None:
            continue
        if not pts or math.hypot(x - pts[-1][0], y - pts[-1][1]) >= PATH_STEP_M:
            pts.append((x, y))
    if len(pts) > PATH_MAX_POINTS:
        step = len(pts) / (PATH_MAX_POINTS - 1)
        pts = [pts[min(len(pts) - 1, round(i * step))] for i in range(PATH_MAX_POINTS - 1)] + [pts[-1]]
    return pts


def write_mcap(out: Path, samples: Sequence[Mapping[str, Any]], started_ms: int | None,
               metadata: Mapping[str, str]) -> tuple[dict[str, int], int]:
    """The run's samples as MCAP on the run log's channels (a value telemetry does not carry is
    ``null`` on a ``clmr.*`` channel; no ``/pose/reference``, see above), the mode changes on
    ``/events``, the reference's path (:func:`reference_path`) on ``/path/reference``; times are
    ``started_ms`` (0 if unknown or past 2100) + ``t``. Returns the message count per topic and the
    samples left out (:func:`cycle_rows`)."""
    rows, skipped = cycle_rows(samples)
    start_ns = 0  # unknown or past 2100: the times count from 0
    if started_ms is not None and 0 <= started_ms <= LATEST_START_MS:
        start_ns = int(started_ms) * 1_000_000
    counts = write_records(out, rows, start_ns, mode_events(rows), metadata, reference_path(rows) or None)
    return counts, skipped
