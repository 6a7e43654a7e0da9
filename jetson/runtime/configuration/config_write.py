"""Writing robot.toml: an overlay merged into the file with its comments and layout kept (tomlkit),
checked before anything is written, a dated backup beside it, the change shown as a diff.

The way PX4's and ArduPilot's ``param set`` and save work, for a TOML file a person also edits by
hand: ``clmr calibrate ... --write /etc/clmr/robot.toml`` and ``clmr config merge BASE OVERLAY
--write`` go through :func:`write_merged`. The merged document must load as a robot config
(:func:`jetson.runtime.configuration.robot_config.robot_config`: every key known, every value in its
range), or nothing is written and the error names the key. The file is replaced atomically (a
temporary file beside it, fsync'd, renamed) after the old one is copied to
``<name>.<UTC time>.bak``.
"""

from __future__ import annotations

import difflib
import os
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from jetson.config import ConfigError


def _tomlkit() -> Any:
    try:
        import tomlkit
    except ImportError:
        raise ConfigError("writing robot.toml keeps its comments with tomlkit: pip install tomlkit") from None
    return tomlkit


def merged_text(text: str, overlay: Mapping[str, Any]) -> str:
    """``text`` (a TOML document) with ``overlay``'s keys set: nested mappings are tables (made where
    missing), every other value replaces the key's; comments, order and layout kept."""
    tk = _tomlkit()
    doc = tk.parse(text)

    def put(table: Any, updates: Mapping[str, Any]) -> None:
        for key, value in updates.items():
            if isinstance(value, Mapping):
                if key not in table or not isinstance(table[key], Mapping):
                    table[key] = tk.table()
                put(table[key], value)
            else:
                table[key] = value

    put(doc, overlay)
    return tk.dumps(doc)


def unified_diff(old: str, new: str, path: str) -> str:
    """The change as a unified diff ('' when there is none)."""
    return "".join(difflib.unified_diff(old.splitlines(keepends=True), new.splitlines(keepends=True),
                                        fromfile=f"{path} (before)", tofile=f"{path} (after)"))


def check_loads(text: str, where: str) -> None:
    """ConfigError naming the key unless ``text`` loads as a robot config."""
    from jetson.config import tomllib
    from jetson.runtime.configuration.robot_config import robot_config
    from jetson.runtime.configuration.settings import check_sections

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not TOML after the merge: {exc}") from None
    check_sections(doc)
    robot_config(doc)


def write_merged(path: Path, overlay: Mapping[str, Any], *, dry_run: bool = False) -> tuple[str, Path | None]:
    """Merge ``overlay`` into the file ``path`` (a new file if there is none): (the diff, the backup
    written, None for a new file or a dry run). ConfigError, nothing written, if the result does not
    load."""
    old = path.read_text() if path.exists() else ""
    new = merged_text(old, overlay)
    check_loads(new, str(path))
    diff = unified_diff(old, new, str(path))
    if dry_run or not diff:
        return diff, None
    backup = None
    if path.exists():
        backup = path.with_name(f"{path.name}.{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.bak")
        shutil.copy2(path, backup)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as fh:
        fh.write(new)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return diff, backup
