"""Firebase Authentication's REST sign-in, served by the local database at its own origin.

- ``POST /v1/accounts:signInWithPassword?key=API_KEY`` with JSON ``{"email", "password",
  "returnSecureToken": true}`` answers an ID token (valid ``token_ttl_s``) and a refresh token;
  a wrong password or an unknown email answers 400 ``INVALID_LOGIN_CREDENTIALS``, as Firebase does.
- ``POST /v1/token?key=API_KEY`` with ``grant_type=refresh_token&refresh_token=...`` (form or JSON)
  answers a fresh ID token and a new refresh token: refresh tokens rotate. The one presented is
  used up; presenting a used one again (a copy in other hands) revokes its whole family, every
  refresh and ID token descended from the same sign-in.

An unknown email costs the same work as a wrong password (a dummy hash of the accounts' cost is
verified), so the answer's timing does not tell them apart. Failed sign-ins are limited per
client address and per email (known or not): past the limit the answer is 429
``TOO_MANY_ATTEMPTS_TRY_LATER`` with ``Retry-After``, without hashing; at most one password hash
runs at a time, so sign-in attempts cannot take every core from the database.

The same paths under ``/identitytoolkit.googleapis.com`` and ``/securetoken.googleapis.com`` (the
Firebase Auth emulator's layout) are served too. An ID token is a JWT signed with a key made at
start (HS256, not Google's RS256: it is opaque to clients, which only pass it back as ``?auth=``);
the database maps it to the rules' ``auth = {"uid": localId, "token": {...}}`` until it expires.

Accounts never live in the repository: an accounts file (``email``, ``uid``, ``password_hash`` as
made by :func:`hash_password`) or ``--user EMAIL:UID`` with the password given at start.
"""

from __future__ import annotations

import base64
import collections
import dataclasses
import hashlib
import hmac
import ipaddress
import json
import math
import os
import secrets
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

SIGN_IN = "/v1/accounts:signInWithPassword"
REFRESH = "/v1/token"
_PREFIXES = ("", "/identitytoolkit.googleapis.com", "/securetoken.googleapis.com")
_PBKDF2 = "pbkdf2_sha256"
DEFAULT_ITERATIONS = 200_000


def hash_password(password: str, iterations: int = DEFAULT_ITERATIONS, salt: bytes | None = None) -> str:
    """``pbkdf2_sha256$ITERATIONS$SALT_HEX$HASH_HEX`` (what an accounts file stores)."""
    salt = salt if salt is not None else os.urandom(16)
    digest = hashlib.pbkdf2_hmac("sha256", password.encode("utf-8"), salt, iterations)
    return f"{_PBKDF2}${iterations}${salt.hex()}${digest.hex()}"


def hash_iterations(stored: str) -> int | None:
    """The PBKDF2 iteration count of a stored hash (None when it is not one of ours)."""
    try:
        scheme, iterations, _, _ = stored.split("$")
        return int(iterations) if scheme == _PBKDF2 and int(iterations) > 0 else None
    except ValueError:
        return None


def dummy_hash(iterations: int) -> str:
    """A hash no password matches (random salt and digest) that costs ``iterations`` to check: what
    an unknown email is verified against, so that it takes as long as a wrong password."""
    return f"{_PBKDF2}${iterations}${os.urandom(16).hex()}${os.urandom(32).hex()}"


def check_password(password: str, stored: str) -> bool:
    try:
        scheme, iterations, salt, digest = stored.split("$")
        if scheme != _PBKDF2:
            return False
        mine = hashlib.pbkdf2_hmac("sha256", password.encode("utf-8"), bytes.fromhex(salt), int(iterations))
    except ValueError:
        return False
    return hmac.compare_digest(mine.hex(), digest)


@dataclasses.dataclass(frozen=True)
class Account:
    """A user who may sign in: ``uid`` becomes ``auth.uid`` in the rules."""

    email: str
    uid: str
    password_hash: str

    @classmethod
    def with_password(cls, email: str, uid: str, password: str,
                      iterations: int = DEFAULT_ITERATIONS) -> Account:
        return cls(email.strip().lower(), uid, hash_password(password, iterations))


