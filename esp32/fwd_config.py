"""The forwarder's configuration: a JSON file on the device (``config.json``, never committed).

``load(text)`` / ``check(dict)`` fill in defaults and refuse unknown keys, wrong types and
out-of-range values with a ``ValueError`` that names the key and the range. (The Jetson side
validates its TOML with ``jetson.config``; MicroPython cannot import it, so this is the device's
own small validator.) ``config.example.json`` shows every key.
"""

import json

# key -> (default, type, lo, hi); None = required / no bound
NUMBERS = {
    "batch_period_ms": (150, int, 10, 10000),
    "batch_max": (25, int, 1, 1000),
    "capacity": (400, int, 2, 10000000),
    "backoff_min_ms": (200, int, 10, 60000),
    "backoff_max_ms": (5000, int, 10, 600000),
    "heartbeat_ms": (1000, int, 100, 600000),
    "partial_timeout_ms": (200, int, 10, 10000),
    "http_timeout_ms": (5000, int, 100, 60000),
    "ntp_resync_s": (3600, int, 60, 86400),
}
STRINGS = {"robot": "clmr-01", "database_url": None, "ntp_host": "pool.ntp.org"}
TABLES = {
    "auth": {"token": "", "api_key": "", "email": "", "password": ""},
    "wifi": {"ssid": "", "password": ""},
    "uart": {"id": 2, "baud": 500000, "rx": 16, "tx": 17, "rxbuf": 8192},
    "serial": {"port": "", "baud": 500000},
    "tls": {"ca_file": ""},
}
_BAD_ROBOT = ".$#[]/"


def _fail(text):
    raise ValueError("config: " + text)


def check(raw):
    if not isinstance(raw, dict):
        _fail("expected a JSON object")
    known = list(NUMBERS) + list(STRINGS) + list(TABLES)
    for k in raw:
        if k not in known:
            _fail("unknown key %r (known: %s)" % (k, ", ".join(sorted(known))))
    cfg = {}
    for k, (default, kind, lo, hi) in NUMBERS.items():
        v = raw.get(k, default)
        if isinstance(v, bool) or not isinstance(v, kind):
            _fail("%s must be an integer, got %r" % (k, v))
        if v < lo or v > hi:
            _fail("%s = %r is out of range (allowed: %s <= value <= %s)" % (k, v, lo, hi))
        cfg[k] = v
    for k, default in STRINGS.items():
        v = raw.get(k, default)
        if not isinstance(v, str) or not v:
            _fail("%s must be a non-empty string" % k)
        cfg[k] = v
    for name, defaults in TABLES.items():
        table = raw.get(name, {})
        if not isinstance(table, dict):
            _fail("%s must be an object" % name)
        out = {}
        for k in table:
            if k not in defaults:
                _fail("unknown key %s.%s (known: %s)" % (name, k, ", ".join(sorted(defaults))))
        for k, default in defaults.items():
            v = table.get(k, default)
            if type(v) is not type(default):
                _fail("%s.%s must be of type %s" % (name, k, type(default).__name__))
            out[k] = v
        cfg[name] = out
    for ch in _BAD_ROBOT:
        if ch in cfg["robot"]:
            _fail("robot must not contain any of . $ # [ ] /")
    url = cfg["database_url"]
    if not (url.startswith("https://") or url.startswith("http://")):
        _fail("database_url must start with https:// (or http:// for a local database)")
    if cfg["capacity"] <= cfg["batch_max"]:
        _fail("capacity must be larger than batch_max")
    if cfg["backoff_max_ms"] < cfg["backoff_min_ms"]:
        _fail("backoff_max_ms must be >= backoff_min_ms")
    auth = cfg["auth"]
    if not auth["token"] and not (auth["api_key"] and auth["email"] and auth["password"]):
        _fail("auth needs a token, or api_key + email + password (Firebase email sign-in)")
    return cfg


def load(text):
    try:
        raw = json.loads(text)
    except ValueError as exc:
        _fail("not valid JSON (%s)" % exc)
    return check(raw)


def load_file(path):
    with open(path) as fh:
        return load(fh.read())


def redacted(cfg):
    """The configuration for a log line: secrets replaced by ``***``."""
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            v = dict((kk, "***" if (kk in ("token", "password", "api_key") and vv) else vv)
                     for kk, vv in v.items())
        out[k] = v
    return out
