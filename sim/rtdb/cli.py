"""``clmr rtdb``: run the local Realtime Database until interrupted."""

from __future__ import annotations

import argparse
import errno
import ipaddress
import logging
import signal
import sys
import threading

from jetson.config import ConfigError, from_mapping, load_toml

from . import DEFAULT_RULES, PortUnavailable, start
from .rules import RulesError
from .server import RtdbConfig
from .tokens import write_names


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", help="address to bind (default 127.0.0.1: loopback only)")
    parser.add_argument("--port", type=int, help="TCP port (default 9000; 0 = any free port)")
    parser.add_argument("--data", help="file that keeps the data across restarts (default: memory only)")
    parser.add_argument("--rules", default=str(DEFAULT_RULES),
                        help="security rules JSON (default: the project's esp32/database.rules.json)")
    parser.add_argument("--robot", action="append", dest="robots",
                        help="robot id that gets a device token (repeatable; default clmr-01)")
    parser.add_argument("--tokens", help="private JSON file of fixed tokens {\"<token>\": {\"uid\": ...}}")
    parser.add_argument("--tokens-out",
                        help="write the generated tokens here (mode 0600) for other processes")
    parser.add_argument("--config", help="TOML file with an [rtdb] table (keys of RtdbConfig)")
    parser.add_argument("--no-owner", action="store_true",
                        help="refuse firebase-admin's local admin credential ('Bearer owner')")
    parser.add_argument("--quiet", action="store_true", help="do not print the tokens")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every request (tokens redacted)")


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
    try:
        table = load_toml(args.config).get("rtdb", {}) if args.config else {}
        table = dict(table)
        if args.host is not None:
            table["host"] = args.host
        table["port"] = args.port if args.port is not None else table.get("port", 9000)
        if args.no_owner:
            table["allow_owner"] = False
        config = from_mapping(RtdbConfig, table, "rtdb")
        db = start(data=args.data, rules=args.rules, robots=args.robots or ["clmr-01"],
                   token_file=args.tokens, config=config)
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
        write_names(args.tokens_out, db.tokens)
    print(f"Realtime Database on {db.url}  (firebase-admin: databaseURL={db.database_url()}"
          f" or FIREBASE_DATABASE_EMULATOR_HOST={db.emulator_host})", flush=True)
    print(f"rules: {args.rules}; data: {args.data or 'memory only'}", flush=True)
    if not args.quiet:
        for name, token in db.tokens.items():
            print(f"token {name}: {token}", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        db.stop()
        print("clmr rtdb: stopped, data saved", flush=True)
    return 0
