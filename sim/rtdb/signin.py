"""Firebase Authentication's REST sign-in, served by the local database at its own origin.

- ``POST /v1/accounts:signInWithPassword?key=API_KEY`` with JSON ``{"email", "password",
  "returnSecureToken": true}`` answers an ID token (valid ``token_ttl_s``) and a refresh token;
  a wrong password or an unknown email answers 400 ``INVALID_LOGIN_CREDENTIALS``, as Firebase does.
- ``POST /v1/token?key=API_KEY`` with ``grant_type=refresh_token&refresh_token=...`` (form or JSON)
  answers a fresh ID token.

The same paths under ``/identitytoolkit.googleapis.com`` and ``/securetoken.googleapis.com`` (the
Firebase Auth emulator's layout) are served too. An ID token is a JWT signed with a key made at
start (HS256, not Google's RS256: it is opaque to clients, which only pass it back as ``?auth=``);
the database maps it to the rules' ``auth = {"uid": localId, "token": {...}}`` until it expires.

Accounts never live in the repository: an accounts file (``email``, ``uid``, ``password_hash`` as
made by :func:`hash_password`) or ``--user EMAIL:UID`` with the password given at start.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import hmac
import json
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


class AuthError(Exception):
    """A sign-in refused: HTTP status and Firebase's error message (``INVALID_LOGIN_CREDENTIALS``...)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message

    def body(self) -> dict:
        reason = "forbidden" if self.status == 403 else "invalid"
        return {"error": {"code": self.status, "message": self.message,
                          "errors": [{"message": self.message, "domain": "global", "reason": reason}],
                          "status": "PERMISSION_DENIED" if self.status == 403 else "INVALID_ARGUMENT"}}


class SignIn:
    """Accounts, ID tokens and refresh tokens of one running database."""

    def __init__(self, accounts: Iterable[Account] = (), token_ttl_s: float = 3600.0,
                 api_key: str | None = None, project_id: str = "clmr-local", clock: Any = time.time):
        self.accounts = {a.email: a for a in accounts}
        self.ttl = token_ttl_s
        self.api_key = api_key
        self.project_id = project_id
        self._clock = clock
        self._key = secrets.token_bytes(32)
        self._refresh: dict[str, str] = {}          # refresh token -> email
        self._lock = threading.Lock()
        self.stats = {"sign_ins": 0, "refused_sign_ins": 0, "refreshes": 0}

    # ---- tokens ---------------------------------------------------------------------------
    def _id_token(self, account: Account) -> str:
        now = int(self._clock())
        claims = {"iss": f"https://securetoken.google.com/{self.project_id}", "aud": self.project_id,
                  "auth_time": now, "user_id": account.uid, "sub": account.uid, "iat": now,
                  "exp": now + int(self.ttl), "email": account.email, "email_verified": False,
                  "firebase": {"identities": {"email": [account.email]}, "sign_in_provider": "password"}}
        head = _b64(json.dumps({"alg": "HS256", "typ": "JWT"}).encode())
        body = _b64(json.dumps(claims, separators=(",", ":")).encode())
        sig = hmac.new(self._key, f"{head}.{body}".encode(), hashlib.sha256).digest()
        return f"{head}.{body}.{_b64(sig)}"

    def verify(self, token: str) -> dict | None | str:
        """The rules' ``auth`` for an ID token of ours, ``"expired"``, or None when not one of ours."""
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
        return {"uid": claims["sub"], "provider": "password", "token": claims}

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

    def handle(self, kind: str, params: dict, content_type: str, raw: bytes) -> dict:
        """The JSON answer of an endpoint; raises :class:`AuthError`."""
        self._check_key(params.get("key"))
        body = _form_or_json(content_type, raw)
        return self._sign_in(body) if kind == "sign_in" else self._refresh_token(body)

    def _check_key(self, key: str | None) -> None:
        if not key:
            raise AuthError(403, "The request is missing a valid API key.")
        if self.api_key is not None and not hmac.compare_digest(key, self.api_key):
            raise AuthError(400, "API key not valid. Please pass a valid API key.")

    def _sign_in(self, body: dict) -> dict:
        email, password = body.get("email"), body.get("password")
        if not isinstance(email, str) or not email.strip():
            raise AuthError(400, "INVALID_EMAIL")
        if not isinstance(password, str) or not password:
            raise AuthError(400, "MISSING_PASSWORD")
        account = self.accounts.get(email.strip().lower())
        if account is None or not check_password(password, account.password_hash):
            self._count("refused_sign_ins")
            raise AuthError(400, "INVALID_LOGIN_CREDENTIALS")
        refresh = secrets.token_urlsafe(32)
        with self._lock:
            self._refresh[refresh] = account.email
        self._count("sign_ins")
        return {"kind": "identitytoolkit#VerifyPasswordResponse", "localId": account.uid,
                "email": account.email, "displayName": "", "idToken": self._id_token(account),
                "registered": True, "refreshToken": refresh, "expiresIn": str(int(self.ttl))}

    def _refresh_token(self, body: dict) -> dict:
        grant, refresh = body.get("grant_type"), body.get("refresh_token")
        if grant != "refresh_token":
            raise AuthError(400, "INVALID_GRANT_TYPE" if grant else "MISSING_GRANT_TYPE")
        if not isinstance(refresh, str) or not refresh:
            raise AuthError(400, "MISSING_REFRESH_TOKEN")
        with self._lock:
            email = self._refresh.get(refresh)
        account = self.accounts.get(email) if email else None
        if account is None:
            raise AuthError(400, "INVALID_REFRESH_TOKEN")
        self._count("refreshes")
        token = self._id_token(account)
        return {"access_token": token, "expires_in": str(int(self.ttl)), "token_type": "Bearer",
                "refresh_token": refresh, "id_token": token, "user_id": account.uid,
                "project_id": self.project_id}

    def _count(self, name: str) -> None:
        with self._lock:
            self.stats[name] += 1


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