def load_accounts(path: str | os.PathLike) -> list[Account]:
    """An accounts file: ``[{"email": ..., "uid": ..., "password_hash": "pbkdf2_sha256$..."}]``."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    rows = data.get("users") if isinstance(data, dict) else data
    if not isinstance(rows, list) or not all(
            isinstance(r, dict) and all(isinstance(r.get(k), str) and r.get(k) for k in ("email", "uid",
                                                                                          "password_hash"))
            for r in rows):
        raise ValueError(f"{path}: expected [{{\"email\": ..., \"uid\": ..., \"password_hash\": ...}}]")
    return [Account(r["email"].strip().lower(), r["uid"], r["password_hash"]) for r in rows]


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


TOO_MANY_ATTEMPTS = ("TOO_MANY_ATTEMPTS_TRY_LATER : Too many unsuccessful login attempts. "
                     "Please try again later.")
_STATUS = {403: ("forbidden", "PERMISSION_DENIED"), 429: ("rateLimitExceeded", "RESOURCE_EXHAUSTED")}


class AuthError(Exception):
    """A sign-in refused: HTTP status and Firebase's error message (``INVALID_LOGIN_CREDENTIALS``...);
    ``retry_after``: seconds, for a 429 (sent as ``Retry-After``)."""

    def __init__(self, status: int, message: str, retry_after: int | None = None):
        super().__init__(message)
        self.status = status
        self.message = message
        self.retry_after = retry_after

    @property
    def headers(self) -> dict:
        return {"Retry-After": str(self.retry_after)} if self.retry_after is not None else {}

    def body(self) -> dict:
        reason, status = _STATUS.get(self.status, ("invalid", "INVALID_ARGUMENT"))
        return {"error": {"code": self.status, "message": self.message,
                          "errors": [{"message": self.message, "domain": "global", "reason": reason}],
                          "status": status}}


def client_key(address: str) -> str:
    """Whose failures an address counts as: the IPv4 address, or the /64 of an IPv6 one (one host
    commonly holds a whole /64)."""
    try:
        ip = ipaddress.ip_address(address.split("%")[0])
    except ValueError:
        return address
    if ip.version == 6:
        if ip.ipv4_mapped is not None:
            return str(ip.ipv4_mapped)
        return str(ipaddress.ip_network(f"{ip}/64", strict=False))
    return str(ip)


class FailureLimiter:
    """At most ``limit`` failures per key in any ``window_s`` (a sliding window of their times);
    at most ``max_keys`` keys are tracked (the longest unused is forgotten first). Not thread-safe:
    the caller holds its lock."""

    def __init__(self, limit: int, window_s: float, clock: Any, max_keys: int = 10_000):
        self.limit, self.window, self._clock, self._max = limit, window_s, clock, max_keys
        self._hits: collections.OrderedDict[str, collections.deque] = collections.OrderedDict()

    def _live(self, key: str) -> collections.deque | None:
        hits = self._hits.get(key)
        if hits is None:
            return None
        horizon = self._clock() - self.window
        while hits and hits[0] <= horizon:
            hits.popleft()
        if not hits:
            del self._hits[key]
            return None
        return hits

    def retry_after(self, key: str) -> float:
        """Seconds until ``key`` may fail again; 0 when it may now."""
        hits = self._live(key)
        if hits is None or len(hits) < self.limit:
            return 0.0
        return max(hits[-self.limit] + self.window - self._clock(), 0.001)

    def fail(self, key: str) -> float:
        """Counts one failure; returns its time (to :meth:`forgive` it)."""
        hits = self._live(key)
        if hits is None:
            hits = self._hits[key] = collections.deque()
            while len(self._hits) > self._max:
                self._hits.popitem(last=False)
        self._hits.move_to_end(key)
        now = self._clock()
        hits.append(now)
        while len(hits) > self.limit:
            hits.popleft()
        return now

    def forgive(self, key: str, when: float | None = None) -> None:
        """Removes the failure counted at ``when`` (an attempt that succeeded), or all of ``key``'s."""
        hits = self._hits.get(key)
        if hits is None:
            return
        if when is None:
            hits.clear()
        else:
            try:
                hits.remove(when)
            except ValueError:
                pass
        if not hits:
            del self._hits[key]

    def __len__(self) -> int:
        return len(self._hits)


@dataclasses.dataclass
class _Family:
    """The refresh tokens descended from one sign-in (their SHA-256 digests, oldest first)."""

    email: str
    sid: str
    tokens: collections.deque = dataclasses.field(default_factory=collections.deque)


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8", "replace")).digest()


