"""The Realtime Database data model: one JSON tree, addressed by paths, with Firebase's rules.

Pure functions, no I/O. Firebase semantics kept here:
- a path is a list of keys; a key is UTF-8, at most 768 bytes, without ``. $ # [ ] /`` or
  ASCII control characters; no key lies deeper than 32 levels below the root (:data:`MAX_DEPTH`);
- ``null`` deletes, and an object left with no children disappears (no empty containers);
- JSON arrays are stored as objects keyed ``"0"``, ``"1"``, ... and rendered back as arrays when
  every key is a canonical integer and the largest is below twice the count (Firebase's rule);
- keys order as 32-bit integers first (numerically), then as strings (``orderBy="$key"``);
- values order null < false < true < numbers < strings < objects (``orderBy="$value"``/child).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import threading
import time
from typing import Any

Path = tuple[str, ...]

MAX_KEY_BYTES = 768
MAX_DEPTH = 32                                          # Firebase: "maximum depth of child nodes: 32"
_BAD_KEY = re.compile(r"[.$#\[\]/\x00-\x1f\x7f]")
_CANONICAL_INT = re.compile(r"^(0|[1-9]\d*)$")        # array detection (Firebase ChildrenNode)
_SORT_INT = re.compile(r"^-?(0*)\d{1,10}$")           # integer keys for ordering (Firebase tryParseInt)
_INT32 = (-2147483648, 2147483647)


class TreeError(ValueError):
    """A path, key or value that the Realtime Database refuses (HTTP 400)."""


def parse_path(text: str) -> Path:
    """``"/robots/clmr-01/"`` -> ``("robots", "clmr-01")``; empty segments are ignored."""
    keys = tuple(k for k in text.split("/") if k)
    if len(keys) > MAX_DEPTH:
        raise TreeError(f"path deeper than {MAX_DEPTH} levels")
    for key in keys:
        check_key(key)
    return keys


def path_text(path: Path) -> str:
    return "/" + "/".join(path)


def check_key(key: str) -> None:
    if not isinstance(key, str) or not key:
        raise TreeError(f"invalid key {key!r}")
    if _BAD_KEY.search(key):
        raise TreeError(f"invalid key {key!r}: keys cannot contain . $ # [ ] / or control characters")
    if len(key.encode("utf-8")) > MAX_KEY_BYTES:
        raise TreeError(f"key longer than {MAX_KEY_BYTES} bytes")


def normalize(value: Any, now_ms: int | None = None, levels: int = MAX_DEPTH) -> Any:
    """A written JSON value as stored: arrays become objects, nulls and empty objects vanish.

    ``{".sv": "timestamp"}`` (a server value) becomes the server's wall-clock time in ms.
    ``levels``: how many levels of keys the value may still nest (``MAX_DEPTH - len(path)``).
    Raises :class:`TreeError` for a non-finite number, a bad key, an unsupported type or a value
    nested deeper than ``levels``.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise TreeError("numbers must be finite")
        return int(value) if value.is_integer() and abs(value) < 2**53 else value
    if isinstance(value, list):
        value = {str(i): v for i, v in enumerate(value)}
    if isinstance(value, dict):
        if ".sv" in value:
            if value == {".sv": "timestamp"}:
                return int(time.time() * 1000) if now_ms is None else now_ms
            raise TreeError(f"unsupported server value {value!r}")
        if value and levels <= 0:
            raise TreeError(f"data nested deeper than {MAX_DEPTH} levels")
        out = {}
        for key, child in value.items():
            check_key(key)
            child = normalize(child, now_ms, levels - 1)
            if child is not None:
                out[key] = child
        return out or None
    raise TreeError(f"unsupported value type {type(value).__name__}")


def prune_deep(node: Any, levels: int = MAX_DEPTH) -> tuple[Any, int]:
    """``node`` without the subtrees nested deeper than ``levels``, and how many were cut.

    For a tree stored before the depth limit (a journal of an older server): it is truncated
    at load rather than answered 500 later. Iterative, so any depth is safe.
    """
    if not isinstance(node, dict):
        return node, 0
    cut, stack = 0, [(node, levels)]
    while stack:
        parent, left = stack.pop()
        for key, child in list(parent.items()):
            if not isinstance(child, dict):
                continue
            if left <= 1:
                del parent[key]
                cut += 1
            else:
                stack.append((child, left - 1))
    return (node or None), cut


def get(root: Any, path: Path) -> Any:
    node = root
    for key in path:
        if not isinstance(node, dict):
            return None
        node = node.get(key)
        if node is None:
            return None
    return node


def set_at(root: Any, path: Path, value: Any) -> Any:
    """The tree with ``value`` (already normalized) at ``path``; returns the new root.

    Mutates containers in place; empty parents left by a delete are pruned.
    """
    if not path:
        return value
    if not isinstance(root, dict):
        if value is None:
            return root
        root = {}
    key, rest = path[0], path[1:]
    child = set_at(root.get(key), rest, value)
    if child is None:
        root.pop(key, None)
    else:
        root[key] = child
    return root or None


def update_at(root: Any, path: Path, children: dict) -> Any:
    """A PATCH: each ``relative/path: value`` of ``children`` (normalized values) is set under ``path``."""
    for rel, value in children.items():
        root = set_at(root, path + parse_path(rel), value)
    return root


