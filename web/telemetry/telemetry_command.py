"""``clmr telemetry tail|export|runs|prune``: read telemetry back from a Realtime Database.

    clmr telemetry tail --database-url http://127.0.0.1:9000              # the local database
    clmr telemetry export --out run.csv --database-url https://PROJECT.firebaseio.com \\
        --credentials service-account.json                                # a real project
    clmr telemetry export --out run.mcap                                  # for Foxglove (--format mcap)
    clmr telemetry prune --robot clmr-01 --older-than 7d                  # what would go; --yes deletes
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from jetson.config import ConfigError, from_mapping, load_toml

from .formats import FORMATS, FormatError, output_format, write_csv, write_jsonl, write_mcap
from .records import json_line, missing_samples, parse_duration, status_line, utc_text
from .source import SourceError, TelemetrySource, close, connect


def configure(parser: argparse.ArgumentParser) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--database-url", help="https://... (Firebase) or http://127.0.0.1:PORT (clmr rtdb); "
                                               "default http://127.0.0.1:9000")
    common.add_argument("--robot", help=f"robot id (default {TelemetrySource().robot})")
    common.add_argument("--credentials",
                        help="service-account JSON (default: $GOOGLE_APPLICATION_CREDENTIALS)")
    common.add_argument("--config", type=Path, help="TOML file with a [telemetry] table (same keys)")
    sub = parser.add_subparsers(dest="action", required=True)
    tail = sub.add_parser("tail", parents=[common], help="print the live status as it changes")
    tail.add_argument("--json", action="store_true", help="one JSON object per line")
    tail.add_argument("--count", type=int, default=0, help="stop after N updates (0: until Ctrl-C)")
    tail.add_argument("--timeout", type=float, default=0.0, help="stop after S seconds without an update")
    export = sub.add_parser("export", parents=[common], help="write one run's samples to a file")
    export.add_argument("--out", type=Path, required=True,
                        help="output file: .csv, .jsonl (one JSON object per line) or .mcap (Foxglove)")
    export.add_argument("--format", choices=FORMATS, default=None,
                        help="csv, jsonl or mcap (default: from the --out extension, which must match)")
    export.add_argument("--run", help="run id (default: the latest)")
    export.add_argument("--page", type=int, default=1000, help="samples per request (default 1000)")
    sub.add_parser("runs", parents=[common], help="list the runs with their sample counts")
    prune = sub.add_parser("prune", parents=[common],
                           help="delete the runs that started longer ago than --older-than (dry run "
                                "unless confirmed or --yes)")
    prune.add_argument("--older-than", required=True, metavar="DURATION",
                       help="age of the runs to delete: 90m, 12h, 7d, 2w (combinations: 1d12h)")
    prune.add_argument("--yes", action="store_true", help="delete without asking")


def _source(args: argparse.Namespace) -> TelemetrySource:
    table = dict(load_toml(args.config).get("telemetry", {})) if args.config else {}
    for key in ("database_url", "robot", "credentials"):
        value = getattr(args, key)
        if value is not None:
            table[key] = value
    return from_mapping(TelemetrySource, table, "telemetry")


def main(args: argparse.Namespace) -> int:
    try:
        if args.action == "export":
            args.format = output_format(args.format, args.out)
        source = _source(args)
        app = connect(source)
    except (ConfigError, SourceError, FormatError) as exc:
        print(f"clmr telemetry: {exc}", file=sys.stderr)
        return 2
    try:
        action = {"tail": _tail, "export": _export, "runs": _runs, "prune": _prune}[args.action]
        return action(app, source, args)
    except Exception as exc:  # firebase_admin.exceptions.FirebaseError and transport errors
        if type(exc).__module__.startswith(("firebase_admin", "requests", "google")):
            print(f"clmr telemetry: the database refused or could not be reached: {exc}{_hint(source, exc)}",
                  file=sys.stderr)
            return 1
        raise
    finally:
        close(app)


def _hint(source: TelemetrySource, exc: Exception) -> str:
    """What to do when a local database refuses the tools (firebase-admin's emulator credential)."""
    text = str(exc).lower()
    refused = "401" in text or "unauthorized" in text or "permission denied" in text or "auth token" in text
    if source.database_url.startswith("http://") and refused:
        return " (a local `clmr rtdb` lets the read-back tools in only when started with --allow-owner)"
    return ""


def _tail(app, source: TelemetrySource, args: argparse.Namespace) -> int:
    from .reader import StatusStream, StreamEnded

    stream = StatusStream(app, source.robot)
    print(f"listening to /robots/{source.robot}/status on {source.database_url}", file=sys.stderr, flush=True)
    shown = 0
    try:
        while not args.count or shown < args.count:
            record = stream.next(timeout=args.timeout or None)
            if record is None:
                print("clmr telemetry: no update", file=sys.stderr)
                break
            print(json_line(record) if args.json else status_line(record), flush=True)
            shown += 1
    except KeyboardInterrupt:
        pass
    except StreamEnded as exc:
        print(f"clmr telemetry: {exc}", file=sys.stderr)
        return 1
    finally:
        stream.close()
    return 0


def _export(app, source: TelemetrySource, args: argparse.Namespace) -> int:
    from . import reader

    if args.page < 1:
        print("clmr telemetry: --page must be at least 1", file=sys.stderr)
        return 2
    run = args.run
    if run is None:
        all_runs = reader.runs(app, source.robot)
        if not all_runs:
            print(f"clmr telemetry: robot {source.robot} has no runs", file=sys.stderr)
            return 2
        run = all_runs[-1]
    t0 = time.monotonic()
    rows = list(reader.samples(app, source.robot, run, page=args.page))
    if not rows:
        print(f"clmr telemetry: run {run} of {source.robot} has no samples", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    left_out = ""
    if args.format == "mcap":
        meta = {"robot": source.robot, "run": run, "source": "telemetry"}
        _, skipped = write_mcap(args.out, rows, reader.run_started_ms(app, source.robot, run), meta)
        left_out = f", {skipped} without a usable time left out" if skipped else ""
    elif args.format == "jsonl":
        write_jsonl(args.out, rows)
    else:
        write_csv(args.out, rows)
    gaps, step = missing_samples([row["i"] for row in rows])
    print(f"run {run}: {len(rows)} samples (i = {rows[0]['i']}..{rows[-1]['i']} every {step}, "
          f"{gaps} missing{left_out}) "
          f"-> {args.out} in {time.monotonic() - t0:.2f} s", file=sys.stderr)
    return 0


def _runs(app, source: TelemetrySource, args: argparse.Namespace) -> int:
    from . import reader

    for run in reader.runs(app, source.robot):
        meta = reader.run_meta(app, source.robot, run)
        count = reader.sample_count(app, source.robot, run)
        print(f"{run}  started {utc_text(meta.get('started_ms'))}  samples={count}")
    return 0


def _prune(app, source: TelemetrySource, args: argparse.Namespace) -> int:
    from . import reader

    try:
        age_s = parse_duration(args.older_than)
    except ValueError as exc:
        print(f"clmr telemetry: {exc}", file=sys.stderr)
        return 2
    cutoff = int(time.time() * 1000 - age_s * 1000)
    old = reader.old_runs(app, source.robot, cutoff)
    total = sum(n for _, _, n in old)
    for run, started, count in old:
        print(f"{run}  started {utc_text(started)}  samples={count}")
    print(f"{len(old)} runs of {source.robot} ({total} samples) started before {utc_text(cutoff)}",
          file=sys.stderr)
    if not old:
        return 0
    if not args.yes and not _confirmed(f"delete these {len(old)} runs ({total} samples)? [y/N] "):
        print("dry run: nothing deleted (confirm, or pass --yes)", file=sys.stderr)
        return 0
    for run, _, _ in old:
        reader.delete_run(app, source.robot, run)
    print(f"deleted {len(old)} runs ({total} samples) of {source.robot}", file=sys.stderr)
    return 0


def _confirmed(question: str) -> bool:
    """Ask on the terminal; no terminal (a script, CI) is a no."""
    if not sys.stdin.isatty():
        return False
    try:
        return input(question).strip().lower() in ("y", "yes")
    except EOFError:
        return False
