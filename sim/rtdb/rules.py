"""Security rules: the subset of the Firebase rules language that ``database.rules.json`` uses.

A rules file is ``{"rules": {...}}``: nested keys mirror the data paths, ``$name`` keys match any
key and bind ``$name``, and ``.read`` / ``.write`` hold ``true``, ``false`` or an expression.
As in Firebase, access at a path is granted when the rule at that path *or any ancestor*
evaluates true (rules cascade down; a deeper rule cannot revoke a grant).

Expressions: ``auth`` (``null`` when unauthenticated, else ``{"uid": ..., "token": {...}}``),
``$variables``, ``now``, string/number/boolean/null literals, member access (``auth.token.robot``),
``+`` (string concatenation or sum), ``== === != !== < <= > >=``, ``! && ||`` and parentheses.
Anything else (``root``, ``data``, ``newData``, methods, ``.validate``) is refused at load with a
clear error rather than silently ignored. Evaluation errors (``auth.uid`` when ``auth`` is null)
make the rule false, as in Firebase.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

Env = dict
Expr = Callable[[Env], Any]

_TOKEN = re.compile(r"""\s*(?:
    (?P<str>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")
  | (?P<num>\d+(?:\.\d+)?)
  | (?P<op>===|!==|==|!=|<=|>=|&&|\|\||[<>!+().])
  | (?P<name>\$?[A-Za-z_][A-Za-z0-9_]*)
)""", re.VERBOSE)

_KNOWN_NAMES = {"auth", "now", "true", "false", "null"}
_RULE_KEYS = {".read", ".write", ".indexOn"}


class RulesError(ValueError):
    """A rules file that cannot be loaded (syntax, or a feature the local server lacks)."""


class _EvalError(Exception):
    pass


def _tokenize(text: str) -> list[tuple[str, str]]:
    out, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise RulesError(f"cannot parse rule {text!r} at {text[pos:]!r}")
        kind = m.lastgroup
        assert kind is not None  # every alternative of _TOKEN is a named group
        out.append((kind, m.group(kind)))
        pos = m.end()
    return out


class _Parser:
    def __init__(self, text: str, variables: set[str]):
        self.text = text
        self.tokens = _tokenize(text)
        self.i = 0
        self.variables = variables

    def peek(self) -> str | None:
        return self.tokens[self.i][1] if self.i < len(self.tokens) else None

    def take(self) -> tuple[str, str]:
        if self.i >= len(self.tokens):
            raise RulesError(f"unexpected end of rule {self.text!r}")
        tok = self.tokens[self.i]
        self.i += 1
        return tok

    def parse(self) -> Expr:
        expr = self.or_()
        if self.i != len(self.tokens):
            raise RulesError(f"unexpected {self.peek()!r} in rule {self.text!r}")
        return expr

    def or_(self) -> Expr:
        left = self.and_()
        while self.peek() == "||":
            self.take()
            right = self.and_()
            left = (lambda a, b: lambda env: _truth(a, env) or _truth(b, env))(left, right)
        return left

    def and_(self) -> Expr:
        left = self.unary()
        while self.peek() == "&&":
            self.take()
            right = self.unary()
            left = (lambda a, b: lambda env: _truth(a, env) and _truth(b, env))(left, right)
        return left

    def unary(self) -> Expr:
        if self.peek() == "!":
            self.take()
            inner = self.unary()
            return lambda env: not _truth(inner, env)
        return self.compare()

    def compare(self) -> Expr:
        left = self.add()
        op = self.peek()
        if op in ("==", "===", "!=", "!==", "<", "<=", ">", ">="):
            self.take()
            right = self.add()
            return _comparison(op, left, right)
        return left

    def add(self) -> Expr:
        left = self.postfix()
        while self.peek() == "+":
            self.take()
            right = self.postfix()
            left = (lambda a, b: lambda env: _plus(a(env), b(env)))(left, right)
        return left

    def postfix(self) -> Expr:
        expr = self.primary()
        while self.peek() == ".":
            self.take()
            kind, name = self.take()
            if kind != "name" or name.startswith("$"):
                raise RulesError(f"expected a member name after '.' in rule {self.text!r}")
            if self.peek() == "(":
                raise RulesError(f"method calls ({name}()) are not supported by the local server")
            expr = (lambda base, member: lambda env: _member(base(env), member))(expr, name)
        return expr

    def primary(self) -> Expr:
        kind, text = self.take()
        if kind == "str":
            value = _string_literal(text)
            return lambda env: value
        if kind == "num":
            number = float(text) if "." in text else int(text)
            return lambda env: number
        if text == "(":
            inner = self.or_()
            if self.take()[1] != ")":
                raise RulesError(f"missing ')' in rule {self.text!r}")
            return inner
        if kind == "name":
            if text.startswith("$"):
                if text not in self.variables:
                    raise RulesError(f"rule {self.text!r} uses {text}, which no enclosing $key binds")
                return lambda env: env[text]
            if text not in _KNOWN_NAMES:
                raise RulesError(f"rule variable {text!r} is not supported by the local server "
                                 f"(supported: auth, now, $variables)")
            if text == "true":
                return lambda env: True
            if text == "false":
                return lambda env: False
            if text == "null":
                return lambda env: None
            if text == "now":
                return lambda env: int(time.time() * 1000)
            return lambda env: env["auth"]
        raise RulesError(f"unexpected {text!r} in rule {self.text!r}")


def _string_literal(text: str) -> str:
    body = text[1:-1]
    return json.loads('"' + body.replace('"', '\\"').replace("\\'", "'") + '"') if "\\" in body else body


def _truth(expr: Expr, env: Env) -> bool:
    value = expr(env)
    if not isinstance(value, bool):
        raise _EvalError("rule expression is not a boolean")
    return value


def _member(base: Any, name: str) -> Any:
    if not isinstance(base, dict):
        raise _EvalError(f"no member {name} of a non-object")
    return base.get(name)


def _plus(a: Any, b: Any) -> Any:
    if isinstance(a, str) and isinstance(b, str):
        return a + b
    if _is_number(a) and _is_number(b):
        return a + b
    raise _EvalError("+ needs two strings or two numbers")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _same(a: Any, b: Any) -> bool:
    if _is_number(a) and _is_number(b):
        return a == b
    return type(a) is type(b) and a == b


def _comparison(op: str, left: Expr, right: Expr) -> Expr:
    def run(env: Env) -> bool:
        a, b = left(env), right(env)
        if op in ("==", "==="):
            return _same(a, b)
        if op in ("!=", "!=="):
            return not _same(a, b)
        if not (_is_number(a) and _is_number(b)) and not (isinstance(a, str) and isinstance(b, str)):
            raise _EvalError("ordering comparison of mismatched types")
        return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op]
    return run


def _compile(value: Any, where: str, variables: set[str]) -> Expr:
    if isinstance(value, bool):
        return lambda env: value
    if isinstance(value, str):
        return _Parser(value, variables).parse()
    raise RulesError(f"{where}: a rule must be true, false or an expression string")


class _Node:
    def __init__(self, table: dict, where: str, variables: set[str]):
        self.read: Expr | None = None
        self.write: Expr | None = None
        self.children: dict[str, _Node] = {}
        self.wildcard: tuple[str, _Node] | None = None
        for key, value in table.items():
            here = f"{where}/{key}"
            if key.startswith("."):
                if key not in _RULE_KEYS:
                    raise RulesError(f"{here}: {key} is not supported by the local server "
                                     f"(supported: {', '.join(sorted(_RULE_KEYS))})")
                if key == ".read":
                    self.read = _compile(value, here, variables)
                elif key == ".write":
                    self.write = _compile(value, here, variables)
                continue
            if not isinstance(value, dict):
                raise RulesError(f"{here}: expected an object of rules")
            if key.startswith("$"):
                if self.wildcard is not None:
                    raise RulesError(f"{where}: two $wildcards at one level")
                self.wildcard = (key, _Node(value, here, variables | {key}))
            else:
                self.children[key] = _Node(value, here, variables)


class Rules:
    """Compiled rules; :meth:`allows` answers whether ``auth`` may read/write at a path."""

    def __init__(self, document: Any, source: str = "rules"):
        if not isinstance(document, dict) or set(document) != {"rules"} or \
                not isinstance(document["rules"], dict):
            raise RulesError(f"{source}: expected {{\"rules\": {{...}}}}")
        self.source = source
        self._root = _Node(document["rules"], "", set())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Rules:
        path = FsPath(path)
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise RulesError(f"{path}: no such rules file") from exc
        except ValueError as exc:
            raise RulesError(f"{path}: not valid JSON ({exc})") from exc
        return cls(document, str(path))

    def allows(self, auth: dict | None, path: tuple, op: str) -> bool:
        """True when a ``.read``/``.write`` rule on ``path`` or an ancestor grants ``op``."""
        env: Env = {"auth": auth}
        node: _Node | None = self._root
        depth = 0
        while node is not None:
            rule = node.read if op == "read" else node.write
            if rule is not None:
                try:
                    if _truth(rule, env):
                        return True
                except _EvalError:
                    pass
            if depth == len(path):
                return False
            key = path[depth]
            depth += 1
            if key in node.children:
                node = node.children[key]
            elif node.wildcard is not None:
                name, node = node.wildcard
                env = dict(env)
                env[name] = key
            else:
                node = None
        return False


OPEN = Rules({"rules": {".read": True, ".write": True}}, "open")