def render(value: Any) -> Any:
    """A stored value as the REST API returns it (objects with integer keys may become arrays)."""
    if not isinstance(value, dict):
        return value
    out = {k: render(v) for k, v in value.items()}
    if out and all(_CANONICAL_INT.match(k) for k in out):
        top = max(int(k) for k in out)
        if top < 2 * len(out):
            return [out.get(str(i)) for i in range(top + 1)]
    return out


def shallow(value: Any) -> Any:
    """``shallow=true``: an object's children become ``true``; a leaf is returned as is."""
    if isinstance(value, dict):
        return {k: True for k in value}
    return value


def etag(value: Any) -> str:
    """A stable tag of a value (what ``X-Firebase-ETag`` / ``if-match`` compare)."""
    text = json.dumps(render(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode("utf-8")).hexdigest()


# ---- ordering and queries -------------------------------------------------------------------

def _key_rank(key: str) -> tuple:
    if _SORT_INT.match(key):
        n = int(key)
        if _INT32[0] <= n <= _INT32[1]:
            return (0, n, key)
    return (1, 0, key)


def _value_rank(value: Any) -> tuple:
    if value is None:
        return (0, 0)
    if value is False:
        return (1, 0)
    if value is True:
        return (2, 0)
    if isinstance(value, (int, float)):
        return (3, value)
    if isinstance(value, str):
        return (4, value)
    return (5, 0)


def query(value: Any, params: dict) -> Any:
    """Apply ``orderBy``/``startAt``/``endAt``/``equalTo``/``limitToFirst``/``limitToLast``.

    ``params`` holds the raw query strings (JSON-encoded, as the REST API takes them).
    Raises :class:`TreeError` for a malformed query.
    """
    if "orderBy" not in params:
        if any(k in params for k in ("startAt", "endAt", "equalTo", "limitToFirst", "limitToLast")):
            raise TreeError("orderBy must be defined when other query parameters are defined")
        return value
    order_by = _json_param(params, "orderBy")
    if not isinstance(order_by, str):
        raise TreeError("orderBy must be a string")
    by_key = order_by == "$key"

    def rank(item: tuple) -> tuple:
        key, child = item
        if by_key or order_by == "$priority":
            return (_key_rank(key),)
        index = child if order_by == "$value" else get(child, parse_path(order_by))
        return (_value_rank(index), _key_rank(key))

    def bound(name: str) -> tuple | None:
        if name not in params:
            return None
        raw = _json_param(params, name)
        if by_key:
            if not isinstance(raw, str):
                raise TreeError(f"{name} with orderBy=\"$key\" must be a string")
            return (_key_rank(raw),)
        return (_value_rank(raw),)

    if not by_key and order_by not in ("$value", "$priority"):
        parse_path(order_by)
    lo, hi, eq = bound("startAt"), bound("endAt"), bound("equalTo")
    if eq is not None:
        lo = hi = eq
    if "limitToFirst" in params and "limitToLast" in params:
        raise TreeError("limitToFirst and limitToLast cannot both be set")
    first = _limit(params, "limitToFirst") if "limitToFirst" in params else None
    last = _limit(params, "limitToLast") if "limitToLast" in params else None
    if not isinstance(value, dict):
        return value
    items = sorted(value.items(), key=rank)
    if lo is not None:
        items = [it for it in items if rank(it)[:1] >= lo]
    if hi is not None:
        items = [it for it in items if rank(it)[:1] <= hi]
    if first is not None:
        items = items[:first]
    if last is not None:
        items = items[len(items) - last:] if last else []
    return dict(items)


def _json_param(params: dict, name: str) -> Any:
    try:
        return json.loads(params[name], parse_constant=_no_constant)
    except ValueError as exc:
        raise TreeError(f"{name} must be valid JSON, got {params[name]!r}") from exc


def _limit(params: dict, name: str) -> int:
    raw = _json_param(params, name)
    if isinstance(raw, bool) or not isinstance(raw, int) or raw < 0:
        raise TreeError(f"{name} must be a non-negative integer")
    return raw


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def loads(text: str | bytes) -> Any:
    """Strict JSON (no NaN/Infinity), raising :class:`TreeError`."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError as exc:
        raise TreeError(f"invalid data; nested deeper than {MAX_DEPTH} levels") from exc
    except (ValueError, UnicodeDecodeError) as exc:
        raise TreeError(f"invalid data; couldn't parse JSON object: {exc}") from exc


# ---- push ids ---------------------------------------------------------------------------------

_PUSH_CHARS = "-0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ_abcdefghijklmnopqrstuvwxyz"
_push_lock = threading.Lock()
_push_state: dict[str, Any] = {"last_ms": -1, "rand": [0] * 12}


def push_id(now_ms: int | None = None) -> str:
    """A 20-character key that sorts by creation time (Firebase's push id scheme)."""
    now = int(time.time() * 1000) if now_ms is None else now_ms
    with _push_lock:
        rand = _push_state["rand"]
        if now == _push_state["last_ms"]:
            for i in range(11, -1, -1):   # increment so ids made in the same ms stay ordered
                if rand[i] < 63:
                    rand[i] += 1
                    break
                rand[i] = 0
        else:
            rand[:] = list(os.urandom(12))
            rand[:] = [b % 64 for b in rand]
        _push_state["last_ms"] = now
        digits = list(rand)
    head = []
    for _ in range(8):
        head.append(_PUSH_CHARS[now % 64])
        now //= 64
    return "".join(reversed(head)) + "".join(_PUSH_CHARS[d] for d in digits)
