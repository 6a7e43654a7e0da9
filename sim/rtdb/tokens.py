"""Local auth tokens: random bearer tokens that stand for Firebase users.

A token maps to the ``auth`` object the rules see: ``{"uid": ..., "provider": "custom",
"token": {...}}``. The default set, made fresh at every start, is one *device* token per robot
(``uid = "device-<robot>"``, which the rules let write only ``/robots/<robot>``) and one *reader*
token (``uid = "reader"``: an authenticated user who may read ``/robots``). Tokens are never
stored in the repository: they are generated at start, or read from a user's own JSON file.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import stat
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


class UnsafeFile(ValueError):
    """A secrets file that others could read or change, or a link to write through: one line that
    names the file and what to do."""


def check_private(path: str | os.PathLike, what: str) -> None:
    """Refuses a file of secrets (``what``: the option that names it) that its group or others may
    read or write: the fix is ``chmod 600``."""
    mode = os.stat(path).st_mode
    if not mode & 0o066:
        return
    kinds = [k for k, bits in (("readable", 0o044), ("writable", 0o022)) if mode & bits]
    whom = [w for w, bits in (("group", 0o060), ("others", 0o006)) if mode & bits]
    raise UnsafeFile(f"{what} {path} is {' and '.join(kinds)} by {' and '.join(whom)} "
                     f"(mode {stat.S_IMODE(mode):04o}) and holds secrets; make it private: chmod 600 {path}")


def write_names(path: str | os.PathLike, names: Mapping[str, str], what: str = "--tokens-out") -> None:
    """Write ``name -> token`` for other local processes, readable by the owner only: created 0600,
    or an existing file set to 0600 before it is truncated; never through a symbolic link
    (``O_NOFOLLOW``) nor into anything but a regular file."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o600)
    except OSError as exc:
        if exc.errno == errno.ELOOP and path.is_symlink():
            raise UnsafeFile(f"{what} {path} is a symbolic link; refusing to write tokens through it: "
                             "remove the link or choose another file") from exc
        raise
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UnsafeFile(f"{what} {path} is not a regular file; choose another file")
        os.fchmod(fd, 0o600)          # an existing file's mode (e.g. 0644) replaced before the tokens go in
        os.ftruncate(fd, 0)
        data = json.dumps(dict(names), indent=1).encode("utf-8")
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)
