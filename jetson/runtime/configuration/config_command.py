"""``clmr config show|diff|merge``: the robot's configuration as the runtime reads it, two of them
compared, overlays merged into a robot.toml (its comments kept: :mod:`config_write`).

    clmr config show --config /etc/clmr/robot.toml             # every key in force, defaults included
    clmr config show --config robot.toml --config overlay.toml  # several files: the later wins
    clmr config diff robot.toml other.toml                     # the keys in force that differ
    clmr config merge /etc/clmr/robot.toml calibrate-encoders.toml calibrate-steering.toml --write

``merge`` prints the diff; with ``--write`` it writes the file (a dated backup beside it), only if
the result loads (every key known and in range). Exit status: 0 done (``diff``: no difference), 1 a
difference (``diff``), 2 a config error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jetson.config import ConfigError, load_toml, to_mapping
from jetson.runtime.configuration.config_files import add_config_argument, merge_tables, read_merged
from jetson.runtime.configuration.config_write import write_merged
from jetson.runtime.configuration.robot_config import RobotConfig, robot_config
from jetson.runtime.configuration.settings import check_sections


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    show = sub.add_parser("show", help="every key in force (defaults included), as TOML")
    add_config_argument(show)
    diff = sub.add_parser("diff", help="the keys in force that differ between two configs")
    diff.add_argument("a", type=Path)
    diff.add_argument("b", type=Path)
    merge = sub.add_parser("merge", help="overlays merged into a robot.toml (comments kept)")
    merge.add_argument("base", type=Path, help="the robot.toml to merge into")
    merge.add_argument("overlays", type=Path, nargs="+", help="overlays, in order (the later wins)")
    merge.add_argument("--write", action="store_true", help="write the result (a dated backup beside it)")


def effective(cfg: RobotConfig) -> dict[str, Any]:
    """Every section in force, defaults included, as plain TOML-able values."""
    out: dict[str, Any] = {"robot": to_mapping(cfg.robot), "tracking": to_mapping(cfg.tracking),
                           "motors": to_mapping(cfg.motors), "encoders": to_mapping(cfg.encoders)}
    out.update(to_mapping(cfg.runtime))
    out["controller"] = {"name": cfg.controller, "predictor": cfg.predictor}
    return out


def flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``section.key`` -> value."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _load(paths: Any) -> RobotConfig:
    doc = read_merged(paths)
    check_sections(doc)
    return robot_config(doc)


def _toml(d: Mapping[str, Any]) -> str:
    import tomlkit

    return tomlkit.dumps(_plain(d))


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def main(args: argparse.Namespace) -> int:
    try:
        if args.action == "show":
            print(_toml(effective(_load(args.config))), end="")
            return 0
        if args.action == "diff":
            a, b = flat(effective(_load(args.a))), flat(effective(_load(args.b)))
            changed = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            for k in changed:
                print(f"{k}: {a.get(k)!r} -> {b.get(k)!r}")
            return 1 if changed else 0
        overlay: dict[str, Any] = {}
        for path in args.overlays:  # each checked alone first: the error names its file
            doc = load_toml(path)
            check_sections(doc)
            overlay = merge_tables(overlay, doc)
        diff, backup = write_merged(args.base, overlay, dry_run=not args.write)
        print(diff or f"{args.base}: no change", end="" if diff else "\n")
        if args.write and diff:
            print(f"written: {args.base}" + (f" (the previous one: {backup})" if backup else ""))
        elif diff:
            print("(not written: give --write)")
        return 0
    except ConfigError as exc:
        print(f"clmr config: {exc}", file=sys.stderr)
        return 2

