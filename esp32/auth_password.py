"""Firebase Authentication for the device: email/password sign-in, then ID-token refresh.

The real database checks the rules against the ID token sent as ``?auth=``. The device signs in
once (Identity Toolkit ``accounts:signInWithPassword``), keeps the refresh token in RAM only,
and renews the ID token (valid one hour) five minutes before it expires or when the database
answers 401. The device's user is created by an administrator with uid ``device-<robot>`` (see
README), which is what ``database.rules.json`` lets write ``/robots/<robot>``.
"""

import json

AUTH_BASE = "https://identitytoolkit.googleapis.com"
TOKEN_BASE = "https://securetoken.googleapis.com"
SIGN_IN = AUTH_BASE + "/v1/accounts:signInWithPassword?key="
REFRESH = TOKEN_BASE + "/v1/token?key="
_MARGIN_MS = 300000


def endpoints(auth_base="", token_base=""):
    """``(sign_in_url, refresh_url)`` for the two bases (empty: Firebase's; a local database
    serves both at its own origin)."""
    return ((auth_base or AUTH_BASE).rstrip("/") + "/v1/accounts:signInWithPassword?key=",
            (token_base or TOKEN_BASE).rstrip("/") + "/v1/token?key=")


def _form(fields):
    """``application/x-www-form-urlencoded`` of a few ASCII-safe values (tokens are URL-safe)."""
    out = []
    for k, v in fields:
        out.append(k + "=" + "".join(c if c.isalpha() or c.isdigit() or c in "-_.~" else
                                     "%%%02X" % ord(c) for c in v))
    return "&".join(out).encode()


class PasswordAuth:
    def __init__(self, http, clock, api_key, email, password, timeout_s, log=None,
                 sign_in_url=SIGN_IN, refresh_url=REFRESH):
        self.http, self.clock = http, clock
        self._key, self._email, self._password = api_key, email, password
        self._timeout = timeout_s
        self._log = log if log is not None else (lambda level, text: None)
        self._sign_in_url, self._refresh_url = sign_in_url, refresh_url
        self._id = None
        self._refresh = None
        self._expires = 0

    def token(self):
        """A valid ID token, or None when sign-in failed (the request then fails with 401)."""
        now = self.clock.ticks_ms()
        if self._id is not None and self.clock.ticks_diff(self._expires, now) > _MARGIN_MS:
            return self._id
        try:
            if self._refresh is not None and self._renew(now):
                return self._id
            self._sign_in(now)
        except (OSError, ValueError, KeyError) as exc:
            self._log("warning", "sign-in failed: %r" % (exc,))
            self._id = None
        return self._id

    def invalidate(self):
        self._id = None

    def _post(self, url, body, content_type="application/json"):
        status, reply = self.http.request("POST", url + self._key, body, self._timeout, content_type)
        if status != 200:
            raise ValueError("authentication answered HTTP %d %s" % (status, _reason(reply)))
        return json.loads(reply)

    def _sign_in(self, now):
        reply = self._post(self._sign_in_url, json.dumps({"email": self._email, "password": self._password,
                                                          "returnSecureToken": True}).encode())
        self._store(now, reply["idToken"], reply["refreshToken"], reply["expiresIn"])

    def _renew(self, now):
        try:
            body = _form((("grant_type", "refresh_token"), ("refresh_token", self._refresh)))
            reply = self._post(self._refresh_url, body, "application/x-www-form-urlencoded")
        except ValueError:
            self._refresh = None
            return False
        self._store(now, reply["id_token"], reply["refresh_token"], reply["expires_in"])
        return True

    def _store(self, now, id_token, refresh_token, expires_in):
        self._id, self._refresh = id_token, refresh_token
        self._expires = self.clock.ticks_add(now, int(expires_in) * 1000)


def _reason(reply):
    """Firebase's error message (``INVALID_LOGIN_CREDENTIALS``), never the request's secrets."""
    try:
        return str(json.loads(reply)["error"]["message"])[:80]
    except (ValueError, KeyError, TypeError):
        return ""
