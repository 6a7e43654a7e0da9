"""Local auth tokens: random bearer tokens that stand for Firebase users.

A token maps to the ``auth`` object the rules see: ``{"uid": ..., "provider": "custom",
"token": {...}}``. The default set, made fresh at every start, is one *device* token per robot
(``uid = "device-<robot>"``, which the rules let write only ``/robots/<robot>``) and one *reader*
token (``uid = "reader"``: an authenticated user who may read ``/robots``). Tokens are never
stored in the repository: they are generated at start, or read from a user's own JSON file.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable, Mapping
from pathlib import Path

READER = "reader"


def device_uid(robot: str) -> str:
    return f"device-{robot}"


def auth_object(uid: str, **claims: str) -> dict:
    return {"uid": uid, "provider": "custom", "token": dict(claims, sub=uid)}


def generate(robots: Iterable[str]) -> tuple[dict[str, str], dict[str, dict]]:
    """Fresh tokens: ``(name -> token, token -> auth)``; names are ``reader`` and ``device:<robot>``."""
    names: dict[str, str] = {READER: secrets.token_urlsafe(24)}
    for robot in robots:
        names[f"device:{robot}"] = secrets.token_urlsafe(24)
    table = {}
    for name, token in names.items():
        if name == READER:
            table[token] = auth_object(READER)
        else:
            robot = name.split(":", 1)[1]
            table[token] = auth_object(device_uid(robot), robot=robot)
    return names, table


def load(path: str | os.PathLike) -> dict[str, dict]:
    """A user's token file: ``{"<token>": {"uid": "...", ...}}`` (kept outside the repository)."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, dict) or not all(isinstance(v, dict) and isinstance(v.get("uid"), str)
                                             for v in data.values()):
        raise ValueError(f"{path}: expected {{\"<token>\": {{\"uid\": \"...\"}}}}")
    return {token: auth_object(a["uid"], **{k: v for k, v in a.get("token", {}).items() if k != "sub"})
            for token, a in data.items()}


def write_names(path: str | os.PathLike, names: Mapping[str, str]) -> None:
    """Write ``name -> token`` for other local processes, readable by the owner only."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(dict(names), fh, indent=1)