class SignIn:
    """Accounts, ID tokens and refresh tokens of one running database.

    ``address_failures`` / ``account_failures``: failed sign-ins allowed per client address / per
    email in any ``window_s``; beyond, 429 ``TOO_MANY_ATTEMPTS_TRY_LATER`` until the oldest one
    leaves the window. ``max_families``: sign-in sessions kept (the oldest is forgotten first).
    """

    MAX_USED_PER_FAMILY = 64          # used refresh tokens remembered per family (to catch a reuse)
    HASH_WAIT_S = 5.0                 # a sign-in queued longer for the hash slot is answered 429

    def __init__(self, accounts: Iterable[Account] = (), token_ttl_s: float = 3600.0,
                 api_key: str | None = None, project_id: str = "clmr-local", clock: Any = time.time,
                 address_failures: int = 10, account_failures: int = 5, window_s: float = 60.0,
                 max_families: int = 10_000):
        self.accounts = {a.email: a for a in accounts}
        self.ttl = token_ttl_s
        self.api_key = api_key
        self.project_id = project_id
        self._clock = clock
        self._key = secrets.token_bytes(32)
        self._lock = threading.Lock()
        self._hash_slot = threading.BoundedSemaphore(1)   # one PBKDF2 at a time: a core stays free
        costs = collections.Counter(hash_iterations(a.password_hash) for a in self.accounts.values())
        costs.pop(None, None)
        # the cost most accounts have (the larger on a tie): an unknown email costs what they cost
        iterations = max(costs, key=lambda n: (costs[n], n)) if costs else DEFAULT_ITERATIONS
        assert iterations is not None  # popped above
        self._dummy = dummy_hash(iterations)
        self._by_address = FailureLimiter(address_failures, window_s, time.monotonic)
        self._by_account = FailureLimiter(account_failures, window_s, time.monotonic)
        self._tokens: dict[bytes, tuple[str, bool]] = {}   # refresh digest -> (family sid, still live)
        self._families: collections.OrderedDict[str, _Family] = collections.OrderedDict()
        self._max_families = max_families
        self._revoked: dict[str, float] = {}                # family sid -> when its last ID token expires
        self.stats = {"sign_ins": 0, "refused_sign_ins": 0, "limited_sign_ins": 0, "refreshes": 0,
                      "refused_refreshes": 0, "revoked_families": 0}

    # ---- tokens ---------------------------------------------------------------------------
    def _id_token(self, account: Account, sid: str) -> str:
        now = int(self._clock())
        claims = {"iss": f"https://securetoken.google.com/{self.project_id}", "aud": self.project_id,
                  "auth_time": now, "user_id": account.uid, "sub": account.uid, "iat": now,
                  "exp": now + int(self.ttl), "email": account.email, "email_verified": False,
                  "sid": sid,
                  "firebase": {"identities": {"email": [account.email]}, "sign_in_provider": "password"}}
        head = _b64(json.dumps({"alg": "HS256", "typ": "JWT"}).encode())
        body = _b64(json.dumps(claims, separators=(",", ":")).encode())
        sig = hmac.new(self._key, f"{head}.{body}".encode(), hashlib.sha256).digest()
        return f"{head}.{body}.{_b64(sig)}"

    def verify(self, token: str) -> dict | None | str:
        """The rules' ``auth`` for an ID token of ours, ``"expired"``, ``"revoked"`` (its family was
        revoked), or None when not one of ours."""
        parts = token.split(".")
        if len(parts) != 3:
            return None
        sig = hmac.new(self._key, f"{parts[0]}.{parts[1]}".encode(), hashlib.sha256).digest()
        try:
            if not hmac.compare_digest(_unb64(parts[2]), sig):
                return None
            claims = json.loads(_unb64(parts[1]))
        except ValueError:
            return None
        if claims["exp"] <= self._clock():
            return "expired"
        if self._revoked and claims.get("sid") in self._revoked:
            return "revoked"
        return {"uid": claims["sub"], "provider": "password", "token": claims}

    def _new_refresh(self, family: _Family) -> str:
        """A fresh refresh token of ``family`` (lock held)."""
        token = secrets.token_urlsafe(32)
        digest = _digest(token)
        self._tokens[digest] = (family.sid, True)
        family.tokens.append(digest)
        while len(family.tokens) > self.MAX_USED_PER_FAMILY:
            self._tokens.pop(family.tokens.popleft(), None)
        self._families.move_to_end(family.sid)
        return token

    def _new_family(self, email: str) -> _Family:
        family = _Family(email, secrets.token_urlsafe(12))
        self._families[family.sid] = family
        while len(self._families) > self._max_families:
            _, old = self._families.popitem(last=False)
            for digest in old.tokens:
                self._tokens.pop(digest, None)
        return family

    def _revoke(self, sid: str) -> None:
        """Every refresh token of the family dead, its ID tokens refused until they would expire."""
        family = self._families.pop(sid, None)
        if family is not None:
            for digest in family.tokens:
                self._tokens.pop(digest, None)
        now = self._clock()
        for old in [s for s, until in self._revoked.items() if until <= now]:
            del self._revoked[old]
        self._revoked[sid] = now + self.ttl + 1
        self.stats["revoked_families"] += 1

    # ---- endpoints ------------------------------------------------------------------------
    @staticmethod
    def route(path: str) -> str | None:
        """``"sign_in"`` / ``"refresh"`` for an endpoint path, else None."""
        for prefix in _PREFIXES:
            if path == prefix + SIGN_IN:
                return "sign_in"
            if path == prefix + REFRESH:
                return "refresh"
        return None

    def handle(self, kind: str, params: dict, content_type: str, raw: bytes, address: str = "") -> dict:
        """The JSON answer of an endpoint for a client at ``address``; raises :class:`AuthError`."""
        self._check_key(params.get("key"))
        body = _form_or_json(content_type, raw)
        return self._sign_in(body, address) if kind == "sign_in" else self._refresh_token(body)

    def _check_key(self, key: str | None) -> None:
        if not key:
            raise AuthError(403, "The request is missing a valid API key.")
        if self.api_key is not None and not hmac.compare_digest(key, self.api_key):
            raise AuthError(400, "API key not valid. Please pass a valid API key.")

    def _sign_in(self, body: dict, address: str) -> dict:
        email, password = body.get("email"), body.get("password")
        if not isinstance(email, str) or not email.strip():
            raise AuthError(400, "INVALID_EMAIL")
        if not isinstance(password, str) or not password:
            raise AuthError(400, "MISSING_PASSWORD")
        email = email.strip().lower()
        where = client_key(address)
        with self._lock:
            wait = max(self._by_address.retry_after(where), self._by_account.retry_after(email))
            if wait:
                self.stats["limited_sign_ins"] += 1
                raise AuthError(429, TOO_MANY_ATTEMPTS, retry_after=max(1, math.ceil(wait)))
            # counted before the hash, forgiven on success: parallel guesses cannot all slip in
            marks = self._by_address.fail(where), self._by_account.fail(email)
        account = self.accounts.get(email)
        if not self._hash_slot.acquire(timeout=self.HASH_WAIT_S):
            with self._lock:
                self._by_address.forgive(where, marks[0])
                self._by_account.forgive(email, marks[1])
                self.stats["limited_sign_ins"] += 1
            raise AuthError(429, TOO_MANY_ATTEMPTS, retry_after=1)
        try:   # an unknown email is checked against the dummy hash: the same work as a wrong password
            good = check_password(password, account.password_hash if account else self._dummy)
        finally:
            self._hash_slot.release()
        with self._lock:
            if not (good and account is not None):
                self.stats["refused_sign_ins"] += 1
                raise AuthError(400, "INVALID_LOGIN_CREDENTIALS")
            self._by_address.forgive(where, marks[0])
            self._by_account.forgive(email)
            family = self._new_family(account.email)
            refresh = self._new_refresh(family)
            self.stats["sign_ins"] += 1
        return {"kind": "identitytoolkit#VerifyPasswordResponse", "localId": account.uid,
                "email": account.email, "displayName": "", "idToken": self._id_token(account, family.sid),
                "registered": True, "refreshToken": refresh, "expiresIn": str(int(self.ttl))}

    def _refresh_token(self, body: dict) -> dict:
        grant, refresh = body.get("grant_type"), body.get("refresh_token")
        if grant != "refresh_token":
            raise AuthError(400, "INVALID_GRANT_TYPE" if grant else "MISSING_GRANT_TYPE")
        if not isinstance(refresh, str) or not refresh:
            raise AuthError(400, "MISSING_REFRESH_TOKEN")
        with self._lock:
            sid, live = self._tokens.get(_digest(refresh), (None, False))
            family = self._families.get(sid) if sid else None
            account = self.accounts.get(family.email) if family else None
            if sid is not None and not live:
                # a used token presented again: two holders of one session, one of them not the
                # user; every token of the family dies (the user signs in again)
                self._revoke(sid)
                self.stats["refused_refreshes"] += 1
                raise AuthError(400, "TOKEN_EXPIRED")
            if account is None:
                self.stats["refused_refreshes"] += 1
                raise AuthError(400, "INVALID_REFRESH_TOKEN")
            assert sid is not None and family is not None  # the account came from them
            self._tokens[_digest(refresh)] = (sid, False)
            fresh = self._new_refresh(family)
            self.stats["refreshes"] += 1
        token = self._id_token(account, sid)
        return {"access_token": token, "expires_in": str(int(self.ttl)), "token_type": "Bearer",
                "refresh_token": fresh, "id_token": token, "user_id": account.uid,
                "project_id": self.project_id}


def _form_or_json(content_type: str, raw: bytes) -> dict:
    text = raw.decode("utf-8", "replace")
    if "json" in content_type or text.lstrip().startswith("{"):
        try:
            value = json.loads(text) if text.strip() else {}
        except ValueError as exc:
            raise AuthError(400, "INVALID_JSON_PAYLOAD") from exc
        if not isinstance(value, dict):
            raise AuthError(400, "INVALID_JSON_PAYLOAD")
        return value
    return {k: v[-1] for k, v in parse_qs(text, keep_blank_values=True).items()}
