"""``--config`` given several times: robot.toml and overlays on top of it, the later file winning.

``clmr calibrate ... --config robot.toml --config cal/calibrate-encoders.toml`` reads robot.toml, then
lays each overlay over it table by table (:func:`merge_tables`: a key of a later file replaces the
same key of an earlier one, sub-tables are merged key by key, keys only in the earlier file stay).
The option's value is a tuple of paths in the order given (None when it is not given: the command's
default); :func:`read_merged` reads them. The dispatcher (``jetson/cli.py``) gives the same option to
the commands that read their robot.toml through :func:`jetson.runtime.configuration.robot_config.
load_robot_config` only. This module imports nothing heavy: the dispatcher loads it for every
such command.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Sequence, Union  # a runtime alias: typing's Sequence on Python 3.8

from jetson.config import load_toml

ConfigPaths = Union[str, Path, Sequence[Union[str, Path]]]


def merge_tables(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict:
    """``base`` with ``over`` laid on top, sub-tables merged key by key."""
    out = dict(base)
    for k, v in over.items():
        both = isinstance(v, Mapping) and isinstance(out.get(k), Mapping)
        out[k] = merge_tables(out[k], v) if both else v
    return out


def as_paths(paths: ConfigPaths) -> list[Path]:
    """One path or several, as a list of paths."""
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def read_merged(paths: ConfigPaths) -> dict:
    """Each file read (a syntax error names its file), merged in order: the later wins."""
    doc: dict = {}
    for path in as_paths(paths):
        doc = merge_tables(doc, load_toml(path))
    return doc


def label(paths: ConfigPaths | None, default: str = "packaged") -> str:
    """The files for a report: ``robot.toml + cal/calibrate-encoders.toml`` (``default`` for None)."""
    return default if paths is None else " + ".join(str(p) for p in as_paths(paths))


class ConfigFiles(argparse.Action):
    """``--config FILE``, repeatable: the value is the tuple of the files in the order given."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        given = getattr(namespace, self.dest, None) or ()
        setattr(namespace, self.dest, (*given, Path(values)))


def add_config_argument(parser: argparse.ArgumentParser, help: str | None = None) -> None:
    """The repeatable ``--config`` (``help``: what the first file is and the default without one)."""
    what = help or "robot.toml (default: the packaged jetson/robot.toml)"
    parser.add_argument("--config", action=ConfigFiles, default=None, metavar="TOML",
                        help=f"{what}; repeat it to lay overlays on top, the later file winning "
                             "(e.g. --config robot.toml --config cal/calibrate-encoders.toml)")
