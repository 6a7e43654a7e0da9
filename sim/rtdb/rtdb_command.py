"""``clmr rtdb``: run the local Realtime Database until interrupted."""

from __future__ import annotations

import argparse
import errno
import ipaddress
import logging
import os
import secrets
import signal
import sys
import threading

from jetson.config import ConfigError, from_mapping, load_toml
from protocol.database import DEFAULT_ROBOT_ID

from . import DEFAULT_RULES, PortUnavailable, start
from .rtdb_server import RtdbConfig
from .rules import RulesError
from .signin import Account, load_accounts
from .store import FSYNC_MODES
from .tokens import check_private, write_names

PASSWORD_ENV = "CLMR_RTDB_PASSWORD"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="address to bind (default 127.0.0.1: loopback only)")
    parser.add_argument("--port", type=int, help="TCP port (default 9000; 0 = any free port)")
    parser.add_argument("--data", help="file that keeps the data across restarts (default: memory only)")
    parser.add_argument("--rules", default=str(DEFAULT_RULES),
                        help="security rules JSON (default: the project's esp32/database.rules.json)")
    parser.add_argument("--robot", action="append", dest="robots",
                        help=f"robot id that gets a device token (repeatable; default {DEFAULT_ROBOT_ID})")
    parser.add_argument("--tokens", help="private JSON file (mode 0600) of fixed tokens "
                                         "{\"<token>\": {\"uid\": ...}}")
    parser.add_argument("--tokens-out",
                        help="write the generated tokens here (mode 0600, never through a symbolic link) "
                             "for other processes")
    parser.add_argument("--config", help="TOML file with an [rtdb] table (keys of RtdbConfig)")
    parser.add_argument("--no-owner", action="store_true",
                        help="refuse firebase-admin's local admin credential ('Bearer owner'; the default)")
    parser.add_argument("--allow-owner", action="store_true",
                        help="accept 'Bearer owner' from loopback as admin (firebase-admin's emulator mode; "
                             "the telemetry tools and tests need it)")
    parser.add_argument("--cors-origin", action="append", dest="cors_origins",
                        help="page origin answered with CORS headers, e.g. http://127.0.0.1:8080 "
                             "(repeatable)")
    parser.add_argument("--fsync", choices=FSYNC_MODES, help="journal durability (default batch: within 1 s)")
    parser.add_argument("--accounts", help="private JSON file (mode 0600) of sign-in accounts "
                                           "[{\"email\", \"uid\", \"password_hash\"}]")
    parser.add_argument("--user", action="append", dest="users", metavar="EMAIL:UID",
                        help="a sign-in account; its password is read from $CLMR_RTDB_PASSWORD or "
                             "generated and printed once (repeatable)")
    parser.add_argument("--token-ttl", type=float, help="sign-in ID token lifetime in s (default 3600)")
    parser.add_argument("--api-key",
                        help="API key the sign-in endpoints require (default: any non-empty key)")
    parser.add_argument("--quiet", action="store_true", help="do not print the tokens")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every request (tokens redacted)")


def _flag_settings(args: argparse.Namespace) -> dict:
    """``[rtdb]`` keys given as flags (flags win over the TOML file)."""
    out: dict = {}
    if args.allow_owner:
        out["allow_owner"] = True
    if args.cors_origins:
        out["cors_origins"] = tuple(args.cors_origins)
    for key, value in (("fsync", args.fsync), ("token_ttl_s", args.token_ttl), ("api_key", args.api_key)):
        if value is not None:
            out[key] = value
    return out


def _accounts(args: argparse.Namespace) -> list[Account]:
    """Accounts from ``--accounts`` and ``--user``; a generated password is printed once, here only."""
    accounts = []
    if args.accounts:
        check_private(args.accounts, "--accounts")
        accounts = load_accounts(args.accounts)
    for spec in args.users or []:
        email, sep, uid = spec.rpartition(":")
        if not sep or not email or not uid:
            raise ValueError(f"--user {spec!r}: expected EMAIL:UID")
        password = os.environ.get(PASSWORD_ENV)
        if not password:
            password = secrets.token_urlsafe(12)
            print(f"password of {email}: {password}  (generated; not stored anywhere)", flush=True)
        accounts.append(Account.with_password(email, uid, password))
    return accounts


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _port_message(exc: PortUnavailable) -> str:
    """One line: which port, why, and what to do instead."""
    held = " (another clmr rtdb or another program holds it)" if exc.errno == errno.EADDRINUSE else ""
    return (f"clmr rtdb: port {exc.port} on {exc.host} is not available: {exc.strerror}{held}; "
            f"choose another with --port N, or --port 0 for any free port")


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    done = threading.Event()          # before the address is printed: a SIGTERM right after it still saves
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        table = load_toml(args.config).get("rtdb", {}) if args.config else {}
        table = dict(table)
        if args.host is not None:
            table["host"] = args.host
        table["port"] = args.port if args.port is not None else table.get("port", 9000)
        if args.no_owner:
            table["allow_owner"] = False
        table.update(_flag_settings(args))
        accounts = _accounts(args)
        if args.tokens:
            check_private(args.tokens, "--tokens")
        config = from_mapping(RtdbConfig, table, "rtdb")
        db = start(data=args.data, rules=args.rules, robots=args.robots or [DEFAULT_ROBOT_ID],
                   token_file=args.tokens, config=config, accounts=accounts)
    except PortUnavailable as exc:
        print(_port_message(exc), file=sys.stderr)
        return 2
    except (ConfigError, RulesError, ValueError, OSError) as exc:
        print(f"clmr rtdb: {exc}", file=sys.stderr)
        return 2
    if not _loopback(db.host):
        print(f"clmr rtdb: WARNING: listening on {db.host}, not loopback: plain HTTP, tokens travel in clear "
              "and 'Bearer owner' is refused from other hosts", file=sys.stderr, flush=True)
    if args.tokens_out:
        try:
            write_names(args.tokens_out, db.tokens)
        except (ValueError, OSError) as exc:
            db.stop()
            print(f"clmr rtdb: {exc}", file=sys.stderr)
            return 2
    print(f"Realtime Database on {db.url}  (firebase-admin: databaseURL={db.database_url()}"
          f" or FIREBASE_DATABASE_EMULATOR_HOST={db.emulator_host})", flush=True)
    print(f"rules: {args.rules}; data: {args.data or 'memory only'}", flush=True)
    if not args.quiet:
        for name, token in db.tokens.items():
            print(f"token {name}: {token}", flush=True)
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        db.stop()
        print("clmr rtdb: stopped, data saved", flush=True)
    return 0
